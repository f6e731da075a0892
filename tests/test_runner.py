"""The runner end to end on toy methods and a tiny SemanticKITTI tree (no other room's code needed).

A toy heuristic (map-crop, no network) and a toy conv net (raw-scan, torch) are registered here;
the data source reads the fake dataset's scans directly, so these tests do not depend on the
pipeline, the real methods or the synthetic world being finished.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lzbench import backends, registry, results
from lzbench.dataset import Dataset
from lzbench.errors import OutputExistsError, UnknownNameError
from lzbench.io.semantickitti import read_label, write_frame, write_poses
from lzbench.method import Method, check_cloud
from lzbench.pipeline.holdout import PARTS, parse_part
from lzbench.runner import (
    Benchmark,
    Cell,
    EvalItem,
    RunConfig,
    merge_runs,
    parse_shard,
    plan_cells,
    resolve_names,
    shard_cells,
)
from lzbench.timing import FrameTiming, read_timing_csv, summarise
from lzbench.types import LZ, NON_LZ, PointCloud

torch.set_num_threads(1)

GRID = 8  # the toy projection: GRID x GRID cells over the cloud's xy extent


# ---- toy methods ------------------------------------------------------------------------------------
class ToyHeuristic(Method):
    """Map-crop, no network: LZ below a height threshold fitted on the training clouds."""

    input = "map-crop"
    learned = False
    interrupt = False
    calls = {"fit": 0}

    def fit(self, train, val, *, progress=True, workdir=None):
        type(self).calls["fit"] += 1
        if type(self).interrupt:
            raise KeyboardInterrupt
        z = np.concatenate([c.xyz[:, 2] for c in train])
        lab = np.concatenate([c.labels for c in train])
        self.threshold = float((z[lab == LZ].mean() + z[lab == NON_LZ].mean()) / 2)
        return {"epochs": 0, "thresholds": {"z_max": self.threshold}, "best_val_miou": 1.0}

    def prepare(self, cloud):
        check_cloud(cloud)
        return {"z": np.asarray(cloud.xyz[:, 2])}

    def forward(self, inputs):
        return inputs["z"] > self.threshold

    def finish(self, outputs, inputs, cloud):
        return np.where(outputs, NON_LZ, LZ).astype(np.uint8)

    def state_dict(self):
        return {"threshold": self.threshold}

    def load_state_dict(self, state):
        self.threshold = float(state["threshold"])


class ToyNet(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.smooth = torch.nn.Conv2d(1, 1, 3, padding=1, bias=False)
        self.head = torch.nn.Conv2d(1, 2, 1)

    def forward(self, x):
        return self.head(self.smooth(x))


class ToyConv(Method):
    """Raw-scan, torch network: max-z image -> identity 3x3 conv -> 1x1 head (z - threshold)."""

    input = "raw-scan"
    learned = True
    reference_params = 13
    calls = {"fit": 0}

    def __init__(self, **kw):
        super().__init__(**kw)
        self.net = ToyNet().eval()

    def fit(self, train, val, *, progress=True, workdir=None):
        type(self).calls["fit"] += 1
        torch.manual_seed(self.seed)
        z = np.concatenate([c.xyz[:, 2] for c in train])
        lab = np.concatenate([c.labels for c in train])
        thr = float((z[lab == LZ].mean() + z[lab == NON_LZ].mean()) / 2)
        with torch.no_grad():
            self.net.smooth.weight.zero_()
            self.net.smooth.weight[0, 0, 1, 1] = 1.0
            self.net.head.weight[:, 0, 0, 0] = torch.tensor([-1.0, 1.0])
            self.net.head.bias[:] = torch.tensor([thr, -thr])
        return {"epochs": 1, "best_val_miou": 1.0}

    def prepare(self, cloud):
        check_cloud(cloud)
        xy = np.asarray(cloud.xyz[:, :2], dtype=np.float64)
        lo, hi = xy.min(0), xy.max(0)
        ij = np.clip(((xy - lo) / np.maximum(hi - lo, 1e-9) * GRID).astype(np.int64), 0, GRID - 1)
        flat = ij[:, 0] * GRID + ij[:, 1]
        image = np.full(GRID * GRID, -10.0, np.float32)
        np.maximum.at(image, flat, cloud.xyz[:, 2].astype(np.float32))
        return {"image": image.reshape(1, 1, GRID, GRID), "flat": flat}

    def network_inputs(self, inputs):
        return (inputs["image"],)

    def forward(self, inputs):
        with torch.inference_mode():
            return self.net(torch.from_numpy(inputs["image"])).numpy()

    def finish(self, outputs, inputs, cloud):
        pixel = np.asarray(outputs)[0].argmax(0).reshape(-1)  # 0 -> LZ, 1 -> non-LZ
        return np.where(pixel[inputs["flat"]] == 0, LZ, NON_LZ).astype(np.uint8)

    def network(self):
        return self.net

    def state_dict(self):
        return {k: v.clone() for k, v in self.net.state_dict().items()}

    def load_state_dict(self, state):
        self.net.load_state_dict(state)


# ---- a tiny SemanticKITTI dataset -------------------------------------------------------------------
def make_cloud(rng: np.random.Generator, n: int = 400) -> PointCloud:
    """Flat ground (LZ) with a box and a pole on it (non-LZ); materials 1 grass, 2 roof."""
    xy = rng.uniform(-20, 20, (n, 2))
    z = rng.normal(0, 0.05, n)
    box = (np.abs(xy[:, 0] - 5) < 4) & (np.abs(xy[:, 1] + 3) < 4)
    pole = np.hypot(xy[:, 0] + 8, xy[:, 1] - 8) < 2
    z[box] += 4.0
    z[pole] += rng.uniform(2, 6, int(pole.sum()))
    obj = box | pole
    labels = np.where(obj, NON_LZ, LZ).astype(np.uint8)
    labels[:3] = 0  # a few unlabeled points, which never count
    return PointCloud(
        np.c_[xy, z].astype(np.float32),
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        labels=labels,
        materials=np.where(obj, 2, 1).astype(np.uint8),
    )


def make_tree(root: Path, frames: int = 4) -> Path:
    rng = np.random.default_rng(7)
    for seq in ("00", "01"):
        poses = []
        for i in range(frames):
            write_frame(root / "sequences" / seq, i, make_cloud(rng))
            pose = np.eye(4)
            pose[:3, 3] = (i * 5.0, 0.0, 40.0)
            poses.append(pose)
        write_poses(root / "sequences" / seq / "poses.txt", np.stack(poses))
    (root / "dataset.json").write_text(
        json.dumps(
            {
                "splits": {"train": ["00"], "val": ["01"]},
                "materials": {
                    "1": {"name": "grass", "landable": True},
                    "2": {"name": "roof", "landable": False},
                },
            }
        )
    )
    return root


class FakeSource:
    """Scans as they are: raw scans for raw-scan methods, each scan as a 'crop' for map-crop ones."""

    def __init__(self, progress: bool = False):  # PipelineSource's signature: the runner passes progress
        self.progress = progress

    def items(self, dataset, input_kind, split, scale, seed):
        out = []
        frames = list(dataset.frames("train" if split in PARTS else split))
        if split in PARTS:  # the two parts of the training split: alternate scans here
            frames = frames[parse_part(split)[0] == "holdout" :: 2] if len(frames) > 1 else frames
        for i, f in enumerate(frames):
            if input_kind == "map-crop":
                out.append(EvalItem(f.cloud, i, crop_ms=0.25, pose=f.pose))
            else:
                out.append(EvalItem(f.cloud, i, 0.0, f.pose, f.pose[:3, :3]))
        return out


def fake_sites(xyz, pred, gt):
    unsafe = int(((pred == LZ) & (gt == NON_LZ)).any())
    return {
        "m600": {"unsafe_site": unsafe, "site_found": 1, "site_offset_m": 0.5},
        "bell412": {"unsafe_site": 0, "site_found": None, "site_offset_m": None},
    }


@pytest.fixture
def toys(tmp_path, monkeypatch):
    """Register the toy methods and the tiny dataset; keep the real plugins out of the way."""
    monkeypatch.setattr(registry, "_loaded", True)
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path / "cache"))
    root = make_tree(tmp_path / "kitti")

    class ToyKitti(Dataset):
        kind = "real"

        def __init__(self, root=None, **kw):
            super().__init__(root=root or ROOT, **kw)

    ROOT = root
    added = {"toy-heuristic": ToyHeuristic, "toy-conv": ToyConv}
    for name, cls in added.items():
        registry.register_method(name)(cls)
        cls.calls["fit"] = 0
    registry.register_dataset("toy-kitti")(ToyKitti)
    ToyHeuristic.interrupt = False
    yield tmp_path
    for name in added:
        registry.unregister_method(name)
    registry.unregister_dataset("toy-kitti")
    ToyHeuristic.interrupt = False


def config(out: Path, **kw) -> RunConfig:
    base = dict(
        methods=["toy-conv", "toy-heuristic"],
        datasets=["toy-kitti"],
        backends=["torch"],
        scale="smoke",
        out=out,
        threads=1,
        progress=False,
    )
    base.update(kw)
    return RunConfig(**base)


def bench(cfg: RunConfig) -> Benchmark:
    return Benchmark(cfg, source=FakeSource(), site_fn=fake_sites, log=lambda msg: None)


RUN_FIELDS = {
    "method",
    "dataset",
    "backend",
    "data",
    "scale",
    "seed",
    "input",
    "config",
    "params",
    "reference_params",
    "fit",
    "metrics",
    "sites",
    "timing",
    "parity",
    "timing_csv",
    "predictions",
    "eval",
    "status",
}
# what the runner writes must be what lzbench.results (the reader's owner) declares, plus these
METRIC_FIELDS = {*results.METRIC_FIELDS, "mode", "per_material"}
TIMING_FIELDS = {*results.TIMING_FIELDS, "hardware"}
ENV_FIELDS = {
    "cpu",
    "cores",
    "threads",
    "gpu",
    "platform",
    "python",
    "lzbench",
    "torch",
    "onnxruntime",
    "git_commit",
}


# ---- tests ------------------------------------------------------------------------------------------
def test_results_json_has_every_field_and_the_files(toys):
    out = toys / "run"
    doc = bench(config(out, backends=["torch", "cpu-bf16"])).run()
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["runs"] == json.loads(json.dumps(doc["runs"]))
    assert on_disk["schema"] == results.SCHEMA and ENV_FIELDS <= set(on_disk["env"])
    assert on_disk["env"]["threads"] == 1
    cells = [(r["method"], r["backend"]) for r in on_disk["runs"]]
    # the heuristic runs once under numpy whatever backends were asked; the net under each
    assert cells == [("toy-conv", "torch"), ("toy-conv", "cpu-bf16"), ("toy-heuristic", "numpy")]
    for rec in on_disk["runs"]:
        assert RUN_FIELDS <= set(rec), RUN_FIELDS - set(rec)
        assert METRIC_FIELDS <= set(rec["metrics"]) and TIMING_FIELDS <= set(rec["timing"])
        assert rec["data"] == "real" and rec["scale"] == "smoke" and rec["status"] == "ok"
        m, t = rec["metrics"], rec["timing"]
        assert m["mode"] == "strict" and m["points"] == 4 * (400 - 3)  # unlabeled points never count
        assert set(m["per_material"]) == {"grass", "roof"}
        assert t["frames"] == 4 and t["warmup"] == 1
        assert t["inference_ms"] == pytest.approx(t["network_ms"] + t["reprojection_ms"])
        assert t["runtime_ms"] == pytest.approx(t["inference_ms"] + t["crop_ms"])
        assert t["rate_hz"] == pytest.approx(1000 / t["runtime_ms"])
        assert rec["sites"]["m600"]["crops"] == 4 and rec["sites"]["bell412"]["site_found_rate"] is None
        rows = read_timing_csv(out / rec["timing_csv"])
        assert len(rows) == 5 and [r.warmup for r in rows] == [True, False, False, False, False]
        preds = sorted((out / rec["predictions"] / "sequences" / "00" / "predictions").glob("*.label"))
        assert len(preds) == 4
        ev = out / rec["eval"] / "sequences" / "00"
        assert len(list((ev / "velodyne").glob("*.bin"))) == 4 and (ev / "poses.txt").exists()
        assert len(read_label(preds[0], 400)) == 400
    heur = on_disk["runs"][2]
    assert heur["input"] == "map-crop" and heur["timing"]["crop_ms"] == pytest.approx(0.25)
    assert heur["parity"] is None and heur["fit"]["thresholds"]["z_max"] > 0
    conv, bf16 = on_disk["runs"][0], on_disk["runs"][1]
    assert conv["input"] == "raw-scan" and conv["timing"]["crop_ms"] == 0.0 and conv["params"] == 13
    assert conv["metrics"]["miou"] > 0.5
    # cpu-bf16 checked against eager fp32 on the real evaluation frames, and the agreement recorded
    assert bf16["parity"]["passed"] and bf16["parity"]["label_agreement"] >= 0.999
    assert bf16["parity"]["points"] == 1600 and bf16["backend_info"]["precision"] == "bf16"
    assert bf16["fit"]["checkpoint"] == conv["fit"]["checkpoint"]  # trained once for every backend


def test_interrupted_run_resumes_without_recomputing(toys):
    out = toys / "run"
    ToyHeuristic.interrupt = True  # cells run in canonical order: toy-conv's two, then the heuristic
    with pytest.raises(KeyboardInterrupt):
        bench(config(out, backends=["torch", "cpu-bf16"])).run()
    ToyHeuristic.interrupt = False
    before = json.loads((out / "results.json").read_text())["runs"]
    assert [(r["method"], r["backend"]) for r in before] == [("toy-conv", "torch"), ("toy-conv", "cpu-bf16")]
    ToyConv.calls["fit"] = 0
    b = bench(config(out, backends=["torch", "cpu-bf16"], resume=True))
    doc = b.run()
    # only the unfinished cell ran: one fit (the heuristic's), one evaluation pass
    assert ToyConv.calls["fit"] == 0 and b.fitter.fits == 1 and b.evaluations == 1
    assert [r for r in doc["runs"] if r["method"] == "toy-conv"] == before  # untouched, timings included
    assert [r["method"] for r in doc["runs"]] == ["toy-conv", "toy-conv", "toy-heuristic"]


def test_resume_recomputes_cells_whose_method_settings_changed(toys, monkeypatch):
    out = toys / "run"
    bench(config(out, backends=["torch"])).run()
    before = {r["method"]: r for r in json.loads((out / "results.json").read_text())["runs"]}
    original = ToyHeuristic.config
    monkeypatch.setattr(ToyHeuristic, "config", lambda self: {**original(self), "z_margin": 0.5})
    logs: list[str] = []
    b = bench(config(out, backends=["torch"], resume=True))
    b.log = logs.append
    doc = b.run()
    # the heuristic's stored result came from other settings: recomputed and said so; the net is kept
    assert b.evaluations == 1 and any("toy-heuristic" in m and "z_margin" in m for m in logs)
    after = {r["method"]: r for r in doc["runs"]}
    assert after["toy-heuristic"]["config"]["z_margin"] == 0.5
    assert after["toy-conv"] == before["toy-conv"]
    b = bench(config(out, backends=["torch"], resume=True))
    b.run()
    assert b.evaluations == 0  # now up to date


def test_resume_recomputes_cells_whose_data_changed(toys, monkeypatch):
    from lzbench.dataset import Dataset

    out = toys / "run"
    bench(config(out, backends=["torch"])).run()
    original = Dataset.card
    monkeypatch.setattr(Dataset, "card", lambda self: {**original(self), "generator_version": "next"})
    logs: list[str] = []
    b = bench(config(out, backends=["torch"], resume=True))
    b.log = logs.append
    b.run()
    assert b.evaluations == 2 and sum("on other data" in m for m in logs) == 2


def test_refuses_to_overwrite_and_force_recomputes(toys):
    out = toys / "run"
    bench(config(out)).run()
    with pytest.raises(OutputExistsError):
        bench(config(out)).run()
    (toys / "other").mkdir()
    (toys / "other" / "notes.txt").write_text("mine")
    with pytest.raises(OutputExistsError):
        bench(config(toys / "other", resume=True)).run()
    with pytest.raises(OutputExistsError):  # resuming at another scale would mix results
        bench(config(out, scale="quick", resume=True)).run()
    b = bench(config(out, force=True))
    b.run()
    assert b.evaluations == 2 and b.fitter.fits == 0  # recomputed, from the cached checkpoints
    b = bench(config(out, resume=True))
    b.run()
    assert b.evaluations == 0


def test_checkpoint_cache_gives_identical_predictions(toys):
    bench(config(toys / "a")).run()
    b = bench(config(toys / "b"))
    doc = b.run()
    assert b.fitter.fits == 0 and all(r["fit"]["cached"] for r in doc["runs"])
    for rel in ("predictions/toy-conv/toy-kitti/torch", "predictions/toy-heuristic/toy-kitti/numpy"):
        for f in sorted((toys / "a" / rel).rglob("*.label")):
            assert f.read_bytes() == (toys / "b" / rel / f.relative_to(toys / "a" / rel)).read_bytes()
    b = bench(config(toys / "c", seed=1))
    b.run()
    assert b.fitter.fits == 2  # another seed is another checkpoint


def _comparable(doc: dict) -> list[dict]:
    """Records without what legitimately differs between two runs: clock readings and cache notes."""
    out = []
    for rec in doc["runs"]:
        rec = json.loads(json.dumps(rec))
        rec.pop("timing")
        for k in ("seconds", "cached", "checkpoint"):
            rec["fit"].pop(k, None)
        rec.get("backend_info", {}).pop("threads", None)
        out.append(rec)
    return out


def test_shards_merged_equal_the_unsharded_run(toys):
    full = bench(config(toys / "full", backends=["torch", "cpu-bf16"])).run()
    for i in range(2):
        bench(config(toys / f"s{i}", backends=["torch", "cpu-bf16"], shard=(i, 2))).run()
    shard_runs = [json.loads((toys / f"s{i}" / "results.json").read_text())["runs"] for i in range(2)]
    assert all(shard_runs) and sum(len(r) for r in shard_runs) == len(full["runs"])
    merged = merge_runs([toys / "s0", toys / "s1"], toys / "merged")
    assert _comparable(merged) == _comparable(full)
    for f in sorted((toys / "full").rglob("*")):
        if f.is_file() and f.suffix in (".label", ".bin") or f.name == "poses.txt":
            assert f.read_bytes() == (toys / "merged" / f.relative_to(toys / "full")).read_bytes(), f
    assert len(list((toys / "merged" / "timings").glob("*.csv"))) == 3
    with pytest.raises(OutputExistsError):
        merge_runs([toys / "s0", toys / "s1"], toys / "merged")
    with pytest.raises(Exception, match="in both"):
        merge_runs([toys / "s0", toys / "s0"], toys / "twice")


def test_shard_plan_is_a_partition():
    cells = plan_cells(["a", "b", "c"], ["x", "y"], ["torch", "onnxruntime"], lambda m: m != "c")
    assert Cell("c", "x", "numpy") in cells and len(cells) == 2 * 2 * 2 + 2
    shares = [shard_cells(cells, i, 3) for i in range(3)]
    assert sorted(c for s in shares for c in s) == sorted(cells)
    for s in shares:  # a (method, dataset) group never straddles two shards
        groups = {(c.method, c.dataset) for c in s}
        assert all(g not in {(c.method, c.dataset) for o in shares if o is not s for c in o} for g in groups)
    assert parse_shard("2/4") == (2, 4)
    for bad in ("4/4", "1", "-1/2", "a/b"):
        with pytest.raises(Exception, match="bad shard"):
            parse_shard(bad)


def test_unknown_names_list_the_known_ones(toys, capsys):
    with pytest.raises(UnknownNameError, match="known methods: .*toy-conv"):
        resolve_names("method", ["toy-*,nope"], registry.list_methods(), [])
    assert resolve_names("method", ["toy-*"], registry.list_methods(), []) == ["toy-conv", "toy-heuristic"]
    with pytest.raises(UnknownNameError, match="known backends: torch, cpu-bf16, onnxruntime"):
        bench(config(toys / "x", backends=["torch", "tpu"]))
    with pytest.raises(UnknownNameError, match="unknown metric mode"):
        bench(config(toys / "x", metric_mode="loose"))
    from lzbench.cli import main

    assert main(["run", "--methods", "nope", "--datasets", "toy-kitti", "--out", str(toys / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown method 'nope'" in err[0] and "toy-heuristic" in err[0]


def test_failing_parity_is_marked_loudly(toys):
    from lzbench.backends.torch_backend import TorchBackend

    class FlippedBackend(TorchBackend):  # swaps the two logits: every label flips
        name = "toy-flipped"

        def predict(self, inputs):
            return super().predict(inputs)[:, ::-1].copy()

    backends.register_backend("toy-flipped", lambda: FlippedBackend)
    logged = []
    try:
        doc = Benchmark(
            config(toys / "run", methods=["toy-conv"], backends=["toy-flipped"]),
            source=FakeSource(),
            site_fn=None,
            log=logged.append,
        ).run()
    finally:
        backends.unregister_backend("toy-flipped")
    rec = doc["runs"][0]
    assert rec["status"] == "parity-failed" and not rec["parity"]["passed"]
    assert rec["parity"]["label_agreement"] < 0.5 and rec["sites"] == {}
    assert any(line.startswith("PARITY FAILED") for line in logged)


def test_reference_metric_mode_and_summary_formulas(toys):
    doc = bench(config(toys / "run", methods=["toy-heuristic"], metric_mode="reference")).run()
    assert doc["runs"][0]["metrics"]["mode"] == "reference"
    frames = [
        FrameTiming(0, 100, 1.0, 5.0, 10.0, 2.0, warmup=True),
        FrameTiming(1, 1000, 1.0, 4.0, 8.0, 2.0),
        FrameTiming(2, 3000, 3.0, 6.0, 16.0, 4.0),
    ]
    t = summarise(frames)
    assert t["frames"] == 2 and t["warmup"] == 1
    assert t["inference_ms"] == pytest.approx(15.0) and t["runtime_ms"] == pytest.approx(17.0)
    assert t["end_to_end_ms"] == pytest.approx(22.0) and t["rate_hz"] == pytest.approx(1000 / 17)
    # eq. 6: mean over frames of points / inference time, not total points / total time
    assert t["throughput_pts_s"] == pytest.approx((1000 / 0.010 + 3000 / 0.020) / 2)
    assert t["p50_ms"] == pytest.approx(17.0)


def test_cli_run_export_and_time(toys, monkeypatch, capsys):
    import lzbench.runner as runner_mod
    import lzbench.runner.benchmark as benchmark_mod
    from lzbench.cli import main

    monkeypatch.setattr(runner_mod, "PipelineSource", FakeSource)  # `lzbench export --frames-from`
    monkeypatch.setattr(benchmark_mod, "PipelineSource", FakeSource)
    monkeypatch.setattr(benchmark_mod, "default_site_fn", lambda: fake_sites)
    out = toys / "cli"
    rc = main(
        [
            "run",
            "--methods",
            "toy-*",
            "--datasets",
            "toy-kitti",
            "--scale",
            "smoke",
            "--out",
            str(out),
            "--threads",
            "1",
            "--no-progress",
            "--device",
            "cpu",
        ]
    )
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    ckpt = next(r["fit"]["checkpoint"] for r in doc["runs"] if r["method"] == "toy-conv")
    model = toys / "toy.onnx"
    assert (
        main(
            [
                "export",
                "toy-conv",
                "--checkpoint",
                ckpt,
                "--out",
                str(model),
                "--frames-from",
                "toy-kitti",
                "--frames",
                "2",
            ]
        )
        == 0
    )
    assert model.exists() and model.with_suffix(".inputs.npz").exists()
    assert main(["export", "toy-conv", "--checkpoint", ckpt, "--out", str(model)]) == 2  # no silent overwrite
    assert main(["time", str(model), "--frames", "3", "--warmup", "1", "--threads", "1"]) == 0
    rec = json.loads(model.with_suffix(".timing.json").read_text())["runs"][0]
    assert rec["kind"] == "timing-only" and rec["method"] == "toy-conv" and "metrics" not in rec
    assert rec["timing"]["frames"] == 3 and rec["timing"]["measured_steps"] == ["network"]
    assert rec["timing"]["inputs"].startswith("real frames (2)") and "runtime_ms" not in rec["timing"]
    merged = merge_runs([out, model.with_suffix(".timing.json")], toys / "with-timing")
    assert [r.get("kind", "run") for r in merged["runs"]][-1] == "timing-only"


def test_method_without_a_fixed_network_is_skipped_not_failed(toys, monkeypatch):
    monkeypatch.setattr(ToyConv, "network", lambda self: None)  # as ConvPoint: no exportable graph
    out = toys / "run"
    doc = bench(config(out, methods=["toy-conv"], backends=["torch", "cpu-bf16"])).run()
    assert [r["backend"] for r in doc["runs"]] == ["torch"]
    assert doc["runs"][0]["backend_info"]["mode"] == "method.forward"
    assert [s["backend"] for s in doc["skipped"]] == ["cpu-bf16"] and "failures" not in doc
    b = bench(config(out, methods=["toy-conv"], backends=["torch", "cpu-bf16"], resume=True))
    b.run()
    assert b.evaluations == 0


# ---- selection never sees the evaluation split (issue 15) ------------------------------------------
class TracingSource(FakeSource):
    """FakeSource that fails on any read of the evaluation split while a fit is running, and tags
    the clouds it hands out so the test can see which split a fit received."""

    fitting = False
    seen_during_fit: list[str] = []

    def items(self, dataset, input_kind, split, scale, seed):
        if split == "val" and type(self).fitting:
            raise AssertionError("the evaluation split was read during fit")
        out = super().items(dataset, input_kind, split, scale, seed)
        for item in out:
            item.cloud.split_tag = split  # type: ignore[attr-defined]
        return out


def test_fit_never_receives_the_evaluation_split(toys, monkeypatch):
    from lzbench.runner import fit as fit_module

    real_run = fit_module.FitRunner.run

    def traced(self, built, train, val):
        TracingSource.fitting = True
        try:
            TracingSource.seen_during_fit += [getattr(c, "split_tag", "?") for c in [*train, *val]]
            return real_run(self, built, train, val)
        finally:
            TracingSource.fitting = False

    monkeypatch.setattr(fit_module.FitRunner, "run", traced)
    TracingSource.seen_during_fit = []
    doc = Benchmark(config(toys / "run"), source=TracingSource(), site_fn=fake_sites, log=lambda m: None).run()
    assert set(TracingSource.seen_during_fit) == {"fit", "holdout"}
    assert {r["selection"] for r in doc["runs"]} == {"holdout"}
    # the paper's practice is still there, as a named option: its fit selects on the evaluation
    # split (the tracer sees it), and every record says so
    TracingSource.seen_during_fit = []
    doc = Benchmark(
        config(toys / "run-val", selection="val"), source=TracingSource(), site_fn=fake_sites, log=lambda m: None
    ).run()
    assert set(TracingSource.seen_during_fit) == {"train", "val"}
    assert {r["selection"] for r in doc["runs"]} == {"val"}
    # the matched band is a holdout too: its fit reads the two matched parts and never val
    TracingSource.seen_during_fit = []
    doc = Benchmark(
        config(toys / "run-matched", selection="holdout-matched"),
        source=TracingSource(),
        site_fn=fake_sites,
        log=lambda m: None,
    ).run()
    assert set(TracingSource.seen_during_fit) == {"fit-matched", "holdout-matched"}
    assert {r["selection"] for r in doc["runs"]} == {"holdout-matched"}


def test_selection_keys_the_checkpoint(toys):
    from lzbench.registry import create_dataset
    from lzbench.runner.fit import build_method
    from lzbench.scales import get_scale

    ds = create_dataset("toy-kitti", scale="smoke", seed=0)
    a = build_method("toy-heuristic", ds, get_scale("smoke"), 0)
    b = build_method("toy-heuristic", ds, get_scale("smoke"), 0, selection="val")
    assert a.key != b.key and a.splits == ("fit", "holdout") and b.splits == ("train", "val")
    c = build_method("toy-heuristic", ds, get_scale("smoke"), 0, selection="holdout-matched")
    assert c.key not in (a.key, b.key) and c.splits == ("fit-matched", "holdout-matched")
    with pytest.raises(UnknownNameError):
        build_method("toy-heuristic", ds, get_scale("smoke"), 0, selection="test")


def test_records_carry_intervals_crop_confusions_and_the_operating_point(toys, tmp_path):
    doc = bench(config(toys / "run")).run()
    for rec in doc["runs"]:  # four crops: too few for an interval (lzbench.stats.MIN_CROPS), so none
        assert len(rec["crop_confusion"]) == 4 and rec["ci95"]["miou"] is None
    root = make_tree(tmp_path / "kitti-8", frames=8)

    class Toy8(Dataset):
        kind = "real"

        def __init__(self, root=None, **kw):
            super().__init__(root=root_8, **kw)

    root_8 = root
    registry.register_dataset("toy-8")(Toy8)
    try:
        doc = bench(config(toys / "run8", datasets=["toy-8"])).run()
    finally:
        registry.unregister_dataset("toy-8")
    for rec in doc["runs"]:
        conf = np.array(rec["crop_confusion"]).reshape(-1, 3, 3)
        assert conf.sum(axis=0).tolist() == rec["metrics"]["confusion"]
        assert len(conf) == 8  # the val split's eight scans
        lo, hi = rec["ci95"]["miou"]
        assert lo <= rec["metrics"]["miou"] <= hi
        assert rec["operating_point"]["chosen_on"] == "holdout"
        assert rec["train_dataset"] == "toy-8" and rec["share_scored"] is not None


# ---- train on A, evaluate on B (issue 14) ----------------------------------------------------------
def test_train_on_fits_once_per_training_dataset_and_evaluates_each_target(toys, tmp_path):
    root_b = make_tree(tmp_path / "kitti-b", frames=3)

    class ToyB(Dataset):
        kind = "real"

        def __init__(self, root=None, **kw):
            super().__init__(root=root_b, **kw)

    registry.register_dataset("toy-b")(ToyB)
    try:
        out = toys / "cross"
        doc = bench(
            config(out, methods=["toy-heuristic"], datasets=["toy-kitti", "toy-b"], train_on=["toy-kitti"])
        ).run()
    finally:
        registry.unregister_dataset("toy-b")
    recs = {(r["dataset"], r["train_dataset"]): r for r in doc["runs"]}
    assert set(recs) == {("toy-kitti", "toy-kitti"), ("toy-b", "toy-kitti")}
    assert ToyHeuristic.calls["fit"] == 1  # one fit, two evaluations
    cross = recs[("toy-b", "toy-kitti")]
    assert cross["fit"]["checkpoint_key"] == recs[("toy-kitti", "toy-kitti")]["fit"]["checkpoint_key"]
    assert "from.toy-kitti" in cross["predictions"] and (out / cross["predictions"]).is_dir()
    assert results.cell_key(cross)[-1] == "toy-kitti" and results.cell_key(recs[("toy-kitti", "toy-kitti")])[-1] == ""


def test_a_raw_scan_method_on_an_imported_map_is_a_skipped_cell(toys, tmp_path):
    root = make_tree(tmp_path / "tiles")
    card = json.loads((root / "dataset.json").read_text())
    (root / "dataset.json").write_text(json.dumps({**card, "kind": "real", "format": "las"}))

    class Tiles(Dataset):
        kind = "real"

        def __init__(self, root=None, **kw):
            super().__init__(root=root_, **kw)

    root_ = root
    registry.register_dataset("toy-tiles")(Tiles)
    try:
        doc = bench(
            config(toys / "tiles-run", methods=["toy-conv"], datasets=["toy-tiles"], train_on=["toy-kitti"])
        ).run()
    finally:
        registry.unregister_dataset("toy-tiles")
    assert not doc["runs"]
    assert len(doc["skipped"]) == 1 and "imported map" in doc["skipped"][0]["reason"]
