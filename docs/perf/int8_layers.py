"""Which layers cost cenet-ortho's int8 parity at quick width (issue 17 item 3, docs/perf/int8.md).

    LZBENCH_CACHE=/tmp/lzc-h7 OPS=all,Conv .venv/bin/python docs/perf/int8_layers.py ends allconv only-head

For each group (argument) the quick checkpoint's network is quantised with onnxruntime's static QDQ
quantiser (per-channel int8 weights, uint8 activations, MinMax over the first NCAL=8 TRAINING crops,
cached in /tmp between groups) with the first and last convolution plus the group's convolutions
left in fp32, for each op set in OPS ("all": every op the quantiser knows; "Conv", "Conv+Add", ...),
and its labels on the 12 validation crops are compared with eager fp32 (the method's `finish`).
CAL=Percentile or Entropy changes the calibration.

    LZBENCH_CACHE=/tmp/lzc-int8 NCAL=16 .venv/bin/python docs/perf/int8_layers.py singles

"singles" splits Concat-reading convolutions as `split_concat` does, quantises each convolution
alone (the rest fp32, ops Conv) and prints, beside the validation agreement, what
`OrtInt8Backend`'s sensitivity check measures: the share of output pixels of the NCAL calibration
crops whose argmax over the classes flips (all three outputs, and LZ / non-LZ only), and the RMS
logit error there. METHOD=cenet-spherical for the other CENet. "kernels" runs conv_2 alone and
every convolution but the ends in int8 with onnxruntime's integer kernels, with graph optimisation
off (DequantizeLinear -> fp32 Conv: exact fake quantisation, no saturation possible), with
7-bit weights (`reduce_range`), U8U8 and S8S8.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


class Frames:
    """onnxruntime's CalibrationDataReader protocol over a list of single-input frames."""

    def __init__(self, frames: list) -> None:
        self._it = iter([{"input": f[0]} for f in frames])

    def get_next(self) -> dict | None:
        return next(self._it, None)


def main() -> None:
    import onnx
    import onnxruntime as ort
    import torch
    from onnxruntime import quantization as q

    from lzbench.backends.ort_backend import export_onnx, session_options
    from lzbench.fsutil import cache_dir
    from lzbench.registry import create_dataset
    from lzbench.runner import FitRunner, PipelineSource, build_method
    from lzbench.scales import get_scale

    torch.set_num_threads(2)
    work = Path(os.environ.get("WORK", "/tmp/int8-layers"))
    work.mkdir(parents=True, exist_ok=True)
    sc = get_scale("quick")
    ds = create_dataset("holyrood-paradise-sim", scale="quick", seed=0)
    method = os.environ.get("METHOD", "cenet-ortho")
    built = build_method(method, ds, sc, 0)
    m = built.method
    src = PipelineSource()
    kind = type(m).input
    train, val = src.items(ds, kind, "train", sc, 0), src.items(ds, kind, "val", sc, 0)
    FitRunner(cache_dir() / "checkpoints", progress=False).run(built, [i.cloud for i in train], [])
    ncal, cal = int(os.environ.get("NCAL", "8")), os.environ.get("CAL", "MinMax")
    inputs = [m.prepare(i.cloud) for i in val]
    feeds = [m.network_inputs(x) for x in inputs]
    calib = [m.network_inputs(m.prepare(i.cloud)) for i in train[:ncal]]
    net = m.network().eval()
    with torch.inference_mode():
        ref_out = [net(torch.from_numpy(f[0])).numpy() for f in feeds]
    ref = [m.finish(o, x, i.cloud) for o, x, i in zip(ref_out, inputs, val)]
    export_onnx(net, tuple(feeds[0]), work / "fp32.onnx")
    q.quant_pre_process(str(work / "fp32.onnx"), str(work / "prep.onnx"), skip_symbolic_shape=True)
    convs = [n.name for n in onnx.load(str(work / "prep.onnx")).graph.node if n.op_type == "Conv"]
    ends = [convs[0], convs[-1]]

    def only(keep: list[str]) -> list[str]:  # every convolution but these stays fp32
        return [c for c in convs if not any(c.startswith(k) for k in keep)]

    stem = ["/conv2/conv/Conv", "/conv3/conv/Conv"]
    head = ["/conv_1/conv/Conv", "/conv_2/conv/Conv"]
    layer1 = [c for c in convs if c.startswith("/layer1/")]
    groups = {
        "ends": [],
        "head": head,
        "stem": stem,
        "layer1": layer1,
        "fullres": stem + layer1 + head,
        "allconv": convs,
        "only-head": only(["/conv_1", "/conv_2"]),
        "only-conv_1": only(["/conv_1"]),
        "only-low": only(["/layer2", "/layer3", "/layer4"]),
        "only-low+head": only(["/layer2", "/layer3", "/layer4", "/conv_1", "/conv_2"]),
    }

    def quantise(exclude: list[str], ops: list[str] | None, **options: Any) -> None:
        """prep.onnx -> int8.onnx: static QDQ, per-channel int8 weights, uint8 activations (`options`
        override these and add calibrate_method, calibration_cache_path, reduce_range)."""
        types = {"activation_type": q.QuantType.QUInt8, "weight_type": q.QuantType.QInt8}
        q.quantize_static(
            str(work / "prep.onnx"),
            str(work / "int8.onnx"),
            Frames(calib),
            quant_format=q.QuantFormat.QDQ,
            per_channel=True,
            nodes_to_exclude=exclude,
            op_types_to_quantize=ops,
            **(types | options),
        )

    if sys.argv[1:] == ["kernels"]:  # is it integer saturation (u8s8 without VNNI) or the rounding?
        from lzbench.backends.ort_backend import split_concat_convolutions

        if split_concat_convolutions(work / "prep.onnx", work / "split.onnx"):
            (work / "split.onnx").replace(work / "prep.onnx")
            convs = [n.name for n in onnx.load(str(work / "prep.onnx")).graph.node if n.op_type == "Conv"]
        u8, s8 = q.QuantType.QUInt8, q.QuantType.QInt8
        settings = {  # name: (activations, weights, reduce_range, graph optimisation)
            "default kernels": (u8, s8, False, True),
            "optimisation off (exact fake quantisation)": (u8, s8, False, False),
            "reduce_range (7-bit weights)": (u8, s8, True, True),
            "U8U8": (u8, u8, False, True),
            "S8S8": (s8, s8, False, True),
        }
        for label, exclude in [("conv_2 only", [c for c in convs if "conv_2" not in c]), ("all but ends", ends)]:
            for name, (act, wt, rr, opt) in settings.items():
                quantise(exclude, ["Conv"], activation_type=act, weight_type=wt, reduce_range=rr)
                so = session_options(2, ort)
                if not opt:
                    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
                s = ort.InferenceSession(str(work / "int8.onnx"), so, ["CPUExecutionProvider"])
                outs = [s.run(None, {"input": f[0]})[0] for f in feeds]
                lab = [m.finish(o, x, i.cloud) for o, x, i in zip(outs, inputs, val)]
                same = np.concatenate([a == b for a, b in zip(lab, ref)]).mean()
                print(f"| {label} | {name} | {same:.4%} |", flush=True)
        return
    if sys.argv[1:] == ["singles"]:  # on the graph `split_concat` makes, as ort-int8 does
        from lzbench.backends.ort_backend import split_concat_convolutions

        if split_concat_convolutions(work / "prep.onnx", work / "split.onnx"):
            (work / "split.onnx").replace(work / "prep.onnx")
            convs = [n.name for n in onnx.load(str(work / "prep.onnx")).graph.node if n.op_type == "Conv"]
        with torch.inference_mode():
            cref = [net(torch.from_numpy(f[0])).numpy() for f in calib]
        for c in convs[1:-1]:
            t = time.time()
            quantise([x for x in convs if x != c], ["Conv"], calibration_cache_path=work / f"calib{ncal}-MinMax.json")
            s = ort.InferenceSession(str(work / "int8.onnx"), session_options(2, ort), ["CPUExecutionProvider"])
            outs = [s.run(None, {"input": f[0]})[0] for f in feeds]
            lab = [m.finish(o, x, i.cloud) for o, x, i in zip(outs, inputs, val)]
            same = np.concatenate([a == b for a, b in zip(lab, ref)]).mean()
            co = [s.run(None, {"input": f[0]})[0] for f in calib]
            fa = np.mean([(a[0].argmax(0) != b[0].argmax(0)).mean() for a, b in zip(co, cref)])
            fl = np.mean([(a[0, 1:3].argmax(0) != b[0, 1:3].argmax(0)).mean() for a, b in zip(co, cref)])
            rms = np.sqrt(np.mean([((a - b) ** 2).mean() for a, b in zip(co, cref)]))
            print(
                f"| {c} | {same:.4%} | {fa:.4%} | {fl:.4%} | {rms:.4f} |  ({time.time() - t:.0f} s)",
                flush=True,
            )
        return
    for ops in os.environ.get("OPS", "all").split(","):
        for g in sys.argv[1:] or list(groups):
            t = time.time()
            quantise(
                ends + groups[g],
                None if ops == "all" else ops.split("+"),
                calibrate_method=getattr(q.CalibrationMethod, cal),
                calibration_cache_path=work / f"calib{ncal}-{cal}.json",
            )
            s = ort.InferenceSession(str(work / "int8.onnx"), session_options(2, ort), ["CPUExecutionProvider"])
            outs = [s.run(None, {"input": f[0]})[0] for f in feeds]
            lab = [m.finish(o, x, i.cloud) for o, x, i in zip(outs, inputs, val)]
            same = np.concatenate([a == b for a, b in zip(lab, ref)]).mean()
            err = max(float(np.abs(o - r).max()) for o, r in zip(outs, ref_out))
            print(
                f"{ops:11s} {g:14s} agree {same:.4%}  max logit error {err:.3f}  ({time.time() - t:.0f} s)", flush=True
            )


if __name__ == "__main__":
    main()
