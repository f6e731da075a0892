"""The compiled ray caster (lzbench.sim.raycast._cast_kernel) against the numpy walk it replaces.

The kernel must give the same hits bit for bit (and the same iteration and step counts), so
generated data does not depend on whether numba is installed: every comparison below is on the
bytes of the outputs, over scenes and rays chosen to reach every branch of the walk and of the
exact cell test, including the inputs the numpy path accepts but no sensor produces (NaN, inf).
"""

from __future__ import annotations

import numpy as np
import pytest

from lzbench.sim import raycast as rc
from lzbench.sim import scene as sc
from lzbench.sim.generate import build_world, generate, get_preset, plan
from lzbench.sim.raycast import Heightfield
from tests.test_sim import bumpy_scene  # noise, a flat and a pitched roof, a tree and a pole

pytest.importorskip("numba")


def cast_both(monkeypatch, hf: Heightfield, o, d, t_max, **kw) -> rc.Hits:
    """Cast with the numpy walk and with the kernel, assert the outputs are identical; the hits."""
    monkeypatch.setenv("LZBENCH_JIT", "0")
    ref = hf.cast(o, d, t_max, **kw)
    calls = []
    kernel = rc._cast_kernel

    def spy(*args):
        calls.append(len(args[0]))
        return kernel(*args)

    monkeypatch.setenv("LZBENCH_JIT", "1")
    monkeypatch.setattr(rc, "_cast_kernel", spy)
    got = hf.cast(o, d, t_max, **kw)
    monkeypatch.setattr(rc, "_cast_kernel", kernel)
    assert calls == ([len(o)] if len(o) else [])  # the compiled path ran
    assert got.t.dtype == ref.t.dtype and got.t.shape == ref.t.shape
    assert np.array_equal(got.t, ref.t)
    assert got.t.tobytes() == ref.t.tobytes()  # bit for bit: signed zeros too
    assert (got.iterations, got.ray_steps) == (ref.iterations, ref.ray_steps)
    return ref


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def random_rays(hf: Heightfield, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Origins over and around the grid, from below the lowest to far above the highest surface;
    directions of every kind: down, up, level, grazing, vertical, axis-aligned."""
    lo_z, hi_z = hf.zmin - 2.0, hf.zmax + 40.0
    o = np.column_stack(
        [
            rng.uniform(-0.2 * hf.size_x, 1.2 * hf.size_x, n),
            rng.uniform(-0.2 * hf.size_y, 1.2 * hf.size_y, n),
            rng.uniform(lo_z, hi_z, n),
        ]
    )
    d = rng.standard_normal((n, 3))
    kind = rng.integers(0, 6, n)
    d[kind == 1, 2] = -np.abs(d[kind == 1, 2]) * 5  # steep down
    d[kind == 2, 2] = -rng.uniform(1e-6, 1e-2, (kind == 2).sum())  # grazing
    d[kind == 3, 2] = 0.0  # level
    d[kind == 4, :2] = 0.0  # vertical
    d[kind == 5, rng.integers(0, 2, (kind == 5).sum())] = 0.0  # in a plane of the grid axes
    return o, unit(d)


@pytest.mark.parametrize("seed", [0, 1])
def test_random_rays_over_bumpy_scene_are_identical(monkeypatch, seed):
    s = bumpy_scene(seed)
    hf = Heightfield(s.height, s.res)
    rng = np.random.default_rng(10 + seed)
    o, d = random_rays(hf, 20_000, rng)
    hits = cast_both(monkeypatch, hf, o, d, 200.0)
    assert 0.2 < hits.hit.mean() < 0.8  # hits and misses both well represented
    # per-ray ranges, some zero, negative, infinite or NaN
    t_max = rng.uniform(0, 150, len(o))
    t_max[::7] = 0.0
    t_max[1::7] = -1.0
    t_max[2::7] = np.inf
    t_max[3::7] = np.nan
    cast_both(monkeypatch, hf, o, d, t_max)


def test_rays_from_below_and_on_the_surface(monkeypatch):
    s = bumpy_scene()
    hf = Heightfield(s.height, s.res)
    rng = np.random.default_rng(5)
    n = 5000
    xy = rng.uniform(1, 119, (n, 2))
    z = sc.bilinear(hf.h, hf.res, xy[:, 0], xy[:, 1])
    o = np.column_stack([xy, z + rng.choice([-1.0, -1e-9, 0.0, 1e-9, 1e-4], n)])
    d = unit(rng.standard_normal((n, 3)))
    hits = cast_both(monkeypatch, hf, o, d, 50.0)
    assert (hits.t == 0).sum() > 1000  # under or on the surface: hit at once


@pytest.mark.parametrize("terrain", ["flat", "tilted", "steep_noise", "spikes"])
def test_flat_and_steep_terrain(monkeypatch, terrain):
    rng = np.random.default_rng(7)
    s = sc.Scene.flat(80, 60, 0.5, z=3.0)
    ny, nx = s.shape
    yy, xx = np.mgrid[0:ny, 0:nx] * s.res
    if terrain == "tilted":  # a 60 degree plane: every patch the same, A = 0 (linear roots)
        s.height += np.tan(np.radians(60)) * xx
    elif terrain == "steep_noise":
        s.height += 0.8 * xx + 6 * np.sin(yy / 2.0) * np.cos(xx / 3.0) + rng.normal(0, 0.5, s.shape)
    elif terrain == "spikes":  # isolated one-vertex poles: thin crests to graze
        s.height[rng.integers(0, ny, 200), rng.integers(0, nx, 200)] += rng.uniform(1, 30, 200)
    hf = Heightfield(s.height, s.res)
    o, d = random_rays(hf, 10_000, rng)
    hits = cast_both(monkeypatch, hf, o, d, 300.0)
    assert hits.hit.sum() > 1000


def test_rays_on_the_lattice_edges_and_borders(monkeypatch):
    """Origins on vertices, cell edges and the grid's border, with axis-aligned, diagonal, level,
    vertical and rising directions: the exact zeros of the cell test (fu = 0 or 1, 0 * inf in the
    cell exit, flat axes in the box clip, the clip to the last cell at the far border)."""
    rng = np.random.default_rng(2)
    s = sc.Scene.flat(20, 15, 0.5, z=1.0)
    s.height += rng.uniform(0, 2, s.shape)
    hf = Heightfield(s.height, s.res)
    xs = np.concatenate([np.arange(0, 20.01, 0.5), np.arange(0.25, 20, 0.5)])
    ys = np.concatenate([np.arange(0, 15.01, 0.5), [0.25, 7.25]])
    xy = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    dirs = [[0, 0, -1], [1, 0, -1], [0, 1, -1], [-1, 0, -1], [0, -1, -1], [1, 1, -1]]
    dirs += [[1, 0, 0], [0, 1, 0], [-1, 0, 0], [1, 1, 0], [0, 0, 1], [1, -1, -2]]
    dirs = unit(np.array(dirs, float))
    d = np.tile(dirs, (len(xy), 1))
    for z in (5.0, 2.0, 0.5):  # above everything, among the vertices, below most of them
        o = np.column_stack([np.repeat(xy, len(dirs), axis=0), np.full(len(d), z)])
        for t_max in (30.0, np.inf):
            hits = cast_both(monkeypatch, hf, o, d, t_max)
            assert hits.hit.sum() > 1000


def test_nan_heights(monkeypatch):
    """A NaN vertex (no reader makes one; the numpy walk accepts it) gives the same hits too."""
    rng = np.random.default_rng(6)
    h = rng.uniform(1, 3, (31, 41))
    h[5, 5] = np.nan
    hf = Heightfield(h, 0.5)
    o, d = random_rays(Heightfield(np.nan_to_num(h), 0.5), 5000, rng)
    cast_both(monkeypatch, hf, o, d, 50.0)


def test_nan_and_inf_rays_and_iteration_limit(monkeypatch):
    s = bumpy_scene()
    hf = Heightfield(s.height, s.res)
    rng = np.random.default_rng(3)
    o, d = random_rays(hf, 600, rng)
    d[0:50, 2] = np.nan  # a NaN descent walks to the iteration limit in the numpy path
    d[50:100, 0] = np.nan
    d[100:150] = np.nan
    o[150:200, 1] = np.nan
    o[200:250, 2] = np.inf
    o[250:300, 0] = -np.inf
    d[300:350, 1] = np.inf
    hits = cast_both(monkeypatch, hf, o, d, 100.0)
    assert hits.iterations == 4000  # the NaN descents never finish
    assert not hits.hit[:350].any() or np.isfinite(hits.t[:350]).sum() < 50
    # a low limit leaves ordinary rays walking too
    o, d = random_rays(hf, 3000, rng)
    for limit in (0, 1, 2, 5):
        hits = cast_both(monkeypatch, hf, o, d, 200.0, max_iterations=limit)
        assert hits.iterations == limit
    hits = cast_both(monkeypatch, hf, o, d, 200.0, max_iterations=-3)
    assert hits.iterations == 0 and not hits.hit.any()


@pytest.mark.parametrize("mode", ["0", "1"])
def test_bad_shapes_fail_clearly_on_both_paths(monkeypatch, mode):
    monkeypatch.setenv("LZBENCH_JIT", mode)
    hf = Heightfield(bumpy_scene().height, 0.25)
    o = np.zeros((5, 3))
    for bad_o, bad_d in ((o[:, :2], o[:, :2]), (o, o[:4]), (o.ravel(), o.ravel())):
        with pytest.raises(ValueError, match=r"\(N, 3\)"):
            hf.cast(bad_o, bad_d, 10.0)
    with pytest.raises(ValueError):  # per-ray ranges of the wrong length
        hf.cast(o, o, np.ones(4))


def test_other_radii_tiny_grids_and_empty_batches(monkeypatch):
    rng = np.random.default_rng(4)
    s = bumpy_scene()
    for radii in ((1,), (1, 2), (1, 4, 16, 64, 256, 1024)):
        hf = Heightfield(s.height, s.res, radii=radii)
        o, d = random_rays(hf, 3000, rng)
        cast_both(monkeypatch, hf, o, d, 200.0)
    for shape in ((2, 2), (2, 7), (5, 3)):
        hf = Heightfield(rng.uniform(0, 3, shape), 1.0)
        o, d = random_rays(hf, 2000, rng)
        cast_both(monkeypatch, hf, o, d, 50.0)
    hf = Heightfield(s.height, s.res)
    hits = cast_both(monkeypatch, hf, np.zeros((0, 3)), np.zeros((0, 3)), 10.0)
    assert hits.t.shape == (0,) and hits.iterations == 0
    # all rays culled before the walk (above everything, pointing up)
    o = np.tile([60.0, 60.0, hf.zmax + 1], (10, 1))
    hits = cast_both(monkeypatch, hf, o, np.tile([0.0, 0.0, 1.0], (10, 1)), 10.0)
    assert hits.iterations == 0 and not hits.hit.any()
    # non-contiguous and float32 input
    o, d = random_rays(hf, 2000, rng)
    cast_both(monkeypatch, hf, np.asfortranarray(o), d[::1].astype(np.float32), 200.0)


def sensor_rays(world, scans: range) -> tuple[np.ndarray, np.ndarray]:
    """The rays lzbench.sim.generate.simulate casts for `scans` of the world's flight."""
    sensor, traj = world.sensor, world.trajectory
    mount, lever = sensor.mount, np.array([0.0, 0.0, -0.2])
    o_parts, d_parts = [], []
    for s in scans:
        f = sensor.firings(traj.times[s])
        frac = f.time / (traj.times[s + 1] - traj.times[s])
        d_parts.append(traj.rotate_in_scan(s, frac, f.direction @ mount.T))
        pos = traj.positions[s] + frac[:, None] * (traj.positions[s + 1] - traj.positions[s])
        o_parts.append(pos + traj.rotate_in_scan(s, frac, f.origin @ mount.T + lever))
    return np.concatenate(o_parts), np.concatenate(d_parts)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", ["holyrood-paradise-sim", "lighthouse-bell412-sim", "hkairport-amtown-sim", "als-survey-sim-dr"]
)
def test_smoke_preset_scenes_are_identical(monkeypatch, name):
    preset = get_preset(name)
    world = build_world(preset, plan(preset, "smoke", 0)[0])
    o, d = sensor_rays(world, range(2))
    hits = cast_both(monkeypatch, world.hf, o, d, world.sensor.max_range_m)
    assert hits.hit.sum() > 0.1 * len(o)


@pytest.mark.slow
def test_whole_smoke_generation_is_identical_with_and_without_the_kernel(tmp_path, monkeypatch):
    trees = {}
    for mode in ("0", "1"):
        monkeypatch.setenv("LZBENCH_JIT", mode)
        trees[mode] = generate("holyrood-paradise-sim", "smoke", 0, tmp_path / mode, progress=False, scans=4)
    a, b = trees["0"], trees["1"]
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "generation-timing.json")
    assert len(files) > 20
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name != "generation-timing.json")
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
