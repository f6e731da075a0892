"""ort-int8's layer choice (issue 17 item 3): which convolutions stay fp32, and which ops are quantised.

A net with known channel counts: stem 5 -> 8 (first), narrow 8 -> 40, wide 40 -> 40 and 40 -> 40
with a residual Add, mix 48 -> 40 reading a Concat, and a 1x1 head (last). With the rules alone
(`flip_budget=None`) only the two wide convolutions (40 input channels >= 32) are int8; the
residual Add, the Concat and the convolution reading it stay fp32. A second net has a layer made
sensitive on purpose, for the sensitivity check.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

from lzbench.backends import create_backend  # noqa: E402
from lzbench.errors import OptionError  # noqa: E402


class ChannelNet(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.stem = torch.nn.Conv2d(5, 8, 3, padding=1)
        self.narrow = torch.nn.Conv2d(8, 40, 3, padding=1)
        self.wide1 = torch.nn.Conv2d(40, 40, 3, padding=1)
        self.wide2 = torch.nn.Conv2d(40, 40, 3, padding=1)
        self.mix = torch.nn.Conv2d(48, 40, 3, padding=1)
        self.head = torch.nn.Conv2d(40, 3, 1)

    def forward(self, x):
        a = torch.nn.functional.hardswish(self.stem(x))
        b = torch.nn.functional.hardswish(self.narrow(a))
        c = b + self.wide2(torch.nn.functional.hardswish(self.wide1(b)))  # residual Add
        return self.head(torch.nn.functional.hardswish(self.mix(torch.cat([a, c], 1))))


def with_frames(net, size: int, n: int, channels):
    """(net, frames, eager outputs): `n` smooth 5-channel size x size frames, `channels(k, xx, yy)`
    giving frame k's channels on the unit grid."""
    yy, xx = np.mgrid[0:size, 0:size] / float(size)
    frames = [(np.stack(channels(k, xx, yy)).astype(np.float32)[None],) for k in range(n)]
    with torch.inference_mode():
        ref = [net(torch.from_numpy(f[0])).numpy() for f in frames]
    return net, frames, ref


def _channel_net_frame(k, xx, yy):
    base = np.sin(5 * xx + k) * np.cos(3 * yy - k)
    return [base, xx, yy, 0.5 * base, xx * yy]


@pytest.fixture(scope="module")
def net_frames():
    torch.manual_seed(0)
    return with_frames(ChannelNet().eval(), 24, 3, _channel_net_frame)


def _graph(backend):
    import onnx

    return onnx.load(str(backend.model_file)).graph


def _requantised(graph, op_type: str) -> list[bool]:
    """Per node of `op_type`: is its output rounded again (read by a QuantizeLinear)?"""
    quantised = {n.input[0] for n in graph.node if n.op_type == "QuantizeLinear"}
    return [n.output[0] in quantised for n in graph.node if n.op_type == op_type]


def _conv_weights_dequantised(graph) -> dict[str, bool]:
    dq = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    return {n.name.split("/")[1]: n.input[1] in dq for n in graph.node if n.op_type == "Conv"}


def test_defaults_keep_the_ends_and_the_narrow_convolutions_fp32(net_frames):
    net, frames, ref = net_frames
    b = create_backend("ort-int8", threads=1, flip_budget=None, split_concat=False)
    b.load(net, frames[0], calibration=frames)
    graph = _graph(b)
    assert _conv_weights_dequantised(graph) == {
        "stem": False,  # first
        "narrow": False,  # 8 input channels < 32
        "wide1": True,
        "wide2": True,
        "mix": False,  # reads the Concat
        "head": False,  # last
    }
    assert len(b.describe()["kept_fp32"]) == 4 and "convolutions only" in b.describe()["quantisation"]
    # ops="conv": the residual Add's and the Concat's results stay fp32 (no QuantizeLinear reads them)
    assert _requantised(graph, "Add") == [False] and _requantised(graph, "Concat") == [False]
    out = [b.predict(f) for f in frames]
    scale = max(float(np.abs(r).max()) for r in ref)
    for o, r in zip(out, ref):
        assert np.abs(o - r).max() > 0  # really ran quantised
        np.testing.assert_allclose(o, r, atol=0.05 * scale)


def test_all_ops_quantises_the_add_and_every_convolution_but_the_ends(net_frames):
    net, frames, _ = net_frames
    b = create_backend(
        "ort-int8", threads=1, flip_budget=None, min_channels=0, ops="all", concat_fp32=False, split_concat=False
    )
    b.load(net, frames[0], calibration=frames)
    graph = _graph(b)
    assert _conv_weights_dequantised(graph) == {
        "stem": False,
        "narrow": True,
        "wide1": True,
        "wide2": True,
        "mix": True,
        "head": False,
    }
    assert _requantised(graph, "Add") == [True]  # the residual sum is rounded to uint8


def test_min_channels_counts_input_channels_only(net_frames):
    net, frames, _ = net_frames
    b = create_backend(
        "ort-int8", threads=1, flip_budget=None, min_channels=41, fp32_ends=False, concat_fp32=False, split_concat=False
    )
    b.load(net, frames[0], calibration=frames)
    # 40 input channels < 41: every convolution but mix (48 in) stays fp32
    assert _conv_weights_dequantised(_graph(b)) == {
        "stem": False,
        "narrow": False,
        "wide1": False,
        "wide2": False,
        "mix": True,
        "head": False,
    }


def test_keep_fp32_names_convolutions_by_part_of_their_name(net_frames):
    net, frames, _ = net_frames
    b = create_backend("ort-int8", threads=1, flip_budget=None, keep_fp32="wide2|nothing-matches", split_concat=False)
    b.load(net, frames[0], calibration=frames)
    assert [k for k, q in _conv_weights_dequantised(_graph(b)).items() if q] == ["wide1"]


@pytest.mark.parametrize(
    ("kw", "option"),
    [
        ({"calibrate": "median"}, "calibrate"),
        ({"ops": "adds"}, "ops"),
        ({"min_channels": -1}, "min_channels"),
        ({"flip_budget": 1.5}, "flip_budget"),
        ({"flip_budget": "lots"}, "flip_budget"),
        ({"probe_frames": 0}, "probe_frames"),
    ],
)
def test_bad_settings_are_option_errors(kw, option):
    with pytest.raises(OptionError, match=f"ort-int8: option '{option}'"):
        create_backend("ort-int8", **kw)


def test_split_concat_rewrite_is_the_same_function(net_frames, tmp_path):
    import onnx
    import onnxruntime as ort
    from onnxruntime import quantization as q

    from lzbench.backends.ort_backend import export_onnx, split_concat_convolutions

    net, frames, ref = net_frames
    export_onnx(net, frames[0], tmp_path / "fp32.onnx")
    q.quant_pre_process(str(tmp_path / "fp32.onnx"), str(tmp_path / "prep.onnx"), skip_symbolic_shape=True)
    done = split_concat_convolutions(tmp_path / "prep.onnx", tmp_path / "split.onnx")
    assert len(done) == 1 and "mix" in done[0]
    nodes = onnx.load(str(tmp_path / "split.onnx")).graph.node
    assert "Concat" not in {n.op_type for n in nodes}  # its only reader was split
    parts = [n for n in nodes if n.op_type == "Conv" and "mix" in n.name]
    assert len(parts) == 2 and sum(n.op_type == "Add" and "mix" in n.name for n in nodes) == 1
    s = ort.InferenceSession(str(tmp_path / "split.onnx"), providers=["CPUExecutionProvider"])
    for f, r in zip(frames, ref):
        np.testing.assert_allclose(s.run(None, {"input": f[0]})[0], r, rtol=1e-4, atol=1e-4)


def test_default_split_keeps_a_narrow_part_fp32_and_quantises_a_wide_one(net_frames):
    net, frames, _ = net_frames
    b = create_backend(
        "ort-int8", threads=1, flip_budget=None
    )  # split_concat: mix -> part0 (a, 8 in), part1 (c, 40 in)
    b.load(net, frames[0], calibration=frames)
    graph = _graph(b)
    deq = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    parts = {
        n.name.rsplit("_", 1)[1]: n.input[1] in deq for n in graph.node if n.op_type == "Conv" and "_part" in n.name
    }
    assert parts == {"part0": False, "part1": True}


def test_split_concat_gives_each_part_its_own_int8_scale(net_frames):
    net, frames, ref = net_frames
    b = create_backend("ort-int8", threads=1, flip_budget=None, split_concat=True, concat_fp32=False, min_channels=0)
    b.load(net, frames[0], calibration=frames)
    assert "split per input" in b.describe()["quantisation"]
    graph = _graph(b)
    deq = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    parts = [n for n in graph.node if n.op_type == "Conv" and n.name.endswith(("_part0", "_part1"))]
    assert len(parts) == 2 and all(n.input[1] in deq for n in parts)  # both halves int8
    out = [b.predict(f) for f in frames]
    scale = max(float(np.abs(r).max()) for r in ref)
    for o, r in zip(out, ref):
        np.testing.assert_allclose(o, r, atol=0.05 * scale)


def test_split_is_undone_when_every_part_stays_fp32(net_frames):
    net, frames, _ = net_frames
    # both parts of mix kept fp32 (by name): splitting would only cost, so the graph stays unsplit
    b = create_backend("ort-int8", threads=1, flip_budget=None, keep_fp32="mix")
    b.load(net, frames[0], calibration=frames)
    graph = _graph(b)
    assert "Concat" in {n.op_type for n in graph.node}
    assert not [n.name for n in graph.node if "_part" in n.name]
    assert "split per input" not in b.describe()["quantisation"]
    # the unsplit mix stays fp32 as its parts did (one scale for its joined inputs is what the split avoids)
    assert [k for k, q in _conv_weights_dequantised(graph).items() if q] == ["wide1", "wide2"]
    assert b.describe()["int8_convolutions"] == 2 and not b.describe()["fp32_fallback"]


def test_nothing_in_int8_runs_the_exported_fp32_graph(net_frames):
    net, frames, ref = net_frames
    b = create_backend("ort-int8", threads=1, min_channels=1000)
    b.load(net, frames[0], calibration=frames)
    d = b.describe()
    assert d["int8_convolutions"] == 0 and d["fp32_fallback"] and "the fp32 graph runs" in d["quantisation"]
    ops = {n.op_type for n in _graph(b).node}
    assert "HardSwish" in ops and "QuantizeLinear" not in ops  # the export, not the quantiser's copy
    for f, r in zip(frames, ref):
        np.testing.assert_allclose(b.predict(f), r, rtol=1e-4, atol=1e-4)


# ---- the sensitivity check -------------------------------------------------------------------------


def test_flip_fraction_counts_changed_classes():
    from lzbench.backends.ort_backend import flip_fraction

    a = np.zeros((1, 3, 2, 2), np.float32)
    a[0, 1] = 1.0  # class 1 everywhere
    b = a.copy()
    b[0, 2, 0, 0] = 2.0  # one of four positions now class 2
    assert flip_fraction(a, b) == 0.25 and flip_fraction(a, a) == 0.0
    assert flip_fraction(np.array([[-1.0], [1.0]]), np.array([[1.0], [1.0]])) == 0.5  # one channel: the sign
    with pytest.raises(ValueError, match="different shapes"):
        flip_fraction(a, a[:, :2])


def test_select_int8_keeps_the_least_sensitive_layers_within_the_budget():
    from lzbench.backends.ort_backend import select_int8

    cost = {"a": 0.004, "b": 0.0001, "c": 0.0002, "d": 0.003, "e": 0.00005}
    calls: list[frozenset[str]] = []

    def flips_of(layers):  # additive, as flips roughly are
        calls.append(frozenset(layers))
        return sum(cost[x] for x in layers)

    chosen, single = select_int8(list(cost), flips_of, 0.0004)
    assert chosen == ["b", "c", "e"]  # 0.00035; adding d (0.003) would pass the budget
    assert single == cost and sum(cost[x] for x in chosen) <= 0.0004
    everything, none_ranked = select_int8(list(cost), flips_of, 0.1)
    assert everything == list(cost) and none_ranked == {}  # all fit: one evaluation, no ranking
    assert select_int8(["a", "d"], flips_of, 0.001)[0] == []  # each alone is over the budget
    assert select_int8([], flips_of, 0.0) == ([], {})


class SensitiveNet(torch.nn.Module):
    """stem (first, fp32) writes one channel 1000x larger than the rest; `fragile` ignores that
    channel (zero weights) but shares its one uint8 input scale with the small ones, whose signal it
    carries, so int8 rounds its input to noise; `robust` reads normal ranges; head (last, fp32)."""

    def __init__(self) -> None:
        super().__init__()
        self.stem = torch.nn.Conv2d(5, 40, 1)
        self.fragile = torch.nn.Conv2d(40, 40, 3, padding=1)
        self.robust = torch.nn.Conv2d(40, 40, 3, padding=1)
        self.head = torch.nn.Conv2d(40, 3, 1)
        with torch.no_grad():
            self.stem.weight[0] *= 1000.0
            self.stem.bias[0] += 1000.0
            self.fragile.weight[:, 0] = 0.0

    def forward(self, x):
        a = self.stem(x)
        return self.head(torch.relu(self.robust(torch.relu(self.fragile(a)))))


def _sensitive_net_frame(k, xx, yy):
    base = np.sin(7 * xx + k) * np.cos(5 * yy - 2 * k)
    return [base, xx, yy, -base, np.cos(9 * xx * yy + k)]


@pytest.fixture(scope="module")
def sensitive_frames():
    torch.manual_seed(1)
    return with_frames(SensitiveNet().eval(), 32, 4, _sensitive_net_frame)


def _flips(backend, frames, ref) -> float:
    from lzbench.backends.ort_backend import flip_fraction

    return float(np.mean([flip_fraction(backend.predict(f), r) for f, r in zip(frames, ref)]))


def test_without_the_check_the_sensitive_layer_is_int8_and_flips_labels(sensitive_frames):
    net, frames, ref = sensitive_frames
    b = create_backend("ort-int8", threads=1, flip_budget=None)
    b.load(net, frames[0], calibration=frames)
    assert [k for k, q in _conv_weights_dequantised(_graph(b)).items() if q] == ["fragile", "robust"]
    assert _flips(b, frames, ref) > 0.5  # the planted sensitivity is real
    assert "sensitivity" not in b.describe()


def test_sensitivity_check_keeps_the_layer_made_sensitive_on_purpose(sensitive_frames):
    net, frames, ref = sensitive_frames
    budget = 0.05  # random weights: near-tied logits, so int8 flips about 1 % even in `robust`
    b = create_backend("ort-int8", threads=1, flip_budget=budget, probe_frames=2)
    b.load(net, frames[0], calibration=frames)
    assert [k for k, q in _conv_weights_dequantised(_graph(b)).items() if q] == ["robust"]
    d = b.describe()
    sens = d["sensitivity"]
    assert [k.split("/")[1] for k in sens["kept_fp32"]] == ["fragile"]
    assert sens["flips_all_candidates"] > budget >= sens["flips"]
    assert d["int8_convolutions"] == 1 and d["convolutions"] == 4
    assert "sensitivity check: 1 more in fp32" in d["quantisation"]
    single = {k.split("/")[1]: v for k, v in b.sensitivity["single_layer_flips"].items()}
    assert single["fragile"] > 0.5 and single["robust"] < budget
    assert _flips(b, frames, ref) <= budget  # the calibration frames were the check's frames


def test_a_zero_budget_keeps_every_layer_that_flips_anything(sensitive_frames):
    net, frames, ref = sensitive_frames
    b = create_backend("ort-int8", threads=1, flip_budget=0.0)
    b.load(net, frames[0], calibration=frames)
    sens = b.describe()["sensitivity"]
    assert sens["flips"] == 0.0 and _flips(b, frames, ref) == 0.0
    assert b.describe()["int8_convolutions"] == sens["candidates"] - len(sens["kept_fp32"])
