"""What the runner calls: the map crops and the raw scans of a dataset split, per scale preset.

* `map_crops(dataset, "train", scale, seed)`: `scale.train_crops` random training crops
  (`crop.training_crops`, at least `scale.min_crop_points` points each, reproducible by seed), spread
  evenly over the split's sequences, one map per sequence.
* `map_crops(dataset, "val", scale)`: `scale.val_crops` Algorithm-1 crops evenly spaced along the
  validation trajectory, cut in real time as the map grows (`crop.stream_crops`), so a crop holds only
  what was mapped up to its pose, as in flight. Empty crops are skipped.
* `map_crops(dataset, "fit" | "holdout", scale, seed)`: the two spatially separate parts of the
  training split (`lzbench.pipeline.holdout`): `scale.train_crops` random crops of the fit region and
  `scale.val_crops` of the holdout region (at least half `scale.min_crop_points` points each: the
  region is narrower than the map), each from its region's points alone. "fit-matched" |
  "holdout-matched" are the same with the holdout band placed to match the fit side's class mix
  (`--selection holdout-matched`).
* `raw_scans(dataset, split, scale)`: at most `scale.max_eval_frames` raw scans of the split (in the
  sensor frame, with their poses), evenly spaced over the split's frames.

Each split's maps are built once per process and kept, with the crops, in a small in-memory cache
keyed by the dataset (class, name, root, scale, seed, splits); `clear_cache()` empties it.

Streamed splits (`--scale paper`, or `stream=True`): the crops go to the on-disk crop cache
(`lzbench.pipeline.cropcache`) instead, built one sequence's map at a time, each crop written as it
is cut, no map kept afterwards; `map_crops` then returns a lazy, memory-mapped `CachedCrops`. The
crops are the same as the in-memory path's, in the same order (tests/test_cropcache.py), and a later
process reads them back instead of rebuilding the maps.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from lzbench.dataset import Dataset, has_flight
from lzbench.errors import DataError
from lzbench.pipeline import cropcache
from lzbench.pipeline.crop import algorithm1_steps, stream_crops, training_crops
from lzbench.pipeline.holdout import (
    FIT,
    GUARD_M,
    HOLDOUT,
    HOLDOUT_FRACTION,
    PARTS,
    Region,
    RegionMap,
    map_region,
    parse_part,
    scan_in_region,
    scans_region,
)
from lzbench.pipeline.mapping import PointMap, build_map
from lzbench.scales import Scale
from lzbench.types import Crop, Frame

LAG = 10  # Algorithm 1's pose lag
TRAIN = "train"
RANDOM_SPLITS = (TRAIN, *PARTS)  # splits of random crops, drawn by seed

_MAPS: dict[tuple, PointMap] = {}
_CROPS: dict[tuple, Sequence[Crop]] = {}
STREAMED_SCALES = ("paper",)  # scales whose crops go through the on-disk crop cache


def clear_cache() -> None:
    _MAPS.clear()
    _CROPS.clear()


def _dataset_key(dataset: Dataset) -> tuple:
    root = dataset.ensure_ready()
    splits = getattr(dataset, "_splits", None)
    return (
        type(dataset).__module__,
        type(dataset).__qualname__,
        dataset.name,
        str(root),
        dataset.scale,
        dataset.seed,
        repr(splits),
    )


def split_map(dataset: Dataset, split: str, sequence: str) -> PointMap:
    """The full map of one sequence of a split (built once per process)."""
    key = (_dataset_key(dataset), split, sequence)
    if key not in _MAPS:
        seq = next(s for s in dataset.sequences(split) if s.name == sequence)
        _MAPS[key] = build_map(seq.frames(labels=True), sequence=sequence)
    return _MAPS[key]


def _even_counts(n: int, parts: int) -> list[int]:
    return [n // parts + (1 if i < n % parts else 0) for i in range(parts)]


def map_crops(
    dataset: Dataset, split: str, scale: Scale, seed: int = 0, *, stream: bool | None = None, progress: bool = False
) -> Sequence[Crop]:
    """Training crops (split "train") or Algorithm-1 crops (any other split); module docstring.

    `stream` (default: the scale is in STREAMED_SCALES) goes through the on-disk crop cache.
    """
    if stream is None:
        stream = scale.name in STREAMED_SCALES
    key = (
        _dataset_key(dataset),
        split,
        scale.name,
        scale.train_crops,
        scale.val_crops,
        scale.min_crop_points,
        scale.crop_size_m,
        seed if split in RANDOM_SPLITS else None,
        stream,
    )
    if key in _CROPS:
        return _CROPS[key]
    if stream:
        _CROPS[key] = _cached_crops(dataset, split, scale, seed, progress)
        return _CROPS[key]
    crops = list(cut_crops(dataset, split, scale, seed, keep_maps=True))
    _CROPS[key] = crops
    return crops


def crop_material(dataset: Dataset, split: str, scale: Scale, seed: int) -> dict[str, Any]:
    """What a cached split is keyed by: the data, the crop settings, the seed of random crops."""
    return {
        "card": dataset.card(),
        "root": str(dataset.ensure_ready()),
        "splits": repr(getattr(dataset, "_splits", None)),
        "split": split,
        "scale": scale.name,
        "train_crops": scale.train_crops,
        "val_crops": scale.val_crops,
        "min_crop_points": scale.min_crop_points,
        "crop_size_m": scale.crop_size_m,
        "lag": LAG,
        "seed": seed if split in RANDOM_SPLITS else None,
        **({"holdout": _holdout_material(split)} if split in PARTS else {}),
    }


def _holdout_material(split: str) -> dict[str, Any]:
    """What keys a part's cached crops: the cut's settings (and its placement unless "end", so the
    crops every earlier "end" run cached keep their keys)."""
    placement = parse_part(split)[1]
    return {"fraction": HOLDOUT_FRACTION, "guard_m": GUARD_M} | ({} if placement == "end" else {"placement": placement})


def _cached_crops(dataset: Dataset, split: str, scale: Scale, seed: int, progress: bool) -> cropcache.CachedCrops:
    from lzbench.progress import progress_bar, progress_write

    material = crop_material(dataset, split, scale, seed)
    folder = cropcache.split_dir(dataset.name or "dataset", scale.name, split, material)
    total = scale.train_crops if split == TRAIN or (split in PARTS and parse_part(split)[0] == FIT) else scale.val_crops

    def build() -> Iterator[Crop]:
        progress_write(f"cutting {total} {split} crops of {dataset.name} into the crop cache {folder}")
        crops = cut_crops(dataset, split, scale, seed, keep_maps=False, progress=progress)
        return iter(progress_bar(crops, enabled=progress, total=total, desc=f"crops ({split})", unit="crop"))

    return cropcache.open_or_build(folder, material, build, log=progress_write)


def cut_crops(
    dataset: Dataset, split: str, scale: Scale, seed: int, keep_maps: bool, progress: bool = False
) -> Iterator[Crop]:
    """The split's crops in order, numbered; `keep_maps=False` builds one map at a time and keeps none."""
    i = 0
    for crop in _raw_crops(dataset, split, scale, seed, keep_maps, progress):
        crop.index = i
        i += 1
        yield crop


def _raw_crops(
    dataset: Dataset, split: str, scale: Scale, seed: int, keep_maps: bool, progress: bool
) -> Iterator[Crop]:
    seqs = dataset.sequences(TRAIN if split in PARTS else split)
    size = (scale.crop_size_m, scale.crop_size_m)
    if split in PARTS:
        yield from _part_crops(dataset, split, scale, seed, keep_maps, progress)
    elif split == "train":
        for j, (seq, n) in enumerate(zip(seqs, _even_counts(scale.train_crops, len(seqs)))):
            if keep_maps:
                pmap = split_map(dataset, split, seq.name)
            else:  # built for this sequence's crops only, then dropped
                pmap = build_map(seq.frames(labels=True), progress=progress, sequence=seq.name)
            crop_seed = seed * 1009 + j
            if keep_maps:
                yield from training_crops(pmap, n, size=size, min_points=scale.min_crop_points, seed=crop_seed)
            else:  # one crop alive at a time: a paper-scale sequence's 240 crops are ~5 GB together
                yield from iter_training_crops(pmap, n, size=size, min_points=scale.min_crop_points, seed=crop_seed)
            del pmap
    elif not has_flight(dataset.card()):
        yield from _tile_crops(dataset, split, scale, keep_maps, progress)
    else:
        steps = [(s, k) for s in range(len(seqs)) for k, _ in algorithm1_steps(len(seqs[s]), LAG)]
        if steps:
            pick = np.unique(np.linspace(0, len(steps) - 1, min(scale.val_crops, len(steps))).round().astype(int))
            wanted = [steps[i] for i in pick]
            for s, seq in enumerate(seqs):
                at = [k for (ws, k) in wanted if ws == s]
                pmap = PointMap(sequence=seq.name)
                if at:
                    for c in stream_crops(seq.frames(labels=True), size=size, lag=LAG, at=at, pmap=pmap):
                        if len(c.cloud):
                            yield c
                    if keep_maps:  # the stream adds every frame, so the map is complete afterwards: keep it
                        pmap.compact()
                        _MAPS.setdefault((_dataset_key(dataset), split, seq.name), pmap)


def _tile_crops(dataset: Dataset, split: str, scale: Scale, keep_maps: bool, progress: bool) -> Iterator[Crop]:
    """Whole-tile evaluation of a map without a flight: crop-size tiles partitioning each sequence's
    map (`lzbench.pipeline.tiles.tile_grid`, coverage 1), so every labelled point is scored once."""
    from lzbench.pipeline.tiles import tile_grid

    size = float(scale.crop_size_m)
    for seq in dataset.sequences(split):
        if keep_maps:
            pmap = split_map(dataset, split, seq.name)
        else:
            pmap = build_map(seq.frames(labels=True), progress=progress, sequence=seq.name)
        if not len(pmap):
            continue
        pts = pmap.points()
        tiling = tile_grid(pts.xyz[:, :2], size, 1, source=str(seq.path))
        z0 = float(pmap.z_min)
        for centre, idx in zip(tiling.centres, tiling.indices):
            tile = pts.subset(idx)
            origin = np.array([centre[0], centre[1], z0])
            local = replace(tile, xyz=(tile.xyz - origin).astype(np.float32), origin=origin)
            yield Crop(cloud=local, centre=origin.copy(), size=(size, size), index=0, sequence=seq.name)
        del pmap, pts


def _part_crops(
    dataset: Dataset, split: str, scale: Scale, seed: int, keep_maps: bool, progress: bool
) -> Iterator[Crop]:
    """Random crops of one region (fit or holdout) of each training sequence (module docstring)."""
    part, placement = parse_part(split)
    seqs = dataset.sequences(TRAIN)
    size = (scale.crop_size_m, scale.crop_size_m)
    total = scale.train_crops if part == FIT else scale.val_crops
    min_points = scale.min_crop_points if part == FIT else max(1, scale.min_crop_points // 2)
    for j, (seq, n) in enumerate(zip(seqs, _even_counts(total, len(seqs)))):
        if n == 0:
            continue
        if keep_maps:
            pmap = split_map(dataset, TRAIN, seq.name)
        else:
            pmap = build_map(seq.frames(labels=True), progress=progress, sequence=seq.name)
        view = RegionMap(pmap, map_region(pmap, part, placement=placement))
        crop_seed = seed * 1009 + j + (0 if part == FIT else 7919)  # the two parts draw apart
        if keep_maps:
            yield from training_crops(view, n, size=size, min_points=min_points, seed=crop_seed)  # type: ignore[arg-type]
        else:
            yield from iter_training_crops(view, n, size=size, min_points=min_points, seed=crop_seed)  # type: ignore[arg-type]
        del pmap, view


def iter_training_crops(
    pmap: PointMap, n: int, size: tuple[float, float], min_points: int, seed: int
) -> Iterator[Crop]:
    """`crop.training_crops` one crop at a time: the same draws from the same generator, the same crops.

    training_crops returns its list only when all are cut; this yields each as it is accepted, so a
    consumer that writes it to the crop cache holds one. tests/test_cropcache.py checks the two agree.
    """
    if n <= 0:
        return
    sx, sy = float(size[0]), float(size[1])
    x0, x1, y0, y1, _, _ = pmap.bounds
    lo_x, hi_x = (x0 + sx / 2, x1 - sx / 2) if x1 - x0 > sx else ((x0 + x1) / 2,) * 2
    lo_y, hi_y = (y0 + sy / 2, y1 - sy / 2) if y1 - y0 > sy else ((y0 + y1) / 2,) * 2
    rng = np.random.default_rng(seed)
    accepted = 0
    for _ in range(50 * n + 100):
        centre = np.array([rng.uniform(lo_x, hi_x), rng.uniform(lo_y, hi_y), 0.0])
        t0 = time.perf_counter()
        cloud = pmap.crop_box(centre[:2], (sx, sy))
        ms = (time.perf_counter() - t0) * 1e3
        if len(cloud) >= min_points:
            centre[2] = cloud.origin[2]
            yield Crop(cloud=cloud, centre=centre, size=(sx, sy), index=accepted, sequence=pmap.sequence, crop_ms=ms)
            accepted += 1
            if accepted == n:
                return
    raise DataError(
        None,
        f"only {accepted} of {n} random {sx:g} x {sy:g} m crops reached {min_points:,} points in "
        f"{50 * n + 100} draws (the map of sequence {pmap.sequence} has {len(pmap):,} points); "
        "lower min_points or use a denser map",
    )


def raw_scans(dataset: Dataset, split: str, scale: Scale) -> list[Frame]:
    """At most `scale.max_eval_frames` raw scans of the split, evenly spaced, in the sensor frame.

    "fit" / "holdout": the training split's scans taken in that region, its points alone
    (`lzbench.pipeline.holdout`); the holdout part has at most half as many scans."""
    if split in PARTS:
        return _part_scans(dataset, split, scale)
    seqs = dataset.sequences(split)
    index = [(s, i) for s, seq in enumerate(seqs) for i in range(len(seq))]
    if not index:
        return []
    count = min(scale.max_eval_frames, len(index))
    pick = np.unique(np.linspace(0, len(index) - 1, count).round().astype(int))
    poses: dict[int, np.ndarray] = {}
    frames = []
    for s, i in (index[p] for p in pick):
        seq = seqs[s]
        if s not in poses:
            has_poses = (seq.path / "poses.txt").exists()
            poses[s] = seq.poses() if has_poses else np.tile(np.eye(4), (len(seq), 1, 1))
        p = poses[s]
        frames.append(
            Frame(
                cloud=seq.cloud(i, labels=True),
                pose=p[i],
                index=i,
                sequence=seq.name,
                end_pose=p[i + 1] if i + 1 < len(p) else None,
            )
        )
    return frames


def _part_scans(dataset: Dataset, split: str, scale: Scale) -> list[Frame]:
    """The training scans (as split "train" picks them; half as many for the holdout part), each cut
    to the part's region of its sequence (module docstring of lzbench.pipeline.holdout).

    The "end" placement finds each side's cut from that side's own scans (as every earlier run
    did); the "matched" one chooses its band from all the training scans, so both sides get the same."""
    part, placement = parse_part(split)
    frames = every = raw_scans(dataset, TRAIN, scale)
    if part == HOLDOUT:
        keep = max(1, len(frames) // 2)
        frames = [frames[i] for i in np.unique(np.linspace(0, len(frames) - 1, keep).round().astype(int))]
    by_seq: dict[str, Region] = {}
    for name in dict.fromkeys(f.sequence for f in frames):
        mine = [f for f in (frames if placement == "end" else every) if f.sequence == name]
        by_seq[name] = scans_region([f.cloud for f in mine], [f.pose for f in mine], part, placement=placement)
    out = []
    for f in frames:
        cloud = scan_in_region(f.cloud, f.pose, by_seq[f.sequence])
        if len(cloud):
            out.append(replace(f, cloud=cloud))
    return out
