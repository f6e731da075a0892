"""Profile one cell (method x dataset x backend) stage by stage, with the network's top operators.

Runs the cell's evaluation as `lzbench run` does (the same method build, checkpoint cache, data
and backend deployment, through lzbench.runner's public API), then times every validation frame
in five stages:

    crop             cutting the box from the map (Algorithm 1, as the pipeline measured it; 0 for raw scans)
    projection       method.prepare + network_inputs (projection, normalisation, the network's layout)
    network          the network through the backend
    back-projection  method.finish (labels back onto the points)
    sites            landing-site search and scoring on the labelled crop (lzbench.sites)

and prints min / median / p90 per stage over the frames after warm-up, with each stage's share of
the end-to-end time and its rate in M points/s. The network stage is then run again under
torch.profiler (not timed with the table: the profiler's own overhead stays out of the figures),
and its top operators by self CPU time are printed. A backend that runs outside torch
(onnxruntime) shows no torch operators; a method without a network has no network stage.

A method that is not cached yet is fitted first, exactly as `lzbench run` would fit it.

examples:
  lzbench profile cenet-ortho --dataset holyrood-paradise-sim --backend cpu-bf16 --frames 8
  lzbench profile scherer --dataset holyrood-paradise-sim --scale smoke --json scherer-profile.json
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.cliargs import non_negative_int, positive_int

STAGES = ("crop", "projection", "network", "back-projection", "sites")
# sums of stages reported beside them: item 1 of issue 17 counts the pipeline around the network
TOTALS = {
    "pipeline (crop+proj+back)": ("crop", "projection", "back-projection"),
    "end-to-end (no sites)": ("crop", "projection", "network", "back-projection"),
    "total": STAGES,
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lzbench.backends import backends_help

    p.add_argument("method", help="a registered method, e.g. cenet-ortho or scherer")
    p.add_argument("--dataset", required=True, help="a registered dataset, e.g. holyrood-paradise-sim")
    p.add_argument("--scale", default="quick", help="smoke | quick | paper (default: quick)")
    p.add_argument(
        "--backend",
        default="torch",
        help=f"one of {backends_help()} (default: torch); ignored for methods without a network",
    )
    p.add_argument(
        "--frames",
        type=positive_int,
        default=None,
        help="timed frames after warm-up (default: every validation crop; more than there are repeats them)",
    )
    p.add_argument("--warmup", type=non_negative_int, default=None, help="untimed frames first (default: the scale's)")
    p.add_argument("--threads", type=positive_int, default=None, help="intra-op threads (default: usable cores)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--top", type=non_negative_int, default=15, help="torch.profiler operators shown (0: none)")
    p.add_argument("--profile-frames", type=positive_int, default=3, help="frames run under torch.profiler (default 3)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def stage_summary(values_ms: Sequence[float], points: Sequence[int]) -> dict[str, float]:
    """min / median / p90 / mean in ms and the median rate in M points/s of one stage's frames."""
    v = np.asarray(values_ms, dtype=np.float64)
    n = np.asarray(points, dtype=np.float64)
    rate = n / np.maximum(v, 1e-9) / 1e3  # points per ms / 1e3 = M points/s
    return {
        "min_ms": float(v.min()),
        "median_ms": float(np.median(v)),
        "p90_ms": float(np.percentile(v, 90)),
        "mean_ms": float(v.mean()),
        "mpts_per_s": float(np.median(rate)) if v.max() > 0 else float("inf"),
    }


def _frame_times(stages: Any, site_fn: Any, item: Any) -> dict[str, float]:
    from lzbench.timing import StepTimer

    timer = StepTimer(stages.sync)
    cloud = item.cloud
    (inputs, args), projection = timer(stages.prepare, cloud)
    outputs, network = timer(stages.network, args)
    labels, back = timer(stages.finish, outputs, inputs, cloud)
    sites = 0.0
    if site_fn is not None and cloud.labels is not None:
        xyz = np.asarray(cloud.xyz, dtype=np.float64)
        t0 = time.perf_counter()
        if item.gravity is not None:  # raw scans: into a gravity-aligned frame, as the runner does
            xyz = xyz @ np.asarray(item.gravity, dtype=np.float64).T
        site_fn(xyz, np.asarray(labels).astype(np.uint8), cloud.labels)
        sites = (time.perf_counter() - t0) * 1e3
    return {
        "crop": float(item.crop_ms),
        "projection": projection,
        "network": network,
        "back-projection": back,
        "sites": sites,
    }


def torch_operators(stages: Any, args_list: Sequence[Any], top: int) -> list[dict[str, Any]]:
    """The network stage's top operators by self CPU time under torch.profiler, per frame."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=False) as prof:
        for args in args_list:
            stages.network(args)
            if stages.sync is not None:
                stages.sync()
    frames = max(len(args_list), 1)
    events = [e for e in prof.key_averages() if e.self_cpu_time_total > 0]
    total_self = sum(e.self_cpu_time_total for e in events) or 1.0
    events.sort(key=lambda e: e.self_cpu_time_total, reverse=True)
    return [
        {
            "operator": e.key,
            "self_ms_per_frame": e.self_cpu_time_total / 1e3 / frames,
            "total_ms_per_frame": e.cpu_time_total / 1e3 / frames,
            "calls_per_frame": e.count / frames,
            "self_share": e.self_cpu_time_total / total_self,
        }
        for e in events[:top]
    ]


def profile_cell(
    method_name: str,
    dataset_name: str,
    scale_name: str = "quick",
    backend: str = "torch",
    frames: int | None = None,
    warmup: int | None = None,
    threads: int | None = None,
    seed: int = 0,
    top: int = 15,
    profile_frames: int = 3,
    device: str = "cpu",
    progress: bool = True,
    source: Any = None,
    site_fn: Any = "auto",
) -> dict[str, Any]:
    """Per-stage figures and top network operators of one cell; `source`/`site_fn` as Benchmark's."""
    from lzbench.backends import list_backends
    from lzbench.envinfo import cpu_model, usable_cores
    from lzbench.errors import DataError, UnknownNameError
    from lzbench.fsutil import cache_dir
    from lzbench.progress import progress_bar
    from lzbench.registry import create_dataset, get_method_class
    from lzbench.results import NO_NETWORK
    from lzbench.runner import FitRunner, PipelineSource, build_method, deploy
    from lzbench.runner.evaluate import default_site_fn
    from lzbench.scales import get_scale
    from lzbench.timing import fix_threads, keep_freed_memory

    scale = get_scale(scale_name)
    if backend not in list_backends():
        raise UnknownNameError("backend", backend, list_backends())
    learned = bool(get_method_class(method_name).learned)
    used_backend = backend if learned else NO_NETWORK  # heuristics run once, as their own code (as `run`)
    n_threads = fix_threads(threads or usable_cores())
    keep_freed_memory()  # as `lzbench run` does (lzbench.timing)
    dataset = create_dataset(dataset_name, scale=scale_name, seed=seed)
    dataset.ensure_ready(progress=progress)
    built = build_method(method_name, dataset, scale, seed, device)
    method = built.method
    src = source or PipelineSource()
    train = src.items(dataset, method.input, "train", scale, seed)
    val = src.items(dataset, method.input, "val", scale, seed)
    if not train or not val:
        raise DataError(None, f"dataset {dataset_name} gave {len(train)} train and {len(val)} val clouds")
    fitter = FitRunner(cache_dir() / "checkpoints", progress=progress, log=print)
    fit = fitter.run(built, [i.cloud for i in train], [i.cloud for i in val])
    stages, info = deploy(method, used_backend, val, train, n_threads, device)
    sites_fn = default_site_fn() if site_fn == "auto" else site_fn
    n_warm = scale.warmup_frames if warmup is None else int(warmup)
    n_timed = len(val) if frames is None else int(frames)
    order = [val[k % len(val)] for k in range(n_warm + n_timed)]  # more frames than crops: repeat them
    per_stage: dict[str, list[float]] = {s: [] for s in STAGES}
    points: list[int] = []
    for k, item in enumerate(progress_bar(order, enabled=progress, desc="profile", unit="frame", leave=False)):
        t = _frame_times(stages, sites_fn, item)
        if k < n_warm:
            continue
        points.append(len(item.cloud))
        for s in STAGES:
            per_stage[s].append(t[s])
    summary = {s: stage_summary(per_stage[s], points) for s in STAGES}
    for name, parts in TOTALS.items():
        summed = [sum(per_stage[s][i] for s in parts) for i in range(len(points))]
        summary[name] = stage_summary(summed, points)
    operators: list[dict[str, Any]] = []
    note = ""
    if not learned:
        note = f"{method_name} has no network: no network stage, no torch operators"
    if top and learned:
        args_list = [stages.prepare(val[k % len(val)].cloud)[1] for k in range(profile_frames)]
        operators = torch_operators(stages, args_list, top)
        if not operators:
            note = f"backend {used_backend} ran no torch operators (it runs outside torch)"
    return {
        "method": method_name,
        "dataset": dataset_name,
        "scale": scale_name,
        "backend": used_backend,
        "backend_info": info,
        "threads": n_threads,
        "hardware": cpu_model(),
        "frames": len(points),
        "warmup": n_warm,
        "points_median": float(np.median(points)),
        "fit_cached": bool(fit.get("cached")),
        "stages": summary,
        "per_frame_ms": per_stage,
        "operators": operators,
        "profile_frames": profile_frames if operators else 0,
        "note": note,
    }


def format_report(rep: dict[str, Any]) -> str:
    """The per-stage table and the operator table as text."""
    total = rep["stages"]["end-to-end (no sites)"]["median_ms"] or 1e-9
    lines = [
        f"{rep['method']} / {rep['dataset']} ({rep['scale']}) / {rep['backend']}: {rep['frames']} frames after "
        f"{rep['warmup']} warm-up, median {rep['points_median']:,.0f} points, {rep['threads']} threads, "
        f"{rep['hardware']}",
        "",
        f"{'stage':<27}{'min ms':>10}{'median ms':>11}{'p90 ms':>10}{'share':>8}{'M pts/s':>10}",
    ]
    for name, s in rep["stages"].items():
        if name == "pipeline (crop+proj+back)":
            lines.append("-" * 76)
        share = f"{s['median_ms'] / total:.0%}" if name in STAGES or name.startswith("pipeline") else ""
        rate = "-" if not np.isfinite(s["mpts_per_s"]) else f"{s['mpts_per_s']:.1f}"
        lines.append(f"{name:<27}{s['min_ms']:>10.2f}{s['median_ms']:>11.2f}{s['p90_ms']:>10.2f}{share:>8}{rate:>10}")
    lines.append("(share: of the median end-to-end time without sites)")
    if rep["operators"]:
        lines += [
            "",
            f"network: top {len(rep['operators'])} torch operators by self CPU time "
            f"(torch.profiler, {rep['profile_frames']} frames, per frame)",
            f"{'operator':<44}{'self ms':>10}{'total ms':>10}{'calls':>8}{'self %':>8}",
        ]
        for op in rep["operators"]:
            lines.append(
                f"{op['operator'][:43]:<44}{op['self_ms_per_frame']:>10.2f}{op['total_ms_per_frame']:>10.2f}"
                f"{op['calls_per_frame']:>8.1f}{op['self_share']:>8.1%}"
            )
    if rep["note"]:
        lines += ["", rep["note"]]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from lzbench.fsutil import write_json

    rep = profile_cell(
        args.method,
        args.dataset,
        args.scale,
        args.backend,
        frames=args.frames,
        warmup=args.warmup,
        threads=args.threads,
        seed=args.seed,
        top=args.top,
        profile_frames=args.profile_frames,
        device=args.device,
        progress=not args.no_progress,
    )
    print(format_report(rep))
    if args.json is not None:
        write_json(args.json, rep)
        print(f"figures: {args.json}")
    return 0
