"""The sensor swap: a synthetic preset generated with another sensor (lzbench.sim.presets.with_sensor),
the dataset that offers it (datasets/synthetic.py SENSORS, sensor=) and `lzbench sweep`'s sensor points."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lzbench.errors import UnknownNameError
from lzbench.registry import create_dataset, get_dataset_class
from lzbench.sim.generate import generate, plan
from lzbench.sim.presets import PRESETS, VLP_DRONE, with_sensor
from lzbench.sim.sensors import ALSScanner, LivoxAvia

HP = "holyrood-paradise-sim"
FLIGHT = ("platform", "altitude", "speed", "flight", "line_length", "line_spacing", "heading_deg")
TERRAIN = ("name", "layout", "res", "scans", "description")


def fields(part, names):
    return tuple(getattr(part, n) for n in names)


# ---- with_sensor --------------------------------------------------------------------------------------
def test_drone_sensor_for_drone_sensor_keeps_the_flight_and_the_native_scene():
    native = PRESETS[HP]
    swapped = with_sensor(native, "avia")
    assert swapped.name == native.name  # the same random streams
    assert swapped.label_rule == native.label_rule and "swapped to avia" in swapped.description
    for p, q in zip(native.parts, swapped.parts):
        assert q.sensor == "avia" and q.sensor_overrides == {}
        assert fields(q, FLIGHT) == fields(p, FLIGHT) and fields(q, TERRAIN) == fields(p, TERRAIN)
        assert q.scene_sensor == ("vlp16", VLP_DRONE)  # the scene is sized for the native sensor
    sp = plan(swapped, "smoke", 0)[0]
    assert isinstance(sp.sensor, LivoxAvia) and sp.seed_key == plan(native, "smoke", 0)[0].seed_key
    # the other way: the drone mount; amtown's 100 m is above 0.8 x a VLP-16's 100 m range gate
    hk = with_sensor(PRESETS["hkairport-amtown-sim"], "vlp16")
    assert [p.altitude for p in hk.parts] == [80.0, 80.0]
    assert all(p.sensor_overrides == VLP_DRONE and p.scene_sensor == ("avia", {}) for p in hk.parts)
    assert plan(hk, "smoke", 0)[0].sensor.mount_rpy_deg == VLP_DRONE["mount_rpy_deg"]


def test_a_part_that_has_the_sensor_is_left_as_it_is():
    lh = PRESETS["lighthouse-bell412-sim"]
    assert with_sensor(lh, "vlp16") is lh  # bell412-6 keeps its raised range
    assert with_sensor(PRESETS["als-survey-sim"], "als").parts == PRESETS["als-survey-sim"].parts


def test_als_for_drone_sensor_flies_an_als_survey_and_back():
    town = PRESETS["als-survey-sim"].parts[0]
    swapped = with_sensor(PRESETS[HP], "als")
    for p, q in zip(PRESETS[HP].parts, swapped.parts):
        assert q.sensor == "als" and q.scene_sensor is None
        assert (q.platform, q.altitude, q.speed, q.flight) == ("aircraft", 400.0, 45.0, "survey")
        assert (q.line_length, q.line_spacing) == (town.line_length, town.line_spacing)
        assert q.sensor_overrides == {"intensity_ref_range_m": 400.0}  # intensity reads reflectivity
        assert fields(q, TERRAIN) == fields(p, TERRAIN) and q.heading_deg == p.heading_deg
    assert isinstance(plan(swapped, "smoke", 0)[0].sensor, ALSScanner)
    # a drone sensor on the ALS preset flies as its reference drone part does (an ALS altitude is
    # beyond a VLP-16's range gate)
    paradise = PRESETS[HP].parts[0]
    for q in with_sensor(PRESETS["als-survey-sim"], "vlp16").parts:
        assert fields(q, FLIGHT[:-1]) == fields(paradise, FLIGHT[:-1]) and q.sensor_overrides == VLP_DRONE
    assert {q.altitude for q in with_sensor(PRESETS["als-survey-sim"], "avia").parts} == {80.0}


def test_the_randomised_variant_swaps_too_and_the_presets_are_not_changed():
    before = {n: p.parts for n, p in PRESETS.items()}
    dr = with_sensor(PRESETS[HP + "-dr"], "avia")
    assert dr.randomise == PRESETS[HP + "-dr"].randomise and {p.sensor for p in dr.parts} == {"avia"}
    assert {n: p.parts for n, p in PRESETS.items()} == before


def test_an_unknown_sensor_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(UnknownNameError, match="sensor 'ouster'"):
        with_sensor(PRESETS[HP], "ouster")
    with pytest.raises(UnknownNameError, match="sensor 'ouster'"):
        generate(HP, "smoke", 0, tmp_path / "x", progress=False, sensor="ouster")
    assert not (tmp_path / "x").exists()
    with pytest.raises(UnknownNameError, match="vlp16, avia, als"):
        create_dataset(HP, scale="smoke", sensor="ouster")


def test_the_dataset_offers_the_swap_in_its_own_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path))
    assert get_dataset_class(HP).SENSORS == ("vlp16", "avia", "als")
    assert get_dataset_class(HP + "-dr").SENSORS == ("vlp16", "avia", "als")
    native = create_dataset(HP, scale="smoke", seed=3)
    assert native.root == tmp_path / "data" / HP / "smoke-seed3"
    assert create_dataset(HP, scale="smoke", seed=3, sensor="als").root == tmp_path / "data" / HP / "smoke-seed3-als"
    # the preset's own sensor is the native tree
    own = create_dataset(HP, scale="smoke", seed=3, sensor="vlp16")
    assert own.root == native.root and own.sensor is None


# ---- generated trees ------------------------------------------------------------------------------------
def first_val_scans(ds, n: int = 3):
    seq = ds.sequences("val")[0]
    return [f.cloud for _, f in zip(range(n), seq.frames())]


@pytest.mark.slow
def test_swapped_trees_have_the_other_sensors_pattern(tmp_path, monkeypatch):
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path))
    trees = {s: create_dataset(HP, scale="smoke", seed=0, sensor=s, scans=3) for s in (None, "avia", "als")}
    for ds in trees.values():
        ds.ensure_ready(progress=False)
    cards = {s: ds.card() for s, ds in trees.items()}
    assert "sensor_swap" not in cards[None] and cards[None]["sensor"]["name"] == "vlp16"
    for s in ("avia", "als"):
        assert cards[s]["sensor_swap"] == s and cards[s]["sensor"]["name"] == s
        assert cards[s]["description"].endswith(f"sensor swapped to {s} (lzbench.sim.presets.with_sensor)")
        assert trees[s].root.name == f"smoke-seed0-{s}"
    scans = {s: first_val_scans(ds) for s, ds in trees.items()}
    # VLP-16: 16 rings by elevation, dual returns of 28,928 firings; Avia: 6 lines, one return of at
    # most 6 x 4,000 rays per 0.1 s frame; ALS: the return number of each of 10,000 pulses per frame
    vlp, avia, als = (np.concatenate([c.ring for c in scans[s]]) for s in (None, "avia", "als"))
    assert set(np.unique(vlp)) == set(range(16))
    assert set(np.unique(avia)) == set(range(6))
    assert als.min() == 1 and 1 < als.max() < 16 and cards["als"]["rings"].startswith("return number")
    assert all(len(c) <= 24_000 for c in scans["avia"])
    assert all(len(c) > len(v) for c, v in zip(scans["avia"], scans[None]))  # at 30 m: 24k rays all on the ground
    assert all(len(c) < 2 * 10_000 for c in scans["als"])
    # the Avia flies the native flight over the native scene: same poses (both sensors are mounted
    # pitched 90 degrees), scene, origin, scan times; the ALS flies at 400 m over a larger scene
    for name in cards[None]["sequences"]:
        n, a, s = (cards[k]["sequences"][name] for k in (None, "avia", "als"))
        assert (a["scene_size_m"], a["world_origin"], a["altitude_m"]) == (
            n["scene_size_m"],
            n["world_origin"],
            n["altitude_m"],
        )
        for f in ("poses.txt", "times.txt"):
            assert (trees["avia"].root / "sequences" / name / f).read_bytes() == (
                trees[None].root / "sequences" / name / f
            ).read_bytes()
        assert (s["platform"], s["altitude_m"], s["speed_mps"]) == ("aircraft", 400.0, 45.0)
        assert s["scene_size_m"][0] * s["scene_size_m"][1] > 2 * n["scene_size_m"][0] * n["scene_size_m"][1]
    z = np.concatenate([c.xyz[:, 2] for c in scans["als"]])
    assert np.median(z) < -350  # the ground is ~400 m below the scanner
    assert cards["als"]["intensity"]["reference_range_m"] == {k: 400.0 for k in cards["als"]["sequences"]}


@pytest.mark.slow
def test_generate_without_sensor_is_the_native_tree(tmp_path):
    """sensor=None changes nothing: the same files as the preset's own sensor named explicitly,
    whose parts with_sensor leaves as they are; only dataset.json says it was asked for."""
    a = generate(HP, "smoke", 0, tmp_path / "a", progress=False, scans=2)
    b = generate(HP, "smoke", 0, tmp_path / "b", progress=False, scans=2, sensor="vlp16")
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "generation-timing.json")
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name != "generation-timing.json")
    for f in files:
        if f != Path("dataset.json"):
            assert (a / f).read_bytes() == (b / f).read_bytes(), f
    ca, cb = json.loads((a / "dataset.json").read_text()), json.loads((b / "dataset.json").read_text())
    assert "sensor_swap" not in ca and cb.pop("sensor_swap") == "vlp16"
    assert ca == cb


# ---- lzbench sweep -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_sweep_scores_scherer_on_each_sensor(tmp_path):
    from lzbench.runner.sweep import Sweep, SweepConfig

    config = SweepConfig(
        methods=["scherer"],
        datasets=[HP],
        scale="smoke",
        perturbations=["sensor"],
        out=tmp_path / "sweep",
        progress=False,
    )
    doc = Sweep(config, log=lambda msg: None).run()
    assert doc["skipped"] == []
    recs = {r["value"]: r for r in doc["records"]}
    assert set(recs) == {"vlp16", "avia", "als"}
    roots = {s: Path(r["data_path"]) for s, r in recs.items()}
    assert roots["vlp16"].name == "smoke-seed0"  # the native tree is the baseline
    assert roots["avia"].name == "smoke-seed0-avia" and roots["als"].name == "smoke-seed0-als"
    for s, r in recs.items():
        assert r["sensor"] == s and r["train_dataset"] == r["dataset"] == HP
        assert json.loads((roots[s] / "dataset.json").read_text()).get("sensor_swap") == (None if s == "vlp16" else s)
        assert 0.0 < r["metrics"]["miou"] <= 1.0 and r["metrics"]["points"] > 0 and r["crop_confusion"]
    # other scanners give other clouds, hence other scores
    assert len({r["metrics"]["points"] for r in recs.values()}) == 3
    assert len({r["metrics"]["miou"] for r in recs.values()}) == 3
