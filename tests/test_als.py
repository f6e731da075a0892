"""The airborne laser scanner (lzbench.sim.sensors.ALSScanner) and the als-survey-sim preset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lzbench.sim import groundtruth as gt
from lzbench.sim import scene as sc
from lzbench.sim.flight import fly, line_path
from lzbench.sim.generate import PLATFORM_FLIGHT, World, generate, get_preset, plan, simulate
from lzbench.sim.materials import mid
from lzbench.sim.raycast import Heightfield
from lzbench.sim.sensors import ALSScanner, make_sensor


def _world(scene: sc.Scene, sensor: ALSScanner, altitude: float, speed: float, scans: int) -> World:
    y = scene.size[1] / 2
    path = line_path((100.0, y), 0.0, speed * (scans + 1) * sensor.scan_period + 1.0)
    traj = fly(path, altitude, speed, scans, sensor.scan_period, **PLATFORM_FLIGHT["aircraft"])
    return World(
        scene=scene,
        hf=Heightfield(scene.height, scene.res),
        grid=np.ones(scene.shape, bool),
        trajectory=traj,
        sensor=sensor,
        rule=gt.LabelRule(),
        ground_z=0.0,
    )


def test_oscillating_mirror_sweeps_the_fov_across_track():
    s = ALSScanner()
    f = s.firings(0.0)
    assert len(f) == s.rays_per_scan == 10_000
    assert np.allclose(np.linalg.norm(f.direction, axis=1), 1.0)
    assert np.all(f.direction[:, 0] == 0.0) and np.all(f.direction[:, 2] < 0)  # across track, downwards
    angle = np.degrees(np.arctan2(f.direction[:, 1], -f.direction[:, 2]))
    assert angle.min() == pytest.approx(-20.0, abs=0.05) and angle.max() == pytest.approx(20.0, abs=0.05)
    # zigzag: constant angular rate between turnarounds, 2 lines per mirror period
    step = np.diff(angle)
    rate = 2 * s.fov_deg * s.mirror_hz / s.pulse_rate_hz  # degrees per pulse
    assert np.median(np.abs(step)) == pytest.approx(rate, rel=1e-6)
    turns = np.count_nonzero(np.diff(np.sign(step)) != 0)
    assert turns == pytest.approx(2 * s.mirror_hz * s.scan_period, abs=1)
    # the pattern continues across frames (absolute time)
    g = s.firings(s.scan_period)
    a0 = np.degrees(np.arctan2(g.direction[0, 1], -g.direction[0, 2]))
    assert abs(a0 - angle[-1]) <= rate + 1e-9
    # a free-running (sine) mirror dwells at the swath edges
    sine = np.degrees(ALSScanner(pattern="sine").mirror_angle(np.arange(10_000) / 1e5))
    assert np.abs(sine).max() <= 20.0 + 1e-9
    assert (np.abs(sine) > 15).mean() > (np.abs(angle) > 15).mean() + 0.1
    with pytest.raises(ValueError, match="scan pattern"):
        ALSScanner(pattern="spiral").firings(0.0)


def test_ground_density_matches_pulse_rate_over_swath_and_speed():
    s = ALSScanner()
    scene = sc.Scene.flat(700.0, 500.0, 0.5, material="grass")
    altitude, speed = 500.0, 50.0
    world = _world(scene, s, altitude, speed, scans=20)
    pts = np.concatenate([scan.world for scan in simulate(world, (0, 0, 0, 0))])
    swath = 2 * altitude * np.tan(np.radians(s.fov_deg / 2))
    assert s.pulse_rate_hz / (swath * speed) == pytest.approx(5.5, abs=0.05)  # the strip's mean density
    # a stretch inside the strip, away from its start, end and edges: the mirror turns at a constant
    # angular rate, so the share of pulses landing within +-Y of the track is atan(Y / h) / (fov / 2)
    x0, half = 100.0 + 3 * speed * s.scan_period, swath / 2 - 20
    inside = (pts[:, 0] > x0) & (pts[:, 0] < x0 + 60) & (np.abs(pts[:, 1] - 250.0) < half)
    share = np.arctan(half / altitude) / np.radians(s.fov_deg / 2)
    expected = s.pulse_rate_hz * share / (2 * half * speed) * (1 - 0.005)  # 0.5 % random dropouts
    density = inside.sum() / (60 * 2 * half)
    assert density == pytest.approx(expected, rel=0.04)
    assert 2 <= density <= 30


def test_several_returns_per_pulse_with_their_return_number():
    s = ALSScanner()
    scene = sc.Scene.flat(700.0, 500.0, 0.5, material="grass")
    rng = np.random.default_rng(0)
    for _ in range(150):
        sc.add_tree(scene, rng.uniform(95, 130), rng.uniform(80, 420), 4.0, 15.0, 8.0)
    world = _world(scene, s, 500.0, 50.0, scans=4)
    scans = list(simulate(world, (0, 0, 0, 1)))
    ring = np.concatenate([x.cloud.ring for x in scans])
    mats = np.concatenate([x.cloud.materials for x in scans])
    assert ring.min() == 1 and ring.max() >= 3
    assert (ring >= 2).sum() > 1000
    # later returns come from inside the crown or the floor beneath it, never from open grass
    later = ring >= 2
    assert set(np.unique(mats[later]).tolist()) <= {mid("tree"), mid("forest_floor")}
    # within a pulse, return numbers count up with the true range (the measured one within its noise)
    t = scans[0].cloud.time
    r = np.linalg.norm(scans[0].cloud.xyz, axis=1)
    same = (t[1:] == t[:-1]) & (scans[0].cloud.ring[1:] == scans[0].cloud.ring[:-1] + 1)
    assert same.any() and np.all(r[1:][same] >= r[:-1][same] - 8 * s.range_noise_m)
    assert np.median(r[1:][same] - r[:-1][same]) > 1.0


def test_intensity_is_16_bit_amplitude_on_the_common_scale():
    s = ALSScanner()
    scene = sc.Scene.flat(700.0, 500.0, 0.5, material="concrete")
    near = np.concatenate([x.cloud.intensity for x in simulate(_world(scene, s, 500.0, 50.0, 2), (1, 0, 0, 0))])
    far = np.concatenate([x.cloud.intensity for x in simulate(_world(scene, s, 1000.0, 50.0, 2), (1, 0, 0, 0))])
    dn = near.astype(np.float64) * s.intensity_full_scale_dn
    assert np.abs(dn - np.rint(dn)).max() < 1e-2  # whole DN steps (float32 rounding aside)
    assert near.min() >= 0 and near.max() <= 1
    # concrete (0.32) at the reference altitude reads 0.32 cos(a) (500 / R)^2 = 0.32 cos^3(a) at mirror
    # angle a (median 10 deg); at twice the altitude a quarter of it (uncalibrated amplitude ~ 1 / R^2)
    assert np.median(near) == pytest.approx(0.32 * np.cos(np.radians(10)) ** 3, rel=0.05)
    assert np.median(far) == pytest.approx(np.median(near) / 4, rel=0.08)


def test_als_preset_parts_fly_survey_lines_at_300_to_1500_m():
    preset = get_preset("als-survey-sim")
    for part in preset.parts:
        assert part.sensor == "als" and part.platform == "aircraft" and part.flight == "survey"
        assert 300 <= part.altitude <= 1500
        s = make_sensor(part.sensor, **part.sensor_overrides)
        swath = 2 * part.altitude * np.tan(np.radians(s.fov_deg / 2))
        density = s.pulse_rate_hz / (swath * part.speed)
        assert 2 <= density <= 30
        assert part.line_spacing < swath  # neighbouring strips overlap
    plans = plan(preset, "quick", 0)
    assert [sp.split for sp in plans] == ["train", "train", "val", "val"]


@pytest.mark.slow
def test_als_preset_generates_with_its_intensity_card(tmp_path):
    root = generate("als-survey-sim", "smoke", 0, tmp_path / "als", progress=False, scans=3)
    info = json.loads((root / "dataset.json").read_text())
    assert info["sensor"]["name"] == "als" and info["intensity"]["source"] == "als-16bit-sim"
    assert info["intensity"]["divisor"] == ALSScanner().intensity_full_scale_dn
    assert info["intensity"]["scale"] == "lzbench-reflectivity-v1"
    assert info["intensity"]["reference_range_m"] == {"00": 400.0, "01": 600.0, "02": 400.0, "03": 600.0}
    assert "return number" in info["rings"]
    from lzbench.registry import create_dataset

    ds = create_dataset("als-survey-sim", root=root, scale="smoke")
    frames = list(ds.frames("train"))
    assert len(frames) == 6
    cloud = frames[0].cloud
    assert len(cloud) > 5000 and cloud.ring.min() >= 1
    assert 0.05 < float(cloud.intensity.mean()) < 0.6
    assert set(np.unique(cloud.labels).tolist()) == {1, 2}
