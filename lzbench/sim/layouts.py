"""Part layouts: the terrain recipe of each part of a preset, `(scene, flight path xy, rng) -> None`.

A layout edits a flat scene in place around the flight path (scene-local metres), from the terrain
primitives in lzbench.sim.terrain. The preset table (lzbench.sim.presets) names one per part.
"""

from __future__ import annotations

import numpy as np

from lzbench.sim import scene as sc
from lzbench.sim.materials import mid
from lzbench.sim.scene import Scene
from lzbench.sim.terrain import (
    Rng,
    base_terrain,
    fill_parcel,
    ground_at,
    house,
    parcels,
    parking_lot,
    road,
    scatter_trees,
    sea,
)


def layout_paradise(scene: Scene, path: np.ndarray, rng: Rng) -> None:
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
    sc.add_fence(scene, cx - field_l / 2 - 11, cy - field_w / 2 - 9, cx + field_l / 2 + 11, cy - field_w / 2 - 9, 1.2)
    ring = lambda x, y: abs(x - cx) > field_l / 2 + 13 or abs(y - cy) > field_w / 2 + 11  # noqa: E731
    scatter_trees(scene, rng, cx - 80, cy - 62, cx + 80, cy + 62, 0.02, avoid=lambda x, y: not ring(x, y))
    house(scene, rng, cx - field_l / 2 - 4, cy + field_w / 2 + 16, 0.0, flat=True, size=(18, 9))  # club house
    parking_lot(scene, rng, cx + field_l / 2 - 5, cy + field_w / 2 + 18, 30, 14)


def layout_holyrood(scene: Scene, path: np.ndarray, rng: Rng) -> None:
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


def layout_lighthouse(scene: Scene, path: np.ndarray, rng: Rng) -> None:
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
        lambda x, y: (x - (cx + 25 + 10 * np.sin(y / 35.0)) > -10) & (x - (cx + 25 + 10 * np.sin(y / 35.0)) < 4),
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


def layout_taxiway(scene: Scene, path: np.ndarray, rng: Rng) -> None:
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
            sc.add_pole(scene, cx + s * np.cos(ang) - o2 * np.sin(ang), cy + s * np.sin(ang) + o2 * np.cos(ang), 0.5)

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


def layout_airport_town(scene: Scene, path: np.ndarray, rng: Rng) -> None:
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


def layout_hkairport(scene: Scene, path: np.ndarray, rng: Rng) -> None:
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
    parcels(scene, rng, 30.0, {"pond": 4.0, "forest": 1.5, "field": 0.8, "house": 0.7, "lawn": 0.5}, skip=airfield)


def layout_amtown(scene: Scene, path: np.ndarray, rng: Rng) -> None:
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


# ---- airborne laser scanning (als-survey-sim): tiles as a national ALS archive holds them ------------
def _canals(scene: Scene, rng: Rng, count: int, half_width: float) -> None:
    """Straight canals across the scene (along x), level water a metre below their banks."""
    W, H = scene.size
    ny, _ = scene.shape
    Y = np.arange(ny)[:, None] * scene.res
    for _ in range(count):
        yc = rng.uniform(0.15, 0.85) * H
        canal = np.broadcast_to(np.abs(Y - yc) < half_width, scene.shape)
        lvl = float(np.percentile(scene.ground[canal], 10)) - 1.0
        scene.ground[canal] = lvl - 2.0
        scene.height[canal] = lvl
        scene.material[canal] = mid("water_calm")


def layout_als_town(scene: Scene, path: np.ndarray, rng: Rng) -> None:
    """A town as an ALS survey sees it: blocks of pitched-roof houses and flat-roofed buildings on a
    street grid, parking, parks and lawns, squares, tree groups, ponds and two canals."""
    base_terrain(scene, rng, relief=0.8)
    parcels(
        scene,
        rng,
        40.0,
        {
            "house": 2.5,
            "block": 1.5,
            "lawn": 2.5,
            "parking": 1.2,
            "concrete": 0.8,
            "forest": 0.6,
            "field": 1.2,
            "pond": 0.2,
        },
        road_width=8.0,
    )
    _canals(scene, rng, 2, 6.0)


def layout_farmland(scene: Scene, path: np.ndarray, rng: Rng) -> None:
    """Open farmland on gently rolling ground: large grass and bare fields, woods, farmsteads with
    orchards, rough pasture, ponds, a country road and a river."""
    base_terrain(scene, rng, relief=1.5)
    parcels(
        scene,
        rng,
        60.0,
        {
            "field": 5.0,
            "lawn": 1.0,
            "forest": 1.5,
            "house": 1.0,
            "orchard": 0.8,
            "rough": 1.0,
            "pond": 0.4,
            "rocks": 0.3,
        },
    )
    W, H = scene.size
    road(scene, rng, 0.0, H * 0.62, W, H * 0.58, width=7.0, traffic=0.01)
    ny, nx = scene.shape
    xs = np.arange(nx) * scene.res
    yc = H * 0.3 + 20 * np.sin(xs / 90.0)
    Y = np.arange(ny)[:, None] * scene.res
    river = np.abs(Y - yc[None, :]) < 9
    lvl = float(np.percentile(scene.ground[river], 10)) - 0.8
    scene.ground[river] = lvl - 1.5
    scene.height[river] = lvl
    scene.material[river] = mid("water_calm")
