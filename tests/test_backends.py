"""Backends against eager fp32 on a small CENet-like net (conv, batch norm, Hardswish, bilinear up)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from lzbench.backends import (
    REFERENCE_BACKEND,
    backend_rank,
    backends_help,
    create_backend,
    get_backend_class,
    list_backends,
    register_backend,
    unregister_backend,
)
from lzbench.backends.base import Backend, BackendUnavailableError
from lzbench.backends.ort_backend import export_onnx, load_frames, save_frames
from lzbench.errors import DataError, UnknownNameError

torch.set_num_threads(1)


class SmallSegNet(torch.nn.Module):
    """Range-image-network shape: stem, strided block, bilinear upsample (align_corners=True), head."""

    def __init__(self, c_in: int = 5, width: int = 8, classes: int = 3):
        super().__init__()
        self.stem = torch.nn.Sequential(
            torch.nn.Conv2d(c_in, width, 3, padding=1), torch.nn.BatchNorm2d(width), torch.nn.Hardswish()
        )
        self.down = torch.nn.Sequential(
            torch.nn.Conv2d(width, 2 * width, 3, stride=2, padding=1),
            torch.nn.BatchNorm2d(2 * width),
            torch.nn.LeakyReLU(0.1),
        )
        self.head = torch.nn.Conv2d(3 * width, classes, 1)

    def forward(self, x):
        a = self.stem(x)
        b = torch.nn.functional.interpolate(self.down(a), size=a.shape[2:], mode="bilinear", align_corners=True)
        return self.head(torch.cat([a, b], 1))


@pytest.fixture(scope="module")
def net_and_frames():
    torch.manual_seed(0)
    net = SmallSegNet()
    with torch.no_grad():  # non-trivial batch-norm statistics, as a trained net has
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    net.eval()
    rng = np.random.default_rng(0)
    # "frames": smooth height fields with structure, not white noise
    yy, xx = np.mgrid[0:32, 0:32] / 32.0
    frames = []
    for k in range(3):
        base = np.sin(6 * xx + k) * np.cos(4 * yy - k)
        img = np.stack([base, xx, yy, base * 0.5, rng.uniform(0, 1, (32, 32))]).astype(np.float32)
        frames.append((img[None],))
    with torch.inference_mode():
        ref = [net(torch.from_numpy(f[0])).numpy() for f in frames]
    return net, frames, ref


def _agreement(out: list[np.ndarray], ref: list[np.ndarray]) -> float:
    return float(np.mean([np.mean(o.argmax(1) == r.argmax(1)) for o, r in zip(out, ref)]))


BUILTIN_ORDER = ["torch", "cpu-bf16", "onnxruntime", "ort-int8", "tensorrt"]


def test_backends_are_listed_in_run_order():
    assert list_backends()[: len(BUILTIN_ORDER)] == BUILTIN_ORDER
    assert list_backends()[0] == REFERENCE_BACKEND  # the reference runs first: the others compare to it
    assert backends_help().startswith(", ".join(BUILTIN_ORDER))


def test_backend_rank_puts_unknown_names_last_by_name():
    ranks = [backend_rank(n) for n in BUILTIN_ORDER]
    assert ranks == sorted(ranks) and [r[0] for r in ranks] == list(range(len(BUILTIN_ORDER)))
    names = ["zz-unknown", "tensorrt", "aa-unknown", "torch", "onnxruntime"]
    assert sorted(names, key=backend_rank) == ["torch", "onnxruntime", "tensorrt", "aa-unknown", "zz-unknown"]
    assert backend_rank("aa-unknown")[0] == backend_rank("zz-unknown")[0] == len(list_backends())


class ToyBackend(Backend):
    """Identity network: returns its first input (a toy for the table's tests)."""

    name = "toy-identity"
    calibration_frames = 2

    def load(self, network, example, calibration=()):
        self.seen_calibration = list(calibration)

    def predict(self, inputs):
        return np.asarray(inputs[0], dtype=np.float32)


@pytest.mark.parametrize(
    "target", [lambda: ToyBackend, ToyBackend, f"{__name__}:ToyBackend"], ids=["factory", "class", "module-path"]
)
def test_register_and_unregister_a_toy_backend(target):
    register_backend("toy-identity", target)
    try:
        register_backend("toy-identity", target)  # the same target again (a plugin imported twice): fine
        assert list_backends()[-1] == "toy-identity"  # after the built-ins in run order
        assert backend_rank("toy-identity")[0] == len(list_backends()) - 1
        assert get_backend_class("toy-identity") is ToyBackend
        b = create_backend("toy-identity", threads=1)
        assert isinstance(b, ToyBackend) and b.threads == 1
        frame = (np.ones((1, 2), np.float32),)
        b.load(None, frame, [frame, frame])
        assert len(b.seen_calibration) == 2 and b.predict(frame).shape == (1, 2)
        with pytest.raises(ValueError, match="registered twice"):
            register_backend("toy-identity", "somewhere.else:Backend")
    finally:
        unregister_backend("toy-identity")
    assert "toy-identity" not in list_backends()
    unregister_backend("toy-identity")  # removing what is not there is a no-op (test teardown)


def test_registering_a_builtin_name_again_is_refused():
    with pytest.raises(ValueError, match="registered twice"):
        register_backend("torch", lambda: ToyBackend)
    assert get_backend_class("torch").__name__ == "TorchBackend"
    with pytest.raises(ValueError, match="module:Class"):
        register_backend("toy-bad", "no_colon_here")
    assert "toy-bad" not in list_backends()


def test_unknown_backend_names_the_known_ones():
    with pytest.raises(UnknownNameError, match="unknown backend 'nope'.*torch, cpu-bf16") as info:
        get_backend_class("nope")
    assert info.value.known[: len(BUILTIN_ORDER)] == BUILTIN_ORDER
    with pytest.raises(UnknownNameError):
        create_backend("nope")


def test_unavailable_reason_is_callable_on_every_class():
    for name in BUILTIN_ORDER:
        cls = get_backend_class(name)
        assert cls.name == name
        reason = cls.unavailable_reason()
        assert reason is None or (isinstance(reason, str) and reason)
    assert get_backend_class("torch").unavailable_reason() is None
    assert get_backend_class("ort-int8").calibration_frames == 16
    assert get_backend_class("cpu-bf16").calibration_frames == 8  # the frames of its sensitivity check
    assert all(get_backend_class(n).calibration_frames == 0 for n in BUILTIN_ORDER if n not in ("ort-int8", "cpu-bf16"))


def test_backends_command_lists_availability_in_run_order(capsys):
    import json

    from lzbench.cli import main

    assert main(["backends", "--json"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in records][: len(BUILTIN_ORDER)] == BUILTIN_ORDER
    by_name = {r["name"]: r for r in records}
    assert by_name["torch"]["available"] and by_name["torch"]["reason"] is None
    assert by_name["torch"]["description"].startswith("Eager fp32")
    for r in records:  # available, or unavailable with the reason the runner would give
        assert r["available"] == (r["reason"] is None)
    assert main(["backends", "o*"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["name", "description", "available"]
    assert [line.split()[0] for line in table[1:]] == ["onnxruntime", "ort-int8"]


def test_importing_the_backend_table_imports_no_runtime():
    # a fresh interpreter: this one has torch loaded already
    code = (
        "import sys\n"
        "import lzbench.backends as b\n"
        "names = b.list_backends(); b.backend_rank('torch'); b.backends_help()\n"
        "heavy = [m for m in ('torch', 'onnxruntime', 'onnx', 'tensorrt', 'torch_tensorrt') if m in sys.modules]\n"
        "loaded = sorted(m for m in sys.modules if m.startswith('lzbench.backends.'))\n"
        "print(heavy, loaded)\n"
        "assert not heavy and not loaded, (heavy, loaded)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_frames_file_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    frames = [(rng.standard_normal((1, 5, 4, 4)).astype(np.float32), np.arange(3)) for _ in range(3)]
    path = tmp_path / "m.inputs.npz"
    save_frames(path, frames)
    back = load_frames(path)
    assert len(back) == 3
    for got, want in zip(back, frames):
        assert len(got) == 2
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)
    np.savez(tmp_path / "bad.npz", weights=np.zeros(2))
    with pytest.raises(DataError, match="unexpected array 'weights'"):
        load_frames(tmp_path / "bad.npz")


def test_torch_backend_is_eager_fp32(net_and_frames):
    net, frames, ref = net_and_frames
    b = create_backend("torch", threads=1)
    b.load(net, frames[0])
    for f, r in zip(frames, ref):
        np.testing.assert_array_equal(b.predict(f), r)
    assert b.describe()["precision"] == "fp32" and b.describe()["torch_threads"] == 1


@pytest.mark.slow
def test_onnxruntime_parity(net_and_frames, tmp_path):
    net, frames, ref = net_and_frames
    b = create_backend("onnxruntime", threads=1, model_path=tmp_path / "m.onnx")
    b.load(net, frames[0])
    out = [b.predict(f) for f in frames]
    for o, r in zip(out, ref):
        np.testing.assert_allclose(o, r, atol=1e-4, rtol=1e-4)
    assert _agreement(out, ref) == 1.0
    d = b.describe()
    assert d["intra_op_threads"] == 1 and d["providers"] == ["CPUExecutionProvider"]
    assert d["input_shapes"] == [[1, 5, 32, 32]] and d["exporter"] in ("dynamo", "torchscript")


def test_cpu_bf16_parity_and_fp32_module_untouched(net_and_frames):
    net, frames, ref = net_and_frames
    b = create_backend("cpu-bf16", threads=1)
    b.load(net, frames[0])
    out = [b.predict(f) for f in frames]
    scale = max(np.abs(r).max() for r in ref)
    for o, r in zip(out, ref):
        assert o.dtype == np.float32 and o.shape == r.shape
        np.testing.assert_allclose(o, r, atol=0.05 * scale)
        assert np.abs(o - r).max() > 0  # really ran in reduced precision
    assert _agreement(out, ref) >= 0.98
    # the backend works on a copy: the module the runner hands to the next backend is still fp32
    assert next(net.parameters()).dtype == torch.float32 and next(net.parameters()).is_contiguous()
    with torch.inference_mode():
        np.testing.assert_array_equal(net(torch.from_numpy(frames[0][0])).numpy(), ref[0])


def test_ort_int8_static_calibration(net_and_frames):
    net, frames, ref = net_and_frames
    # the rules alone (this net's convolutions are all narrow): its random, near-tied logits would make
    # the sensitivity check keep every convolution fp32
    b = create_backend("ort-int8", threads=1, min_channels=0, flip_budget=None)
    assert b.calibration_frames > 0
    b.load(net, frames[0], calibration=frames)
    out = [b.predict(f) for f in frames]
    assert _agreement(out, ref) >= 0.9
    assert b.describe()["quantisation"].startswith("static QDQ") and b.describe()["precision"] == "int8"
    import onnx

    graph = onnx.load(str(b.model_file)).graph
    assert {"QuantizeLinear", "DequantizeLinear"} <= {n.op_type for n in graph.node}
    # the first and last convolutions stay fp32: their weights are plain initialisers, not dequantised
    kept = b.describe()["kept_fp32"]
    assert len(kept) == 2 and "2 convolutions in fp32" in b.describe()["quantisation"]
    dequantised = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    initialisers = {t.name for t in graph.initializer}
    convs = {n.name: n for n in graph.node if n.op_type == "Conv"}
    for name in kept:
        assert convs[name].input[1] in initialisers and convs[name].input[1] not in dequantised
    quantised = [n for n in convs.values() if n.name not in kept]
    assert quantised and all(n.input[1] in dequantised for n in quantised)


def test_tensorrt_is_unavailable_here_with_a_clear_error(net_and_frames):
    from lzbench.backends.trt_backend import TensorRTBackend

    if TensorRTBackend.unavailable_reason() is None:
        pytest.skip("TensorRT is installed here")
    with pytest.raises(BackendUnavailableError, match="tensorrt.*unavailable here.*torch_tensorrt"):
        create_backend("tensorrt").load(net_and_frames[0], net_and_frames[1][0])


@pytest.mark.slow
def test_export_is_checked_and_failures_leave_no_file(net_and_frames, tmp_path):
    import onnx

    net, frames, _ = net_and_frames
    path = tmp_path / "net.onnx"
    info = export_onnx(net, frames[0], path)
    model = onnx.load(str(path))
    dims = [d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]
    assert dims == [1, 5, 32, 32] and info["checker"] == "full_check ok"  # a fixed input shape

    class Unexportable(torch.nn.Module):  # refuses both exporters, as an unsupported operator would
        def forward(self, x):
            if torch.jit.is_tracing() or torch.compiler.is_compiling() or torch.compiler.is_exporting():
                raise RuntimeError("unsupported operator")
            return x

    bad = tmp_path / "bad.onnx"
    with pytest.raises(Exception, match="ONNX export failed"):
        export_onnx(Unexportable(), frames[0], bad)
    assert not bad.exists() and not list(tmp_path.glob(".bad.onnx*"))


def test_batchnorm_folding_is_exact_in_fp32(net_and_frames):
    import copy

    from lzbench.backends.torch_backend import fold_batchnorm
    from lzbench.nn.blocks import BasicBlock, BasicConv2d

    net, frames, ref = net_and_frames
    folded = copy.deepcopy(net)
    assert fold_batchnorm(folded) == ["stem.0+1", "down.0+1"]  # Sequential pairs
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    with torch.inference_mode():
        for f, r in zip(frames, ref):
            np.testing.assert_allclose(folded(torch.from_numpy(f[0])).numpy(), r, rtol=1e-5, atol=1e-5)
    # attribute pairs (conv/bn, convN/bnN) of lzbench's blocks, with a projected identity
    torch.manual_seed(1)
    blocks = torch.nn.Sequential(BasicConv2d(5, 8), BasicBlock(8, 16, stride=2)).eval()
    with torch.no_grad():
        for m in blocks.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    x = torch.from_numpy(frames[0][0])
    with torch.inference_mode():
        want = blocks(x)
        names = fold_batchnorm(blocks)
        got = blocks(x)
    assert sorted(names) == ["0.conv+bn", "1.conv1+bn1", "1.conv2+bn2", "1.downsample.0+1"]
    np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=1e-5, atol=1e-5)


def test_cpu_bf16_folds_casts_and_freezes(net_and_frames):
    net, frames, ref = net_and_frames
    b = create_backend("cpu-bf16", threads=1)
    b.load(net, frames[0])
    d = b.describe()
    assert d["batchnorm_folded"] == 2 and d["fold_rel_error_fp32"] < 1e-5
    assert "TorchScript" in d["mode"] and "bf16 weights" in d["mode"]
    auto = create_backend("cpu-bf16", threads=1, mode="autocast")
    auto.load(net, frames[0])
    scale = max(np.abs(r).max() for r in ref)
    for f, r in zip(frames, ref):  # both bf16 paths stay within bf16 rounding of fp32
        np.testing.assert_allclose(b.predict(f), r, atol=0.05 * scale)
        np.testing.assert_allclose(auto.predict(f), r, atol=0.05 * scale)
    with pytest.raises(ValueError, match="unknown cpu-bf16 mode"):
        create_backend("cpu-bf16", mode="fp8")


def test_cpu_bf16_onednn_graph_fuses_and_restores_the_global_switch(net_and_frames):
    net, frames, ref = net_and_frames
    assert not torch.jit.onednn_fusion_enabled()
    fused = create_backend("cpu-bf16", threads=1)
    fused.load(net, frames[0])
    assert not torch.jit.onednn_fusion_enabled()  # switched on only while tracing and warming up
    plain = create_backend("cpu-bf16", threads=1, onednn_graph=False)
    plain.load(net, frames[0])
    assert fused.describe()["onednn_fusion_groups"] > 0 and plain.describe()["onednn_fusion_groups"] == 0
    assert "oneDNN Graph" in fused.describe()["mode"] and "oneDNN Graph" not in plain.describe()["mode"]
    scale = max(np.abs(r).max() for r in ref)
    for f, r in zip(frames, ref):  # the fused plan computes the same bf16 network
        a, b = fused.predict(f), plain.predict(f)
        np.testing.assert_allclose(a, r, atol=0.05 * scale)
        np.testing.assert_allclose(a, b, atol=0.02 * scale)


class OffsetNet(torch.nn.Module):
    """A middle layer that reads a large offset: `lift` adds 1000 to channel 0, `decide` subtracts it
    again and scales the small rest into two logits. In bf16 the lifted values (1000 + x, x in
    [0, 1]) all round to 1000, so the labels `decide` writes flip wherever x decides them."""

    def __init__(self) -> None:
        super().__init__()
        self.lift = torch.nn.Conv2d(2, 2, 1)
        self.decide = torch.nn.Conv2d(2, 2, 1)
        self.head = torch.nn.Conv2d(2, 2, 1)
        with torch.no_grad():
            self.lift.weight.copy_(torch.eye(2).reshape(2, 2, 1, 1))
            self.lift.bias.copy_(torch.tensor([1000.0, 0.0]))
            self.decide.weight.copy_(torch.tensor([[10.0, 0.0], [-10.0, 0.0]]).reshape(2, 2, 1, 1))
            self.decide.bias.copy_(torch.tensor([-10005.0, 10005.0]))
            self.head.weight.copy_(torch.eye(2).reshape(2, 2, 1, 1))
            self.head.bias.zero_()

    def forward(self, x):
        return self.head(self.decide(self.lift(x)))


def test_cpu_bf16_keeps_a_range_sensitive_layer_in_fp32():
    torch.manual_seed(0)
    net = OffsetNet().eval()
    rng = np.random.default_rng(0)
    frames = [(rng.uniform(0, 1, (1, 2, 24, 24)).astype(np.float32),) for _ in range(4)]
    with torch.inference_mode():
        ref = [net(torch.from_numpy(f[0])).numpy() for f in frames]
    assert 0.3 < np.mean([r.argmax(1).mean() for r in ref]) < 0.7  # both labels occur
    # the rule alone: `head` (writes the logits) stays fp32, and `decide` runs in bf16 on 1000 + x,
    # which bf16 cannot tell apart: about half the labels flip
    rules = create_backend("cpu-bf16", threads=1, flip_budget=None)
    rules.load(net, frames[0], calibration=frames)
    assert rules.describe()["fp32_layers"] == ["head"]
    assert _agreement([rules.predict(f) for f in frames], ref) < 0.8
    # the sensitivity check measures those flips on the calibration frames and keeps what it takes
    # in fp32: `lift` (its output), `decide` (its input) and the input's cast
    b = create_backend("cpu-bf16", threads=1)
    b.load(net, frames[0], calibration=frames)
    d = b.describe()
    assert {"lift", "decide"} <= set(d["sensitivity"]["kept_fp32"]) and "head" in d["fp32_layers"]
    assert d["sensitivity"]["flips_all_candidates"] > 0.2
    assert d["sensitivity"]["flips"] <= d["sensitivity"]["flip_budget"]
    assert b.scripted  # the mixed network still traces and freezes
    assert _agreement([b.predict(f) for f in frames], ref) >= 0.999
    # a network in bf16 throughout, for contrast: the input cast alone rounds x away
    plain = create_backend("cpu-bf16", threads=1, fp32_logits=False, flip_budget=None)
    plain.load(net, frames[0], calibration=frames)
    assert plain.describe()["fp32_layers"] == []
    assert _agreement([plain.predict(f) for f in frames], ref) < 0.8


def test_cpu_bf16_mixed_layers_cast_at_the_precision_boundaries(net_and_frames):
    from lzbench.backends.torch_backend import INPUT, mixed_precision, network_layers

    net, frames, ref = net_and_frames
    x = torch.from_numpy(frames[0][0])
    layers, readers, writers = network_layers(net, [x])
    assert layers == ["stem.0", "down.0", "head"] and readers == ["stem.0"] and writers == ["head"]
    mixed = mixed_precision(net, ["stem.0", "head"], [x], torch.bfloat16)
    with torch.inference_mode():
        out = mixed(x.bfloat16())
    assert out.dtype == torch.float32  # the kept head writes fp32 logits
    # stem.0 keeps fp32 weights and writes fp32, so the BatchNorm after it (bf16) casts on entry;
    # down.0 is handed bf16 and runs unwrapped
    assert type(mixed.stem[0]).__name__ == "PrecisionCast" and mixed.stem[0].module.weight.dtype == torch.float32
    assert type(mixed.stem[1]).__name__ == "PrecisionCast" and mixed.stem[1].dtype == torch.bfloat16
    assert isinstance(mixed.down[0], torch.nn.Conv2d) and mixed.down[0].weight.dtype == torch.bfloat16
    np.testing.assert_allclose(out.numpy(), ref[0], atol=0.05 * np.abs(ref[0]).max())
    # fp32 input with a bf16 first layer: that layer casts it on entry
    only_input = mixed_precision(net, [INPUT], [x], torch.bfloat16)
    assert type(only_input.stem[0]).__name__ == "PrecisionCast" and only_input.stem[0].dtype == torch.bfloat16
    with torch.inference_mode():
        assert only_input(x).dtype == torch.bfloat16
    assert next(net.parameters()).dtype == torch.float32  # the network itself is untouched
