"""`lzbench profile`: one cell's stages timed frame by frame, and the network's torch operators.

A toy conv method on toy clouds (fast) checks the mechanics: every stage is timed on the frames
asked for, the totals are the sums of their stages, and the operator table holds the toy net's
convolutions. The real smoke data of holyrood-paradise-sim with scherer (slow: it generates the
data) checks the CLI end to end.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lzbench import registry  # noqa: E402
from lzbench.commands.profile import STAGES, format_report, profile_cell  # noqa: E402
from lzbench.dataset import Dataset  # noqa: E402
from lzbench.method import Method, check_cloud  # noqa: E402
from lzbench.runner import EvalItem  # noqa: E402
from lzbench.types import LZ, NON_LZ, PointCloud  # noqa: E402

GRID = 16


class _ToyNet(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(1, 4, 3, padding=1)
        self.head = torch.nn.Conv2d(4, 2, 1)

    def forward(self, x):
        return self.head(torch.relu(self.conv(x)))


class ProfileToyConv(Method):
    """Map-crop, torch network on a GRID x GRID max-z image; labels by pixel."""

    input = "map-crop"
    learned = True

    def __init__(self, **kw):
        super().__init__(**kw)
        torch.manual_seed(0)
        self.net = _ToyNet().eval()

    def fit(self, train, val, *, progress=True, workdir=None):
        return {"epochs": 0, "best_val_miou": 1.0}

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
        pixel = np.asarray(outputs)[0].argmax(0).reshape(-1)
        return np.where(pixel[inputs["flat"]] == 0, LZ, NON_LZ).astype(np.uint8)

    def network(self):
        return self.net

    def state_dict(self):
        return {k: v.clone() for k, v in self.net.state_dict().items()}

    def load_state_dict(self, state):
        self.net.load_state_dict(state)


def _cloud(rng: np.random.Generator, n: int) -> PointCloud:
    xyz = np.c_[rng.uniform(-20, 20, (n, 2)), rng.normal(0, 0.5, n)].astype(np.float32)
    labels = np.where(xyz[:, 2] > 0.3, NON_LZ, LZ).astype(np.uint8)
    return PointCloud(xyz, intensity=rng.uniform(0, 1, n).astype(np.float32), labels=labels)


class ToySource:
    """Three 'crops' of 500, 700 and 900 points each split, with a known crop time."""

    def items(self, dataset, input_kind, split, scale, seed):
        rng = np.random.default_rng(1 if split == "train" else 2)
        return [EvalItem(_cloud(rng, n), i, crop_ms=0.5 + i) for i, n in enumerate((500, 700, 900))]


@pytest.fixture
def toy(tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "_loaded", True)
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "toy"
    (root / "sequences").mkdir(parents=True)

    class ToyData(Dataset):
        kind = "real"

        def __init__(self, root=None, **kw):
            super().__init__(root=root or ROOT, **kw)

    ROOT = root
    registry.register_method("profile-toy-conv")(ProfileToyConv)
    registry.register_dataset("profile-toy-data")(ToyData)
    yield tmp_path
    registry.unregister_method("profile-toy-conv")
    registry.unregister_dataset("profile-toy-data")


def test_profile_times_every_stage_and_lists_the_convolutions(toy):
    calls = []

    def sites(xyz, pred, gt):
        calls.append(len(xyz))
        return {}

    rep = profile_cell(
        "profile-toy-conv",
        "profile-toy-data",
        scale_name="smoke",
        backend="torch",
        frames=5,
        warmup=1,
        threads=1,
        top=5,
        profile_frames=2,
        progress=False,
        source=ToySource(),
        site_fn=sites,
    )
    assert rep["frames"] == 5 and rep["warmup"] == 1 and rep["backend"] == "torch"
    # frames repeat the three crops: warm-up on crop 0, then crops 1 2 0 1 2
    assert calls == [500, 700, 900, 500, 700, 900]
    per = rep["per_frame_ms"]
    assert per["crop"] == [1.5, 2.5, 0.5, 1.5, 2.5]  # the pipeline's own crop times, as recorded
    assert all(len(per[s]) == 5 and min(per[s]) >= 0 for s in STAGES)
    assert min(per["network"]) > 0 and min(per["projection"]) > 0
    e2e = [sum(per[s][i] for s in ("crop", "projection", "network", "back-projection")) for i in range(5)]
    assert rep["stages"]["end-to-end (no sites)"]["min_ms"] == pytest.approx(min(e2e))
    assert rep["stages"]["crop"]["median_ms"] == pytest.approx(1.5)
    assert rep["stages"]["crop"]["mpts_per_s"] == pytest.approx(
        700 / 1.5 / 1e3  # median of points / ms over crops 1 2 0 1 2
    )
    ops = [op["operator"] for op in rep["operators"]]
    assert "aten::mkldnn_convolution" in ops or "aten::thnn_conv2d" in ops or any("conv" in o for o in ops)
    assert all(op["calls_per_frame"] > 0 for op in rep["operators"]) and len(ops) <= 5
    text = format_report(rep)
    for stage in (*STAGES, "pipeline (crop+proj+back)", "end-to-end (no sites)"):
        assert stage in text
    assert "torch operators" in text


def test_profile_of_an_onnxruntime_cell_says_no_torch_operators(toy):
    pytest.importorskip("onnxruntime")
    rep = profile_cell(
        "profile-toy-conv",
        "profile-toy-data",
        scale_name="smoke",
        backend="onnxruntime",
        frames=2,
        warmup=0,
        threads=1,
        profile_frames=1,
        progress=False,
        source=ToySource(),
        site_fn=None,
    )
    assert rep["backend_info"]["backend"] == "onnxruntime" and rep["frames"] == 2
    assert rep["per_frame_ms"]["sites"] == [0.0, 0.0]
    assert all("Conv" not in op["operator"] for op in rep["operators"])


def test_unknown_backend_is_refused_with_the_known_ones(toy):
    from lzbench.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="cpu-bf16"):
        profile_cell("profile-toy-conv", "profile-toy-data", "smoke", "no-such", progress=False, source=ToySource())


@pytest.mark.slow
def test_cli_profile_scherer_on_smoke_data(tmp_path, monkeypatch, capsys):
    from lzbench.cli import main

    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path / "cache"))
    out = Path(tmp_path / "prof.json")
    argv = ["profile", "scherer", "--dataset", "holyrood-paradise-sim", "--scale", "smoke", "--threads", "1"]
    rc = main([*argv, "--frames", "3", "--no-progress", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "scherer / holyrood-paradise-sim (smoke) / numpy: 3 frames" in text
    assert "has no network" in text
    rep = json.loads(out.read_text())
    assert rep["backend"] == "numpy" and rep["frames"] == 3 and rep["operators"] == []
    assert all(len(rep["per_frame_ms"][s]) == 3 for s in STAGES)
    assert min(rep["per_frame_ms"]["crop"]) > 0 and min(rep["per_frame_ms"]["sites"]) > 0
