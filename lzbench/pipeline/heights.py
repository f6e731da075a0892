"""Heights relative to the local ground of a crop, beside the paper's map frame (issue 14, item 3).

A map crop's z is measured from the map's lowest point (`PointMap.crop_box`), so the same flat field
has z = 0 in one crop and z = 8 m in the next where the terrain slopes across the map, and a
network that learned "low = ground" on a flat synthetic world reads gently sloping farmland as
raised. `relative_xyz(xyz, ref)` returns the points with z replaced by a height above a local ground
estimate (x and y unchanged), for the projection input of a map-crop method:

- ``map``: z unchanged (the paper's frame; the same array is returned, so outputs are bit-identical).
- ``ground``: z minus the crop's GROUND_PERCENTILE-th percentile of z (1 %): one offset per crop,
  robust to a few low outliers (multipath, noise below the ground). Removes the datum; keeps the
  slope inside the crop and every relative height.
- ``terrain``: z minus a terrain surface: the lowest z of each TERRAIN_CELL_M cell (empty cells take
  the nearest occupied one's), less a plane fitted to the lower half of those minima, then a
  grey-scale opening over TERRAIN_WINDOW_M (so objects narrower than the window, buildings and
  trees, do not lift the surface), a mean over 3 x 3 cells, and the plane added back. Also removes
  slope across the crop; a flat roof wider than the window becomes "ground" height.

All are vectorised (numpy percentiles, scipy.ndimage filters on a grid of at most a few thousand
cells for a 100 m crop); the grid follows lzbench.pipeline.grids' size rule.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from lzbench.errors import DataError

HeightRef = Literal["map", "ground", "terrain"]
HEIGHT_REFS: tuple[str, ...] = ("map", "ground", "terrain")
GROUND_PERCENTILE = 1.0
TERRAIN_CELL_M = 2.0
TERRAIN_WINDOW_M = 30.0


def ground_offset(z: np.ndarray, percentile: float = GROUND_PERCENTILE) -> float:
    """The crop's ground level for ``ground``: a low percentile of z (0.0 for no points)."""
    z = np.asarray(z)
    if not len(z):
        return 0.0
    return float(np.percentile(z, percentile))


def terrain_surface(xyz: np.ndarray, cell_m: float = TERRAIN_CELL_M, window_m: float = TERRAIN_WINDOW_M) -> np.ndarray:
    """(N,) the terrain height under every point (``terrain``; module docstring)."""
    from scipy import ndimage

    from lzbench.pipeline.grids import check_dense, check_span

    xyz = np.asarray(xyz)
    if not len(xyz):
        return np.zeros(0, np.float64)
    if not (cell_m > 0 and window_m > 0):
        raise DataError(None, f"terrain cell and window must be positive, got {cell_m} and {window_m}")
    xy = xyz[:, :2].astype(np.float64)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    check_span(lo[0], hi[0], cell_m, "x", None, "terrain grid")
    check_span(lo[1], hi[1], cell_m, "y", None, "terrain grid")
    ij = np.floor((xy - lo) / cell_m).astype(np.int64)
    shape = (int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1)
    check_dense(shape, len(xyz), cell_m, None, "terrain grid", "crop the cloud first")
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    grid = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(grid, flat, xyz[:, 2].astype(np.float64))
    grid = grid.reshape(shape)
    empty = ~np.isfinite(grid)
    if empty.any():
        _, (ni, nj) = ndimage.distance_transform_edt(empty, return_indices=True)
        grid = grid[ni, nj]
    plane = _lower_plane(grid, occupied=~empty)
    k = max(1, int(round(window_m / cell_m)) | 1)  # odd, so the window is centred
    rest = ndimage.grey_opening(grid - plane, size=(k, k), mode="nearest")
    grid = plane + ndimage.uniform_filter(rest, size=3, mode="nearest")
    return grid.ravel()[flat]


def _lower_plane(grid: np.ndarray, occupied: np.ndarray) -> np.ndarray:
    """A plane through the lower half of the occupied cells' minima (least squares, refitted once on
    the cells at or below it), evaluated on the grid: the opening then works on the residual, so a
    uniform slope is kept exactly up to the crop's edges (an opening alone lowers them)."""
    i, j = np.nonzero(occupied)
    if len(i) < 3:
        return np.full(grid.shape, float(grid[occupied].min()) if len(i) else 0.0)
    a = np.column_stack([i, j, np.ones(len(i))]).astype(np.float64)
    z = grid[i, j]
    keep = np.ones(len(i), bool)
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(a[keep], z[keep], rcond=None)
        resid = z - a @ coef
        keep = resid <= np.median(resid)
        if keep.sum() < 3:
            break
    ii, jj = np.indices(grid.shape)
    return coef[0] * ii + coef[1] * jj + coef[2]


def relative_xyz(xyz: np.ndarray, ref: str = "map") -> np.ndarray:
    """`xyz` with z measured from the reference `ref` (module docstring); ``map`` returns `xyz` itself.

    The result keeps xyz's dtype (float32 crops stay float32, so the projection's fast path applies)."""
    if ref == "map":
        return xyz
    if ref not in HEIGHT_REFS:
        raise DataError(None, f"height reference {ref!r}: expected one of {', '.join(HEIGHT_REFS)}")
    xyz = np.asarray(xyz)
    out = np.array(xyz, copy=True)
    if not len(out):
        return out
    z = xyz[:, 2].astype(np.float64)
    base = ground_offset(z) if ref == "ground" else terrain_surface(xyz)
    out[:, 2] = (z - base).astype(out.dtype)
    return out
