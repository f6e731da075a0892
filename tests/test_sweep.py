"""Generalisation sweeps: the perturbations' effects, and `lzbench sweep` writing sweep.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lzbench import registry
from lzbench.cli import main
from lzbench.dataset import Dataset
from lzbench.errors import DataError, LzbenchError, OutputExistsError, UnknownNameError
from lzbench.io.semantickitti import write_frame, write_poses
from lzbench.method import Method, check_cloud
from lzbench.metrics import ConfusionMatrix
from lzbench.pipeline import perturb
from lzbench.pipeline.holdout import PARTS
from lzbench.runner.sources import EvalItem
from lzbench.runner.sweep import (
    NOT_SCALAR,
    PERTURBATIONS,
    Sweep,
    SweepConfig,
    parse_perturbations,
)
from lzbench.sweepfile import SCHEMA, SWEEP_FILE, find_sweep, new_sweep, point_key, read_sweep, write_sweep
from lzbench.types import LZ, NON_LZ, UNLABELED, PointCloud


def cloud(n: int = 20_000, seed: int = 0) -> PointCloud:
    """Ground below x = 0 is LZ, above it non-LZ; materials hold the point's index (mod 256)."""
    rng = np.random.default_rng(seed)
    xyz = np.c_[rng.uniform(-50, 50, (n, 2)), rng.normal(0.0, 0.1, n)].astype(np.float32)
    labels = np.where(xyz[:, 0] < 0, LZ, NON_LZ).astype(np.uint8)
    return PointCloud(
        xyz,
        intensity=rng.uniform(0.0, 1.0, n).astype(np.float32),
        time=np.arange(n, dtype=np.float64),
        labels=labels,
        materials=(np.arange(n) % 256).astype(np.uint8),
        origin=np.array([1000.0, 2000.0, 30.0]),
    )


# ---- density ----------------------------------------------------------------------------------------
def test_density_halves_the_count_and_keeps_fields_aligned():
    c = cloud()
    half = perturb.subsample(c, 0.5, seed=3)
    assert len(half) == len(c) // 2
    # every field travels with its point: time is the point's index in the original cloud
    idx = half.time.astype(np.int64)
    assert np.all(np.diff(idx) > 0)  # original order, no repeats
    assert np.array_equal(half.xyz, c.xyz[idx]) and np.array_equal(half.labels, c.labels[idx])
    assert np.array_equal(half.intensity, c.intensity[idx]) and np.array_equal(half.materials, c.materials[idx])
    assert np.array_equal(half.labels, np.where(half.xyz[:, 0] < 0, LZ, NON_LZ))
    assert np.array_equal(half.origin, c.origin)
    assert len(perturb.subsample(c, 0.1, seed=3)) == round(0.1 * len(c))


def test_density_is_seeded_and_nested():
    c = cloud()
    a, b = perturb.subsample(c, 0.25, seed=1), perturb.subsample(c, 0.25, seed=1)
    assert np.array_equal(a.time, b.time)
    assert not np.array_equal(a.time, perturb.subsample(c, 0.25, seed=2).time)
    # for one seed, the cloud at 0.25 is a subset of the cloud at 0.5
    assert set(a.time.tolist()) <= set(perturb.subsample(c, 0.5, seed=1).time.tolist())
    full = perturb.subsample(c, 1.0, seed=1)
    assert np.array_equal(full.xyz, c.xyz) and full.xyz is not c.xyz
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="density"):
            perturb.subsample(c, bad)


# ---- intensity ----------------------------------------------------------------------------------------
def test_gain_scales_intensity_and_clips_to_the_common_scale():
    c = cloud()
    before = c.intensity.copy()
    low = perturb.intensity_gain(c, 0.1)
    assert np.allclose(low.intensity, before * 0.1, atol=1e-7)
    high = perturb.intensity_gain(c, 10.0)
    assert high.intensity.max() == 1.0 and high.intensity.min() >= 0.0
    small = before < 0.1
    assert np.allclose(high.intensity[small], before[small] * 10, atol=1e-6)
    assert np.all(high.intensity[~small] == 1.0)
    assert high.intensity.dtype == np.float32
    assert np.array_equal(c.intensity, before)  # the input is not modified
    assert np.array_equal(high.xyz, c.xyz) and np.array_equal(high.labels, c.labels)
    no_intensity = c.with_fields(intensity=None)
    assert perturb.intensity_gain(no_intensity, 10.0).intensity is None
    with pytest.raises(ValueError, match="gain"):
        perturb.intensity_gain(c, 0.0)


# ---- range noise -----------------------------------------------------------------------------------
def test_range_noise_has_the_right_std_along_the_rays_from_one_sensor():
    c = cloud(200_000)
    sensor = np.array([0.0, 0.0, 30.0])
    noisy = perturb.range_noise(c, 0.05, seed=4, sensor=sensor)
    moved = noisy.xyz.astype(np.float64) - c.xyz.astype(np.float64)
    rays = c.xyz.astype(np.float64) - sensor
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    along = np.einsum("ij,ij->i", moved, rays)
    assert abs(along.std() - 0.05) < 0.05 * 0.02 and abs(along.mean()) < 1e-3
    across = moved - along[:, None] * rays
    assert np.abs(across).max() < 1e-4  # float32 rounding only: no sideways displacement
    # the range itself changed by `along`
    r0 = np.linalg.norm(c.xyz.astype(np.float64) - sensor, axis=1)
    r1 = np.linalg.norm(noisy.xyz.astype(np.float64) - sensor, axis=1)
    assert np.allclose(r1 - r0, along, atol=1e-4)
    assert np.array_equal(noisy.labels, c.labels) and np.array_equal(noisy.time, c.time)
    assert noisy.xyz.dtype == np.float32
    # seeded; the same normal draws whatever sigma
    again = perturb.range_noise(c, 0.10, seed=4, sensor=sensor)
    assert np.allclose(again.xyz - c.xyz, 2 * (noisy.xyz - c.xyz), atol=1e-4)
    assert np.array_equal(perturb.range_noise(c, 0.0, seed=4, sensor=sensor).xyz, c.xyz)
    with pytest.raises(ValueError, match="sigma"):
        perturb.range_noise(c, -0.1)


def test_range_noise_rays_come_from_the_nearest_track_position_or_are_vertical():
    xyz = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [100.0, 0.0, 50.0]])
    track = np.array([[0.0, 0.0, 30.0], [100.0, 0.0, 30.0], [50.0, 0.0, 30.0]])
    rays = perturb.ray_directions(xyz, track)
    assert np.allclose(rays, [[0, 0, -1], [0, 0, -1], [0, 0, 1]])
    assert np.allclose(perturb.ray_directions(xyz, None), [[0, 0, 1]] * 3)
    # without a sensor the noise is vertical
    c = cloud(50_000)
    noisy = perturb.range_noise(c, 0.02, seed=0)
    moved = noisy.xyz.astype(np.float64) - c.xyz.astype(np.float64)
    assert np.abs(moved[:, :2]).max() == 0.0 and abs(moved[:, 2].std() - 0.02) < 0.001


def test_perturbed_items_are_the_same_lazy_or_listed_and_seeded_per_crop():
    from lzbench.lazyseq import LazySequence
    from lzbench.runner.sweep import perturbed_items

    items = [EvalItem(cloud(2_000, seed=i), i) for i in range(3)]

    class Lazy(LazySequence[EvalItem]):
        def __len__(self):
            return len(items)

        def item(self, i):
            return items[i]

    listed = perturbed_items(items, "density", 0.5, 0, "d", "map-crop", None)
    lazy = perturbed_items(Lazy(), "density", 0.5, 0, "d", "map-crop", None)
    assert isinstance(listed, list) and not isinstance(lazy, list)
    for a, b, c in zip(listed, lazy, lazy):  # a lazy view gives the same cloud each time it is read
        assert np.array_equal(a.cloud.time, b.cloud.time) and np.array_equal(b.cloud.time, c.cloud.time)
    assert not np.array_equal(listed[0].cloud.time, listed[1].cloud.time)  # each crop its own draw
    other = perturbed_items(items, "density", 0.5, 0, "another-dataset", "map-crop", None)
    assert not np.array_equal(listed[0].cloud.time, other[0].cloud.time)
    # a raw scan's rays start at its sensor (the origin of its frame), a map crop's at the track
    noisy = perturbed_items(items, "range_noise_m", 0.05, 0, "d", "raw-scan", None)[0].cloud
    rays = items[0].cloud.xyz.astype(np.float64)
    moved = noisy.xyz.astype(np.float64) - rays
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    assert np.abs(moved - np.einsum("ij,ij->i", moved, rays)[:, None] * rays).max() < 1e-4


# ---- names ------------------------------------------------------------------------------------------
def test_perturbation_names():
    assert parse_perturbations("density,range_noise,intensity_gain,sensor") == list(PERTURBATIONS)
    assert parse_perturbations("range_noise_m, density,density") == ["range_noise_m", "density"]
    with pytest.raises(UnknownNameError, match="perturbation 'blur'.*density"):
        parse_perturbations("density,blur")


def test_cli_refuses_unknown_perturbations_and_bad_values(tmp_path, capsys):
    out = str(tmp_path / "s")
    assert main(["sweep", "--methods", "scherer", "--perturb", "blur", "--out", out]) == 2
    assert "perturbation 'blur'" in capsys.readouterr().err
    assert main(["sweep", "--methods", "scherer", "--perturb", "density", "--gain", "2", "--out", out]) == 2
    assert "intensity_gain" in capsys.readouterr().err
    assert main(["sweep", "--methods", "scherer", "--density", "0,0.5", "--out", out]) == 2
    assert "density" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()  # refused before any work


# ---- the sweep on a toy method and dataset -----------------------------------------------------------
class ToyBright(Method):
    """LZ where intensity is below a threshold fitted on the training clouds (no network)."""

    input = "map-crop"
    learned = False
    calls = {"fit": 0, "forward": 0}

    def fit(self, train, val, *, progress=True, workdir=None):
        type(self).calls["fit"] += 1
        i = np.concatenate([c.intensity for c in train])
        lab = np.concatenate([c.labels for c in train])
        self.threshold = float((i[lab == LZ].mean() + i[lab == NON_LZ].mean()) / 2)
        return {"epochs": 0}

    def prepare(self, cloud):
        check_cloud(cloud)
        return {"i": np.asarray(cloud.intensity)}

    def forward(self, inputs):
        type(self).calls["forward"] += 1
        return inputs["i"] < self.threshold

    def finish(self, outputs, inputs, cloud):
        return np.where(outputs, LZ, NON_LZ).astype(np.uint8)

    def state_dict(self):
        return {"threshold": self.threshold}

    def load_state_dict(self, state):
        self.threshold = float(state["threshold"])


def make_tree(root: Path, lz_intensity: float, sensor: str = "vlp16") -> Path:
    rng = np.random.default_rng(int(lz_intensity * 100))
    for seq in ("00", "01"):
        poses = []
        for i in range(3):
            n = 600
            xyz = np.c_[rng.uniform(-20, 20, (n, 2)), rng.normal(0, 0.05, n)].astype(np.float32)
            lz = xyz[:, 0] < 0
            intensity = np.where(lz, lz_intensity, 0.6) + rng.normal(0, 0.02, n)
            labels = np.where(lz, LZ, NON_LZ).astype(np.uint8)
            labels[:5] = UNLABELED
            write_frame(
                root / "sequences" / seq,
                i,
                PointCloud(xyz, intensity=intensity.astype(np.float32), labels=labels),
            )
            pose = np.eye(4)
            pose[:3, 3] = (i * 5.0, 0.0, 40.0)
            poses.append(pose)
        write_poses(root / "sequences" / seq / "poses.txt", np.stack(poses))
    card = {"splits": {"train": ["00"], "val": ["01"]}, "sensor": {"name": sensor}}
    (root / "dataset.json").write_text(json.dumps(card))
    return root


class FakeSource:
    """Each scan of the split as one 'crop', in its own frame; the fit and held-out parts are the train split."""

    def __init__(self, progress: bool = False):
        self.progress = progress

    def items(self, dataset, input_kind, split, scale, seed):
        split = "train" if split in PARTS else split
        return [EvalItem(f.cloud, i, 0.0, f.pose) for i, f in enumerate(dataset.frames(split))]


@pytest.fixture
def toys(tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "_loaded", True)
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path / "cache"))
    roots = {
        "a": make_tree(tmp_path / "a", 0.2),
        "b": make_tree(tmp_path / "b", 0.3),
        "b-avia": make_tree(tmp_path / "b-avia", 0.45, sensor="avia"),
    }

    class ToyA(Dataset):
        def __init__(self, root=None, **kw):
            super().__init__(root=roots["a"], **kw)

    class ToyB(Dataset):
        SENSORS = ("vlp16", "avia")  # the sensor-swap hook of lzbench.runner.sweep.sensor_dataset

        def __init__(self, root=None, sensor=None, **kw):
            super().__init__(root=roots["b-avia" if sensor == "avia" else "b"], **kw)

    registry.register_method("toy-bright")(ToyBright)
    registry.register_dataset("toy-a")(ToyA)
    registry.register_dataset("toy-b")(ToyB)
    ToyBright.calls.update(fit=0, forward=0)
    yield tmp_path
    registry.unregister_method("toy-bright")
    registry.unregister_dataset("toy-a")
    registry.unregister_dataset("toy-b")


def sweep(out: Path, **kw) -> Sweep:
    base = dict(methods=["toy-bright"], datasets=["toy-b"], scale="smoke", out=out, threads=1, progress=False)
    base.update(kw)
    return Sweep(SweepConfig(**base), source=FakeSource(), log=lambda msg: None)


RECORD_FIELDS = {
    "method",
    "dataset",
    "train_dataset",
    "seed",
    "scale",
    "data",
    "perturbation",
    "value",
    "metrics",
    "share_scored",
    "crop_confusion",
}


def test_sweep_writes_the_schema_and_applies_each_perturbation(toys):
    out = toys / "sw"
    values = {"density": [1.0, 0.5], "range_noise_m": [0.0, 0.05], "intensity_gain": [1.0, 10.0]}
    doc = sweep(
        out, train_on=["toy-a"], values=values, perturbations=["density", "range_noise_m", "intensity_gain"]
    ).run()
    on_disk = json.loads((out / "sweep.json").read_text())
    assert on_disk["records"] == json.loads(json.dumps(doc["records"])) and set(on_disk["env"]) >= {"cpu", "git_commit"}
    recs = {(r["perturbation"], r["value"]): r for r in on_disk["records"]}
    assert set(recs) == {(p, v) for p, vs in values.items() for v in vs}
    scalar = {k for k in ConfusionMatrix().compute() if k not in NOT_SCALAR}
    for r in recs.values():
        assert RECORD_FIELDS <= set(r) and set(r["metrics"]) == scalar
        assert (r["method"], r["dataset"], r["train_dataset"], r["data"]) == ("toy-bright", "toy-b", "toy-a", "real")
        assert r["share_scored"] is None or 0.0 <= r["share_scored"] <= 1.0
        assert len(r["crop_confusion"]) == 3 and all(len(c) == 9 for c in r["crop_confusion"])
        # conf[gt, pred] row-major: rows 1 and 2 (labelled ground truth) hold the scored points
        assert sum(sum(c[3:]) for c in r["crop_confusion"]) == r["metrics"]["points"]
    # trained on toy-a (LZ intensity 0.2: threshold 0.4), scored on toy-b (LZ at 0.3): still separable
    base = recs[("density", 1.0)]["metrics"]
    assert base["miou"] == 1.0
    for key in (("range_noise_m", 0.0), ("intensity_gain", 1.0)):
        assert recs[key]["metrics"] == base  # the unperturbed baseline, evaluated once
    assert ToyBright.calls["fit"] == 1 and ToyBright.calls["forward"] == 3 * 4  # 3 crops x 4 evaluations
    assert sum(map(sum, recs[("density", 0.5)]["crop_confusion"])) == 3 * 300  # half of each crop's 600 points
    assert recs[("intensity_gain", 10.0)]["metrics"]["iou_lz"] in (0.0, None)  # everything is bright now
    assert recs[("intensity_gain", 10.0)]["metrics"]["unsafe_lz_rate"] is None  # no LZ predicted
    assert recs[("range_noise_m", 0.05)]["metrics"]["miou"] == 1.0  # geometry is not what it looks at


def test_sweep_swaps_the_sensor_where_the_dataset_offers_it(toys):
    doc = sweep(toys / "sw", perturbations=["sensor"], values={"sensor": ["vlp16", "avia", "als"]}).run()
    recs = {r["value"]: r for r in doc["records"]}
    assert set(recs) == {"vlp16", "avia"}
    assert recs["vlp16"]["data_path"] == str(toys / "b") and recs["avia"]["data_path"] == str(toys / "b-avia")
    assert recs["avia"]["sensor"] == "avia"
    # trained on toy-b itself (threshold 0.45): the avia copy's LZ (intensity 0.45) sits on it
    assert recs["vlp16"]["metrics"]["miou"] == 1.0 > recs["avia"]["metrics"]["miou"]
    (skip,) = doc["skipped"]
    assert skip["value"] == "als" and "cannot be generated with sensor 'als'" in skip["reason"]


def test_sweep_refuses_to_overwrite_resumes_and_forces(toys):
    out = toys / "sw"
    kw = dict(perturbations=["density"], values={"density": [1.0, 0.5]})
    sweep(out, **kw).run()
    first = (out / "sweep.json").read_text()
    with pytest.raises(OutputExistsError, match="--resume"):
        sweep(out, **kw).run()
    calls = ToyBright.calls["forward"]
    # resume with one more value: only the new point is evaluated, the old records are kept
    doc = sweep(out, resume=True, perturbations=["density"], values={"density": [1.0, 0.5, 0.25]}).run()
    assert ToyBright.calls["forward"] == calls + 3
    assert json.loads(first)["records"] == doc["records"][:2] and doc["records"][2]["value"] == 0.25
    # the same perturbed clouds again: identical records
    doc = sweep(out, force=True, **kw).run()
    assert [r["metrics"] for r in doc["records"]] == [r["metrics"] for r in json.loads(first)["records"]]
    with pytest.raises(LzbenchError, match="scale"):
        sweep(out, resume=True, scale="quick", **kw).run()


def test_resuming_from_a_damaged_sweep_json_names_the_file_and_keeps_it(toys):
    out = toys / "sw"
    kw = dict(perturbations=["density"], values={"density": [1.0, 0.5]})
    doc = sweep(out, **kw).run()
    path = out / "sweep.json"
    assert json.loads(path.read_text())["schema"] == SCHEMA == doc["schema"]
    # no checkpoint folder named: the fit is cached where `lzbench run` caches it ($LZBENCH_CACHE)
    assert [p.name.split("-")[:2] for p in (toys / "cache" / "checkpoints").iterdir()] == [["toy", "bright"]]
    for damage in (
        lambda d: d["records"][1].update(value="half"),  # not a number
        lambda d: d["records"].append(dict(d["records"][0])),  # one point twice
        lambda d: d.update(schema="lzbench-sweep/99"),  # a newer format
    ):
        bad = json.loads(json.dumps(doc))
        damage(bad)
        path.write_text(json.dumps(bad))
        with pytest.raises(DataError, match="cannot resume from it") as exc:
            sweep(out, resume=True, **kw).run()
        assert str(path) in str(exc.value)
        assert json.loads(path.read_text()) == bad  # refused before anything was written


def test_an_empty_fit_split_names_the_training_data(toys):
    class NoFitPart(FakeSource):
        def items(self, dataset, input_kind, split, scale, seed):
            return [] if split == "fit" else super().items(dataset, input_kind, split, scale, seed)

    config = SweepConfig(
        methods=["toy-bright"], datasets=["toy-b"], scale="smoke", out=toys / "sw", threads=1, progress=False
    )
    with pytest.raises(DataError, match="gave 0 fit and 3 holdout clouds") as exc:
        Sweep(config, source=NoFitPart(), log=lambda msg: None).run()
    assert str(toys / "b") in str(exc.value) and ToyBright.calls["fit"] == 0


# ---- the sweep.json format (lzbench.sweepfile) ---------------------------------------------------------
def _record(**kw) -> dict:
    rec = {"method": "m", "dataset": "d", "train_dataset": "d", "seed": 0, "perturbation": "density", "value": 0.5}
    rec["metrics"] = {"miou": 0.5, "unsafe_lz_rate": None, "accuracy": 0.75}
    return {**rec, "share_scored": 0.9, **kw}


def test_sweep_file_round_trip_and_files_before_the_schema(tmp_path):
    records = [_record(), _record(perturbation="sensor", value="avia"), _record(seed=1)]
    skipped = [{**_record(perturbation="sensor", value="als"), "reason": "no swap"}]
    doc = new_sweep(
        scale="smoke",
        metric_mode="strict",
        seeds=[0, 1],
        perturbations={"density": [0.5], "sensor": ["avia", "als"]},
        records=records,
        skipped=skipped,
        env={},
    )
    path = write_sweep(tmp_path / SWEEP_FILE, doc)
    assert find_sweep(tmp_path) == path and find_sweep(path) == path and find_sweep(tmp_path / "x") is None
    assert read_sweep(path) == json.loads(json.dumps(doc))
    with pytest.raises(ValueError, match="not a sweep document"):
        write_sweep(tmp_path / "other.json", {"records": []})
    # an older file: no schema, a record without train_dataset or seed (trained on its own data, seed 0)
    old = {"records": [{k: v for k, v in _record().items() if k not in ("train_dataset", "seed")}]}
    path.write_text(json.dumps(old))
    (rec,) = read_sweep(path)["records"]
    assert (rec["train_dataset"], rec["seed"]) == ("d", 0) and point_key(rec) == point_key(_record())
    assert point_key(_record(value=1)) == point_key(_record(value=1.0)) != point_key(_record(value=0.25))


@pytest.mark.parametrize(
    ("doc", "problem"),
    [
        ({"records": [], "schema": "lzbench-results/1"}, "schema is 'lzbench-results/1'"),
        ({"records": [], "skipped": {}}, "'skipped' is not a list"),
        ({"records": [], "skipped": [{"method": "m"}]}, r"skipped\[0\] has no 'dataset'"),
        ({"records": [_record(seed=-1)]}, "seed is -1"),
        ({"records": [_record(train_dataset=3)]}, "train_dataset is 3"),
        ({"records": [_record(metrics={"miou": "high"})]}, "not a number"),
        ({"records": [_record(share_scored="all")]}, "share_scored"),
    ],
)
def test_bad_sweep_files_are_refused_by_the_one_reader(tmp_path, doc, problem):
    path = tmp_path / SWEEP_FILE
    path.write_text(json.dumps(doc))
    with pytest.raises(DataError, match=problem) as exc:
        read_sweep(path)
    assert str(path) in str(exc.value)


# ---- end to end ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_sweep_command_end_to_end_with_scherer(tmp_path, capsys):
    from lzbench.runner import Benchmark, RunConfig

    out = tmp_path / "sweep"
    argv = ["sweep", "--methods", "scherer", "--datasets", "holyrood-paradise-sim", "--scale", "smoke"]
    argv += ["--perturb", "density,range_noise,intensity_gain,sensor", "--density", "1,0.25", "--range-noise", "0.1"]
    argv += ["--gain", "10", "--sensors", "vlp16,als", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert {"records", "env", "skipped"} <= set(doc)
    recs = {(r["perturbation"], r["value"]): r for r in doc["records"]}
    assert {("density", 1.0), ("density", 0.25), ("range_noise_m", 0.1), ("intensity_gain", 10.0)} <= set(recs)
    for r in recs.values():
        assert RECORD_FIELDS <= set(r) and r["train_dataset"] == r["dataset"] == "holyrood-paradise-sim"
        assert r["data"] == "synthetic" and r["scale"] == "smoke" and 0.0 < r["share_scored"] <= 1.0
    # the unperturbed point is what `lzbench run` scores for the same cell
    run = Benchmark(
        RunConfig(
            methods=["scherer"], datasets=["holyrood-paradise-sim"], scale="smoke", out=tmp_path / "run", progress=False
        ),
        log=lambda msg: None,
    ).run()
    (cell,) = run["runs"]
    base = recs[("density", 1.0)]["metrics"]
    assert base == {k: v for k, v in cell["metrics"].items() if k not in NOT_SCALAR}
    assert recs[("density", 1.0)]["share_scored"] == cell["share_scored"]
    assert recs[("density", 1.0)]["crop_confusion"] == cell["crop_confusion"]
    assert recs[("density", 0.25)]["metrics"]["points"] == pytest.approx(base["points"] / 4, abs=3)
    # scherer is geometric: intensity does not move it, 10 cm of range noise does
    assert recs[("intensity_gain", 10.0)]["metrics"] == base
    assert recs[("range_noise_m", 0.1)]["metrics"]["miou"] != base["miou"]
    assert recs[("sensor", "als")]["sensor"] == "als" and not any(s["value"] == "als" for s in doc["skipped"])
    assert "sweep:" in capsys.readouterr().out
