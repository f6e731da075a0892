"""Crop-size tiles covering a whole map, and the overlap rule that stitches their predictions back.

`lzbench predict` runs a map-crop method over a map that has no trajectory (a LAS/LAZ or PLY tile)
by cutting it into square tiles of the crop size the method was trained on (`Scale.crop_size_m`,
100 m); issue 14's whole-tile evaluation reuses the same tiling.

Tiling (`tile_grid`). `coverage` K sets the stride, `size / K`: K = 1 (the default) gives a
partition, every point in exactly one tile; K = 2 gives half-tile steps, every point away from the
border in 2 x 2 tiles. The grid is centred on the points' x-y extent, so a map smaller than one
tile sits in the middle of its tile (as in a training crop) rather than in a corner. Membership is
computed in whole stride cells (cell = floor((x - x0) / stride)), never by comparing a point with
two float box edges, so a point on a tile edge belongs to exactly the tiles its cell says: tile i
holds the cells i .. i + K - 1, i.e. the half-open box [x0 + i stride, x0 + i stride + size). Tiles
whose box holds no point are left out.

Overlap rule (`stitch`), for tiles and for Algorithm-1 crops alike, given each crop's point indices,
labels and LZ scores (in [0, 1]):

- `mean` (default): a point's score is the mean of the scores of every crop that holds it; its
  label is LZ when that mean is above 0.5, non-LZ otherwise (a tie is non-LZ: not known to be safe).
- `nearest`: the point takes label and score from the crop, among those that hold it, whose centre
  is nearest in x-y (ties: the lower crop number).

A point that no crop holds gets label 0 (unlabeled) and score NaN. With K = 1 both rules give the
same result, and each point's label is exactly the label its one tile's prediction gave it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lzbench.errors import DataError
from lzbench.pipeline.grids import check_span
from lzbench.types import LZ, NON_LZ, UNLABELED

OVERLAP_RULES = ("mean", "nearest")


@dataclass(frozen=True)
class Tiling:
    """Tiles of one map: their centres and the indices of the points each holds.

    size: tile edge (m).  stride: distance between neighbouring tile centres (size / coverage).
    origin: x-y of the lower-left corner of grid tile (0, 0).  ij: (T, 2) grid column and row of
    each kept tile.  centres: (T, 2) float64 x-y of each tile's centre.  indices: per tile, the
    ascending int64 indices of the points its box holds.
    """

    size: float
    stride: float
    coverage: int
    origin: np.ndarray
    ij: np.ndarray
    centres: np.ndarray
    indices: list[np.ndarray]

    def __len__(self) -> int:
        return len(self.indices)

    def counts(self, n_points: int) -> np.ndarray:
        """(N,) how many tiles hold each point."""
        if not self.indices:
            return np.zeros(n_points, np.int64)
        return np.bincount(np.concatenate(self.indices), minlength=n_points)


def _axis_grid(v: np.ndarray, size: float, stride: float, k: int) -> tuple[float, int, np.ndarray]:
    """x0, number of tiles and each value's stride cell (clipped into the grid) along one axis."""
    lo, hi = float(v.min()), float(v.max())
    span = hi - lo
    n = max(1, int(np.floor(span / stride)) + 2 - k)  # (n + k - 1) * stride > span: the max point is inside
    x0 = (lo + hi) / 2 - (n + k - 1) * stride / 2
    cells = np.floor((v - x0) / stride).astype(np.int64)
    np.clip(cells, 0, n + k - 2, out=cells)  # a rounding at the outer edges cannot drop a point
    return x0, n, cells


def tile_grid(xy: np.ndarray, size: float = 100.0, coverage: int = 1, source: str | None = None) -> Tiling:
    """Tiles of edge `size` covering every point of `xy` (N, >= 2), stride size / coverage.

    Every point lies in at least one tile and, away from the grid's border, in coverage^2 tiles
    (module docstring). Raises DataError (naming `source`) for no points, non-finite coordinates,
    a bad size or coverage, or an extent too large to index.
    """
    xy = np.asarray(xy)
    if xy.ndim != 2 or xy.shape[1] < 2 or len(xy) == 0:
        raise DataError(source, f"tiling needs (N, 2) coordinates with N > 0, got shape {xy.shape}")
    if not (np.isfinite(size) and size > 0):
        raise DataError(source, f"tile size must be a positive number of metres, got {size}")
    if int(coverage) != coverage or coverage < 1:
        raise DataError(source, f"tile coverage must be a whole number >= 1, got {coverage}")
    k = int(coverage)
    stride = float(size) / k
    x = np.asarray(xy[:, 0], np.float64)
    y = np.asarray(xy[:, 1], np.float64)
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise DataError(source, "NaN/inf coordinates cannot be tiled")
    for name, v in (("x", x), ("y", y)):
        check_span(float(v.min()), float(v.max()), stride, name, source, what="tiles")
    x0, nx, cx = _axis_grid(x, size, stride, k)
    y0, ny, cy = _axis_grid(y, size, stride, k)
    # each point belongs to the tiles (cx - a, cy - b) for a, b in 0 .. k-1 that lie in the grid
    tile_ids, point_ids = [], []
    points = np.arange(len(x), dtype=np.int64)
    for a in range(k):
        ti = cx - a
        ok_i = (ti >= 0) & (ti < nx)
        for b in range(k):
            tj = cy - b
            ok = ok_i & (tj >= 0) & (tj < ny)
            tile_ids.append(tj[ok] * nx + ti[ok])
            point_ids.append(points[ok])
    tid = np.concatenate(tile_ids)
    pid = np.concatenate(point_ids)
    order = np.argsort(tid, kind="stable")
    tid, pid = tid[order], pid[order]
    keys, starts = np.unique(tid, return_index=True)
    bounds = np.append(starts, len(tid))
    indices = [np.sort(pid[s:e]) for s, e in zip(bounds[:-1], bounds[1:])]
    ij = np.column_stack([keys % nx, keys // nx]).astype(np.int64)
    centres = np.column_stack([x0 + ij[:, 0] * stride + size / 2, y0 + ij[:, 1] * stride + size / 2])
    return Tiling(float(size), stride, k, np.array([x0, y0]), ij, centres, indices)


def box_members(xy: np.ndarray, centres: np.ndarray, size: float) -> list[np.ndarray]:
    """Per centre, the ascending indices of the points in the half-open box [c - size/2, c + size/2).

    The boxes `PointMap.crop_box` cuts (Algorithm-1 crops at arbitrary centres); one sort by x,
    then per box a binary search for its x slab and a mask in y.
    """
    xy = np.asarray(xy, np.float64)
    order = np.argsort(xy[:, 0], kind="stable")
    xs, ys = xy[order, 0], xy[order, 1]
    half = float(size) / 2
    out = []
    for cx, cy in np.asarray(centres, np.float64).reshape(-1, 2)[:, :2].tolist():
        a, b = np.searchsorted(xs, [cx - half, cx + half], side="left")
        sel = order[a:b][(ys[a:b] >= cy - half) & (ys[a:b] < cy + half)]
        out.append(np.sort(sel))
    return out


def nearest_owner(xy: np.ndarray, indices: Sequence[np.ndarray], centres: np.ndarray) -> np.ndarray:
    """(N,) the crop number, among the crops that hold each point, whose centre is nearest (-1: none).

    Ties go to the lower crop number (a later crop must be strictly nearer to take a point).
    """
    xy = np.asarray(xy, np.float64)
    best = np.full(len(xy), np.inf)
    owner = np.full(len(xy), -1, np.int64)
    for t, (idx, c) in enumerate(zip(indices, np.asarray(centres, np.float64))):
        if not len(idx):
            continue
        d2 = (xy[idx, 0] - c[0]) ** 2 + (xy[idx, 1] - c[1]) ** 2
        win = d2 < best[idx]
        best[idx[win]] = d2[win]
        owner[idx[win]] = t
    return owner


def stitch(
    n_points: int,
    indices: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    scores: Sequence[np.ndarray],
    rule: str = "mean",
    owner: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One label (uint8 0/1/2) and one LZ score (float32, NaN: no crop) per point (module docstring).

    indices, labels, scores: per crop, aligned. rule "nearest" needs `owner` (`nearest_owner`).
    """
    if rule not in OVERLAP_RULES:
        raise DataError(None, f"overlap rule {rule!r}: expected one of {', '.join(OVERLAP_RULES)}")
    if not (len(indices) == len(labels) == len(scores)):
        raise DataError(None, f"{len(indices)} crops but {len(labels)} label and {len(scores)} score arrays")
    for t, (idx, lab, sc) in enumerate(zip(indices, labels, scores)):
        if not (len(idx) == len(lab) == len(sc)):
            raise DataError(None, f"crop {t}: {len(idx)} points, {len(lab)} labels, {len(sc)} scores")
    out_labels = np.zeros(n_points, np.uint8)
    out_scores = np.full(n_points, np.nan, np.float32)
    if not indices:
        return out_labels, out_scores
    idx = np.concatenate([np.asarray(i, np.int64) for i in indices])
    if rule == "mean":
        sc = np.concatenate([np.asarray(s, np.float64) for s in scores])
        total = np.bincount(idx, weights=sc, minlength=n_points)
        count = np.bincount(idx, minlength=n_points)
        held = count > 0
        mean = total[held] / count[held]
        out_scores[held] = mean
        out_labels[held] = np.where(mean > 0.5, LZ, NON_LZ)
        return out_labels, out_scores
    if owner is None or len(owner) != n_points:
        raise DataError(None, "the 'nearest' overlap rule needs each point's owning crop")
    crop_of = np.concatenate([np.full(len(i), t, np.int64) for t, i in enumerate(indices)])
    mine = crop_of == owner[idx]
    lab = np.concatenate([np.asarray(v, np.uint8) for v in labels])
    sc32 = np.concatenate([np.asarray(v, np.float32) for v in scores])
    out_labels[idx[mine]] = lab[mine]
    out_scores[idx[mine]] = sc32[mine]
    out_labels[owner < 0] = UNLABELED
    return out_labels, out_scores
