"""Eager fp32 vs the optimised CPU backends for `cenet-ortho` at reference width (issue 6 item 7).

    LZBENCH_CACHE=/tmp/lzc .venv/bin/python docs/perf/cenet_backends.py --threads 1

Builds CENet at width 1.0 (6,773,196 parameters with the auxiliary heads) for 300 x 300 frames,
either from a trained checkpoint (`--checkpoint`, a `cenet-ortho` state_dict at width 1.0) or with
random weights whose BatchNorm statistics are calibrated on real training crops of the dataset
(train-mode forward passes, cumulative averages), so that activations have a trained network's
scale. Every backend then runs the same validation crops (real frames, not random tensors), in
rounds that interleave the backends, so load on a shared machine hits all of them alike. The table
gives, per backend, the minimum and median per-frame network time, both wall clock and CPU time of
this process (`time.process_time`; at one thread the CPU time is the compute the frame needed,
independent of how many other processes share the cores), the speed-up over eager fp32 on each,
and the parity against eager fp32 on every point of every crop (labels through the method's own
`finish`, so the back-projection is the one the benchmark uses) and the validation mIoU delta.
It also measures this CPU's GEMM rate (2048^3 matmul, same process) for fp32 and bf16, and gives
the network's achieved rate (counted convolution FLOPs / CPU time) as a fraction of it.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from perfutil import conv_flops, gemm_rate  # docs/perf/ is on sys.path: this script's own folder

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def calibrate_batchnorm(net: Any, images: list[np.ndarray]) -> None:
    import torch

    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.reset_running_stats()
            m.momentum = None  # cumulative average over the calibration frames
    net.train()
    with torch.no_grad():
        for img in images:
            net(torch.from_numpy(np.ascontiguousarray(img[None])))
    net.eval()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="holyrood-paradise-sim")
    ap.add_argument("--scale", default="smoke", help="the benchmark scale whose crops are used")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frames", type=int, default=3, help="validation crops timed and compared")
    ap.add_argument("--calib", type=int, default=3, help="training crops for BN / int8 calibration")
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="a cenet-ortho state_dict at width 1.0, or the "
        "checkpoint `lzbench train cenet-ortho --set width=1.0 --set size=300` cached",
    )
    ap.add_argument("--backends", default="torch,onnxruntime,cpu-bf16,ort-int8")
    args = ap.parse_args()

    import torch

    from lzbench.backends import create_backend
    from lzbench.checkpoints import FORMAT as CHECKPOINT_FORMAT
    from lzbench.checkpoints import LEGACY_FORMAT, load_weights_only, read_checkpoint
    from lzbench.metrics import ConfusionMatrix
    from lzbench.pipeline.ortho import channel_stats
    from lzbench.pipeline.splits import map_crops
    from lzbench.registry import create_dataset, create_method
    from lzbench.scales import get_scale

    torch.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    method = create_method("cenet-ortho", scale="smoke", width=1.0, size=300)
    dataset = create_dataset(args.dataset)
    scale = get_scale(args.scale)
    train = [c.cloud for c in map_crops(dataset, "train", scale)][: args.calib]
    val_crops = map_crops(dataset, "val", scale)[: args.frames]
    val = [c.cloud for c in val_crops]
    if args.checkpoint:
        # never a full unpickle: a cached checkpoint of `lzbench train` / `lzbench run` (its state is
        # under "state"), or a bare state_dict saved with torch.save, both loaded without pickle
        saved = load_weights_only(args.checkpoint)
        if isinstance(saved, dict) and saved.get("format") in (CHECKPOINT_FORMAT, LEGACY_FORMAT):
            saved = read_checkpoint(args.checkpoint)["state"]
        method.load_state_dict(saved)
        weights = f"checkpoint {args.checkpoint}"
    else:
        method.mean, method.std = channel_stats([method.project(c) for c in train])
        calibrate_batchnorm(method.model, [method.prepare(c)["image"] for c in train])
        weights = f"random (seed 0), BatchNorm calibrated on {len(train)} training crops"
    net = method.network()
    val_inputs = [method.prepare(c) for c in val]
    feeds = [method.network_inputs(i) for i in val_inputs]
    calib = [method.network_inputs(method.prepare(c)) for c in train]
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs visible, "
        f"torch {torch.__version__}, threads {args.threads}, load average {os.getloadavg()}"
    )
    n_params = sum(p.numel() for p in method.model.parameters())
    print(
        f"# weights: {weights}; params (with aux heads) {n_params:,}; "
        f"{len(val)} validation crops of {args.dataset} ({', '.join(str(len(c)) for c in val)} points)"
    )

    flops = conv_flops(net, torch.from_numpy(feeds[0][0]))
    rates = {"fp32": gemm_rate(torch.float32), "bf16": gemm_rate(torch.bfloat16)}
    print(
        f"# network: {flops / 1e9:.1f} GFLOP per frame (convolutions); GEMM rate (CPU time, 2048^3): "
        f"fp32 {rates['fp32']:.0f}, bf16 {rates['bf16']:.0f} GFLOP/s"
    )

    backends: dict[str, Any] = {}
    for name in args.backends.split(","):
        base, _, mode = name.partition(":")  # e.g. cpu-bf16:compile
        b = create_backend(base, threads=args.threads, **({"mode": mode} if mode else {}))
        w, c = time.perf_counter(), time.process_time()
        # all --calib crops, not the runner's calibration_frames: the published table used 3
        b.load(net, feeds[0], calib if b.calibration_frames else ())
        b.predict(feeds[0])  # warm-up, excluded
        print(
            f"# {name}: load + warm-up {time.perf_counter() - w:.1f} s wall, "
            f"{time.process_time() - c:.1f} s CPU; "
            f"{b.describe().get('mode') or b.describe().get('quantisation') or ''}",
            flush=True,
        )
        backends[name] = b
    wall: dict[str, list[float]] = {n: [] for n in backends}
    cpu: dict[str, list[float]] = {n: [] for n in backends}
    outs: dict[str, list[np.ndarray]] = {n: [] for n in backends}
    for i, feed in enumerate(feeds):  # rounds: every backend on frame i, then frame i + 1
        for name, b in backends.items():
            w, c = time.perf_counter(), time.process_time()
            o = b.predict(feed)
            wall[name].append(time.perf_counter() - w)
            cpu[name].append(time.process_time() - c)
            outs[name].append(o)
        print(f"# round {i}: " + ", ".join(f"{n} {cpu[n][-1]:.2f}" for n in backends) + " s CPU", flush=True)

    ref_name = next(iter(backends))
    ref_labels = [method.finish(o, inp, cl) for o, inp, cl in zip(outs[ref_name], val_inputs, val)]
    # the pipeline around the network (issue 6: under 10 % of runtime): crop, projection, back-projection
    prep_ms, fin_ms = [], []
    for cl, o in zip(val, outs[ref_name]):
        w = time.perf_counter()
        inp = method.prepare(cl)
        prep_ms.append(1e3 * (time.perf_counter() - w))
        w = time.perf_counter()
        method.finish(o, inp, cl)
        fin_ms.append(1e3 * (time.perf_counter() - w))
    crop_ms = [c.crop_ms for c in val_crops]
    pipeline_ms = statistics.median(crop_ms) + statistics.median(prep_ms) + statistics.median(fin_ms)

    def miou(labels: list[np.ndarray]) -> float:
        cm = ConfusionMatrix("strict")
        for lab, cl in zip(labels, val):
            cm.update(lab, cl.labels)
        return float(cm.compute()["miou"])

    ref_miou = miou(ref_labels)
    print()
    print(
        "| backend | precision | wall min / median (s) | CPU min / median (s) "
        "| speed-up (wall min, CPU min) | GFLOP/s (CPU) | of GEMM rate | same label | mIoU delta |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, b in backends.items():
        labels = [method.finish(o, inp, cl) for o, inp, cl in zip(outs[name], val_inputs, val)]
        same = float(np.concatenate([a == r for a, r in zip(labels, ref_labels)]).mean())
        prec = str(b.describe()["precision"])
        rate = flops / min(cpu[name]) / 1e9
        frac = f"{rate / rates[prec]:.0%} of {prec}" if prec in rates else "-"
        print(
            f"| {name} | {prec} | {min(wall[name]):.2f} / {statistics.median(wall[name]):.2f} "
            f"| {min(cpu[name]):.2f} / {statistics.median(cpu[name]):.2f} "
            f"| {min(wall[ref_name]) / min(wall[name]):.2f}x, {min(cpu[ref_name]) / min(cpu[name]):.2f}x "
            f"| {rate:.0f} | {frac} | {same:.4%} | {miou(labels) - ref_miou:+.4f} |"
        )
    print(
        f"\n# pipeline per frame (median, wall): crop {statistics.median(crop_ms):.1f} ms, projection + "
        f"normalisation {statistics.median(prep_ms):.1f} ms, back-projection {statistics.median(fin_ms):.1f} ms;"
        " share of the runtime (pipeline / (pipeline + network min wall)): "
        + ", ".join(f"{n} {pipeline_ms / (pipeline_ms + 1e3 * min(wall[n])):.1%}" for n in backends)
    )
    print(
        f"\n# reference ({ref_name}) mIoU {ref_miou:.4f} on {sum(len(c) for c in val):,} points; "
        f"load average now {os.getloadavg()}"
    )


if __name__ == "__main__":
    main()
