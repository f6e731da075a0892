"""Per-point landing-zone ground truth of the synthetic world.

A point is LZ (label 1) only if all three hold, else non-LZ (2):
  1. its material is a landable surface type (grass, sports field, asphalt, concrete, helipad,
     bare ground, packed snow; water, roofs, vegetation, vehicles, rocks, roads with traffic,
     poles and fences are not);
  2. the local geometry is safe: over a `window_m` square (the paper's 3 m patch) the least-squares
     plane through the true surface tilts at most `max_slope_deg` and the residual standard
     deviation is at most `max_roughness_m`;
  3. it lies clear of anything failing 1 or 2 by `clearance_m` (half the vehicle footprint plus a
     margin: a point at the edge of a parking lot next to a wall is not a landing spot).
The rule is evaluated on the scene's vertex grid (the true surface, not the noisy points), then
looked up at each point's true hit position. Points that are not on the top surface (returns from
inside a crown or from the ground beneath it) carry a non-landable material and are non-LZ.
So flat calm water and flat roofs are non-LZ by rule 1 although they pass rule 2: exactly the
cases geometry-only methods get wrong.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from lzbench.sim.materials import LANDABLE
from lzbench.sim.scene import Scene
from lzbench.types import LZ, NON_LZ, UNLABELED


@dataclass(frozen=True)
class LabelRule:
    max_slope_deg: float = 5.0
    max_roughness_m: float = 0.10
    window_m: float = 3.0
    clearance_m: float = 1.5

    def describe(self) -> dict:
        return {
            **asdict(self),
            "text": (
                "LZ iff material landable AND plane-fit slope over a window_m square <= max_slope_deg "
                "AND residual std <= max_roughness_m AND every vertex within clearance_m passes both"
            ),
        }


def plane_fit_maps(height: np.ndarray, res: float, window_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Slope (degrees) and residual std (m) of the least-squares plane over a square window
    centred on every vertex, from box-filtered moments. On a regular grid the window's x and y
    offsets are uncorrelated with variance (w^2 - 1) / 12 res^2, so the plane's gradient is
    cov(h, x) / var(x) and cov(h, y) / var(y). The outermost half-window (beyond any sensor's reach
    by construction of the scenes) uses the reflected surface."""
    w = max(int(round(window_m / res)) | 1, 3)  # odd window in vertices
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


def lz_grid(scene: Scene, rule: LabelRule) -> np.ndarray:
    """(ny, nx) bool: True where a landing is safe by the rule."""
    slope, rough = plane_fit_maps(scene.height, scene.res, rule.window_m)
    safe = LANDABLE[scene.material] & (slope <= rule.max_slope_deg) & (rule.max_roughness_m >= rough)
    if rule.clearance_m > 0:
        dist = ndimage.distance_transform_edt(safe, sampling=scene.res)  # to the nearest unsafe vertex
        safe &= dist > rule.clearance_m
    return safe


def label_points(scene: Scene, grid: np.ndarray, x: np.ndarray, y: np.ndarray, materials: np.ndarray) -> np.ndarray:
    """(N,) uint8 internal labels for points with true scene-local (x, y) and their materials."""
    ny, nx = grid.shape
    j = np.clip(np.rint(x / scene.res).astype(np.int64), 0, nx - 1)
    i = np.clip(np.rint(y / scene.res).astype(np.int64), 0, ny - 1)
    ok = grid[i, j] & LANDABLE[materials]
    return np.where(ok, LZ, NON_LZ).astype(np.uint8)


def point_lz_labels(
    xyz: np.ndarray,
    candidate: np.ndarray,
    rule: LabelRule,
    cell: float = 0.5,
    unsafe: np.ndarray | None = None,
    min_points: int = 0,
    source: str | Path | None = None,
) -> np.ndarray:
    """The same rule on a point cloud (a classified ALS tile, a map): (N,) uint8 LZ / non-LZ.

    `candidate` (N,) bool marks points whose class allows a landing (rule 1); `unsafe` (N,) bool the
    points that make their cell unsafe whatever the geometry (default: every non-candidate point).
    The surface is the mean z of the points in each `cell` x `cell` m cell (empty cells take the
    nearest occupied cell's value, so a gap neither passes nor fails by itself); rules 2 and 3 are
    then exactly `plane_fit_maps` and the clearance of `lz_grid` on that grid: a cell is safe when it
    holds no unsafe point and its window's plane passes the slope and roughness limits, and a point
    is LZ when it is a candidate in a safe cell farther than `clearance_m` from every unsafe cell.
    A candidate whose window holds `min_points` points or fewer is unknown (0), not LZ: too sparse to
    tell (prelabel's rule for a patch). A grid too large for the cloud (a far outlier) is a DataError
    naming `source`. Vectorised (bincount, one distance transform); the grid spans
    the points' x-y box."""
    xyz = np.asarray(xyz, np.float64)
    candidate = np.asarray(candidate, bool)
    unsafe = ~candidate if unsafe is None else np.asarray(unsafe, bool)
    out = np.full(len(xyz), NON_LZ, np.uint8)
    if len(xyz) == 0:
        return out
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
    pad = max(int(round(rule.window_m / cell)) | 1, 3) // 2 + 1
    slope, rough = (
        m[pad:-pad, pad:-pad] for m in plane_fit_maps(np.pad(height, pad, mode="reflect"), cell, rule.window_m)
    )
    safe = ~bad & (slope <= rule.max_slope_deg) & (rule.max_roughness_m >= rough)
    if rule.clearance_m > 0:
        safe &= ndimage.distance_transform_edt(safe, sampling=cell) > rule.clearance_m
    ok = candidate & safe.ravel()[key]
    out[ok] = LZ
    if min_points > 0:
        w = max(int(round(rule.window_m / cell)) | 1, 3)
        in_window = ndimage.uniform_filter(n.reshape(ny, nx).astype(np.float64), size=w, mode="constant") * w * w
        sparse = candidate & (np.rint(in_window).ravel()[key] <= min_points)
        out[sparse] = UNLABELED
    return out
