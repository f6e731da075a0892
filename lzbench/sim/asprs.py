"""The synthetic world in ASPRS terms: each material's LAS class, and the ASPRS import rule that states
the synthetic ground-truth rule's definition of a landing zone (docs/synthetic-world.md, "One definition
of a landing zone").

`ASPRS_CLASS` maps every material to the class an ALS producer's classification would most likely
give it (LAS 1.4 R15 codes, lzbench.io.asprs.ASPRS_CLASSES): landable surfaces, bare rock, rough and
steep ground and the floor under trees are ground (2), so the import rule must reject them by their
geometry, as the synthetic rule does; roads with traffic are road surface (11); water 9; trees high
vegetation (5); shrubs medium vegetation (4); roofs and walls building (6); vehicles unassigned (1,
as IGN LiDAR HD leaves them); poles and fences a user-defined structure class (64, IGN's "permanent
above-ground structures").

`window_labels` labels a classified cloud with the ASPRS import rule (`lzbench.io.asprs.AsprsLabelRule`,
geometry "window") set to a preset's limits (`import_rule`): the definition both sides share lives in
`lzbench.pipeline.lzrule` (measured in docs/synthetic-world.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lzbench.pipeline.lzrule import LabelRule
from lzbench.sim.materials import MATERIALS, N_IDS

if TYPE_CHECKING:
    from lzbench.io.asprs import AsprsLabelRule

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

# (256,) uint8 lookup by material id; unknown ids are unassigned (1)
CLASS_OF_ID = np.full(N_IDS, UNASSIGNED, np.uint8)
for _m in MATERIALS:
    CLASS_OF_ID[_m.id] = ASPRS_CLASS[_m.name]


def asprs_classes(materials: np.ndarray) -> np.ndarray:
    """(N,) uint8 ASPRS class of every point from its material id."""
    return CLASS_OF_ID[np.asarray(materials, np.uint8)]


def import_rule(rule: LabelRule, **overrides: Any) -> AsprsLabelRule:
    """The ASPRS import rule with a synthetic preset's limits (`rule`): its default classes, the
    window geometry, and `rule`'s slope, roughness, window and clearance (`overrides`: any other
    field of `AsprsLabelRule`)."""
    from lzbench.io.asprs import AsprsLabelRule

    return AsprsLabelRule(
        **{
            "max_slope_deg": rule.max_slope_deg,
            "max_roughness_m": rule.max_roughness_m,
            "window_m": rule.window_m,
            "clearance_m": rule.clearance_m,
            **overrides,
        }
    )


def window_labels(
    xyz: np.ndarray,
    classes: np.ndarray,
    rule: LabelRule,
    asprs: AsprsLabelRule | None = None,
    source: str | Path | None = None,
) -> np.ndarray:
    """(N,) uint8 labels of a classified cloud by the synthetic world's definition of a landing zone:
    the ASPRS import rule `asprs` (default `import_rule(rule)`: AsprsLabelRule's defaults, ground (2)
    the only landable class, with the preset's limits) applied with geometry "window"
    (`lzbench.pipeline.lzrule.point_lz_labels`: 3 m window plane fit, slope and roughness limits,
    clearance; docs/synthetic-world.md, "One definition of a landing zone"; tests/test_lz_definition.py).
    `rule` is ignored when `asprs` is given."""
    asprs = import_rule(rule) if asprs is None else asprs
    if asprs.geometry != "window":
        raise ValueError(f"window_labels needs an AsprsLabelRule with geometry 'window', got {asprs.geometry!r}")
    return asprs.apply(xyz, classes, source)


__all__ = ["ASPRS_CLASS", "CLASS_OF_ID", "asprs_classes", "import_rule", "window_labels"]
