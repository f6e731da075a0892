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
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.backends.base import Backend, BackendUnavailableError
from lzbench.errors import DataError, LzbenchError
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

    Static: QDQ, per-channel weights, MinMax ranges over the frames `load` is given as `calibration`
    (the runner passes `calibration_frames` of the training split's).

    `fp32_ends` (default) keeps the first and the last convolution in fp32: the first sees the raw
    five channels, whose ranges differ by orders of magnitude, and the last writes the logits whose
    small LZ / non-LZ margins decide the label. Both are a tiny share of the FLOPs.
    """

    name = "ort-int8"
    precision = "int8"
    calibration_frames = 8  # training frames the static quantiser's MinMax ranges are taken over

    def __init__(
        self, threads: int | None = None, device: str = "cpu", mode: str = "auto", fp32_ends: bool = True, **kw: Any
    ):
        super().__init__(threads, device, **kw)
        if mode not in ("auto", "static", "dynamic"):
            raise ValueError(f"unknown int8 mode {mode!r}")
        self.mode = mode
        self.fp32_ends = bool(fp32_ends)
        self.kept_fp32: list[str] = []
        self.quant_mode = ""

    def load(
        self, network: Any, example: tuple[np.ndarray, ...], calibration: Sequence[tuple[np.ndarray, ...]] = ()
    ) -> None:
        from onnxruntime import quantization as q

        fp32 = self._workdir() / "model-fp32.onnx"
        self.export_info = export_onnx(network, example, fp32)
        out = self.model_path or self._workdir() / "model-int8.onnx"
        prep = self._workdir() / "model-prep.onnx"
        try:  # shape inference + graph clean-up, which the static quantiser wants
            q.quant_pre_process(str(fp32), str(prep), skip_symbolic_shape=True)
        except Exception:  # noqa: BLE001 - pre-processing is an optimisation, never required
            prep = fp32
        frames = list(calibration)
        static = self.mode == "static" or (self.mode == "auto" and frames)
        self.kept_fp32 = _end_convolutions(prep) if self.fp32_ends else []
        if static:
            names = input_names(len(example))
            q.quantize_static(
                str(prep),
                str(out),
                _FrameReader(names, frames or [example]),
                quant_format=q.QuantFormat.QDQ,
                per_channel=True,
                activation_type=q.QuantType.QUInt8,
                weight_type=q.QuantType.QInt8,
                calibrate_method=q.CalibrationMethod.MinMax,
                nodes_to_exclude=self.kept_fp32,
            )
            self.quant_mode = f"static QDQ, per-channel, MinMax over {len(frames) or 1} frames"
            if self.kept_fp32:
                self.quant_mode += f", first and last convolution in fp32 ({len(self.kept_fp32)} nodes)"
        else:
            q.quantize_dynamic(
                str(prep), str(out), per_channel=True, weight_type=q.QuantType.QInt8, nodes_to_exclude=self.kept_fp32
            )
            self.quant_mode = "dynamic"
        self.open(out)

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["quantisation"] = self.quant_mode
        d["kept_fp32"] = list(self.kept_fp32)
        return d


def _end_convolutions(path: Path) -> list[str]:
    """Names of the first and the last Conv node (ONNX graphs are stored in topological order)."""
    import onnx

    convs = [n.name for n in onnx.load(str(path)).graph.node if n.op_type == "Conv" and n.name]
    return list(dict.fromkeys(convs[:1] + convs[-1:]))
