"""The definition of a landing zone, shared by the synthetic ground truth and the ASPRS import rule.

A point is LZ only if all three hold:
  1. it lies on a landable surface (a landable material in the synthetic world, class ground in an
     ASPRS-classified tile: the callers decide which points are *candidates*);
  2. the local geometry is safe: over a `window_m` square (the paper's 3 m patch) the least-squares
     plane through the surface tilts at most `max_slope_deg` and its residual standard deviation is
     at most `max_roughness_m`;
  3. it lies farther than `clearance_m` from anything failing 1 or 2 (half the vehicle footprint
     plus a margin).

The numbers have one owner: the module constants below, which are `LabelRule`'s defaults (the
synthetic presets state theirs explicitly, some with a steeper slope limit) and
`lzbench.io.asprs.AsprsLabelRule`'s. `plane_fit_maps` is the plane fit on a regular grid;
`lzbench.sim.groundtruth.lz_grid` applies the rule on a scene's true surface, `point_lz_labels` on a
point cloud (a classified tile, a simulated map) through a grid of mean point heights. Side by side
in docs/synthetic-world.md ("One definition of a landing zone"). Light to import (numpy only; scipy
when a rule is evaluated): lzbench.io.las takes its defaults from here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lzbench.types import LZ, NON_LZ, UNLABELED

MAX_SLOPE_DEG = 5.0  # plane tilt over the window
MAX_ROUGHNESS_M = 0.10  # residual std of that plane
WINDOW_M = 3.0  # side of the square window (the paper's 3 m patch)
CLEARANCE_M = 1.5  # distance to the nearest unsafe vertex or cell
CELL_M = 0.5  # point rule: grid cell of the mean-height surface
MIN_POINTS = 15  # point rule: a window with this many points or fewer is unknown (prelabel's "> 15")


@dataclass(frozen=True)
class LabelRule:
    max_slope_deg: float = MAX_SLOPE_DEG
    max_roughness_m: float = MAX_ROUGHNESS_M
    window_m: float = WINDOW_M
    clearance_m: float = CLEARANCE_M

    def describe(self) -> dict:
        return {
            **asdict(self),
            "text": (
                "LZ iff material landable AND plane-fit slope over a window_m square <= max_slope_deg "
                "AND residual std <= max_roughness_m AND every vertex within clearance_m passes both"
            ),
        }


def window_cells(window_m: float, res: float) -> int:
    """The window's side in grid cells: odd, at least 3."""
    return max(int(round(window_m / res)) | 1, 3)


def plane_fit_maps(height: np.ndarray, res: float, window_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Slope (degrees) and residual std (m) of the least-squares plane over a square window
    centred on every vertex, from box-filtered moments. On a regular grid the window's x and y
    offsets are uncorrelated with variance (w^2 - 1) / 12 res^2, so the plane's gradient is
    cov(h, x) / var(x) and cov(h, y) / var(y). The outermost half-window (beyond any sensor's reach
    by construction of the scenes) uses the reflected surface."""
    from scipy import ndimage

    w = window_cells(window_m, res)
    h = np.asarray(height, np.float64)
    ny, nx = h.shape
    f = lambda a: ndimage.uniform_filter(a, size=w, mode="reflect")  # noqa: E731
    # offsets relative to the grid centre keep the products small (no cancellation)
    X = ((np.arange(nx) - nx // 2) * res)[None, :]
    Y = ((np.arange(ny) - ny // 2) * res)[:, None]
    hc = h - float(np.median(h))
    mh = f(hc)
    var_xy = (w * w - 1) / 12.0 * res * res
    cov_hx = f(hc * X) - mh * X
    cov_hy = f(hc * Y) - mh * Y
    gx, gy = cov_hx / var_xy, cov_hy / var_xy
    var_h = f(hc * hc) - mh * mh
    resid = np.maximum(var_h - gx * cov_hx - gy * cov_hy, 0.0)
    slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    return slope, np.sqrt(resid)


def point_lz_labels(
    xyz: np.ndarray,
    candidate: np.ndarray,
    rule: LabelRule,
    cell: float = CELL_M,
    unsafe: np.ndarray | None = None,
    min_points: int = 0,
    source: str | Path | None = None,
) -> np.ndarray:
    """The rule on a point cloud (a classified ALS tile, a map): (N,) uint8 LZ / non-LZ / unknown.

    `candidate` (N,) bool marks points whose class allows a landing (rule 1); `unsafe` (N,) bool the
    points that make their cell unsafe whatever the geometry (default: every non-candidate point).
    The surface is the mean z of the points in each `cell` x `cell` m cell (empty cells take the
    nearest occupied cell's value, so a gap neither passes nor fails by itself); rules 2 and 3 are
    then exactly `plane_fit_maps` and the clearance of `lz_grid` on that grid: a cell is safe when it
    holds no unsafe point and its window's plane passes the slope and roughness limits, and a point
    is LZ when it is a candidate in a safe cell farther than `clearance_m` from every unsafe cell.
    A candidate whose window holds `min_points` points or fewer is unknown (0), not LZ: too sparse to
    tell (prelabel's rule for a patch). A grid too large for the cloud (a far outlier) is a
    `GridTooLarge` DataError naming `source`. Vectorised (bincount, one distance transform); the grid
    spans the points' x-y box."""
    xyz = np.asarray(xyz, np.float64)
    candidate = np.asarray(candidate, bool)
    unsafe = ~candidate if unsafe is None else np.asarray(unsafe, bool)
    out = np.full(len(xyz), NON_LZ, np.uint8)
    if len(xyz) == 0:
        return out
    from scipy import ndimage

    from lzbench.pipeline.grids import check_dense, check_span

    lo, hi = xyz[:, :2].min(axis=0), xyz[:, :2].max(axis=0)
    for a, name in ((0, "x"), (1, "y")):  # a far outlier must not ask for an absurd grid
        check_span(float(lo[a]), float(hi[a]), cell, name, source, "landing-zone grid")
    ij = np.floor((xyz[:, :2] - lo) / cell).astype(np.int64)
    nx, ny = (int(v) + 1 for v in ij.max(axis=0))
    check_dense((ny, nx), len(xyz), cell, source, "landing-zone grid")
    key = ij[:, 1] * nx + ij[:, 0]
    n = np.bincount(key, minlength=nx * ny)
    z = xyz[:, 2] - xyz[:, 2].min()
    mean = np.bincount(key, weights=z, minlength=nx * ny) / np.maximum(n, 1)
    empty = (n == 0).reshape(ny, nx)
    height = mean.reshape(ny, nx)
    if empty.any():
        _, (ii, jj) = ndimage.distance_transform_edt(empty, return_distances=True, return_indices=True)
        height = height[ii, jj]
    bad = (np.bincount(key, weights=unsafe.astype(np.float64), minlength=nx * ny) > 0).reshape(ny, nx)
    # plane_fit_maps is exact away from the grid's edge only: pad by more than half a window (mirrored
    # surface) so that every cell of the cloud is evaluated with the interior formula
    w = window_cells(rule.window_m, cell)
    pad = w // 2 + 1
    slope, rough = (
        m[pad:-pad, pad:-pad] for m in plane_fit_maps(np.pad(height, pad, mode="reflect"), cell, rule.window_m)
    )
    safe = ~bad & (slope <= rule.max_slope_deg) & (rule.max_roughness_m >= rough)
    if rule.clearance_m > 0 and not safe.all():  # (with no unsafe cell, the transform has nothing to measure to)
        safe &= ndimage.distance_transform_edt(safe, sampling=cell) > rule.clearance_m
    ok = candidate & safe.ravel()[key]
    out[ok] = LZ
    if min_points > 0:
        in_window = ndimage.uniform_filter(n.reshape(ny, nx).astype(np.float64), size=w, mode="constant") * w * w
        sparse = candidate & (np.rint(in_window).ravel()[key] <= min_points)
        out[sparse] = UNLABELED
    return out


__all__ = [
    "CELL_M",
    "CLEARANCE_M",
    "LabelRule",
    "MAX_ROUGHNESS_M",
    "MAX_SLOPE_DEG",
    "MIN_POINTS",
    "WINDOW_M",
    "plane_fit_maps",
    "point_lz_labels",
    "window_cells",
]
