"""ort-int8's layer choice (issue 17 item 3): which convolutions stay fp32, and which ops are quantised.

A net with known channel counts: stem 5 -> 8 (first), narrow 8 -> 40, wide 40 -> 40 and 40 -> 40
with a residual Add, mix 48 -> 40 reading a Concat, and a 1x1 head (last). With the defaults only
the two wide convolutions (40 input channels >= 32) are int8; the residual Add, the Concat and the
convolution reading it stay fp32.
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


@pytest.fixture(scope="module")
def net_frames():
    torch.manual_seed(0)
    net = ChannelNet().eval()
    yy, xx = np.mgrid[0:24, 0:24] / 24.0
    frames = []
    for k in range(3):
        base = np.sin(5 * xx + k) * np.cos(3 * yy - k)
        frames.append((np.stack([base, xx, yy, 0.5 * base, xx * yy]).astype(np.float32)[None],))
    with torch.inference_mode():
        ref = [net(torch.from_numpy(f[0])).numpy() for f in frames]
    return net, frames, ref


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
    b = create_backend("ort-int8", threads=1, split_concat=False)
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
    b = create_backend("ort-int8", threads=1, min_channels=0, ops="all", concat_fp32=False, split_concat=False)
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
    b = create_backend("ort-int8", threads=1, min_channels=41, fp32_ends=False, concat_fp32=False, split_concat=False)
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
    b = create_backend("ort-int8", threads=1, keep_fp32="wide2|nothing-matches", split_concat=False)
    b.load(net, frames[0], calibration=frames)
    assert [k for k, q in _conv_weights_dequantised(_graph(b)).items() if q] == ["wide1"]


@pytest.mark.parametrize(
    ("kw", "option"),
    [({"calibrate": "median"}, "calibrate"), ({"ops": "adds"}, "ops"), ({"min_channels": -1}, "min_channels")],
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
    b = create_backend("ort-int8", threads=1)  # split_concat: mix -> part0 (a, 8 in), part1 (c, 40 in)
    b.load(net, frames[0], calibration=frames)
    graph = _graph(b)
    deq = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    parts = {
        n.name.rsplit("_", 1)[1]: n.input[1] in deq for n in graph.node if n.op_type == "Conv" and "_part" in n.name
    }
    assert parts == {"part0": False, "part1": True}


def test_split_concat_gives_each_part_its_own_int8_scale(net_frames):
    net, frames, ref = net_frames
    b = create_backend("ort-int8", threads=1, split_concat=True, concat_fp32=False, min_channels=0)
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
