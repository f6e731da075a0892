"""ROI crops from a map (Section III-D): Algorithm 1 for inference, random boxes for training.

Algorithm 1: at each new mapping pose P_k, a box of `size` (100 x 100 m) centred on P_(k-lag)
(lag 10), spanning the map's full z range, transformed to the local frame (`PointMap.crop_box`: origin
at the box centre and the map's minimum z). It is defined from k = lag on; `inference_crops` starts
there (or at the last pose for a trajectory shorter than the lag, centred on pose 0). `crop_ms` is the
wall time of the cut alone, the paper's "cropping time".

`inference_crops` cuts from a finished map (every crop sees the whole map, also points scanned after
P_k); `stream_crops` is the real-time form: it adds scans one at a time and cuts after each, so the
crop at P_k holds only what was mapped up to k.

Training crops: box centres drawn uniformly over the map's x-y extent (shrunk by half a box so the
box lies inside the map when it can), redrawn until the crop holds `min_points` points (200,000 in
the paper, `Scale.min_crop_points` per preset), reproducible by seed.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from typing import cast

import numpy as np

from lzbench.errors import DataError
from lzbench.pipeline.mapping import PointMap
from lzbench.types import Crop, Frame


def _timed_crop(pmap: PointMap, centre: np.ndarray, size, pose, index: int) -> Crop:
    t0 = time.perf_counter()
    cloud = pmap.crop_box(centre[:2], size)
    ms = (time.perf_counter() - t0) * 1e3
    return Crop(
        cloud=cloud,
        centre=np.asarray(centre, np.float64)[:3].copy(),
        size=tuple(size),
        pose=None if pose is None else np.array(pose),
        index=index,
        sequence=pmap.sequence,
        crop_ms=ms,
    )


def algorithm1_steps(n_poses: int, lag: int = 10, every: int = 1) -> list[tuple[int, int]]:
    """(k, centre pose index) pairs Algorithm 1 visits on a trajectory of `n_poses` poses."""
    if n_poses <= 0:
        return []
    start = min(lag, n_poses - 1)
    return [(k, max(k - lag, 0)) for k in range(start, n_poses, max(int(every), 1))]


def inference_crops(
    pmap: PointMap, poses: np.ndarray, size=(100.0, 100.0), lag: int = 10, every: int = 1
) -> Iterator[Crop]:
    """Algorithm 1 on a finished map: for k = lag, lag + every, ..., a crop centred on pose k - lag."""
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    for i, (k, c) in enumerate(algorithm1_steps(len(poses), lag, every)):
        yield _timed_crop(pmap, poses[c, :3, 3], size, poses[k], index=i)


def stream_crops(
    frames: Iterable[Frame],
    size=(100.0, 100.0),
    lag: int = 10,
    every: int = 1,
    at: Iterable[int] | None = None,
    pmap: PointMap | None = None,
    motion_compensate: bool = True,
) -> Iterator[Crop]:
    """Algorithm 1 in real time: add each scan to `pmap` (a new map if None), then at k >= lag (every
    `every`th, or only the frame numbers in `at`) cut the box centred on the pose k - lag."""
    pmap = pmap if pmap is not None else PointMap()
    wanted = None if at is None else set(int(a) for a in at)
    i = 0
    for k, frame in enumerate(frames):
        if k == 0 and not len(pmap):
            pmap.sequence = frame.sequence
        pmap.add(frame, motion_compensate=motion_compensate)
        due = (k in wanted) if wanted is not None else (k >= lag and (k - lag) % max(every, 1) == 0)
        if due:
            centre = pmap.trajectory[max(k - lag, 0), :3, 3]
            yield _timed_crop(pmap, centre, size, frame.pose, index=i)
            i += 1


def training_crops(
    pmap: PointMap, n: int, size=(100.0, 100.0), min_points: int = 200_000, seed: int = 0, max_draws: int | None = None
) -> list[Crop]:
    """`n` random boxes with at least `min_points` points each (module docstring); raises DataError
    when `max_draws` (default 50 n + 100) draws do not give enough, naming what the map holds."""
    if n <= 0:
        return []
    if not len(pmap):
        raise DataError(None, "the map is empty: no training crops can be cut")
    # np.isscalar's stub narrows to every scalar type (complex too); size is a real number here
    sx, sy = (float(cast(float, size)),) * 2 if np.isscalar(size) else (float(size[0]), float(size[1]))
    x0, x1, y0, y1, _, _ = pmap.bounds
    lo_x, hi_x = (x0 + sx / 2, x1 - sx / 2) if x1 - x0 > sx else ((x0 + x1) / 2,) * 2
    lo_y, hi_y = (y0 + sy / 2, y1 - sy / 2) if y1 - y0 > sy else ((y0 + y1) / 2,) * 2
    rng = np.random.default_rng(seed)
    max_draws = 50 * n + 100 if max_draws is None else max_draws
    crops: list[Crop] = []
    best = 0
    for _ in range(max_draws):
        centre = np.array([rng.uniform(lo_x, hi_x), rng.uniform(lo_y, hi_y), 0.0])
        crop = _timed_crop(pmap, centre, (sx, sy), None, index=len(crops))
        best = max(best, len(crop.cloud))
        if len(crop.cloud) >= min_points:
            crop.centre[2] = crop.cloud.origin[2]
            crops.append(crop)
            if len(crops) == n:
                return crops
    raise DataError(
        None,
        f"only {len(crops)} of {n} random {sx:g} x {sy:g} m crops reached {min_points:,} "
        f"points in {max_draws} draws (largest {best:,}; the map has {len(pmap):,} points over "
        f"{x1 - x0:.0f} x {y1 - y0:.0f} m); lower min_points or use a denser map",
    )
