"""The synthetic world in ASPRS terms: each material's LAS class, and the ASPRS import rule that states
the synthetic ground-truth rule's definition of a landing zone (docs/synthetic-world.md, "One definition
of a landing zone").

`ASPRS_CLASS` maps every material to the class an ALS producer's classification would most likely
give it (LAS 1.4 R15 codes, lzbench.io.las.ASPRS_CLASSES): landable surfaces, bare rock, rough and
steep ground and the floor under trees are ground (2), so the import rule must reject them by their
geometry, as the synthetic rule does; roads with traffic are road surface (11); water 9; trees high
vegetation (5); shrubs medium vegetation (4); roofs and walls building (6); vehicles unassigned (1,
as IGN LiDAR HD leaves them); poles and fences a user-defined structure class (64, IGN's "permanent
above-ground structures").

`window_labels` labels a classified cloud with the ASPRS rule's classes and the synthetic rule's
geometry (`lzbench.sim.groundtruth.point_lz_labels`): what the import rule needs to state the same
definition (measured in docs/synthetic-world.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lzbench.sim.groundtruth import LabelRule
from lzbench.sim.materials import MATERIALS, N_IDS

if TYPE_CHECKING:
    from lzbench.io.las import AsprsLabelRule

GROUND, LOW_VEG, MEDIUM_VEG, HIGH_VEG, BUILDING, WATER, ROAD, UNASSIGNED, STRUCTURE = 2, 3, 4, 5, 6, 9, 11, 1, 64

# material name -> ASPRS class (every material of lzbench.sim.materials, checked below)
ASPRS_CLASS: dict[str, int] = {
    "grass": GROUND,
    "sports_field": GROUND,
    "asphalt": GROUND,  # parking lots, aprons, taxiways: bare-earth ground in IGN and AHN tiles
    "concrete": GROUND,
    "helipad": GROUND,
    "helipad_marking": GROUND,
    "bare_ground": GROUND,
    "packed_snow": GROUND,
    "runway_marking": GROUND,
    "water_calm": WATER,
    "water_ocean": WATER,
    "tree": HIGH_VEG,
    "shrub": MEDIUM_VEG,
    "forest_floor": GROUND,
    "roof_flat": BUILDING,
    "roof_pitched": BUILDING,
    "building_wall": BUILDING,
    "vehicle": UNASSIGNED,
    "rock": GROUND,
    "rock_armour": GROUND,
    "snowy_rock": GROUND,
    "steep_slope": GROUND,
    "rough_ground": GROUND,
    "road": ROAD,
    "pole": STRUCTURE,
    "fence": STRUCTURE,
}
if set(ASPRS_CLASS) != {m.name for m in MATERIALS}:  # pragma: no cover - a material added without a class
    raise RuntimeError("lzbench.sim.asprs.ASPRS_CLASS must name every material")

# classes whose points are obstacles wherever they are (the rest only when raised above the ground):
# building, water, rail, road surface, bridge deck
ALWAYS_UNSAFE = (BUILDING, WATER, 10, ROAD, 17)

# (256,) uint8 lookup by material id; unknown ids are unassigned (1)
CLASS_OF_ID = np.full(N_IDS, UNASSIGNED, np.uint8)
for _m in MATERIALS:
    CLASS_OF_ID[_m.id] = ASPRS_CLASS[_m.name]


def asprs_classes(materials: np.ndarray) -> np.ndarray:
    """(N,) uint8 ASPRS class of every point from its material id."""
    return CLASS_OF_ID[np.asarray(materials, np.uint8)]


def window_labels(
    xyz: np.ndarray,
    classes: np.ndarray,
    rule: LabelRule,
    asprs: AsprsLabelRule | None = None,
    cell: float = 0.5,
    min_points: int = 15,
    source: str | Path | None = None,
) -> np.ndarray:
    """(N,) uint8 labels of a classified cloud by the synthetic world's definition of a landing zone:
    the ASPRS rule's classes (`asprs`: ignored classes -> 0, candidates = landable classes and low
    vegetation; default AsprsLabelRule(landable_classes=(2,)): ground only, roads are not landing
    zones) with the synthetic rule's geometry, `groundtruth.point_lz_labels` (3 m window plane fit,
    slope and roughness limits, clearance). Obstacles, which keep the clearance, are points of the
    classes in ALWAYS_UNSAFE and any other non-candidate point at least `asprs.low_vegetation_m`
    above the ground (`lzbench.io.las.height_above_ground`). A candidate in a window of `min_points`
    points or fewer is unknown: non-LZ, or ignored with the ASPRS rule's unknown="ignore".

    This is the geometry the import rule needs to express the same definition as the synthetic
    ground truth (docs/synthetic-world.md, "One definition of a landing zone"; tests/test_lz_definition.py)."""
    from lzbench.io.las import AsprsLabelRule
    from lzbench.sim.groundtruth import point_lz_labels
    from lzbench.types import NON_LZ, UNLABELED

    asprs = AsprsLabelRule(landable_classes=(2,)) if asprs is None else asprs
    xyz = np.asarray(xyz, np.float64)
    classes = np.asarray(classes)
    out = np.full(len(xyz), UNLABELED, np.uint8)
    kept = ~np.isin(classes, asprs.ignore_classes)
    if not kept.any():
        return out
    from lzbench.io.las import height_above_ground

    xk, ck = xyz[kept], classes[kept]
    cand = asprs.candidates(xk, ck, source)
    # obstacles: surfaces that are never landable (buildings, water, roads, rail, bridges) and anything
    # else not landable that stands low_vegetation_m or more above the ground; a stray unassigned or
    # artefact point lying on the ground is not LZ itself but keeps no clearance around it
    ground = np.isin(ck, (2, *asprs.landable_classes))
    hag = height_above_ground(xk, ground, asprs.ground_cell_m, source)
    unsafe = ~cand & (np.isin(ck, ALWAYS_UNSAFE) | (hag >= asprs.low_vegetation_m))
    lab = point_lz_labels(xk, cand, rule, cell=cell, unsafe=unsafe, min_points=min_points, source=source)
    if asprs.unknown == "non-lz":
        lab[lab == UNLABELED] = NON_LZ
    out[kept] = lab
    return out


__all__ = ["ASPRS_CLASS", "CLASS_OF_ID", "asprs_classes", "window_labels"]
