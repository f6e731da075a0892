"""Surface materials of the synthetic world: id, name, landable, 905 nm reflectance and return kind.

Reflectances are simulation defaults near 905 nm from ../shared/reference/sensors-and-ground-truth.md
section 2.4 (water 2-5 %, fresh asphalt 5-10 %, concrete 25-40 %, soil 20-35 %, grass 40-60 %, snow
80-90 %), not measured truth. `landable` says whether the *surface type* may carry a landing; the
ground-truth rule (lzbench.sim.groundtruth) still needs safe geometry and a clear footprint.

Return kinds decide how a ray is answered (lzbench.sim.returns):
  solid      one diffuse (Lambertian) return;
  water      specular: a return only near normal incidence (a glint), otherwise mostly a dropout;
  vegetation partial returns: canopy, inside the crown and the ground below.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SOLID, WATER, VEGETATION = 0, 1, 2
KIND_NAMES = {SOLID: "solid", WATER: "water", VEGETATION: "vegetation"}


@dataclass(frozen=True)
class Material:
    id: int
    name: str
    landable: bool
    reflectance: float  # diffuse reflectance at 905 nm, 0..1 (above 1: retro-reflective paint)
    kind: int = SOLID
    penetration: float = 0.0  # vegetation: probability that a pulse also reaches the ground below
    retro: bool = False  # retro-reflective markings (VLP-16 reflectivity 101-255)


# Ids are stable: they are written to materials/*.bin and the dataset.json legend.
MATERIALS: tuple[Material, ...] = (
    # landable surface types
    Material(1, "grass", True, 0.50),
    Material(2, "sports_field", True, 0.55),
    Material(3, "asphalt", True, 0.08),
    Material(4, "concrete", True, 0.32),
    Material(5, "helipad", True, 0.30),
    Material(6, "helipad_marking", True, 1.20, retro=True),
    Material(7, "bare_ground", True, 0.27),
    Material(8, "packed_snow", True, 0.85),
    Material(9, "runway_marking", True, 0.95, retro=True),
    # not landable
    Material(20, "water_calm", False, 0.03, kind=WATER),
    Material(21, "water_ocean", False, 0.03, kind=WATER),
    Material(22, "tree", False, 0.45, kind=VEGETATION, penetration=0.35),
    Material(23, "shrub", False, 0.40, kind=VEGETATION, penetration=0.20),
    Material(24, "forest_floor", False, 0.20),
    Material(25, "roof_flat", False, 0.12),
    Material(26, "roof_pitched", False, 0.18),
    Material(27, "building_wall", False, 0.30),
    Material(28, "vehicle", False, 0.25),
    Material(29, "rock", False, 0.22),
    Material(30, "rock_armour", False, 0.24),
    Material(31, "snowy_rock", False, 0.70),
    Material(32, "steep_slope", False, 0.25),
    Material(33, "rough_ground", False, 0.20),
    Material(34, "road", False, 0.09),
    Material(35, "pole", False, 0.35),
    Material(36, "fence", False, 0.30),
)

BY_NAME: dict[str, Material] = {m.name: m for m in MATERIALS}
BY_ID: dict[int, Material] = {m.id: m for m in MATERIALS}
N_IDS = 256  # material ids are uint8

# Lookup tables indexed by material id (uint8), for vectorised use.
REFLECTANCE = np.zeros(N_IDS, np.float64)
LANDABLE = np.zeros(N_IDS, bool)
KIND = np.full(N_IDS, SOLID, np.int8)
PENETRATION = np.zeros(N_IDS, np.float64)
for _m in MATERIALS:
    REFLECTANCE[_m.id] = _m.reflectance
    LANDABLE[_m.id] = _m.landable
    KIND[_m.id] = _m.kind
    PENETRATION[_m.id] = _m.penetration


def mid(name: str) -> int:
    """The id of a material by name (KeyError lists nothing: names are fixed in this module)."""
    return BY_NAME[name].id


def legend(ids: np.ndarray | list[int] | None = None) -> dict[str, dict]:
    """dataset.json's `materials` entry: {"id": {"name", "landable", "reflectance", "kind"}}."""
    chosen = MATERIALS if ids is None else [BY_ID[int(i)] for i in sorted(set(int(i) for i in ids))]
    return {
        str(m.id): {
            "name": m.name,
            "landable": m.landable,
            "reflectance": m.reflectance,
            "kind": KIND_NAMES[m.kind],
        }
        for m in chosen
    }
