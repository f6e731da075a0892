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

The rule itself (`LabelRule`, its default numbers, the plane fit and the same rule on a point cloud,
`point_lz_labels`) lives in `lzbench.pipeline.lzrule`, shared with the ASPRS import rule
(`lzbench.io.asprs.AsprsLabelRule`); this module applies it to a scene and is where the synthetic
world imports it from.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from lzbench.pipeline.lzrule import LabelRule, plane_fit_maps, point_lz_labels
from lzbench.sim.materials import LANDABLE
from lzbench.sim.scene import Scene
from lzbench.types import LZ, NON_LZ


def lz_grid(scene: Scene, rule: LabelRule) -> np.ndarray:
    """(ny, nx) bool: True where a landing is safe by the rule."""
    slope, rough = plane_fit_maps(scene.height, scene.res, rule.window_m)
    safe = LANDABLE[scene.material] & (slope <= rule.max_slope_deg) & (rule.max_roughness_m >= rough)
    if rule.clearance_m > 0 and not safe.all():  # scipy's transform is undefined without a zero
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


__all__ = ["LabelRule", "label_points", "lz_grid", "plane_fit_maps", "point_lz_labels"]
