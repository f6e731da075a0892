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

A method without a network (the heuristic) runs its `prepare` inside the network step
(`runner.evaluate.whole_method_stages`), so its inference covers all of its per-crop work; which
steps each method's figures cover: docs/running.md, "Which steps each method's figures cover".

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


def percentiles(values: Sequence[float] | np.ndarray, qs: Sequence[int] = PERCENTILES) -> dict[str, float]:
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


KEEP_MEMORY_ENV = "LZBENCH_KEEP_MEMORY"


def keep_freed_memory() -> str:
    """Ask glibc's allocator to keep freed memory for reuse, so frames after the first do not pay for
    fresh pages; returns what was done, for the results' env ("kept" or why not).

    A frame's crop, pixel slots and labels are fresh arrays of megabytes. By default glibc returns
    freed blocks of that size to the kernel, so the next frame's arrays arrive as new pages, and on
    this project's VM the first write to a new 4 KiB page costs 1.5-12 us: for a 570k-point crop
    (10 MB) as much as cutting it. A real-time pipeline allocates its buffers once; here the same
    effect comes from `mallopt`: blocks up to 32 MiB from the heap (M_MMAP_THRESHOLD) and the heap
    never trimmed below 2 GiB (M_TRIM_THRESHOLD). Peak memory is unchanged (freed memory is reused,
    not added to); only its return to the system is deferred. LZBENCH_KEEP_MEMORY=0 keeps glibc's
    defaults (the A/B of docs/perf/pipeline.md)."""
    from lzbench.jit import env_switch

    if not env_switch(KEEP_MEMORY_ENV):
        return f"glibc defaults ({KEEP_MEMORY_ENV}=0)"
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt if name else None
    except (OSError, AttributeError):
        mallopt = None
    if mallopt is None:
        return "not glibc: allocator defaults"
    m_trim_threshold, m_mmap_threshold = -1, -3  # <malloc.h>
    ok = mallopt(m_mmap_threshold, 32 << 20) == 1 and mallopt(m_trim_threshold, (1 << 31) - 1) == 1
    return "kept (glibc mallopt: mmap threshold 32 MiB, trim threshold 2 GiB)" if ok else "mallopt refused"


def fix_threads(threads: int | None) -> int:
    """Pin torch's intra-op thread count (when torch is installed) and return the count in use; the
    compiled pipeline kernels (lzbench.jit) get the same count, so every stage of a frame runs on
    the threads the record names."""
    from lzbench.jit import set_threads

    try:
        import torch
    except ImportError:
        count = int(threads or 1)
    else:
        if threads:
            torch.set_num_threads(int(threads))
        count = int(torch.get_num_threads())
    set_threads(count)
    return count
