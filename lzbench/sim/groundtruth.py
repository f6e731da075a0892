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

import numpy as np
from scipy import ndimage

from lzbench.sim.materials import LANDABLE
from lzbench.sim.scene import Scene
from lzbench.types import LZ, NON_LZ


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
