"""ONNX Runtime backends: fp32 (`onnxruntime`) and int8 (`ort-int8`).

Only the network is exported (projection and back-projection stay in the method, as mlcommons'
ONNX backend does), with the fixed input shape of the example frame and auxiliary heads already
removed by `Method.network()`. The exported graph is checked with `onnx.checker` (full check) and
run with an explicit intra-op thread count, which is recorded (ecosystem.md §4.1).
"""

from __future__ import annotations

import contextlib
import io
import logging
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.backends.base import Backend, BackendUnavailableError
from lzbench.errors import DataError, LzbenchError, OptionError
from lzbench.fsutil import atomic_path

OPSET = 18


def input_names(n: int) -> list[str]:
    return ["input"] if n == 1 else [f"input{i}" for i in range(n)]


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Silence the exporters' progress prints, deprecation warnings and torchvision notices."""
    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        log.setLevel(level)


def export_onnx(
    network: Any, example_inputs: tuple[np.ndarray, ...], path: str | Path, opset: int = OPSET
) -> dict[str, Any]:
    """Export `network` at the fixed shape of `example_inputs` to `path` (atomically) and check it.

    Tries the TorchScript exporter first (seconds for CENet, where the torch.export-based one takes
    about a minute on these CPUs) and falls back to the dynamo exporter for graphs TorchScript cannot
    trace; the record says which one wrote the file.
    """
    import onnx
    import torch

    net = network.eval().cpu()
    args = tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in example_inputs)
    names = input_names(len(args))
    errors = []
    for exporter in ("torchscript", "dynamo"):
        kwargs: dict[str, Any] = {
            "dynamo": exporter == "dynamo",
            "opset_version": opset,
            "input_names": names,
            "output_names": ["logits"],
        }
        if exporter == "dynamo":
            kwargs.update(external_data=False, verbose=False)
        try:
            # a failure inside atomic_path leaves nothing at `path`
            with atomic_path(path) as tmp, _quiet_exporter():
                torch.onnx.export(net, args, str(tmp), **kwargs)
                onnx.checker.check_model(onnx.load(str(tmp)), full_check=True)
        except Exception as exc:  # noqa: BLE001 - any exporter failure means: try the next one
            errors.append(f"{exporter}: {type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:200]}")
            continue
        return {
            "exporter": exporter,
            "opset": opset,
            "inputs": names,
            "input_shapes": [list(a.shape) for a in example_inputs],
            "checker": "full_check ok",
        }
    raise LzbenchError(f"ONNX export failed: {'; '.join(errors)}")


# The frames file beside an exported model (MODEL.inputs.npz): real network inputs, written by
# `lzbench export --frames-from` and read by `lzbench time`. Both sides live here so the key format
# (frameK_inputJ) has one definition.
def save_frames(path: str | Path, frames: Sequence[tuple[np.ndarray, ...]]) -> None:
    arrays: dict[str, Any] = {f"frame{k}_input{i}": a for k, frame in enumerate(frames) for i, a in enumerate(frame)}
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_frames(path: str | Path) -> list[tuple[np.ndarray, ...]]:
    """Network inputs saved by `save_frames`: arrays frame0_input0, frame0_input1, ..."""
    try:
        data = np.load(path)
    except (OSError, ValueError) as exc:
        raise DataError(path, f"cannot read frames: {exc}") from exc
    frames: dict[int, dict[int, np.ndarray]] = {}
    for key in data.files:
        f, _, i = key.removeprefix("frame").partition("_input")
        if not (f.isdigit() and i.isdigit()):
            raise DataError(path, f"unexpected array {key!r} (expected frameK_inputJ)")
        frames.setdefault(int(f), {})[int(i)] = data[key]
    return [tuple(v[i] for i in sorted(v)) for _, v in sorted(frames.items())]


def session_options(threads: int | None, ort: Any) -> Any:
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.intra_op_num_threads = int(threads or 0)
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    return so


def cpu_providers(device: str) -> list[Any]:
    if device.startswith("cuda"):
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    return ["CPUExecutionProvider"]


class OrtBackend(Backend):
    """ONNX Runtime fp32: the exported network, all graph optimisations, explicit intra-op threads."""

    name = "onnxruntime"
    precision = "fp32"

    def __init__(
        self,
        threads: int | None = None,
        device: str = "cpu",
        model_path: str | Path | None = None,
        providers: Sequence[Any] | None = None,
    ):
        super().__init__(threads, device)
        self.model_path = Path(model_path) if model_path else None
        self.providers = list(providers) if providers else cpu_providers(device)
        self.export_info: dict[str, Any] = {}

    @classmethod
    def unavailable_reason(cls) -> str | None:
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            return "onnxruntime is not installed (pip install onnxruntime)"
        return None

    def _workdir(self) -> Path:
        if not hasattr(self, "_tmp"):
            self._tmp = tempfile.TemporaryDirectory(prefix="lzbench-onnx-")
        return Path(self._tmp.name)

    def _export(self, network: Any, example_inputs: tuple[np.ndarray, ...]) -> Path:
        path = self.model_path or self._workdir() / "model.onnx"
        self.export_info = export_onnx(network, example_inputs, path)
        return path

    def load(
        self, network: Any, example: tuple[np.ndarray, ...], calibration: Sequence[tuple[np.ndarray, ...]] = ()
    ) -> None:
        self.open(self._export(network, example))

    def open(self, path: str | Path) -> None:
        """Start a session on an exported model file (also what `lzbench time` uses)."""
        reason = self.unavailable_reason()
        if reason:
            raise BackendUnavailableError(self.name, reason)
        import onnxruntime as ort

        self.model_file = Path(path)
        self.session = ort.InferenceSession(
            str(path), sess_options=session_options(self.threads, ort), providers=self.providers
        )
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.input_shapes = [i.shape for i in self.session.get_inputs()]
        self.input_types = [i.type for i in self.session.get_inputs()]

    def predict(self, inputs: tuple[np.ndarray, ...]) -> np.ndarray:
        feed = {n: np.ascontiguousarray(a) for n, a in zip(self.input_names, inputs)}
        return np.asarray(self.session.run(None, feed)[0], dtype=np.float32)

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["providers"] = self.session.get_providers() if hasattr(self, "session") else self.providers
        d["intra_op_threads"] = int(self.threads or 0)  # 0 = onnxruntime's own choice (all cores)
        d["graph_optimization"] = "ORT_ENABLE_ALL"
        d.update({k: v for k, v in self.export_info.items() if k in ("exporter", "opset", "input_shapes")})
        return d


class _FrameReader:
    """onnxruntime's CalibrationDataReader protocol over a list of input tuples."""

    def __init__(self, names: list[str], frames: Sequence[tuple[np.ndarray, ...]]):
        self._feeds = iter([{n: np.ascontiguousarray(a) for n, a in zip(names, f)} for f in frames])

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._feeds, None)

    def rewind(self) -> None:  # not needed for MinMax, part of the protocol in newer releases
        pass


class OrtInt8Backend(OrtBackend):
    """int8 through onnxruntime's quantiser: static QDQ with calibration frames, dynamic without.

    Static: QDQ, per-channel int8 weights, uint8 activations with MinMax ranges (or `calibrate`
    "percentile" / "entropy") over the frames `load` is given as `calibration` (the runner passes
    the first `calibration_frames` crops of the TRAINING split, never validation ones).

    Which layers stay fp32 (issue 17 item 3; measurements in docs/perf/int8.md):

    - `fp32_ends` (default): the first and the last convolution. The first sees the raw five
      channels, whose ranges differ by orders of magnitude; the last writes the logits whose small
      LZ / non-LZ margins decide the label. Both are a tiny share of the FLOPs.
    - `min_channels` (default 32): every convolution with fewer input channels. A narrow layer
      sums few products, so its rounding noise does not average out, and int8 buys it little
      speed. At the quick width (8-16 channels, 80 and 32 in the head) this leaves the two head
      convolutions for int8; at the reference width (64-640) every convolution.
    - `ops="conv"` (default): only convolutions are quantised. Quantising the residual Adds, the
      Concat and the Resize as well ("all", the setting before issue 17) rounds the fp32 residual
      stream to uint8 after every block: at quick width that alone cost 0.37 % of the labels
      (99.63 % agreement with every convolution in fp32), the parity failure of issue 17.
    - `concat_fp32` (default): convolutions that read a Concat stay fp32. Their input joins feature
      maps of different ranges (CENet's conv_1: the stem and four upsampled stages), and one uint8
      scale for all of them left cenet-spherical at 99.88 % with only its two head convolutions
      in int8; with this one in fp32, 99.94 %. It is 45 % of the reference-width FLOPs, so alone
      this rule costs int8 most of its speed-up there; `split_concat` avoids that.
    - `split_concat` (default): before quantising, a convolution that reads a channel Concat is
      rewritten as one convolution per concatenated input, summed (`split_concat_convolutions`,
      the same function), so each input gets its own scale; the parts then follow the rules
      above. At quick width CENet's parts have 16 input channels and stay fp32; at reference
      width (128 each) they are int8, which gives back the speed `concat_fp32` alone would cost
      (3.79 s against 4.91 s a frame, onnxruntime fp32 5.69 s; docs/perf/int8.md).
    - `keep_fp32`: more convolutions to keep, by parts of their ONNX node names.
    - `flip_budget` (default 0.0001, a tenth of the 0.1 % parity allowance): the sensitivity
      check. The rules above name the candidates; the check then quantises them, runs the result
      and the fp32 model on the calibration frames and counts the output positions whose argmax
      over the classes differs ("flips"). Within the budget, all candidates are int8. Otherwise
      each candidate is quantised alone and its flips counted (on the first `probe_frames`
      frames), and the largest set of the least sensitive ones whose combined flips stay within
      the budget is kept int8 (bisection over that ranking, `select_int8`); the rest stay fp32.
      Why a tenth: the calibration frames are training frames, where a trained network's margins
      are wider than on held-out ones, and positions include empty pixels; at quick width the
      held-out point labels flipped up to 3x (cenet-ortho) and 3-10x (cenet-spherical) as often
      as the calibration pixels, layer by layer (docs/perf/int8.md).
      `flip_budget=None` turns the check off (the rules alone decide).
    """

    name = "ort-int8"
    precision = "int8"
    # training frames the static quantiser's MinMax ranges are taken over and the sensitivity check
    # counts flips on
    calibration_frames = 16

    CALIBRATE = {"minmax": "MinMax", "percentile": "Percentile", "entropy": "Entropy"}
    OPS = ("all", "conv")

    def __init__(
        self,
        threads: int | None = None,
        device: str = "cpu",
        mode: str = "auto",
        fp32_ends: bool = True,
        min_channels: int = 32,
        calibrate: str = "minmax",
        ops: str = "conv",
        keep_fp32: str | Sequence[str] = (),
        concat_fp32: bool = True,
        split_concat: bool = True,
        flip_budget: float | str | None = 0.0001,
        probe_frames: int = 4,
        **kw: Any,
    ):
        super().__init__(threads, device, **kw)
        if mode not in ("auto", "static", "dynamic"):
            raise ValueError(f"unknown int8 mode {mode!r}")
        if calibrate not in self.CALIBRATE:
            raise OptionError(self.name, "calibrate", f"is {calibrate!r}", list(self.CALIBRATE), "known")
        if ops not in self.OPS:
            raise OptionError(self.name, "ops", f"is {ops!r}", list(self.OPS), "known")
        if int(min_channels) < 0:
            raise OptionError(self.name, "min_channels", f"is {min_channels}, not >= 0")
        if isinstance(flip_budget, str):  # from the command line: "none" turns the check off
            flip_budget = None if flip_budget.lower() in ("none", "off") else _float_option(flip_budget)
        if flip_budget is not None and not 0 <= float(flip_budget) < 1:
            raise OptionError(self.name, "flip_budget", f"is {flip_budget}, not a fraction in [0, 1)")
        self.flip_budget = None if flip_budget is None else float(flip_budget)
        if int(probe_frames) < 1:
            raise OptionError(self.name, "probe_frames", f"is {probe_frames}, not >= 1")
        self.probe_frames = int(probe_frames)  # frames each single-layer probe of the check runs on
        self.mode = mode
        self.fp32_ends = bool(fp32_ends)
        # convolutions with fewer input channels than this stay fp32 (0: none on that ground)
        self.min_channels = int(min_channels)
        self.calibrate = calibrate
        self.ops = ops
        # more convolutions to keep fp32: parts of their ONNX node names ("a|b" in a string)
        self.keep_fp32 = [k for k in (keep_fp32.split("|") if isinstance(keep_fp32, str) else keep_fp32) if k]
        self.concat_fp32 = bool(concat_fp32)
        self.split_concat = bool(split_concat)
        self.split: list[str] = []
        self.kept_fp32: list[str] = []
        self.quant_mode = ""
        self.sensitivity: dict[str, Any] = {}
        self.split_undone = False  # every part of the split convolutions stayed fp32: graph not split
        self.fp32_fallback = False  # no convolution in int8: the exported fp32 graph runs
        self.conv_counts: dict[str, int] = {}

    def load(
        self, network: Any, example: tuple[np.ndarray, ...], calibration: Sequence[tuple[np.ndarray, ...]] = ()
    ) -> None:
        from onnxruntime import quantization as q

        self.sensitivity, self.split_undone, self.split, self.fp32_fallback = {}, False, [], False
        fp32 = self._workdir() / "model-fp32.onnx"
        self.export_info = export_onnx(network, example, fp32)
        out = self.model_path or self._workdir() / "model-int8.onnx"
        prep = self._workdir() / "model-prep.onnx"
        try:  # shape inference + graph clean-up, which the static quantiser wants
            q.quant_pre_process(str(fp32), str(prep), skip_symbolic_shape=True)
        except Exception:  # noqa: BLE001 - pre-processing is an optimisation, never required
            prep = fp32
        frames = list(calibration)
        static = self.mode == "static" or (self.mode == "auto" and bool(frames))
        unsplit = prep
        if self.split_concat:
            split_path = self._workdir() / "model-split.onnx"
            self.split = split_concat_convolutions(prep, split_path)
            prep = split_path if self.split else prep
        kept = _end_convolutions(prep) if self.fp32_ends else []
        if self.min_channels:
            kept += _small_convolutions(prep, self.min_channels)
        if self.keep_fp32:
            kept += [c for c in _convolutions(prep) if any(k in c for k in self.keep_fp32)]
        if self.concat_fp32:
            kept += _concat_readers(prep)
        self.kept_fp32 = list(dict.fromkeys(kept))
        op_types = ["Conv"] if self.ops == "conv" else None
        if static:
            names = input_names(len(example))
            frames = frames or [example]
            cache = self._workdir() / "calibration.json"  # ranges of this load only
            cache.unlink(missing_ok=True)

            def quantise(exclude: list[str], path: Path, model: Path = prep) -> None:
                q.quantize_static(
                    str(model),
                    str(path),
                    _FrameReader(names, frames),
                    quant_format=q.QuantFormat.QDQ,
                    op_types_to_quantize=op_types,
                    per_channel=True,
                    activation_type=q.QuantType.QUInt8,
                    weight_type=q.QuantType.QInt8,
                    calibrate_method=getattr(q.CalibrationMethod, self.CALIBRATE[self.calibrate]),
                    nodes_to_exclude=exclude,
                    calibration_cache_path=cache,  # calibrated once, reused by every probe
                )

            quantise(self.kept_fp32, out)
            if self.flip_budget is not None:
                self._sensitivity_check(prep, out, frames, quantise)
            int8 = int8_convolutions(out)["names"]
            if self.split and not any(n.startswith(f"{c}_part") for c in self.split for n in int8):
                # every part stayed fp32: the split only costs (more, narrower convolutions and the
                # Adds; 26 against 17 ms a frame at quick width), so quantise the unsplit graph
                parts = tuple(f"{c}_part" for c in self.split)
                self.kept_fp32 = [c for c in self.kept_fp32 if not c.startswith(parts)] + self.split
                quantise(self.kept_fp32, out, unsplit)
                self.split_undone = True
            self.quant_mode = f"static QDQ, per-channel, {self.CALIBRATE[self.calibrate]} over {len(frames)} frames"
            if self.ops == "conv":
                self.quant_mode += ", convolutions only"
            if self.kept_fp32:
                self.quant_mode += f", {len(self.kept_fp32)} convolutions in fp32"
            if self.split and not self.split_undone:
                self.quant_mode += f", {len(self.split)} Concat-reading convolutions split per input"
            if self.sensitivity:
                self.quant_mode += (
                    f", sensitivity check: {len(self.sensitivity['kept_fp32'])} more in fp32 "
                    f"(flip budget {self.flip_budget:.4%})"
                )
        else:
            q.quantize_dynamic(
                str(prep), str(out), per_channel=True, weight_type=q.QuantType.QInt8, nodes_to_exclude=self.kept_fp32
            )
            self.quant_mode = "dynamic"
        self.conv_counts = int8_convolutions(out)
        self.fp32_fallback = static and self.ops == "conv" and self.conv_counts["int8"] == 0
        if self.fp32_fallback:
            # nothing passed the rules and the check: run the exported graph itself, the onnxruntime
            # backend's (the quantiser's pre-processed copy splits each HardSwish in two)
            with atomic_path(out) as tmp:
                shutil.copyfile(fp32, tmp)
            self.quant_mode += "; no convolution in int8: the fp32 graph runs"
        self.open(out)

    def _sensitivity_check(
        self, prep: Path, out: Path, frames: list[tuple[np.ndarray, ...]], quantise: Callable[[list[str], Path], None]
    ) -> None:
        """Keep in fp32 the candidates whose int8 error flips too many outputs on `frames` (see class doc)."""
        import onnx
        import onnxruntime as ort

        t0 = time.perf_counter()
        convs = _convolutions(prep)
        candidates = [c for c in convs if c not in self.kept_fp32 and c in int8_convolutions(out)["names"]]
        names = input_names(len(frames[0]))
        feeds = [{n: np.ascontiguousarray(a) for n, a in zip(names, f)} for f in frames]
        so = session_options(self.threads, ort)

        def outputs(path: Path, n: int) -> list[np.ndarray]:
            s = ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])
            return [np.asarray(s.run(None, f)[0]) for f in feeds[:n]]

        ref = outputs(prep, len(feeds))
        probe = self._workdir() / "model-probe.onnx"
        flips: dict[tuple[frozenset[str], int], float] = {}

        def flips_of(int8: Sequence[str], n: int = len(feeds)) -> float:
            key = (frozenset(int8), n)
            if not key[0]:
                return 0.0  # nothing in int8: the fp32 model itself
            if key not in flips:
                if key[0] == frozenset(candidates):
                    path = out
                else:
                    quantise([c for c in convs if c not in key[0]], probe)
                    path = probe
                flips[key] = float(np.mean([flip_fraction(o, r) for o, r in zip(outputs(path, n), ref)]))
            return flips[key]

        budget = float(self.flip_budget or 0.0)
        probes = min(self.probe_frames, len(feeds))
        chosen, single = select_int8(candidates, flips_of, budget, lambda c: flips_of([c], probes))
        kept = [c for c in candidates if c not in chosen]
        if kept:
            self.kept_fp32 += kept
            quantise(self.kept_fp32, out)
            onnx.checker.check_model(str(out))
        self.sensitivity = sensitivity_record(
            budget, len(frames), candidates, chosen, kept, flips_of, probes, lambda: len(flips)
        )
        self.sensitivity["single_layer_flips"] = {c: round(v, 8) for c, v in single.items()}
        self.sensitivity["seconds"] = round(time.perf_counter() - t0, 2)

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["quantisation"] = self.quant_mode
        d["kept_fp32"] = list(self.kept_fp32)
        if self.conv_counts:
            d["convolutions"] = self.conv_counts["convolutions"]
            d["int8_convolutions"] = self.conv_counts["int8"]
            d["fp32_fallback"] = self.fp32_fallback
        if self.sensitivity:
            d["sensitivity"] = {k: v for k, v in self.sensitivity.items() if k != "single_layer_flips"}
        return d


def _float_option(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise OptionError("ort-int8", "flip_budget", f"is {text!r}, not a number or 'none'") from None


def flip_fraction(a: np.ndarray, b: np.ndarray) -> float:
    """Share of output positions whose class (argmax over axis 1) differs; the sign for one channel."""
    if a.shape != b.shape:
        raise ValueError(f"outputs of different shapes {a.shape} and {b.shape}")
    if a.ndim < 2 or a.shape[1] == 1:
        return float(np.mean((a > 0) != (b > 0)))
    return float(np.mean(a.argmax(axis=1) != b.argmax(axis=1)))


def select_int8(
    candidates: Sequence[str],
    flips_of: Callable[[Sequence[str]], float],
    budget: float,
    single_of: Callable[[str], float] | None = None,
) -> tuple[list[str], dict[str, float]]:
    """The candidates to run in int8: all when `flips_of(candidates)` is within `budget`, else the
    largest prefix of the candidates ranked by their own flips (least first) that stays within it.

    `flips_of(layers)`: the measured flips with exactly `layers` in int8 (0 for none); `single_of`
    ranks (default: `flips_of([layer])`; the backend's is on fewer frames). Returns the chosen
    layers (in candidate order) and the single-layer flips ({} when all fit). The prefix is
    found by bisection, which assumes flips grow as layers are added (checked: the result is
    always a measured set within the budget).
    """
    cands = list(candidates)
    if not cands or flips_of(cands) <= budget:
        return cands, {}
    single = {c: (single_of(c) if single_of else flips_of([c])) for c in cands}
    order = sorted(cands, key=lambda c: single[c])  # stable: graph order among ties
    lo = 0  # order[:lo] is known to fit (none in int8: no flips)
    hi = sum(single[c] <= budget for c in order)  # a layer over the budget alone never fits
    hi = min(hi, len(order) - 1)  # all of them is known not to fit
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if flips_of(order[:mid]) <= budget:
            lo = mid
        else:
            hi = mid - 1
    chosen = set(order[:lo])
    return [c for c in cands if c in chosen], single


def sensitivity_record(
    budget: float,
    frames: int,
    candidates: Sequence[str],
    chosen: Sequence[str],
    kept: Sequence[str],
    flips_of: Callable[[Sequence[str]], float],
    probes: int,
    evaluations: Callable[[], int],
) -> dict[str, Any]:
    """What a backend's sensitivity check records (ort-int8's and cpu-bf16's: the same search);
    `evaluations()` is read after the two flips below are measured (they may add evaluations)."""
    flips_all, flips_chosen = flips_of(candidates), flips_of(chosen)
    return {
        "flip_budget": budget,
        "frames": frames,
        "candidates": len(candidates),
        "flips_all_candidates": round(flips_all, 8),
        "flips": round(flips_chosen, 8),
        "kept_fp32": list(kept),
        "probe_frames": probes,
        "evaluations": evaluations(),
    }


def int8_convolutions(path: Path) -> dict[str, Any]:
    """How many Conv nodes the model has and which run in int8 (their weight is a DequantizeLinear output)."""
    import onnx

    nodes = onnx.load(str(path)).graph.node
    dq = {o for n in nodes if n.op_type == "DequantizeLinear" for o in n.output}
    convs = [n for n in nodes if n.op_type == "Conv"]
    names = [n.name for n in convs if len(n.input) > 1 and n.input[1] in dq]
    return {"convolutions": len(convs), "int8": len(names), "names": names}


def _convolutions(path: Path) -> list[str]:
    """Names of the Conv nodes, in graph order (ONNX graphs are stored in topological order)."""
    import onnx

    return [n.name for n in onnx.load(str(path)).graph.node if n.op_type == "Conv" and n.name]


def _end_convolutions(path: Path) -> list[str]:
    """Names of the first and the last Conv node."""
    convs = _convolutions(path)
    return list(dict.fromkeys(convs[:1] + convs[-1:]))


def split_concat_convolutions(path: Path, out: Path) -> list[str]:
    """Rewrite conv(concat(x_1..x_n), W) + b as conv(x_1, W_1) + b + ... + conv(x_n, W_n); write `out`.

    The same function (W_i: the input-channel slice of W that meets x_i), but each x_i is read by its
    own convolution, so the quantiser gives each its own activation scale instead of one for maps of
    different ranges. Only plain cases are rewritten (channel Concat, group 1, every part's channel
    count known from shape inference); returns the names of the convolutions rewritten ([]: `out`
    is not written).
    """
    import onnx
    from onnx import helper, numpy_helper

    model = onnx.load(str(path))
    graph = model.graph
    inits = {t.name: t for t in graph.initializer}
    channels = {
        v.name: v.type.tensor_type.shape.dim[1].dim_value
        for v in [*graph.value_info, *graph.input]
        if len(v.type.tensor_type.shape.dim) == 4 and v.type.tensor_type.shape.dim[1].dim_value > 0
    }
    producers = {o: n for n in graph.node for o in n.output}
    readers: dict[str, int] = {}
    for n in graph.node:
        for i in n.input:
            readers[i] = readers.get(i, 0) + 1
    done: list[str] = []
    new_nodes = []
    dropped: set[str] = set()
    for n in graph.node:
        cat = producers.get(n.input[0]) if n.op_type == "Conv" and n.input else None
        attrs = {a.name: helper.get_attribute_value(a) for a in n.attribute}
        ok = (
            cat is not None
            and cat.op_type == "Concat"
            and helper.get_attribute_value(next(a for a in cat.attribute if a.name == "axis")) in (1, -3)
            and attrs.get("group", 1) == 1
            and len(n.input) >= 2
            and n.input[1] in inits
            and all(x in channels for x in cat.input)
        )
        if not ok:
            new_nodes.append(n)
            continue
        assert cat is not None
        w = numpy_helper.to_array(inits[n.input[1]])
        sizes = [channels[x] for x in cat.input]
        if sum(sizes) != w.shape[1]:
            new_nodes.append(n)
            continue
        bias = n.input[2] if len(n.input) > 2 and n.input[2] else None
        start, partial = 0, []
        for k, (x, c) in enumerate(zip(cat.input, sizes)):
            wname = f"{n.input[1]}_part{k}"
            graph.initializer.append(numpy_helper.from_array(w[:, start : start + c].copy(), wname))
            start += c
            ins = [x, wname] + ([bias] if bias and k == 0 else [])
            y = f"{n.output[0]}_part{k}"
            new_nodes.append(helper.make_node("Conv", ins, [y], name=f"{n.name}_part{k}", **attrs))
            partial.append(y)
        acc = partial[0]
        for k, y in enumerate(partial[1:], 1):
            last = k == len(partial) - 1
            s = n.output[0] if last else f"{n.output[0]}_sum{k}"
            new_nodes.append(helper.make_node("Add", [acc, y], [s], name=f"{n.name}_sum{k}"))
            acc = s
        done.append(n.name)
        if readers.get(n.input[0], 0) == 1:
            dropped.add(cat.name)
    if not done:
        return []
    kept = [n for n in new_nodes if n.name not in dropped or n.op_type != "Concat"]
    del graph.node[:]
    graph.node.extend(kept)
    used = {i for n in kept for i in n.input}
    unused = [t for t in graph.initializer if t.name not in used]  # the unsplit weights
    for t in unused:
        graph.initializer.remove(t)
    onnx.checker.check_model(model)
    with atomic_path(out) as tmp:
        onnx.save(model, str(tmp))
    return done


def _concat_readers(path: Path) -> list[str]:
    """Names of the Conv nodes whose input is the output of a Concat."""
    import onnx

    nodes = onnx.load(str(path)).graph.node
    concat_out = {o for n in nodes if n.op_type == "Concat" for o in n.output}
    return [n.name for n in nodes if n.op_type == "Conv" and n.name and n.input and n.input[0] in concat_out]


def _small_convolutions(path: Path, min_channels: int) -> list[str]:
    """Names of the Conv nodes with fewer than `min_channels` input channels (their reduction depth)."""
    import onnx

    model = onnx.load(str(path))
    shapes = {t.name: tuple(t.dims) for t in model.graph.initializer}
    small = []
    for n in model.graph.node:
        if n.op_type != "Conv" or not n.name or len(n.input) < 2 or n.input[1] not in shapes:
            continue
        in_per_group = shapes[n.input[1]][1]
        groups = next((a.i for a in n.attribute if a.name == "group"), 1)
        if in_per_group * groups < min_channels:
            small.append(n.name)
    return small
