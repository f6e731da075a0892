"""Terrain primitives the part layouts (lzbench.sim.layouts) are built from.

Each takes the scene and the layout's random generator and edits the scene in place: rolling
ground, trees, parking lots, roads with traffic, ponds, sea, houses, and parcels of random land use.
Coordinates are metres in the scene's local frame. Each draws from `rng` in a fixed order, so the
order of the calls in a layout is part of the generated data.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lzbench.sim import scene as sc
from lzbench.sim.materials import mid
from lzbench.sim.scene import Scene

Rng = np.random.Generator


def base_terrain(scene: Scene, rng: Rng, relief: float = 1.0, micro: float = 0.02) -> None:
    """Gentle rolling ground (slopes of 1-2 degrees) with a little micro-relief."""
    h = sc.fractal_noise(scene.shape, scene.res, (120.0, 40.0), (relief, relief * 0.25), rng)
    h += sc.smooth_noise(scene.shape, scene.res, 1.5, micro, rng)
    scene.height[:] = h
    scene.ground[:] = h


def ground_at(scene: Scene, x: float, y: float) -> float:
    return float(scene.sample_ground(np.array([x]), np.array([y]))[0])


def scatter_trees(
    scene: Scene,
    rng: Rng,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    density: float,
    material: str = "tree",
    radius: tuple[float, float] = (2.0, 4.5),
    height: tuple[float, float] = (8.0, 18.0),
    avoid: Callable[[float, float], bool] | None = None,
) -> None:
    """Trees (or shrubs) at a Poisson number of uniform spots in the box, `density` per square metre."""
    n = rng.poisson(max(density * (x1 - x0) * (y1 - y0), 0))
    for _ in range(n):  # objects, not points
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if avoid is not None and avoid(x, y):
            continue
        r = rng.uniform(*radius)
        hgt = rng.uniform(*height)
        sc.add_tree(scene, x, y, r, hgt, min(hgt * rng.uniform(0.5, 0.8), hgt - 0.5), material)


def parking_lot(
    scene: Scene,
    rng: Rng,
    cx: float,
    cy: float,
    length: float,
    width: float,
    angle: float = 0.0,
    fill: float = 0.6,
) -> None:
    """Asphalt with painted bays in rows 12 m apart; `fill` is the share of bays with a car."""
    level = ground_at(scene, cx, cy)
    sc.paint_rect(scene, cx, cy, length, width, angle, "asphalt", level=level, blend=4.0)
    scene.height[:] = np.maximum(scene.height, scene.ground)
    rows = max(int((width - 6) // 12), 1)
    ca, sa = np.cos(angle), np.sin(angle)
    for r in range(rows):
        v = -width / 2 + 6 + r * 12
        for k in range(int((length - 4) // 3)):
            u = -length / 2 + 3 + k * 3
            sc.paint_rect(scene, cx + u * ca - v * sa, cy + u * sa + v * ca, 0.12, 5.0, angle, "runway_marking")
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


def road(
    scene: Scene,
    rng: Rng,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    width: float = 8.0,
    traffic: float = 0.02,
) -> None:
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


def pond(scene: Scene, rng: Rng, cx: float, cy: float, rx: float, ry: float, angle: float = 0.0) -> None:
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


def sea(scene: Scene, rng: Rng, mask: np.ndarray, level: float, amplitude: float = 0.4) -> None:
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


def house(
    scene: Scene,
    rng: Rng,
    cx: float,
    cy: float,
    angle: float = 0.0,
    flat: bool = False,
    size: tuple[float, float] | None = None,
) -> None:
    """A pitched-roof house, or with `flat` a flat-roofed block; `size` (length, width) or drawn."""
    L, W = size if size is not None else (rng.uniform(9, 16), rng.uniform(7, 10))
    if flat:
        sc.add_building(scene, cx, cy, L, W, angle, rng.uniform(4, 9), "flat", rng=rng)
    else:
        sc.add_building(scene, cx, cy, L, W, angle, rng.uniform(3, 6), "pitched", rise=rng.uniform(2, 4))


def lawn_with_shrubs(
    scene: Scene, rng: Rng, x0: float, y0: float, x1: float, y1: float, shrub_density: float = 0.0015
) -> None:
    scatter_trees(scene, rng, x0, y0, x1, y1, shrub_density, material="shrub", radius=(0.8, 1.8), height=(1.0, 2.5))


def parcels(
    scene: Scene,
    rng: Rng,
    block: float,
    weights: dict[str, float],
    skip: Callable[[float, float], bool] | None = None,
    road_width: float = 0.0,
    margin: float = 0.0,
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


def fill_parcel(scene: Scene, rng: Rng, use: str, x0: float, y0: float, x1: float, y1: float) -> None:
    """Fill the box with one land use: lawn, field, forest, orchard, house, block, parking, pond, rough,
    rocks or concrete."""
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
