"""Honest per-frame timing: device-synchronised step timers, warm-up exclusion, percentiles.

Every evaluated frame is split into the four steps the runner times separately:

    crop_ms          cutting the box from the map (Algorithm 1; 0 for raw scans)
    projection_ms    method.prepare: projection / sampling (+ handing the arrays to the network)
    network_ms       the network, through the backend
    reprojection_ms  method.finish: back-projection / KNN to per-point labels

and the figures of results.json are built from them (paper eqs. 6-8, docs/contracts.md):

    inference_ms   = network + re-projection        (the paper's "inference time")
    runtime_ms     = inference + crop               (eq. 7)
    end_to_end_ms  = crop + projection + network + re-projection   (what the paper leaves out)
    throughput     = mean_i(points_i / inference_i)  (eq. 6)
    rate_hz        = 1 / mean runtime                (eq. 8)

This module imports neither torch nor onnxruntime at import time, so `lzbench time` runs on a
machine that has only onnxruntime.
"""

from __future__ import annotations

import csv
import io
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.fsutil import write_text

STEPS = ("crop_ms", "projection_ms", "network_ms", "reprojection_ms")
CSV_COLUMNS = ("frame", "points", *STEPS, "inference_ms", "runtime_ms", "warmup")
PERCENTILES = (50, 90, 99)


def cuda_synchronize() -> None:
    """Wait for queued CUDA work, if torch is loaded and CUDA is in use; a no-op otherwise.

    Looks torch up in sys.modules instead of importing it: a process that never imported torch
    has no CUDA work queued, and `lzbench time` must not need torch.
    """
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


class StepTimer:
    """Times callables in milliseconds with a synchronisation before and after each one.

    The sync before makes sure earlier asynchronous work is not billed to this step, the sync
    after that this step's own asynchronous work is (CUDA kernels return before they finish).
    """

    def __init__(self, sync: Callable[[], None] | None = None):
        self._syncs = [cuda_synchronize] if sync is None else [cuda_synchronize, sync]

    def sync(self) -> None:
        for s in self._syncs:
            s()

    def __call__(self, fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
        self.sync()
        t0 = time.perf_counter()
        result = fn(*args)
        self.sync()
        return result, (time.perf_counter() - t0) * 1000.0


@dataclass
class FrameTiming:
    frame: int
    points: int
    crop_ms: float = 0.0
    projection_ms: float = 0.0
    network_ms: float = 0.0
    reprojection_ms: float = 0.0
    warmup: bool = False

    @property
    def inference_ms(self) -> float:
        return self.network_ms + self.reprojection_ms

    @property
    def runtime_ms(self) -> float:
        return self.inference_ms + self.crop_ms

    @property
    def end_to_end_ms(self) -> float:
        return self.crop_ms + self.projection_ms + self.network_ms + self.reprojection_ms

    def row(self) -> dict[str, Any]:
        d = asdict(self)
        d["inference_ms"] = self.inference_ms
        d["runtime_ms"] = self.runtime_ms
        d["warmup"] = int(self.warmup)
        return {k: d[k] for k in CSV_COLUMNS}


def percentiles(values: Sequence[float], qs: Sequence[int] = PERCENTILES) -> dict[str, float]:
    """{"p50_ms": ..., ...}; linear interpolation between order statistics (numpy's default)."""
    if len(values) == 0:
        return {f"p{q}_ms": float("nan") for q in qs}
    arr = np.asarray(values, dtype=np.float64)
    return {f"p{q}_ms": float(np.percentile(arr, q)) for q in qs}


def summarise(frames: Sequence[FrameTiming], hardware: str | None = None) -> dict[str, Any]:
    """The `timing` block of a run record from per-frame timings; warm-up frames are excluded."""
    timed = [f for f in frames if not f.warmup]
    warmup = len(frames) - len(timed)
    if not timed:
        raise ValueError("no timed frames (all frames were warm-up)")
    col = {k: np.array([getattr(f, k) for f in timed], dtype=np.float64) for k in STEPS}
    inference = col["network_ms"] + col["reprojection_ms"]
    runtime = inference + col["crop_ms"]
    end_to_end = runtime + col["projection_ms"]
    points = np.array([f.points for f in timed], dtype=np.float64)
    mean_runtime = float(runtime.mean())
    mean_e2e = float(end_to_end.mean())
    out: dict[str, Any] = {k: float(col[k].mean()) for k in STEPS}
    out.update(
        {
            "inference_ms": float(inference.mean()),
            "runtime_ms": mean_runtime,
            "end_to_end_ms": mean_e2e,
            "end_to_end_hz": 1000.0 / mean_e2e if mean_e2e > 0 else float("inf"),
            # eq. 6: mean over frames of points_i / t_i, t_i the inference time of frame i
            "throughput_pts_s": float(np.mean(points / np.maximum(inference / 1000.0, 1e-12))),
            "rate_hz": 1000.0 / mean_runtime if mean_runtime > 0 else float("inf"),
            **percentiles(runtime),
            "runtime_std_ms": float(runtime.std()),
            "frames": len(timed),
            "warmup": warmup,
            "points_per_frame": float(points.mean()),
        }
    )
    # Steps the paper leaves out, as a share of the honest end-to-end time (issue 6 item 7).
    out["pipeline_overhead"] = float(
        (col["crop_ms"] + col["projection_ms"] + col["reprojection_ms"]).sum() / max(end_to_end.sum(), 1e-12)
    )
    if hardware:
        out["hardware"] = hardware
    return out


def timing_csv(frames: Sequence[FrameTiming]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), lineterminator="\n")
    writer.writeheader()
    for f in frames:
        row = f.row()
        writer.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def write_timing_csv(path: str | Path, frames: Sequence[FrameTiming]) -> None:
    write_text(path, timing_csv(frames))


def read_timing_csv(path: str | Path) -> list[FrameTiming]:
    names = {f.name for f in fields(FrameTiming)}
    out = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            kw: dict[str, Any] = {k: float(v) for k, v in row.items() if k in names}
            kw["frame"], kw["points"] = int(kw["frame"]), int(kw["points"])
            kw["warmup"] = bool(int(kw["warmup"]))
            out.append(FrameTiming(**kw))
    return out


def fix_threads(threads: int | None) -> int:
    """Pin torch's intra-op thread count (when torch is installed) and return the count in use."""
    try:
        import torch
    except ImportError:
        return int(threads or 1)
    if threads:
        torch.set_num_threads(int(threads))
    return int(torch.get_num_threads())


def gemm_rate(
    dtype: str = "float32", n: int = 2048, seconds: float = 1.0, threads: int | None = None
) -> float:
    """This CPU's measured dense matrix-multiply rate in GFLOP/s (n x n @ n x n, torch/oneDNN).

    The yardstick for "the network reaches X % of the machine": a convolution network cannot beat
    the GEMM rate of its precision, so network FLOPs / network time over this rate is its efficiency.
    """
    import torch

    if threads:
        torch.set_num_threads(int(threads))
    dt = {"float32": torch.float32, "bfloat16": torch.bfloat16}[dtype]
    a = torch.randn(n, n).to(dt)
    b = torch.randn(n, n).to(dt)
    with torch.inference_mode():
        for _ in range(2):
            torch.mm(a, b)
        reps, t0 = 0, time.perf_counter()
        while True:
            torch.mm(a, b)
            reps += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= seconds:
                break
    return 2.0 * n**3 * reps / elapsed / 1e9


def conv_flops(network: Any, example_inputs: tuple[np.ndarray, ...]) -> float:
    """Multiply-add FLOPs (2 per MAC) of the Conv2d/Linear layers of one forward pass.

    Counted with forward hooks on the real input shape, so it holds for any fixed-shape network.
    """
    import torch

    total = [0.0]

    def conv_hook(mod, _inp, out):
        k = mod.kernel_size[0] * mod.kernel_size[1]
        total[0] += 2.0 * out.numel() * (mod.in_channels // mod.groups) * k

    def linear_hook(mod, _inp, out):
        total[0] += 2.0 * out.numel() * mod.in_features

    handles = []
    for m in network.modules():
        if isinstance(m, torch.nn.Conv2d):
            handles.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, torch.nn.Linear):
            handles.append(m.register_forward_hook(linear_hook))
    try:
        with torch.inference_mode():
            network(*[torch.from_numpy(np.ascontiguousarray(a)) for a in example_inputs])
    finally:
        for h in handles:
            h.remove()
    return total[0]


# ---- timing an exported model on its own (`lzbench time`) -------------------------------------------
PROVIDERS = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
    "coreml": "CoreMLExecutionProvider",
    "dml": "DmlExecutionProvider",
}


def provider_name(name: str) -> str:
    return PROVIDERS.get(name.lower(), name)


def load_frames(path: str | Path) -> list[tuple[np.ndarray, ...]]:
    """Network inputs saved by `lzbench export --frames-from`: arrays frame0_input0, frame0_input1, ..."""
    from lzbench.errors import DataError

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


def save_frames(path: str | Path, frames: Sequence[tuple[np.ndarray, ...]]) -> None:
    from lzbench.fsutil import atomic_path

    arrays = {f"frame{k}_input{i}": a for k, frame in enumerate(frames) for i, a in enumerate(frame)}
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def time_onnx_model(
    model: str | Path,
    provider: str = "cpu",
    frames: int = 50,
    warmup: int = 10,
    threads: int | None = None,
    inputs: str | Path | None = None,
    hardware: str | None = None,
) -> dict[str, Any]:
    """Time an exported network with onnxruntime alone; returns a timing-only run record.

    Only the network step is measured here, so only network figures are written: nothing about
    projection, re-projection or cropping on this hardware is claimed.
    """
    import json

    from lzbench.backends.ort_backend import OrtBackend
    from lzbench.envinfo import cpu_model, environment
    from lzbench.errors import DataError

    model = Path(model)
    if not model.exists():
        raise DataError(model, "model file not found")
    if frames < 1 or warmup < 0:
        raise DataError(None, f"--frames must be >= 1 and --warmup >= 0 (got {frames}, {warmup})")
    sidecar_path = Path(str(model) + ".json")
    sidecar = json.loads(sidecar_path.read_text()) if sidecar_path.exists() else {}
    prov = provider_name(provider)
    backend = OrtBackend(
        threads=threads,
        device="cuda" if prov != "CPUExecutionProvider" else "cpu",
        providers=[prov, "CPUExecutionProvider"] if prov != "CPUExecutionProvider" else [prov],
    )
    backend.open(model)
    active = backend.session.get_providers()
    if prov not in active:
        raise DataError(model, f"onnxruntime did not start {prov} (session runs on {', '.join(active)})")
    frames_path = Path(inputs) if inputs else model.with_suffix(".inputs.npz")
    if frames_path.exists():
        real = load_frames(frames_path)
        source = f"real frames ({len(real)}) from {frames_path.name}"
    elif inputs:
        raise DataError(frames_path, "frames file not found")
    else:
        rng = np.random.default_rng(0)
        shapes = [[d if isinstance(d, int) else 1 for d in s] for s in backend.input_shapes]
        real = [tuple(rng.standard_normal(s).astype(np.float32) for s in shapes)]
        source = "random tensors (no frames file: export with --frames-from for real frames)"
    timer = StepTimer(backend.synchronize)
    for k in range(warmup):
        timer(backend.predict, real[k % len(real)])
    ms = [timer(backend.predict, real[k % len(real)])[1] for k in range(frames)]
    arr = np.asarray(ms)
    timing = {
        "network_ms": float(arr.mean()),
        "network_std_ms": float(arr.std()),
        **{f"network_{k}": v for k, v in percentiles(arr).items()},
        "network_hz": 1000.0 / float(arr.mean()),
        "frames": frames,
        "warmup": warmup,
        "measured_steps": ["network"],
        "inputs": source,
        "hardware": hardware
        or (
            cpu_model() if prov == "CPUExecutionProvider" else f"unnamed device via {prov} (pass --hardware)"
        ),
    }
    return {
        "kind": "timing-only",
        "method": sidecar.get("method", model.stem),
        "backend": f"onnxruntime-{provider.lower()}",
        "dataset": sidecar.get("dataset"),
        "model": model.name,
        "precision": sidecar.get("precision", "fp32"),
        "input_shapes": sidecar.get("input_shapes"),
        "providers": active,
        "timing": timing,
        "env": environment(backend.threads, gpu=False),
    }
