"""The three dataset analogues, named after the paper's groups, each a list of parts (sequences).

Every part has its own sensor, platform, altitude, speed, flight pattern and terrain, after the
paper (Section III-A) and the facts file:
  holyrood-paradise-sim   VLP-16 on a DJI M600 hexacopter [altitude and speed: guess, 30 m, 5 m/s]
    paradise   a football field surrounded by vegetation, houses, a pond
    holyrood   a marine-base parking lot, harbour water, rock armour, flat-roofed sheds, a road
  lighthouse-bell412-sim  VLP-16
    lighthouse  M600 at 28 m: a helipad, ocean waves, snowy rocks, a cliff, packed snow
    bell412-1   Bell 412 at 25 m along a flat taxiway
    bell412-6   Bell 412 at 168 m, a looping flight over buildings, highways and runways; the
                range is raised to 200 m, or a 100 m VLP-16 would see nothing from 168 m while the
                real sequence has points (bright targets do return beyond the spec) [guess]
  hkairport-amtown-sim    Livox Avia on a DJI M300 quadrotor
    hkairport  a concrete runway at 80 m and 6 m/s, grass, fish ponds (Yuen Long), a club house
    amtown     a rural town at 12 m/s [altitude guess: 100 m]: houses, roads with traffic, gardens,
               orchards, fields, a river, fences and poles
  als-survey-sim          airborne laser scanner (oscillating mirror, 100 kHz, 40 deg) on a survey aircraft
    town       400 m, 45 m/s, survey lines: houses, flat-roofed blocks, streets, parking, parks, canals
    farmland   600 m, 55 m/s, survey lines: fields, woods, farmsteads, ponds, a country road, a river
Every preset is also registered as `<name>-dr`, its domain-randomised variant (lzbench.sim.randomise):
each flight draws intensity gain/offset, reflectances, altitude, speed, range noise, dropout, pose
drift, terrain roughness and slope; the plain presets are unchanged by it.
`with_sensor(preset, sensor)` is the same preset generated with another sensor (the sensor swap of
`lzbench sweep`, docs/sweeps.md); its rules are in its docstring.
Each part is flown twice over two different draws of its terrain (same recipe, different seeds):
the first draw is the training sequence, the second the validation sequence, so validation
measures generalisation to unseen terrain of the same kind.

Sizes per scale (scans per sequence) are chosen so that the pipeline finds its crops: `smoke`
has >= 14 scans per val sequence (Algorithm 1 needs the pose 10 scans back), `quick` keeps each
sequence at a few million points, `paper` gives maps large enough for 480 random 100 x 100 m
training crops with >= 200,000 points and 120 validation crops.

PRESETS below is the one place presets are defined: `lzbench generate` reads it, and
datasets/synthetic.py registers one dataset per entry. The terrain of each part is a layout in
lzbench.sim.layouts, built from the primitives in lzbench.sim.terrain.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from lzbench.sim import layouts
from lzbench.sim.groundtruth import LabelRule
from lzbench.sim.randomise import Randomisation
from lzbench.sim.scene import Scene
from lzbench.sim.sensors import SENSORS, make_sensor


@dataclass(frozen=True)
class Part:
    name: str
    sensor: str  # "vlp16" | "avia" | "als"
    platform: str  # "m600" | "m300" | "bell412" | "aircraft"
    altitude: float  # m above the take-off ground
    speed: float  # m/s
    flight: str  # "survey" | "loop" | "line"
    scans: dict[str, int]  # scans per sequence, per scale
    layout: Callable[[Scene, np.ndarray, np.random.Generator], None]
    res: float = 0.25
    line_length: float = 160.0
    line_spacing: float = 60.0
    heading_deg: float = 0.0
    sensor_overrides: dict = field(default_factory=dict)
    description: str = ""
    # the sensor (name, overrides) the scene is sized for, when it is not the part's own: a swapped
    # sensor on the same flight keeps the native sensor's scene, hence the native terrain
    # (with_sensor); None: the part's own sensor
    scene_sensor: tuple[str, dict] | None = None


@dataclass(frozen=True)
class Preset:
    name: str
    parts: tuple[Part, ...]
    label_rule: LabelRule
    description: str  # written to dataset.json (so part of the generated data)
    dataset_description: str  # the registered dataset's one line in `lzbench datasets`
    randomise: Randomisation | None = None  # domain randomisation (lzbench.sim.randomise); None: off


def _scans(smoke: int, quick: int, paper: int) -> dict[str, int]:
    return {"smoke": smoke, "quick": quick, "paper": paper}


VLP_DRONE = {"mount_rpy_deg": (0.0, 90.0, 0.0)}  # spin axis along the flight direction: a vertical
# across-track scan plane, the 16 beams fanned +-15 degrees along-track

PRESETS: dict[str, Preset] = {
    "holyrood-paradise-sim": Preset(
        name="holyrood-paradise-sim",
        parts=(
            Part(
                name="paradise",
                sensor="vlp16",
                platform="m600",
                altitude=30.0,
                speed=5.0,
                flight="survey",
                scans=_scans(smoke=16, quick=110, paper=1300),
                layout=layouts.layout_paradise,
                line_length=140.0,
                line_spacing=70.0,
                sensor_overrides=VLP_DRONE,
                description="football field surrounded by vegetation",
            ),
            Part(
                name="holyrood",
                sensor="vlp16",
                platform="m600",
                altitude=30.0,
                speed=5.0,
                flight="survey",
                scans=_scans(smoke=16, quick=110, paper=1300),
                layout=layouts.layout_holyrood,
                line_length=140.0,
                line_spacing=70.0,
                heading_deg=90.0,
                sensor_overrides=VLP_DRONE,
                description="marine-base parking lot, harbour, rock armour",
            ),
        ),
        label_rule=LabelRule(max_slope_deg=5.0, max_roughness_m=0.10, window_m=3.0, clearance_m=1.5),
        description="VLP-16 on an M600 hexacopter: Paradise (football field) and Holyrood (marine base)",
        dataset_description=(
            "synthetic: VLP-16 on a hexacopter; football field, marine-base parking lot, water, rock armour"
        ),
    ),
    "lighthouse-bell412-sim": Preset(
        name="lighthouse-bell412-sim",
        parts=(
            Part(
                name="lighthouse",
                sensor="vlp16",
                platform="m600",
                altitude=28.0,
                speed=5.0,
                flight="survey",
                scans=_scans(smoke=16, quick=90, paper=900),
                layout=layouts.layout_lighthouse,
                line_length=120.0,
                line_spacing=60.0,
                heading_deg=90.0,
                sensor_overrides=VLP_DRONE,
                description="helipad, ocean waves, snowy rocks",
            ),
            Part(
                name="bell412-1",
                sensor="vlp16",
                platform="bell412",
                altitude=25.0,
                speed=10.0,
                flight="line",
                scans=_scans(smoke=16, quick=60, paper=700),
                layout=layouts.layout_taxiway,
                sensor_overrides=VLP_DRONE,
                description="low pass along a flat taxiway",
            ),
            Part(
                name="bell412-6",
                sensor="vlp16",
                platform="bell412",
                altitude=168.0,
                speed=12.0,
                flight="loop",
                scans=_scans(smoke=16, quick=60, paper=900),
                layout=layouts.layout_airport_town,
                res=0.5,
                sensor_overrides={**VLP_DRONE, "max_range_m": 220.0, "range_at_10pct_m": 200.0},
                description="looping flight at 168 m over buildings, highways and runways",
            ),
        ),
        label_rule=LabelRule(max_slope_deg=6.0, max_roughness_m=0.10, window_m=3.0, clearance_m=1.5),
        description="VLP-16: Lighthouse (M600 at 28 m), Bell412-1 (taxiway at 25 m), Bell412-6 (loop at 168 m)",
        dataset_description=(
            "synthetic: VLP-16; helipad, ocean, snowy rocks (28 m), taxiway (25 m), airport town loop (168 m)"
        ),
    ),
    "hkairport-amtown-sim": Preset(
        name="hkairport-amtown-sim",
        parts=(
            Part(
                name="hkairport",
                sensor="avia",
                platform="m300",
                altitude=80.0,
                speed=6.0,
                flight="survey",
                scans=_scans(smoke=16, quick=60, paper=800),
                layout=layouts.layout_hkairport,
                res=0.5,
                line_length=200.0,
                line_spacing=90.0,
                description="concrete runway at 80 m, 6 m/s",
            ),
            Part(
                name="amtown",
                sensor="avia",
                platform="m300",
                altitude=100.0,
                speed=12.0,
                flight="survey",
                scans=_scans(smoke=16, quick=50, paper=800),
                layout=layouts.layout_amtown,
                res=0.5,
                line_length=400.0,
                line_spacing=120.0,
                heading_deg=90.0,
                description="rural town at 12 m/s",
            ),
        ),
        label_rule=LabelRule(max_slope_deg=8.0, max_roughness_m=0.10, window_m=3.0, clearance_m=1.5),
        description="Livox Avia on an M300: HKairport (runway, 80 m, 6 m/s) and AMtown (rural town, 12 m/s)",
        dataset_description="synthetic: Livox Avia on a quadrotor; concrete runway at 80 m, rural town at 12 m/s",
    ),
    "als-survey-sim": Preset(
        name="als-survey-sim",
        parts=(
            Part(
                name="town",
                sensor="als",
                platform="aircraft",
                altitude=400.0,
                speed=45.0,
                flight="survey",
                scans=_scans(smoke=16, quick=200, paper=1500),
                layout=layouts.layout_als_town,
                res=0.5,
                line_length=400.0,
                line_spacing=200.0,
                sensor_overrides={"intensity_ref_range_m": 400.0},  # intensity reads reflectivity at 400 m
                description="town: houses, flat-roofed blocks, streets, parking, parks, canals; 400 m, 45 m/s",
            ),
            Part(
                name="farmland",
                sensor="als",
                platform="aircraft",
                altitude=600.0,
                speed=55.0,
                flight="survey",
                scans=_scans(smoke=16, quick=200, paper=1500),
                layout=layouts.layout_farmland,
                res=0.5,
                line_length=450.0,
                line_spacing=300.0,
                heading_deg=90.0,
                sensor_overrides={"intensity_ref_range_m": 600.0},
                description="rolling farmland: fields, woods, farmsteads, ponds, a road and a river; 600 m, 55 m/s",
            ),
        ),
        label_rule=LabelRule(max_slope_deg=5.0, max_roughness_m=0.10, window_m=3.0, clearance_m=1.5),
        description=(
            "Airborne laser scanning: oscillating-mirror scanner (100 kHz, 40 deg) on a survey aircraft, "
            "town at 400 m and farmland at 600 m, survey lines"
        ),
        dataset_description=(
            "synthetic: airborne laser scanner (oscillating mirror) at 400-600 m; town with canals, farmland"
        ),
    ),
}

DR_SUFFIX = "-dr"


def randomised(preset: Preset, ranges: Randomisation | None = None) -> Preset:
    """The domain-randomised variant of a preset (lzbench.sim.randomise): its name + `-dr`."""
    r = ranges or Randomisation()
    return replace(
        preset,
        name=preset.name + DR_SUFFIX,
        randomise=r,
        description=preset.description + "; domain-randomised (sensor, flight, terrain; see randomisation)",
        dataset_description=preset.dataset_description + "; domain-randomised",
    )


def _reference_parts() -> dict[str, Part]:
    """Each sensor's reference part: the first part of the preset that carries it natively."""
    return {
        "vlp16": PRESETS["holyrood-paradise-sim"].parts[0],  # paradise: M600, 30 m, 5 m/s, VLP_DRONE
        "avia": PRESETS["hkairport-amtown-sim"].parts[0],  # hkairport: M300, 80 m, 6 m/s
        "als": PRESETS["als-survey-sim"].parts[0],  # town: aircraft, 400 m, 45 m/s
    }


AIRBORNE = ("als",)  # sensors flown by a survey aircraft, hundreds of metres up (the rest by drones)


def with_sensor(preset: Preset, sensor: str) -> Preset:
    """`preset` with each part's sensor replaced by `sensor` (the sensor swap of `lzbench sweep`).

    The name stays the preset's, so every random stream (scenes, scans, randomisation) is seeded as
    in the native preset. Per part:
      - a part that already carries `sensor` is left as it is (with its own overrides: bell412-6's
        raised VLP-16 range); a preset whose parts all carry it is returned as it is;
      - the sensor takes the overrides of its reference part (the first part of the preset that
        carries it natively): the drone mount VLP_DRONE for vlp16, none for avia, and for als the
        town part's intensity reference range (its altitude, 400 m, so intensity reads reflectivity
        as in als-survey-sim);
      - drone sensor for drone sensor (vlp16 <-> avia): the flight is kept (platform, altitude,
        speed, pattern), and the scene stays sized for the native sensor (`scene_sensor`), so the
        terrain and ground truth are the native ones and only the scanner differs. The altitude is
        capped at 0.8 x the new sensor's range gate (the randomisation's rule): a 100 m VLP-16 sees
        nothing from amtown's 100 m, so it flies amtown at 80 m (then that part's scene differs);
      - drone sensor for ALS or ALS for drone sensor: the flight cannot be kept (an ALS scanner's
        minimum range is 50 m, a drone sensor's range gate 100-450 m), so the part flies as the
        reference part does: platform, altitude, speed, survey pattern, line length and spacing
        (holyrood-paradise-sim's paradise for vlp16, hkairport-amtown-sim's hkairport for avia,
        als-survey-sim's town for als); its terrain recipe, resolution, heading and scans stay. The
        scene is sized for the new flight, so the terrain is another draw of the same recipe.
    The label rule, splits and scans per scale are the preset's."""
    if sensor not in SENSORS:
        from lzbench.errors import UnknownNameError

        raise UnknownNameError("sensor", sensor, sorted(SENSORS))
    ref = _reference_parts()[sensor]
    parts = []
    for part in preset.parts:
        if part.sensor == sensor:
            parts.append(part)
            continue
        overrides = dict(ref.sensor_overrides)
        if (part.sensor in AIRBORNE) != (sensor in AIRBORNE):
            new = replace(
                part,
                sensor=sensor,
                sensor_overrides=overrides,
                platform=ref.platform,
                altitude=ref.altitude,
                speed=ref.speed,
                flight=ref.flight,
                line_length=ref.line_length,
                line_spacing=ref.line_spacing,
                scene_sensor=None,
            )
        else:
            gate = make_sensor(sensor, **overrides).max_range_m
            new = replace(
                part,
                sensor=sensor,
                sensor_overrides=overrides,
                altitude=min(part.altitude, round(0.8 * gate, 3)),
                scene_sensor=part.scene_sensor or (part.sensor, dict(part.sensor_overrides)),
            )
        parts.append(new)
    if tuple(parts) == preset.parts:
        return preset  # every part has the sensor already: the preset itself
    return replace(
        preset,
        parts=tuple(parts),
        description=f"{preset.description}; sensor swapped to {sensor} (lzbench.sim.presets.with_sensor)",
        dataset_description=f"{preset.dataset_description}; sensor {sensor}",
    )


# every preset also as `<name>-dr`: the same parts, each flight drawn from Randomisation's ranges
for _name in list(PRESETS):
    PRESETS[_name + DR_SUFFIX] = randomised(PRESETS[_name])
