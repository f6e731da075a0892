"""Domain randomisation (lzbench.sim.randomise): the draws, the preset switch, the terrain edit, the returns."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lzbench.sim import scene as sc
from lzbench.sim.generate import generate, get_preset, plan
from lzbench.sim.groundtruth import plane_fit_maps
from lzbench.sim.materials import MATERIALS, REFLECTANCE, mid
from lzbench.sim.presets import DR_SUFFIX, PRESETS
from lzbench.sim.randomise import Randomisation, apply_terrain
from lzbench.sim.raycast import Heightfield
from lzbench.sim.returns import respond
from lzbench.sim.sensors import LivoxAvia
from lzbench.sim.terrain import pond

KEY = (0, 1, 2, 0)


def test_draws_are_seeded_and_within_the_documented_ranges():
    r = Randomisation()
    a, b = r.draw(KEY), r.draw(KEY)
    assert a == b  # a function of the sequence's key alone
    draws = [r.draw((s, 1, 2, 0)) for s in range(200)]
    assert len({d.intensity_gain for d in draws}) == 200
    for name in (
        "intensity_gain",
        "intensity_offset",
        "altitude_scale",
        "speed_scale",
        "range_noise_m",
        "dropout",
        "pose_drift_per_100m",
        "terrain_roughness_m",
        "terrain_slope_deg",
    ):
        lo, hi = getattr(r, name)
        vals = np.array([getattr(d, name) for d in draws])
        assert lo <= vals.min() and vals.max() <= hi, name
        assert vals.max() - vals.min() > 0.5 * (hi - lo), name  # the range is used, not one corner
    # the gain is log-uniform: as many draws below 1 as above (0.33 .. 3 is symmetric in log)
    gains = np.array([d.intensity_gain for d in draws])
    assert 0.35 < (gains < 1).mean() < 0.65
    f = np.array([d.reflectance_factor for d in draws])
    assert f.shape == (200, len(MATERIALS))
    assert abs(np.log(f).std() - r.reflectance_spread) < 0.03
    table = draws[0].reflectance()
    for m, k in zip(MATERIALS, draws[0].reflectance_factor):
        assert table[m.id] == pytest.approx(m.reflectance * k)


def test_every_preset_has_a_registered_randomised_variant():
    from lzbench.registry import create_dataset, list_datasets

    base = [n for n in PRESETS if not n.endswith(DR_SUFFIX)]
    assert {"holyrood-paradise-sim", "lighthouse-bell412-sim", "hkairport-amtown-sim", "als-survey-sim"} <= set(base)
    names = list_datasets()
    for name in base:
        dr = PRESETS[name + DR_SUFFIX]
        assert PRESETS[name].randomise is None and dr.randomise == Randomisation()
        assert dr.parts == PRESETS[name].parts and dr.label_rule == PRESETS[name].label_rule
        assert name + DR_SUFFIX in names
        ds = create_dataset(name + DR_SUFFIX, scale="smoke")
        assert ds.kind == "synthetic" and ds.preset == name + DR_SUFFIX


def test_randomised_plan_scales_altitude_speed_and_range_noise():
    plain = plan(get_preset("lighthouse-bell412-sim"), "smoke", 0)
    dr = plan(get_preset("lighthouse-bell412-sim-dr"), "smoke", 0)
    r = Randomisation()
    assert all(sp.draw is None for sp in plain)
    for p, d in zip(plain, dr):
        assert d.draw is not None and d.part.name == p.part.name
        cap = 0.8 * p.sensor.max_range_m
        assert r.altitude_scale[0] <= d.draw.altitude_scale <= r.altitude_scale[1]
        assert d.part.altitude == pytest.approx(min(p.part.altitude * d.draw.altitude_scale, cap), abs=1e-3)
        assert d.part.speed == pytest.approx(p.part.speed * d.draw.speed_scale, abs=1e-3)
        assert d.sensor.range_noise_m == pytest.approx(d.draw.range_noise_m, abs=1e-6)
        assert d.n_scans == p.n_scans
    # bell412-6 flies at 168 m with a 220 m range gate: a high draw is capped so the ground stays in range
    assert max(d.part.altitude for d in dr) <= 0.8 * 220.0


def test_terrain_tilt_and_roughness_follow_the_draw_and_water_stays_level():
    rng = np.random.default_rng(0)
    s = sc.Scene.flat(120, 100, 0.25)
    pond(s, rng, 60, 50, 15, 10)
    water = s.material == mid("water_calm")
    assert water.any()
    draw = Randomisation(terrain_slope_deg=(4.0, 4.0), terrain_roughness_m=(0.0, 0.0)).draw(KEY)
    apply_terrain(s, draw, KEY)
    slope, rough = plane_fit_maps(s.height, s.res, 3.0)
    land = ~water
    # away from the pond, the surface is a plane at the drawn slope
    far = land & (np.abs(np.arange(s.shape[1]) * s.res - 60)[None, :] > 30)
    assert np.median(slope[far]) == pytest.approx(4.0, abs=0.05)
    assert np.median(rough[far]) < 1e-3
    # the water body is level and lies below every bank vertex next to it
    assert np.ptp(s.height[water]) == 0.0
    from scipy import ndimage

    bank = ndimage.binary_dilation(water, iterations=2) & ~water
    assert s.height[water].max() < s.height[bank].min()

    s2 = sc.Scene.flat(60, 60, 0.25)
    d2 = Randomisation(terrain_slope_deg=(0.0, 0.0), terrain_roughness_m=(0.04, 0.04)).draw(KEY)
    apply_terrain(s2, d2, KEY)
    assert s2.height.std() == pytest.approx(0.04, rel=0.05)
    _, rough2 = plane_fit_maps(s2.height, s2.res, 3.0)
    assert 0.02 < np.median(rough2) < 0.05  # micro-relief at ~1 m shows as roughness in a 3 m window
    assert np.array_equal(s2.ground, s2.height)


def _rays(n=4000):
    s = sc.Scene.flat(60, 60, 0.25, material="concrete")
    hf = Heightfield(s.height, s.res)
    rng = np.random.default_rng(3)
    o = np.column_stack([rng.uniform(20, 40, n), rng.uniform(20, 40, n), np.full(n, 30.0)])
    d = np.tile([0.0, 0.0, -1.0], (n, 1))
    return s, hf, o, d, hf.cast(o, d, 100.0).t


def test_returns_apply_gain_offset_reflectance_and_dropout():
    s, hf, o, d, t = _rays()
    sensor = LivoxAvia()
    base = respond(s, hf, sensor, o, d, t, np.random.default_rng(5))
    same = respond(s, hf, sensor, o, d, t, np.random.default_rng(5), reflectance=REFLECTANCE.copy())
    assert np.array_equal(base.intensity, same.intensity) and np.array_equal(base.range, same.range)
    gained = respond(s, hf, sensor, o, d, t, np.random.default_rng(5), intensity_gain=2.0, intensity_offset=0.01)
    assert np.allclose(gained.intensity, np.clip(base.intensity * 2.0 + 0.01, 0, 1), atol=1e-6)
    table = REFLECTANCE.copy()
    table[mid("concrete")] *= 0.5
    darker = respond(s, hf, sensor, o, d, t, np.random.default_rng(5), reflectance=table)
    assert darker.intensity.mean() == pytest.approx(0.5 * base.intensity.mean(), rel=1e-3)
    assert np.isfinite(t).all()
    lost = respond(s, hf, sensor, o, d, t, np.random.default_rng(5), dropout=0.3)
    assert len(lost.firing) / len(base.firing) == pytest.approx(0.7 / 0.995, abs=0.03)


@pytest.mark.slow
def test_randomised_generation_is_deterministic_and_records_its_draws(tmp_path):
    a = generate("hkairport-amtown-sim-dr", "smoke", 1, tmp_path / "a", progress=False, scans=2)
    b = generate("hkairport-amtown-sim-dr", "smoke", 1, tmp_path / "b", progress=False, scans=2)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "generation-timing.json")
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    info = json.loads((a / "dataset.json").read_text())
    assert info["preset"] == "hkairport-amtown-sim-dr" and info["pose_noise"] is True
    assert info["randomisation"]["ranges"] == Randomisation().describe()
    plans = plan(get_preset("hkairport-amtown-sim-dr"), "smoke", 1, scans=2)
    for sp in plans:
        seq = info["sequences"][sp.name]
        assert seq["randomisation"] == json.loads(json.dumps(sp.draw.describe()))
        assert seq["altitude_m"] == sp.part.altitude and seq["speed_mps"] == sp.part.speed
        assert seq["sensor"]["range_noise_m"] == pytest.approx(sp.draw.range_noise_m, abs=1e-6)
        assert set(seq["randomisation"]["reflectance_factor"]) == {m.name for m in MATERIALS}
    # another seed draws other flights
    c = plan(get_preset("hkairport-amtown-sim-dr"), "smoke", 2, scans=2)
    assert [sp.draw for sp in c] != [sp.draw for sp in plans]
