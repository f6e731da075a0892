"""The synthetic aerial-LiDAR world: ray casting, sensors, ground truth, presets, output layout."""

from __future__ import annotations

import json
from itertools import islice

import numpy as np
import pytest

from lzbench.io.semantickitti import read_poses
from lzbench.sim import groundtruth as gt
from lzbench.sim import scene as sc
from lzbench.sim.flight import fly, line_path
from lzbench.sim.generate import World, build_world, generate, get_preset, plan, simulate
from lzbench.sim.materials import LANDABLE, mid
from lzbench.sim.presets import PRESETS
from lzbench.sim.raycast import Heightfield, brute_force_cast
from lzbench.sim.sensors import VLP16, VLP16_ELEVATIONS_DEG, VLP16_VERT_OFFSET_M, LivoxAvia
from lzbench.sim.terrain import pond
from lzbench.types import LZ, NON_LZ


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    torch.set_num_threads(1)


def bumpy_scene(seed=0) -> sc.Scene:
    rng = np.random.default_rng(seed)
    s = sc.Scene.flat(120, 120, 0.25)
    s.height += sc.smooth_noise(s.shape, 0.25, 15, 0.8, rng)
    s.ground[:] = s.height
    sc.add_building(s, 60, 60, 20, 12, 0.4, 9.0)
    sc.add_building(s, 30, 90, 14, 10, 0.0, 5.0, roof="pitched", rise=3.0)
    sc.add_tree(s, 90, 30, 4.0, 12.0, 7.0)
    sc.add_pole(s, 80, 80, 8.0)
    return s


def make_world(scene, traj, sensor, grid=None) -> World:
    grid = np.ones(scene.shape, bool) if grid is None else grid
    return World(
        scene=scene,
        hf=Heightfield(scene.height, scene.res),
        grid=grid,
        trajectory=traj,
        sensor=sensor,
        rule=gt.LabelRule(),
        ground_z=0.0,
    )


# ---- ray casting ---------------------------------------------------------------------------------
def test_raycast_matches_dense_sampling_exactly():
    s = bumpy_scene()
    hf = Heightfield(s.height, s.res)
    rng = np.random.default_rng(1)
    n = 60
    o = np.column_stack([rng.uniform(30, 90, n), rng.uniform(30, 90, n), np.full(n, 35.0)])
    d = rng.standard_normal((n, 3))
    d[:, 2] = -np.abs(d[:, 2]) * rng.uniform(0.3, 3.0, n) - 0.6
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    fast = hf.cast(o, d, 120.0).t
    ref = brute_force_cast(hf, o, d, 120.0, step=0.01)
    assert np.array_equal(np.isfinite(fast), np.isfinite(ref))
    ok = np.isfinite(ref)
    assert ok.sum() > 40
    # the reference brackets the first crossing to 1 cm steps, then bisects: agreement to 1e-5 m
    # unless a ray grazes a crest thinner than the sampling step
    assert np.median(np.abs(fast[ok] - ref[ok])) < 1e-5
    assert np.abs(fast[ok] - ref[ok]).max() < 0.02


def test_raycast_flat_ground_hits_are_exact_and_sky_misses():
    s = sc.Scene.flat(100, 100, 0.5, z=2.0)
    hf = Heightfield(s.height, s.res)
    o = np.array([[50.0, 50.0, 30.0]] * 4)
    d = np.array([[0, 0, -1.0], [0.6, 0, -0.8], [0, 0, 1.0], [1.0, 0, 0.0]])
    t = hf.cast(o, d, 100.0).t
    assert t[0] == pytest.approx(28.0, abs=1e-9)
    assert t[1] == pytest.approx(28.0 / 0.8, abs=1e-9)
    assert np.isinf(t[2]) and np.isinf(t[3])
    # beyond range: no return
    assert np.isinf(hf.cast(o[:1], d[:1], 20.0).t[0])


# ---- sensors ---------------------------------------------------------------------------------
def test_vlp16_revolution_firings_and_elevations():
    v = VLP16()
    f = v.firings(0.0)
    assert len(f) <= 28_935 and len(f) == 1808 * 16
    assert f.time.max() < 0.1 and np.all(np.diff(f.time) > 0)
    assert v.azimuth_step_deg == pytest.approx(0.199, abs=5e-4)
    # cast from a drone over flat ground: the points in the sensor frame lie on the 16 elevations
    s = sc.Scene.flat(260, 260, 0.5)
    traj = fly(line_path((130.0, 130.0), 0.0, 30.0), 30.0, 5.0, 2)
    scans = list(simulate(make_world(s, traj, VLP16(mount_rpy_deg=(0.0, 90.0, 0.0), return_mode="strongest")), (0, 0)))
    cloud = scans[0].cloud
    assert 5_000 < len(cloud) <= 28_935
    ring = cloud.ring.astype(np.int64)
    laser_of_ring = np.argsort(VLP16_ELEVATIONS_DEG)
    el = np.degrees(
        np.arctan2(
            cloud.xyz[:, 2] - VLP16_VERT_OFFSET_M[laser_of_ring[ring]],
            np.hypot(cloud.xyz[:, 0], cloud.xyz[:, 1]),
        )
    )
    assert np.abs(el - (-15.0 + 2.0 * ring)).max() < 1e-3  # float32 storage only
    assert len(np.unique(ring)) == 16
    assert cloud.time.min() >= 0 and cloud.time.max() < 0.1


def _avia_over_ground(n_frames: int, start: int = 0):
    s = sc.Scene.flat(300, 300, 0.5)
    a = LivoxAvia()
    traj = fly(line_path((150.0, 150.0), 0.0, 10.0), 80.0, 0.0, start + n_frames)
    return a, list(islice(simulate(make_world(s, traj, a), (0, 1)), start, start + n_frames))


def test_avia_frame_count_fov_and_fill_in():
    a, scans = _avia_over_ground(10)
    for scan in scans:
        assert len(scan.cloud) <= 24_000
        assert a.in_fov(scan.cloud.xyz.astype(np.float64)).all()
        assert set(np.unique(scan.cloud.ring)) <= set(range(6))
    assert len(scans[0].cloud) > 20_000  # nadir over flat ground: nearly every ray returns

    def covered(k):
        d = np.concatenate([s.cloud.xyz for s in scans[:k]]).astype(np.float64)
        h, v = a.angles(d)
        return len(np.unique(np.floor(h / 0.5) * 1000 + np.floor(v / 0.5)))

    c1, c10 = covered(1), covered(10)
    assert c10 > 1.4 * c1  # the rosette fills in over successive frames
    # and successive frames are different patterns (non-repetitive)
    assert not np.allclose(a.firings(0.0).direction[:100], a.firings(0.1).direction[:100])


# ---- ground truth ----------------------------------------------------------------------------
def test_label_rule_exact_clearance_and_slope():
    s = sc.Scene.flat(20, 20, 0.25)
    rule = gt.LabelRule(clearance_m=1.5)
    s.material[40, 40] = mid("road")  # one non-landable vertex in flat grass
    grid = gt.lz_grid(s, rule)
    i, j = np.mgrid[-6:7, -6:7]
    inside = (i * i + j * j) * 0.25**2 <= 1.5**2
    assert (~grid).sum() == inside.sum() == 113  # exactly the vertices within 1.5 m
    # a 10 degree plane fails the 5 degree slope limit everywhere, a 3 degree one passes
    for deg, expect in ((10.0, False), (3.0, True)):
        t = sc.Scene.flat(20, 20, 0.25)
        t.height += np.arange(t.shape[1])[None, :] * t.res * np.tan(np.radians(deg))
        slope, rough = gt.plane_fit_maps(t.height, t.res, 3.0)
        assert np.allclose(slope[10:-10, 10:-10], deg, atol=1e-6)
        assert rough[10:-10, 10:-10].max() < 1e-6
        # (the outer half window sees a reflected surface: scenes keep it beyond sensor reach)
        assert (gt.lz_grid(t, gt.LabelRule(clearance_m=0.0))[6:-6, 6:-6] == expect).all()


def scene_with_traps():
    """Flat calm water, a flat roof, open grass and a concrete runway, all geometrically perfect."""
    s = sc.Scene.flat(200, 200, 0.25, material="grass")
    sc.paint_rect(s, 108, 100, 40, 24, 0.0, "concrete")
    pond(s, np.random.default_rng(0), 60, 66, 18, 14)
    sc.add_building(s, 60, 134, 30, 24, 0.0, 8.0, "flat")
    return s


def test_water_and_flat_roofs_are_non_lz_grass_and_runway_lz():
    s = scene_with_traps()
    rule = gt.LabelRule()
    grid = gt.lz_grid(s, rule)
    slope, rough = gt.plane_fit_maps(s.height, s.res, rule.window_m)
    # the traps are geometrically perfect landing spots ...
    for x, y in ((60, 66), (60, 134), (25, 100), (108, 100)):
        i, j = int(y / s.res), int(x / s.res)
        assert slope[i, j] < 0.01 and rough[i, j] < 1e-6

    # ... yet only grass and the runway are LZ
    def lab(x, y, m):
        return gt.label_points(s, grid, np.array([x]), np.array([y]), np.array([mid(m)], np.uint8))[0]

    assert lab(60, 66, "water_calm") == NON_LZ
    assert lab(60, 134, "roof_flat") == NON_LZ
    assert lab(25, 100, "grass") == LZ
    assert lab(108, 100, "concrete") == LZ
    # simulated points say the same, and water only answers near normal incidence
    traj = fly(line_path((55.0, 100.0), 0.0, 200.0), 70.0, 2.0, 12)
    clouds = [scan.cloud for scan in simulate(make_world(s, traj, LivoxAvia(), grid), (0, 2))]
    mats = np.concatenate([c.materials for c in clouds])
    labels = np.concatenate([c.labels for c in clouds])
    for m in ("water_calm", "roof_flat"):
        assert (mats == mid(m)).sum() > 0 and (labels[mats == mid(m)] == NON_LZ).all()
    for m in ("grass", "concrete"):
        sel = mats == mid(m)
        assert sel.sum() > 1000 and (labels[sel] == LZ).mean() > 0.9
    assert not (LANDABLE[mats] == 0)[labels == LZ].any()
    # water drops out: far fewer water points than its share of the ground would give
    water_area = (s.material == mid("water_calm")).mean()
    assert (mats == mid("water_calm")).mean() < 0.5 * water_area


# ---- presets ---------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_lz_share_within_25_to_75_percent(name):
    preset = get_preset(name)
    n_lz = n = 0
    for sp in plan(preset, "smoke", 0, scans=4):
        world = build_world(preset, sp)
        for scan in simulate(world, sp.seed_key):
            n_lz += int((scan.cloud.labels == LZ).sum())
            n += len(scan.cloud)
    assert n > 10_000
    assert 0.25 <= n_lz / n <= 0.75


@pytest.mark.slow
def test_generate_layout_determinism_and_dataset(tmp_path, monkeypatch):
    a = generate("hkairport-amtown-sim", "smoke", 3, tmp_path / "a", progress=False, scans=2)
    b = generate("hkairport-amtown-sim", "smoke", 3, tmp_path / "b", progress=False, scans=2)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "generation-timing.json")
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name != "generation-timing.json")
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    info = json.loads((a / "dataset.json").read_text())
    assert info["splits"] == {"train": ["00", "01"], "val": ["02", "03"]}
    for key in ("materials", "sensor", "label_rule", "preset", "scale", "seed", "generator_version"):
        assert key in info
    assert info["materials"][str(mid("water_calm"))] == {
        **info["materials"][str(mid("water_calm"))],
        "name": "water_calm",
        "landable": False,
    }
    assert (a / "labels.yaml").exists()
    seq = a / "sequences" / "00"
    n = (seq / "velodyne" / "000000.bin").stat().st_size // 16
    assert (seq / "labels" / "000000.label").stat().st_size == 4 * n
    assert (seq / "times" / "000000.bin").stat().st_size == 8 * n
    assert (seq / "rings" / "000000.bin").stat().st_size == 2 * n
    assert (seq / "materials" / "000000.bin").stat().st_size == n
    assert len(read_poses(seq / "poses.txt")) == 2
    # sequences sit apart in the world
    p0, p2 = read_poses(seq / "poses.txt")[0], read_poses(a / "sequences" / "02" / "poses.txt")[0]
    assert np.linalg.norm(p0[:2, 3] - p2[:2, 3]) > 1000
    # refuse to overwrite without force
    from lzbench.errors import OutputExistsError

    with pytest.raises(OutputExistsError):
        generate("hkairport-amtown-sim", "smoke", 3, a, progress=False, scans=2)

    # the registered dataset reads the tree back, with materials and labels
    from lzbench.registry import create_dataset

    ds = create_dataset("hkairport-amtown-sim", root=a, scale="smoke", seed=3)
    assert ds.kind == "synthetic" and ds.ensure_ready() == a
    frames = list(ds.frames("train"))
    assert len(frames) == 4 and frames[0].cloud.materials is not None and frames[0].cloud.labels is not None
    assert ds.material_names[mid("roof_flat")] == "roof_flat"


def test_dataset_generates_into_cache_atomically(tmp_path, monkeypatch):
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path))
    from lzbench.registry import create_dataset
    from lzbench.sim import generate as gen

    ds = create_dataset("hkairport-amtown-sim", scale="smoke", seed=1, scans=1)
    assert ds.root == tmp_path / "data" / "hkairport-amtown-sim" / "smoke-seed1"
    real = gen.build_world
    calls = []

    def interrupted(*args, **kw):
        calls.append(1)
        if len(calls) == 2:  # the first sequence is already on disk
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(gen, "build_world", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ds.ensure_ready(progress=False)
    assert not ds.root.exists() and list(ds.root.parent.iterdir()) == []
    monkeypatch.setattr(gen, "build_world", real)
    assert ds.ensure_ready(progress=False) == ds.root
    assert json.loads((ds.root / "dataset.json").read_text())["seed"] == 1


@pytest.mark.slow
def test_cached_data_of_an_older_generator_is_regenerated(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path))
    from lzbench.registry import create_dataset
    from lzbench.sim.generate import GENERATOR_VERSION

    ds = create_dataset("hkairport-amtown-sim", scale="smoke", seed=2, scans=1)
    ds.ensure_ready(progress=False)
    card = ds.root / "dataset.json"
    first = json.loads(card.read_text())
    assert first["generator_version"] == GENERATOR_VERSION
    card.write_text(json.dumps({**first, "generator_version": "0.9"}))
    ds.ensure_ready(progress=False)
    assert "generated by generator '0.9'" in capsys.readouterr().err
    again = json.loads(card.read_text())
    assert again["generator_version"] == GENERATOR_VERSION
    assert again["sequences"] == first["sequences"]  # regenerated, byte for byte the same recipe
    # a folder the user named is theirs: read as it is, whatever made it
    mine = create_dataset("hkairport-amtown-sim", root=tmp_path / "mine", scale="smoke", seed=2)
    import shutil

    shutil.copytree(ds.root, mine.root)
    (mine.root / "dataset.json").write_text(json.dumps({**again, "generator_version": "0.9"}))
    mine.ensure_ready(progress=False)
    assert json.loads((mine.root / "dataset.json").read_text())["generator_version"] == "0.9"


def test_cli_generate_refuses_existing_dir(tmp_path, capsys):
    from lzbench.cli import main

    out = tmp_path / "x"
    out.mkdir()
    assert main(["generate", "hkairport-amtown-sim", "--scale", "smoke", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (
        main(
            [
                "generate",
                "hkairport-amtown-sim",
                "--scale",
                "smoke",
                "--scans",
                "1",
                "--quiet",
                "--out",
                str(out),
                "--force",
            ]
        )
        == 0
    )
    assert (out / "dataset.json").exists()
