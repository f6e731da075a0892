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
Each part is flown twice over two different draws of its terrain (same recipe, different seeds):
the first draw is the training sequence, the second the validation sequence, so validation
measures generalisation to unseen terrain of the same kind.

Sizes per scale (scans per sequence) are chosen so that the pipeline finds its crops: `smoke`
has >= 14 scans per val sequence (Algorithm 1 needs the pose 10 scans back), `quick` keeps each
sequence at a few million points, `paper` gives maps large enough for 480 random 100 x 100 m
training crops with >= 200,000 points and 120 validation crops.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from lzbench.sim import scene as sc
from lzbench.sim.groundtruth import LabelRule
from lzbench.sim.materials import mid
from lzbench.sim.scene import Scene


@dataclass(frozen=True)
class Part:
    name: str
    sensor: str  # "vlp16" | "avia"
    platform: str  # "m600" | "m300" | "bell412"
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


@dataclass(frozen=True)
class Preset:
    name: str
    parts: tuple[Part, ...]
    label_rule: LabelRule
    description: str


# ---- terrain fillers ---------------------------------------------------------------------------
def base_terrain(scene: Scene, rng, relief: float = 1.0, micro: float = 0.02) -> None:
    """Gentle rolling ground (slopes of 1-2 degrees) with a little micro-relief."""
    h = sc.fractal_noise(scene.shape, scene.res, (120.0, 40.0), (relief, relief * 0.25), rng)
    h += sc.smooth_noise(scene.shape, scene.res, 1.5, micro, rng)
    scene.height[:] = h
    scene.ground[:] = h


def ground_at(scene: Scene, x, y) -> float:
    return float(scene.sample_ground(np.array([x]), np.array([y]))[0])


def scatter_trees(
    scene: Scene,
    rng,
    x0,
    y0,
    x1,
    y1,
    density: float,
    material="tree",
    radius=(2.0, 4.5),
    height=(8.0, 18.0),
    avoid=None,
) -> None:
    n = rng.poisson(max(density * (x1 - x0) * (y1 - y0), 0))
    for _ in range(n):  # objects, not points
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if avoid is not None and avoid(x, y):
            continue
        r = rng.uniform(*radius)
        hgt = rng.uniform(*height)
        sc.add_tree(scene, x, y, r, hgt, min(hgt * rng.uniform(0.5, 0.8), hgt - 0.5), material)


def parking_lot(scene: Scene, rng, cx, cy, length, width, angle=0.0, fill=0.6) -> None:
    level = ground_at(scene, cx, cy)
    sc.paint_rect(scene, cx, cy, length, width, angle, "asphalt", level=level, blend=4.0)
    scene.height[:] = np.maximum(scene.height, scene.ground)
    rows = max(int((width - 6) // 12), 1)
    ca, sa = np.cos(angle), np.sin(angle)
    for r in range(rows):
        v = -width / 2 + 6 + r * 12
        for k in range(int((length - 4) // 3)):
            u = -length / 2 + 3 + k * 3
            sc.paint_rect(
                scene, cx + u * ca - v * sa, cy + u * sa + v * ca, 0.12, 5.0, angle, "runway_marking"
            )
            if rng.random() < fill:
                du = u + 1.5
                sc.raise_box(
                    scene,
                    cx + du * ca - v * sa,
                    cy + du * sa + v * ca,
                    4.6,
                    1.8,
                    angle + np.pi / 2,
                    rng.uniform(1.4, 1.9),
                    "vehicle",
                    rounded=0.4,
                )


def road(scene: Scene, rng, x0, y0, x1, y1, width=8.0, traffic=0.02) -> None:
    """A road with traffic (vehicles along it): not landable."""
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    length = float(np.hypot(x1 - x0, y1 - y0))
    ang = float(np.arctan2(y1 - y0, x1 - x0))
    sc.paint_rect(scene, cx, cy, length, width, ang, "road")
    n = rng.poisson(traffic * length)
    for _ in range(n):
        s = rng.uniform(-length / 2, length / 2)
        lane = rng.choice([-1, 1]) * width / 4
        sc.raise_box(
            scene,
            cx + s * np.cos(ang) - lane * np.sin(ang),
            cy + s * np.sin(ang) + lane * np.cos(ang),
            rng.uniform(4.2, 12.0),
            rng.uniform(1.8, 2.5),
            ang,
            rng.uniform(1.4, 3.5),
            "vehicle",
            rounded=0.3,
        )


def pond(scene: Scene, rng, cx, cy, rx, ry, angle=0.0) -> None:
    """Calm water: a perfectly flat surface a little below the surrounding ground."""
    r = max(rx, ry) + 2
    sy, sx, X, Y = scene.window(cx - r, cy - r, cx + r, cy + r)
    ca, sa = np.cos(angle), np.sin(angle)
    u = ((X - cx) * ca + (Y - cy) * sa) / rx
    v = (-(X - cx) * sa + (Y - cy) * ca) / ry
    wobble = 1 + 0.12 * np.sin(3 * np.arctan2(v, u) + rng.uniform(0, 6))
    inside = (u * u + v * v) < wobble**2
    if not inside.any():
        return
    level = float(scene.ground[sy, sx][inside].min()) - 0.3
    scene.ground[sy, sx][inside] = level - 1.0
    scene.height[sy, sx][inside] = level
    scene.material[sy, sx][inside] = mid("water_calm")


def sea(scene: Scene, rng, mask: np.ndarray, level: float, amplitude=0.4) -> None:
    """Ocean with waves where `mask`: the surface is the sea level plus a few crossing swells."""
    ny, nx = scene.shape
    X, Y = np.meshgrid(np.arange(nx) * scene.res, np.arange(ny) * scene.res)
    waves = np.zeros(scene.shape)
    for _ in range(4):
        k = 2 * np.pi / rng.uniform(8, 30)
        a = rng.uniform(0, 2 * np.pi)
        waves += amplitude / 2 * np.sin(k * (X * np.cos(a) + Y * np.sin(a)) + rng.uniform(0, 2 * np.pi))
    scene.ground[mask] = np.minimum(scene.ground[mask], level - 3.0)
    scene.height[mask] = level + waves[mask]
    scene.material[mask] = mid("water_ocean")


def house(scene: Scene, rng, cx, cy, angle=0.0, flat=False, size=None) -> None:
    L, W = size if size is not None else (rng.uniform(9, 16), rng.uniform(7, 10))
    if flat:
        sc.add_building(scene, cx, cy, L, W, angle, rng.uniform(4, 9), "flat", rng=rng)
    else:
        sc.add_building(scene, cx, cy, L, W, angle, rng.uniform(3, 6), "pitched", rise=rng.uniform(2, 4))


def lawn_with_shrubs(scene, rng, x0, y0, x1, y1, shrub_density=0.0015):
    scatter_trees(
        scene, rng, x0, y0, x1, y1, shrub_density, material="shrub", radius=(0.8, 1.8), height=(1.0, 2.5)
    )


def parcels(
    scene: Scene, rng, block: float, weights: dict[str, float], skip=None, road_width=0.0, margin=0.0
) -> None:
    """Fill the scene with square parcels of random land use (weights per use)."""
    W, H = scene.size
    uses = list(weights)
    p = np.asarray([weights[u] for u in uses], np.float64)
    p /= p.sum()
    nx, ny = int(W // block), int(H // block)
    for i in range(ny):
        for j in range(nx):
            x0, y0 = margin + j * block, margin + i * block
            x1, y1 = x0 + block - road_width, y0 + block - road_width
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            if skip is not None and skip(cx, cy):
                continue
            use = uses[int(rng.choice(len(uses), p=p))]
            fill_parcel(scene, rng, use, x0, y0, x1, y1)
            if road_width:
                road(
                    scene,
                    rng,
                    x0 - road_width / 2,
                    y1 + road_width / 2,
                    x1 + road_width / 2,
                    y1 + road_width / 2,
                    width=road_width,
                )
                road(
                    scene,
                    rng,
                    x1 + road_width / 2,
                    y0 - road_width / 2,
                    x1 + road_width / 2,
                    y1 + road_width / 2,
                    width=road_width,
                )


def fill_parcel(scene: Scene, rng, use: str, x0, y0, x1, y1) -> None:
    cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    if use == "lawn":
        lawn_with_shrubs(scene, rng, x0, y0, x1, y1, 0.001)
    elif use == "field":
        sc.paint_rect(scene, cx, cy, w, h, 0.0, "bare_ground" if rng.random() < 0.5 else "grass")
    elif use == "forest":
        scatter_trees(scene, rng, x0, y0, x1, y1, 0.03)
    elif use == "orchard":
        for gx in np.arange(x0 + 3, x1 - 2, 6.0):
            for gy in np.arange(y0 + 3, y1 - 2, 6.0):
                sc.add_tree(scene, gx, gy, 2.2, rng.uniform(3.5, 5.0), 3.0)
    elif use == "house":
        house(scene, rng, cx + rng.uniform(-3, 3), cy + rng.uniform(-3, 3), rng.uniform(0, np.pi), flat=False)
        sc.add_fence(scene, x0 + 1, y0 + 1, x1 - 1, y0 + 1)
        scatter_trees(
            scene,
            rng,
            x0,
            y0,
            x1,
            y1,
            0.004,
            radius=(1.5, 3.0),
            height=(4, 9),
            avoid=lambda x, y: abs(x - cx) < 9 and abs(y - cy) < 9,
        )
    elif use == "block":
        house(scene, rng, cx, cy, 0.0, flat=True, size=(w * rng.uniform(0.5, 0.8), h * rng.uniform(0.5, 0.8)))
    elif use == "parking":
        parking_lot(scene, rng, cx, cy, w - 4, h - 4, 0.0, fill=rng.uniform(0.2, 0.8))
    elif use == "pond":
        pond(scene, rng, cx, cy, w * 0.35, h * 0.3, rng.uniform(0, np.pi))
    elif use == "rough":
        sy, sx, X, Y = scene.window(x0, y0, x1, y1)
        bumps = sc.smooth_noise(X.shape, scene.res, 1.2, 0.25, rng)
        scene.ground[sy, sx] += bumps
        scene.height[sy, sx] += bumps
        scene.material[sy, sx] = mid("rough_ground")
    elif use == "rocks":
        sc.add_boulders(
            scene,
            lambda x, y: np.ones(len(x), bool),
            x0,
            y0,
            x1,
            y1,
            int(w * h / 12),
            material="rock",
            rng=rng,
        )
    elif use == "concrete":
        sc.paint_rect(scene, cx, cy, w - 2, h - 2, 0.0, "concrete", level=ground_at(scene, cx, cy), blend=3.0)
    else:
        raise ValueError(f"unknown parcel use {use!r}")


# ---- part layouts: (scene, flight path xy, rng) -> None --------------------------------------------
def layout_paradise(scene: Scene, path: np.ndarray, rng) -> None:
    base_terrain(scene, rng, relief=1.2)
    cx, cy = path[:, 0].mean(), path[:, 1].mean()
    field_w, field_l = 68.0, 105.0
    parcels(
        scene,
        rng,
        36.0,
        {"forest": 4, "house": 2, "lawn": 2, "pond": 0.6, "field": 1.5},
        skip=lambda x, y: abs(x - cx) < 80 and abs(y - cy) < 62,
    )
    # the football field: flat, marked, with goals; a running track; vegetation round it
    level = ground_at(scene, cx, cy)
    sc.paint_rect(scene, cx, cy, field_l + 24, field_w + 20, 0.0, "bare_ground", level=level, blend=8.0)
    sc.paint_rect(scene, cx, cy, field_l, field_w, 0.0, "sports_field")
    for u in (-field_l / 2, 0.0, field_l / 2):
        sc.paint_rect(scene, cx + u, cy, 0.12, field_w, 0.0, "runway_marking")
    sc.paint_ring(scene, cx, cy, 9.0, 9.15, "runway_marking")
    for side in (-1, 1):
        gx = cx + side * field_l / 2
        sc.add_pole(scene, gx, cy - 3.66, 2.44)
        sc.add_pole(scene, gx, cy + 3.66, 2.44)
        sc.add_fence(scene, gx, cy - 3.66, gx, cy + 3.66, 0.4)
    for k in range(4):  # floodlight masts at the corners
        sc.add_pole(
            scene,
            cx + (1 if k % 2 else -1) * (field_l / 2 + 9),
            cy + (1 if k // 2 else -1) * (field_w / 2 + 7),
            14.0,
        )
    sc.add_fence(
        scene, cx - field_l / 2 - 11, cy - field_w / 2 - 9, cx + field_l / 2 + 11, cy - field_w / 2 - 9, 1.2
    )
    ring = lambda x, y: abs(x - cx) > field_l / 2 + 13 or abs(y - cy) > field_w / 2 + 11  # noqa: E731
    scatter_trees(scene, rng, cx - 80, cy - 62, cx + 80, cy + 62, 0.02, avoid=lambda x, y: not ring(x, y))
    house(scene, rng, cx - field_l / 2 - 4, cy + field_w / 2 + 16, 0.0, flat=True, size=(18, 9))  # club house
    parking_lot(scene, rng, cx + field_l / 2 - 5, cy + field_w / 2 + 18, 30, 14)


def layout_holyrood(scene: Scene, path: np.ndarray, rng) -> None:
    base_terrain(scene, rng, relief=0.8)
    W, H = scene.size
    cx, cy = path[:, 0].mean(), path[:, 1].mean()
    shore_x = cx + 35 + 6 * np.sin(np.arange(scene.shape[0]) * scene.res / 40)  # harbour to the east
    X = np.arange(scene.shape[1])[None, :] * scene.res
    water = X > shore_x[:, None]
    level = float(np.median(scene.ground)) - 2.0
    # rock armour along the shore, then the calm harbour water
    armour = (X > shore_x[:, None] - 6) & ~water
    scene.material[armour] = mid("rock_armour")
    ground_level = ground_at(scene, cx, cy)
    scene.ground[water | armour] = np.minimum(scene.ground[water | armour], ground_level)
    scene.height[:] = scene.ground
    scene.height[water] = level
    scene.ground[water] = level - 4
    scene.material[water] = mid("water_calm")
    sc.add_boulders(
        scene,
        lambda x, y: (
            (x > np.interp(y, np.arange(len(shore_x)) * scene.res, shore_x) - 7)
            & (x < np.interp(y, np.arange(len(shore_x)) * scene.res, shore_x) + 1)
        ),
        cx + 20,
        0,
        cx + 50,
        H,
        int(H * 4),
        size=(1.0, 2.4),
        height=(0.6, 1.6),
        material="rock_armour",
        rng=rng,
    )
    # the marine base: a big parking lot, sheds with flat roofs, a wharf, a road
    parking_lot(scene, rng, cx - 15, cy, 70, 60, 0.0, fill=0.55)
    for k in range(3):
        house(scene, rng, cx - 75, cy - 50 + k * 42, 0.0, flat=True, size=(30, 20))
    sc.paint_rect(scene, cx + 22, cy - 10, 16, 40, 0.0, "concrete", level=ground_at(scene, cx + 22, cy - 10))
    road(scene, rng, cx - 100, cy + 45, cx + 30, cy + 45, width=9, traffic=0.03)
    parcels(
        scene,
        rng,
        34.0,
        {"forest": 2, "house": 2, "lawn": 3, "rough": 0.7, "parking": 1},
        skip=lambda x, y: x > cx - 95,
    )


SNOW_SHARE = 0.2  # of the lighthouse part's grass that lies under packed snow


def layout_lighthouse(scene: Scene, path: np.ndarray, rng) -> None:
    base_terrain(scene, rng, relief=2.0, micro=0.03)
    cx, cy = path[:, 0].mean(), path[:, 1].mean()
    ny, nx = scene.shape
    X, Y = np.meshgrid(np.arange(nx) * scene.res, np.arange(ny) * scene.res)
    # a headland: land to the west rising to 12 m, a cliff and snowy rocks, ocean to the east
    coast = cx + 25 + 10 * np.sin(Y / 35.0)
    dist = X - coast
    rise = 12.0 * np.clip(-dist / 40.0, 0, 1) ** 0.7
    scene.ground += rise
    scene.height[:] = scene.ground
    steep = (dist > -14) & (dist < -2)
    scene.material[steep] = mid("steep_slope")
    drop = np.clip((dist + 14) / 12.0, 0, 1)
    scene.ground -= 10.0 * drop
    scene.height[:] = scene.ground
    sc.add_boulders(
        scene,
        lambda x, y: (
            (x - (cx + 25 + 10 * np.sin(y / 35.0)) > -10) & (x - (cx + 25 + 10 * np.sin(y / 35.0)) < 4)
        ),
        cx - 10,
        0,
        cx + 60,
        scene.size[1],
        int(scene.size[1] * 3),
        size=(1.0, 3.0),
        height=(0.5, 2.0),
        material="snowy_rock",
        rng=rng,
    )
    sea(scene, rng, dist > 3, level=-1.5, amplitude=0.5)
    # the helipad on the headland, packed snow, a lighthouse, rough heath, grass
    hx, hy = cx - 35, cy
    level = ground_at(scene, hx, hy)
    sc.paint_disk(scene, hx, hy, 14.0, "packed_snow", level=level, blend=6.0)
    sc.paint_rect(scene, hx, hy, 20, 20, 0.0, "helipad", level=level)
    sc.paint_ring(scene, hx, hy, 7.5, 8.0, "helipad_marking")
    for du in (-3.0, 3.0):
        sc.paint_rect(scene, hx + du, hy, 0.8, 7.0, 0.0, "helipad_marking")
    sc.paint_rect(scene, hx, hy, 6.0, 0.8, 0.0, "helipad_marking")
    sc.add_building(scene, cx - 20, cy + 40, 6, 6, 0.0, 15.0, "flat")
    sc.add_building(scene, cx - 40, cy + 50, 12, 8, 0.3, 3.5, "pitched", rise=2.5)
    sc.add_fence(scene, hx - 20, hy - 18, hx + 20, hy - 18, 1.2)
    for k in range(6):
        sc.add_pole(scene, hx - 20 + 8 * k, hy + 22, 6.0)
    land = dist < -16
    for _ in range(int(scene.size[1] // 25)):
        rx, ry = rng.uniform(0, cx - 50), rng.uniform(0, scene.size[1])
        use = rng.choice(["rough", "rocks", "field", "lawn", "forest"], p=[0.3, 0.15, 0.25, 0.2, 0.1])
        if land[int(ry / scene.res) % ny, int(rx / scene.res) % nx] and abs(rx - hx) > 30:
            fill_parcel(scene, rng, str(use), rx - 12, ry - 12, rx + 12, ry + 12)
    # snow patches on flat ground (landable packed snow): the top SNOW_SHARE of the noise over the
    # grass, so every terrain draw (the training and the validation sequence) has the same share;
    # a fixed noise threshold gave 7.7 % of the training points and 19.1 % of the validation points
    grass = scene.material == mid("grass")
    noise = sc.smooth_noise(scene.shape, scene.res, 30.0, 1.0, rng)
    if grass.any():
        snow = grass & (noise > np.quantile(noise[grass], 1.0 - SNOW_SHARE))
        scene.material[snow] = mid("packed_snow")


def layout_taxiway(scene: Scene, path: np.ndarray, rng) -> None:
    base_terrain(scene, rng, relief=0.4)
    p0, p1 = path[0], path[-1]
    ang = float(np.arctan2(p1[1] - p0[1], p1[0] - p0[0]))
    cx, cy = path[:, 0].mean(), path[:, 1].mean()
    L = float(np.hypot(*(p1 - p0))) + 200
    level = ground_at(scene, cx, cy)
    sc.paint_rect(scene, cx, cy, L, 23.0, ang, "asphalt", level=level, blend=10.0)
    sc.paint_rect(scene, cx, cy, L, 0.3, ang, "runway_marking")
    for side in (-1, 1):
        off = side * 11.0
        sc.paint_rect(scene, cx - off * np.sin(ang), cy + off * np.cos(ang), L, 0.3, ang, "runway_marking")
        for s in np.arange(-L / 2, L / 2, 30.0):
            o2 = side * 14.0
            sc.add_pole(
                scene, cx + s * np.cos(ang) - o2 * np.sin(ang), cy + s * np.sin(ang) + o2 * np.cos(ang), 0.5
            )

    # one side: a service road with traffic, a fence, the apron with parked aircraft, hangars
    def at(s_along, off):
        return cx + s_along * np.cos(ang) - off * np.sin(ang), cy + s_along * np.sin(ang) + off * np.cos(ang)

    road(scene, rng, *at(-L / 2, 24.0), *at(L / 2, 24.0), width=7.0, traffic=0.03)
    sc.add_fence(scene, *at(-L / 2, 29.0), *at(L / 2, 29.0), 2.0)
    ax, ay = at(0.0, 52.0)
    sc.paint_rect(scene, ax, ay, L, 40, ang, "concrete", level=level, blend=4.0)
    for s_along in np.arange(-L / 2 + 20, L / 2 - 20, 28.0):
        px, py = at(s_along + rng.uniform(-4, 4), 52.0 + rng.uniform(-6, 6))
        sc.raise_box(
            scene,
            px,
            py,
            rng.uniform(10, 16),
            rng.uniform(2.5, 3.5),
            ang + rng.uniform(-0.3, 0.3),
            rng.uniform(2.5, 4.0),
            "vehicle",
            rounded=0.8,
        )
    for s_along in np.arange(-L / 2 + 30, L / 2 - 30, 55.0):
        hx, hy = at(s_along, 90.0)
        sc.add_building(scene, hx, hy, 40, 28, ang, rng.uniform(8, 12), "flat", rng=rng)
    # other side: rough, unmown verge with a drainage ditch, then trees
    vx, vy = at(0.0, -24.0)
    sy, sx, X, Y = scene.window(
        *(np.minimum(at(-L / 2, -18.0), at(L / 2, -34.0)) - 2),
        *(np.maximum(at(-L / 2, -18.0), at(L / 2, -34.0)) + 2),
    )
    across = -(X - cx) * np.sin(ang) + (Y - cy) * np.cos(ang)
    verge = (across < -17.0) & (across > -34.0)
    bumps = sc.smooth_noise(X.shape, scene.res, 1.2, 0.22, rng)
    scene.ground[sy, sx][verge] += bumps[verge]
    scene.height[sy, sx][verge] = scene.ground[sy, sx][verge]
    scene.material[sy, sx][verge] = mid("rough_ground")
    ditch = (across < -26.0) & (across > -30.0)
    scene.height[sy, sx][ditch] = level - 0.6
    scene.material[sy, sx][ditch] = mid("water_calm")
    scatter_trees(
        scene,
        rng,
        0,
        0,
        *scene.size,
        0.01,
        avoid=lambda x, y: -(x - cx) * np.sin(ang) + (y - cy) * np.cos(ang) > -38,
    )


def layout_airport_town(scene: Scene, path: np.ndarray, rng) -> None:
    """Bell412-6: buildings, highways and runways around an airport, seen from 168 m."""
    base_terrain(scene, rng, relief=1.0)
    cx, cy = path[:, 0].mean(), path[:, 1].mean()
    level = ground_at(scene, cx, cy)
    ang = rng.uniform(0, np.pi)
    rx, ry = cx + 90 * np.cos(ang + np.pi / 2), cy + 90 * np.sin(ang + np.pi / 2)
    sc.paint_rect(scene, rx, ry, 900, 45, ang, "concrete", level=level, blend=20)
    sc.paint_rect(scene, rx, ry, 900, 1.0, ang, "runway_marking")
    road(scene, rng, cx - 400, cy - 60, cx + 400, cy - 60, width=24, traffic=0.04)  # highway
    runway = lambda x, y: abs(-(x - rx) * np.sin(ang) + (y - ry) * np.cos(ang)) < 45 or abs(y - cy + 60) < 20  # noqa: E731
    parcels(
        scene,
        rng,
        48.0,
        {"block": 4, "house": 3, "lawn": 1.5, "parking": 1.5, "forest": 2.5, "field": 1, "pond": 0.5},
        skip=runway,
        road_width=10.0,
    )


def layout_hkairport(scene: Scene, path: np.ndarray, rng) -> None:
    base_terrain(scene, rng, relief=0.3)
    cx, cy = path[:, 0].mean(), path[:, 1].mean()
    level = ground_at(scene, cx, cy)
    # the model airfield is small: a 200 x 22 m runway in a narrow grass strip, hemmed in by fish
    # ponds, trees and the club's buildings (Yuen Long)
    sc.paint_rect(scene, cx, cy, 240, 44, 0.0, "grass", level=level, blend=6)
    sc.paint_rect(scene, cx, cy, 200, 22, 0.0, "concrete", level=level)
    for s in np.arange(-90, 91, 12.0):
        sc.paint_rect(scene, cx + s, cy, 6.0, 0.4, 0.0, "runway_marking")
    sc.add_fence(scene, cx - 120, cy + 21, cx + 120, cy + 21, 1.5)
    house(scene, rng, cx - 40, cy + 30, 0.0, flat=True, size=(24, 10))
    parking_lot(scene, rng, cx + 10, cy + 31, 40, 14, fill=0.6)
    road(scene, rng, cx - 400, cy + 44, cx + 400, cy + 44, width=7, traffic=0.03)
    scatter_trees(scene, rng, cx - 400, cy - 34, cx + 400, cy - 24, 0.05)
    airfield = lambda x, y: abs(x - cx) < 130 and abs(y - cy) < 50  # noqa: E731
    parcels(
        scene, rng, 30.0, {"pond": 4.0, "forest": 1.5, "field": 0.8, "house": 0.7, "lawn": 0.5}, skip=airfield
    )


def layout_amtown(scene: Scene, path: np.ndarray, rng) -> None:
    base_terrain(scene, rng, relief=3.0)
    parcels(
        scene,
        rng,
        38.0,
        {
            "house": 3.0,
            "lawn": 2.0,
            "orchard": 0.8,
            "field": 4.0,
            "block": 0.5,
            "parking": 0.4,
            "pond": 0.3,
            "forest": 0.5,
        },
        road_width=7.0,
    )
    W, H = scene.size
    # a river across the town
    ny, nx = scene.shape
    xs = np.arange(nx) * scene.res
    yc = H * 0.3 + 15 * np.sin(xs / 60.0)
    Y = np.arange(ny)[:, None] * scene.res
    river = np.abs(Y - yc[None, :]) < 7
    lvl = float(np.percentile(scene.ground[river], 10)) - 0.5
    scene.ground[river] = lvl - 1.0
    scene.height[river] = lvl
    scene.material[river] = mid("water_calm")


def _scans(smoke, quick, paper):
    return {"smoke": smoke, "quick": quick, "paper": paper}


VLP_DRONE = {"mount_rpy_deg": (0.0, 90.0, 0.0)}  # spin axis along the flight direction: a vertical
# across-track scan plane, the 16 beams fanned +-15 degrees along-track

PRESETS: dict[str, Preset] = {
    "holyrood-paradise-sim": Preset(
        "holyrood-paradise-sim",
        (
            Part(
                "paradise",
                "vlp16",
                "m600",
                30.0,
                5.0,
                "survey",
                _scans(16, 110, 1300),
                layout_paradise,
                line_length=140.0,
                line_spacing=70.0,
                sensor_overrides=VLP_DRONE,
                description="football field surrounded by vegetation",
            ),
            Part(
                "holyrood",
                "vlp16",
                "m600",
                30.0,
                5.0,
                "survey",
                _scans(16, 110, 1300),
                layout_holyrood,
                line_length=140.0,
                line_spacing=70.0,
                heading_deg=90.0,
                sensor_overrides=VLP_DRONE,
                description="marine-base parking lot, harbour, rock armour",
            ),
        ),
        LabelRule(max_slope_deg=5.0, max_roughness_m=0.10, window_m=3.0, clearance_m=1.5),
        "VLP-16 on an M600 hexacopter: Paradise (football field) and Holyrood (marine base)",
    ),
    "lighthouse-bell412-sim": Preset(
        "lighthouse-bell412-sim",
        (
            Part(
                "lighthouse",
                "vlp16",
                "m600",
                28.0,
                5.0,
                "survey",
                _scans(16, 90, 900),
                layout_lighthouse,
                line_length=120.0,
                line_spacing=60.0,
                heading_deg=90.0,
                sensor_overrides=VLP_DRONE,
                description="helipad, ocean waves, snowy rocks",
            ),
            Part(
                "bell412-1",
                "vlp16",
                "bell412",
                25.0,
                10.0,
                "line",
                _scans(16, 60, 700),
                layout_taxiway,
                sensor_overrides=VLP_DRONE,
                description="low pass along a flat taxiway",
            ),
            Part(
                "bell412-6",
                "vlp16",
                "bell412",
                168.0,
                12.0,
                "loop",
                _scans(16, 60, 900),
                layout_airport_town,
                res=0.5,
                sensor_overrides={**VLP_DRONE, "max_range_m": 220.0, "range_at_10pct_m": 200.0},
                description="looping flight at 168 m over buildings, highways and runways",
            ),
        ),
        LabelRule(max_slope_deg=6.0, max_roughness_m=0.10, window_m=3.0, clearance_m=1.5),
        "VLP-16: Lighthouse (M600 at 28 m), Bell412-1 (taxiway at 25 m), Bell412-6 (loop at 168 m)",
    ),
    "hkairport-amtown-sim": Preset(
        "hkairport-amtown-sim",
        (
            Part(
                "hkairport",
                "avia",
                "m300",
                80.0,
                6.0,
                "survey",
                _scans(16, 60, 800),
                layout_hkairport,
                res=0.5,
                line_length=200.0,
                line_spacing=90.0,
                description="concrete runway at 80 m, 6 m/s",
            ),
            Part(
                "amtown",
                "avia",
                "m300",
                100.0,
                12.0,
                "survey",
                _scans(16, 50, 800),
                layout_amtown,
                res=0.5,
                line_length=400.0,
                line_spacing=120.0,
                heading_deg=90.0,
                description="rural town at 12 m/s",
            ),
        ),
        LabelRule(max_slope_deg=8.0, max_roughness_m=0.10, window_m=3.0, clearance_m=1.5),
        "Livox Avia on an M300: HKairport (runway, 80 m, 6 m/s) and AMtown (rural town, 12 m/s)",
    ),
}
