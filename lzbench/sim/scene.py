"""A procedural scene: a vertex heightfield (bilinear between vertices) with a material per vertex.

The surface a ray sees is `height` (terrain plus buildings, vehicles, crowns, rocks, poles, fences);
`ground` is the bare terrain beneath (returns from below a canopy land there), `crown_base` the
height of a crown's lower side (returns from inside a crown fall between it and the surface).
Coordinates are scene-local metres (x east along columns, y north along rows); `origin` is the
float64 world position of the local (0, 0, 0), so each sequence can sit apart from the others.

Every shape operation works on the bounding window of the shape with array masks (no per-vertex
Python loops). Randomness comes only from the `np.random.Generator` a builder is given, so a scene
is a pure function of its seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lzbench.sim.materials import mid


@dataclass
class Scene:
    res: float  # vertex spacing (m)
    height: np.ndarray  # (ny, nx) float64 surface seen by rays
    ground: np.ndarray  # (ny, nx) float64 bare terrain
    material: np.ndarray  # (ny, nx) uint8 material id per vertex
    crown_base: np.ndarray  # (ny, nx) float32 lower side of crowns (vegetation vertices only)
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "scene"

    @classmethod
    def flat(
        cls,
        size_x: float,
        size_y: float,
        res: float = 0.25,
        material: str = "grass",
        z: float = 0.0,
        origin=(0.0, 0.0, 0.0),
        name: str = "scene",
    ) -> Scene:
        nx, ny = int(round(size_x / res)) + 1, int(round(size_y / res)) + 1
        h = np.full((ny, nx), z, np.float64)
        return cls(
            res=res,
            height=h,
            ground=h.copy(),
            material=np.full((ny, nx), mid(material), np.uint8),
            crown_base=np.zeros((ny, nx), np.float32),
            origin=np.asarray(origin, np.float64),
            name=name,
        )

    @property
    def shape(self) -> tuple[int, int]:
        return self.height.shape

    @property
    def size(self) -> tuple[float, float]:
        ny, nx = self.shape
        return (nx - 1) * self.res, (ny - 1) * self.res

    # ---- windows -----------------------------------------------------------------------------
    def window(self, x0: float, y0: float, x1: float, y1: float):
        """(slice_y, slice_x, X, Y): vertex index ranges and coordinates covering [x0,x1] x [y0,y1]."""
        ny, nx = self.shape
        j0, j1 = max(int(np.floor(x0 / self.res)), 0), min(int(np.ceil(x1 / self.res)) + 1, nx)
        i0, i1 = max(int(np.floor(y0 / self.res)), 0), min(int(np.ceil(y1 / self.res)) + 1, ny)
        j1, i1 = max(j1, j0), max(i1, i0)
        xs = np.arange(j0, j1) * self.res
        ys = np.arange(i0, i1) * self.res
        X, Y = np.meshgrid(xs, ys)
        return slice(i0, i1), slice(j0, j1), X, Y

    def sample_ground(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return bilinear(self.ground, self.res, x, y)

    def sample_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return bilinear(self.height, self.res, x, y)

    def material_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ny, nx = self.shape
        j = np.clip(np.rint(np.asarray(x) / self.res).astype(np.int64), 0, nx - 1)
        i = np.clip(np.rint(np.asarray(y) / self.res).astype(np.int64), 0, ny - 1)
        return self.material[i, j]


def bilinear(grid: np.ndarray, res: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear sample of a vertex grid at scene-local (x, y), clamped to the grid."""
    ny, nx = grid.shape
    u = np.clip(np.asarray(x, np.float64) / res, 0, nx - 1.000001)
    v = np.clip(np.asarray(y, np.float64) / res, 0, ny - 1.000001)
    j, i = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fu, fv = u - j, v - i
    g = grid
    return (g[i, j] * (1 - fu) + g[i, j + 1] * fu) * (1 - fv) + (g[i + 1, j] * (1 - fu) + g[i + 1, j + 1] * fu) * fv


# ---- noise -------------------------------------------------------------------------------------
def smooth_noise(
    shape: tuple[int, int], res: float, wavelength: float, amplitude: float, rng: np.random.Generator
) -> np.ndarray:
    """Gaussian-filtered white noise with features about `wavelength` metres, std `amplitude`
    (filtered in the Fourier domain: O(N log N) whatever the wavelength; periodic, which is harmless
    for terrain)."""
    ny, nx = shape
    white = rng.standard_normal((ny, nx))
    fy = np.fft.fftfreq(ny, d=res)[:, None]
    fx = np.fft.rfftfreq(nx, d=res)[None, :]
    sigma_f = 1.0 / (np.pi * wavelength)  # a Gaussian of std wavelength / (2 pi) in space... in frequency
    spectrum = np.fft.rfft2(white) * np.exp(-(fx * fx + fy * fy) / (2 * sigma_f * sigma_f))
    out = np.fft.irfft2(spectrum, s=(ny, nx))
    return amplitude * out / (out.std() + 1e-12)


def fractal_noise(shape, res, wavelengths, amplitudes, rng) -> np.ndarray:
    out = np.zeros(shape)
    for w, a in zip(wavelengths, amplitudes):
        out += smooth_noise(shape, res, w, a, rng)
    return out


# ---- masks -------------------------------------------------------------------------------------
def rect_mask(X, Y, cx, cy, length, width, angle=0.0, margin=0.0):
    """Vertices inside a rectangle of `length` along `angle` (radians from +x) and `width` across."""
    c, s = np.cos(angle), np.sin(angle)
    u = (X - cx) * c + (Y - cy) * s
    v = -(X - cx) * s + (Y - cy) * c
    return (np.abs(u) <= length / 2 + margin) & (np.abs(v) <= width / 2 + margin), u, v


def disk_mask(X, Y, cx, cy, r):
    rr = np.hypot(X - cx, Y - cy)
    return rr <= r, rr


# ---- shape operations --------------------------------------------------------------------------
def paint_rect(
    scene: Scene, cx, cy, length, width, angle, material: str, level: float | None = None, blend: float = 0.0
) -> None:
    """Set the material inside a rectangle; with `level`, also flatten ground and surface to it.

    `blend` metres outside the rectangle ease the terrain into the level (an embankment), so a
    flattened pad does not end in a cliff.
    """
    r = 0.5 * np.hypot(length, width) + blend + scene.res
    sy, sx, X, Y = scene.window(cx - r, cy - r, cx + r, cy + r)
    inside, u, v = rect_mask(X, Y, cx, cy, length, width, angle)
    if level is not None:
        if blend > 0:
            du = np.maximum(np.abs(u) - length / 2, 0)
            dv = np.maximum(np.abs(v) - width / 2, 0)
            w = np.clip(1 - np.hypot(du, dv) / blend, 0, 1)
            w = w * w * (3 - 2 * w)
        else:
            w = inside.astype(np.float64)
        g = scene.ground[sy, sx]
        scene.ground[sy, sx] = g * (1 - w) + level * w
        scene.height[sy, sx] = np.where(scene.height[sy, sx] > g + 0.05, scene.height[sy, sx], scene.ground[sy, sx])
    scene.material[sy, sx][inside] = mid(material)


def paint_disk(scene: Scene, cx, cy, radius, material: str, level: float | None = None, blend=0.0) -> None:
    r = radius + blend + scene.res
    sy, sx, X, Y = scene.window(cx - r, cy - r, cx + r, cy + r)
    inside, rr = disk_mask(X, Y, cx, cy, radius)
    if level is not None:
        w = np.clip(1 - (rr - radius) / blend, 0, 1) if blend > 0 else inside.astype(np.float64)
        w = np.where(inside, 1.0, w * w * (3 - 2 * w))
        scene.ground[sy, sx] = scene.ground[sy, sx] * (1 - w) + level * w
        scene.height[sy, sx] = scene.ground[sy, sx]
    scene.material[sy, sx][inside] = mid(material)


def paint_ring(scene: Scene, cx, cy, r_in, r_out, material: str) -> None:
    sy, sx, X, Y = scene.window(cx - r_out - 1, cy - r_out - 1, cx + r_out + 1, cy + r_out + 1)
    rr = np.hypot(X - cx, Y - cy)
    scene.material[sy, sx][(rr >= r_in) & (rr <= r_out)] = mid(material)


def raise_box(
    scene: Scene,
    cx,
    cy,
    length,
    width,
    angle,
    top: float,
    material: str,
    relative: bool = True,
    rounded: float = 0.0,
) -> None:
    """A solid box (building, vehicle, container). `top` is above the footprint's lowest ground
    when `relative`, else absolute. `rounded` lowers the top towards the long edges (a car body)."""
    r = 0.5 * np.hypot(length, width) + scene.res
    sy, sx, X, Y = scene.window(cx - r, cy - r, cx + r, cy + r)
    inside, u, v = rect_mask(X, Y, cx, cy, length, width, angle)
    if not inside.any():
        return
    base = scene.ground[sy, sx][inside].min() if relative else 0.0
    z = base + top - rounded * (2 * np.abs(v) / width) ** 2 - rounded * (2 * np.abs(u) / length) ** 4
    h = scene.height[sy, sx]
    h[inside] = np.maximum(h[inside], z[inside])
    scene.material[sy, sx][inside] = mid(material)


def add_building(
    scene: Scene,
    cx,
    cy,
    length,
    width,
    angle,
    eave: float,
    roof: str = "flat",
    rise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> None:
    """A building on the footprint's lowest ground: a flat roof at `eave`, or a gable roof whose
    ridge runs along `length` and rises `rise` above the eaves. Flat roofs get a low parapet and,
    with `rng`, a rooftop unit or two (as real flat roofs do); their interior stays exactly flat."""
    r = 0.5 * np.hypot(length, width) + scene.res
    sy, sx, X, Y = scene.window(cx - r, cy - r, cx + r, cy + r)
    inside, u, v = rect_mask(X, Y, cx, cy, length, width, angle)
    if not inside.any():
        return
    base = scene.ground[sy, sx][inside].min()
    if roof == "flat":
        z = np.full(X.shape, base + eave)
        edge = inside & ((np.abs(u) > length / 2 - 0.5) | (np.abs(v) > width / 2 - 0.5))
        z = np.where(edge, base + eave + 0.4, z)
        mat = mid("roof_flat")
    else:
        z = base + eave + rise * (1 - 2 * np.abs(v) / width)
        mat = mid("roof_pitched")
    h = scene.height[sy, sx]
    h[inside] = np.maximum(h[inside], z[inside])
    scene.material[sy, sx][inside] = mat
    if roof == "flat" and rng is not None and min(length, width) > 10:
        for _ in range(int(rng.integers(0, 3))):
            ux, uy = rng.uniform(-0.3, 0.3) * length, rng.uniform(-0.3, 0.3) * width
            ca, sa = np.cos(angle), np.sin(angle)
            raise_box(
                scene,
                cx + ux * ca - uy * sa,
                cy + ux * sa + uy * ca,
                rng.uniform(2, 4),
                rng.uniform(1.5, 3),
                angle,
                base + eave + rng.uniform(1.0, 2.0),
                "roof_flat",
                relative=False,
            )


def add_tree(scene: Scene, cx, cy, crown_radius, tree_height, crown_depth, material: str = "tree") -> None:
    """A crown as a paraboloid cap over bare ground; the ground beneath becomes forest floor."""
    r = crown_radius + scene.res
    sy, sx, X, Y = scene.window(cx - r, cy - r, cx + r, cy + r)
    inside, rr = disk_mask(X, Y, cx, cy, crown_radius)
    if not inside.any():
        return
    g = scene.ground[sy, sx]
    g0 = float(g[inside].mean())
    q = (rr / crown_radius) ** 2
    top = g0 + tree_height - crown_depth * q
    base = g0 + max(tree_height - crown_depth, 0.0) + 0.3 * crown_depth * q
    h = scene.height[sy, sx]
    m = scene.material[sy, sx]
    cb = scene.crown_base[sy, sx]
    grow = inside & (top > h + 0.05)
    h[grow] = top[grow]
    m[grow] = mid(material)
    cb[grow] = np.maximum(np.minimum(base[grow], top[grow] - 0.2), g[grow]).astype(np.float32)


def add_pole(scene: Scene, cx, cy, height: float, material: str = "pole") -> None:
    """A pole or mast: the vertex nearest (cx, cy) raised by `height` (a spike one cell wide)."""
    ny, nx = scene.shape
    j, i = int(round(cx / scene.res)), int(round(cy / scene.res))
    if 0 <= i < ny and 0 <= j < nx:
        scene.height[i, j] = scene.ground[i, j] + height
        scene.material[i, j] = mid(material)


def add_fence(scene: Scene, x0, y0, x1, y1, height: float = 1.4, material: str = "fence") -> None:
    """A fence as a one-vertex-wide wall between two points."""
    n = int(np.ceil(np.hypot(x1 - x0, y1 - y0) / scene.res)) + 1
    ny, nx = scene.shape
    j = np.rint(np.linspace(x0, x1, n) / scene.res).astype(np.int64)
    i = np.rint(np.linspace(y0, y1, n) / scene.res).astype(np.int64)
    ok = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
    i, j = i[ok], j[ok]
    scene.height[i, j] = np.maximum(scene.height[i, j], scene.ground[i, j] + height)
    scene.material[i, j] = mid(material)


def add_boulders(
    scene: Scene,
    mask_fn,
    x0,
    y0,
    x1,
    y1,
    count: int,
    size=(0.8, 2.0),
    height=(0.5, 1.5),
    material: str = "rock",
    rng: np.random.Generator | None = None,
) -> None:
    """Scatter rounded boulders (rock armour, scree, snowy rocks) inside a box, where `mask_fn(x, y)`
    is true, all in one vectorised pass: each vertex takes the highest boulder cap covering it."""
    assert rng is not None
    cxs, cys = rng.uniform(x0, x1, count), rng.uniform(y0, y1, count)
    keep = mask_fn(cxs, cys)
    cxs, cys = cxs[keep], cys[keep]
    rad = rng.uniform(*size, len(cxs)) / 2
    hts = rng.uniform(*height, len(cxs))
    sy, sx, X, Y = scene.window(x0 - size[1], y0 - size[1], x1 + size[1], y1 + size[1])
    if not len(cxs) or X.size == 0:
        return
    cap = np.full(X.shape, -np.inf)
    # one small window per boulder (objects, not points: a few hundred at most)
    for k in range(len(cxs)):
        r = rad[k]
        ssy, ssx, XX, YY = scene.window(cxs[k] - r, cys[k] - r, cxs[k] + r, cys[k] + r)
        d2 = ((XX - cxs[k]) ** 2 + (YY - cys[k]) ** 2) / (r * r)
        z = scene.ground[ssy, ssx] + hts[k] * np.sqrt(np.clip(1 - d2, 0, 1))
        z = np.where(d2 < 1, z, -np.inf)
        li, lj = ssy.start - sy.start, ssx.start - sx.start
        sub = cap[li : li + z.shape[0], lj : lj + z.shape[1]]
        np.maximum(sub, z, out=sub)
    hit = cap > scene.height[sy, sx]
    scene.height[sy, sx][hit] = cap[hit]
    scene.material[sy, sx][hit] = mid(material)
