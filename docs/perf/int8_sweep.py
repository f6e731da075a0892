"""int8 variants of cenet-ortho against eager fp32 and cpu-bf16 (issue 17 item 3).

    LZBENCH_CACHE=/tmp/lzc-h7 .venv/bin/python docs/perf/int8_sweep.py --threads 2
    LZBENCH_CACHE=/tmp/lzc-h7 .venv/bin/python docs/perf/int8_sweep.py --width 1.0 --size 300 --frames 3

Quick width (default): the `cenet-ortho` checkpoint `make bench` trains at scale quick (read from
the cache, fitted if missing), its 12 validation crops and the runner's calibration frames (the
first `--calib` crops of the TRAINING split, as `lzbench.runner.evaluate.deploy` takes them).
Reference width (`--width 1.0 --size 300`): the procedure of cenet_backends.py without a
checkpoint (random weights, BatchNorm statistics calibrated on training crops): speed only, its
parity says nothing about a trained network.

Every variant is an `OrtInt8Backend` with other settings (`--variants`, NAME=key:value,...), run
interleaved per frame with the others; the table gives min / median network wall time and CPU time,
the speed over cpu-bf16 and the parity against eager fp32 (labels through the method's `finish`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

DEFAULT_VARIANTS = (
    "ort-int8=",  # today's defaults (rules + sensitivity check)
    "int8-no-check=flip_budget:none",  # the rules alone (the defaults before the sensitivity check)
    "int8-check-all=min_channels:0",  # no channel rule: the sensitivity check picks among all convolutions
    # the defaults before issue 17: every op but the end convolutions
    "int8-all-ops=min_channels:0,ops:all,flip_budget:none,concat_fp32:0,split_concat:0",
)


def parse_variant(text: str) -> tuple[str, dict[str, Any]]:
    name, _, spec = text.partition("=")
    kw: dict[str, Any] = {}
    for item in filter(None, spec.split(",")):
        k, _, v = item.partition(":")
        kw[k] = int(v) if v.isdigit() else v
    return name, kw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="cenet-ortho", help="cenet-ortho or cenet-spherical (quick width)")
    ap.add_argument("--dataset", default="holyrood-paradise-sim")
    ap.add_argument("--scale", default="quick")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=12, help="validation crops")
    ap.add_argument("--calib", type=int, default=16, help="training crops for calibration (ort-int8's default)")
    ap.add_argument("--rounds", type=int, default=1, help="passes over the frames (timing only)")
    ap.add_argument("--width", type=float, default=None, help="1.0: reference width, random weights")
    ap.add_argument("--size", type=int, default=300)
    ap.add_argument("--variants", nargs="*", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--no-bf16", action="store_true")
    args = ap.parse_args()

    import torch

    from lzbench.backends import create_backend
    from lzbench.fsutil import cache_dir
    from lzbench.metrics import ConfusionMatrix
    from lzbench.registry import create_dataset, create_method, get_method_class
    from lzbench.runner import FitRunner, PipelineSource, build_method
    from lzbench.scales import get_scale

    torch.set_num_threads(args.threads)
    scale = get_scale(args.scale)
    dataset = create_dataset(args.dataset, scale=args.scale, seed=0)
    dataset.ensure_ready(progress=False)
    src = PipelineSource()
    kind = "map-crop" if args.width is not None else get_method_class(args.method).input
    train = src.items(dataset, kind, "train", scale, 0)
    val = src.items(dataset, kind, "val", scale, 0)[: args.frames]
    if args.width is None:
        built = build_method(args.method, dataset, scale, 0)
        fit = FitRunner(cache_dir() / "checkpoints", progress=False).run(
            built, [i.cloud for i in train], [i.cloud for i in val]
        )
        method = built.method
        weights = f"quick checkpoint {fit['checkpoint']}"
    else:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from cenet_backends import calibrate_batchnorm

        from lzbench.pipeline.ortho import channel_stats

        method = create_method("cenet-ortho", scale="smoke", width=args.width, size=args.size)
        method.mean, method.std = channel_stats([method.project(i.cloud) for i in train[: args.calib]])
        calibrate_batchnorm(method.model, [method.prepare(i.cloud)["image"] for i in train[: args.calib]])
        weights = f"random, BatchNorm calibrated on {args.calib} training crops"
    net = method.network()
    inputs = [method.prepare(i.cloud) for i in val]
    feeds = [tuple(method.network_inputs(x)) for x in inputs]
    calib = [tuple(method.network_inputs(method.prepare(i.cloud))) for i in train[: args.calib]]
    print(
        f"# {os.cpu_count()} CPUs, torch {torch.__version__}, threads {args.threads}, load {os.getloadavg()}; "
        f"weights: {weights}; input {feeds[0][0].shape}; {len(val)} val crops, {len(calib)} calibration (train)"
    )
    backends: dict[str, Any] = {"torch": create_backend("torch", threads=args.threads)}
    if not args.no_bf16:
        backends["cpu-bf16"] = create_backend("cpu-bf16", threads=args.threads)
    backends["onnxruntime"] = create_backend("onnxruntime", threads=args.threads)
    for text in args.variants:
        name, kw = parse_variant(text)
        backends[name] = create_backend("ort-int8", threads=args.threads, **kw)
    for name, b in backends.items():
        w = time.perf_counter()
        b.load(net, feeds[0], calib if b.calibration_frames else ())
        b.predict(feeds[0])
        d = b.describe()
        print(f"# {name}: load {time.perf_counter() - w:.1f} s; {d.get('quantisation') or d.get('mode')}", flush=True)
    wall: dict[str, list[float]] = {n: [] for n in backends}
    cpu: dict[str, list[float]] = {n: [] for n in backends}
    outs: dict[str, list[np.ndarray]] = {n: [] for n in backends}
    for r in range(args.rounds):
        for feed in feeds:
            for name, b in backends.items():
                w, c = time.perf_counter(), time.process_time()
                o = b.predict(feed)
                wall[name].append(time.perf_counter() - w)
                cpu[name].append(time.process_time() - c)
                if r == 0:
                    outs[name].append(o)

    def labels_of(name: str) -> list[np.ndarray]:
        return [method.finish(o, x, i.cloud) for o, x, i in zip(outs[name], inputs, val)]

    def miou(labels: list[np.ndarray]) -> float:
        cm = ConfusionMatrix("strict")
        for lab, i in zip(labels, val):
            cm.update(lab, i.cloud.labels)
        return float(cm.compute()["miou"])

    ref = labels_of("torch")
    ref_miou = miou(ref)
    base = "cpu-bf16" if "cpu-bf16" in backends else "torch"
    print(f"\n# eager mIoU {ref_miou:.4f} on {sum(len(a) for a in ref):,} points; load {os.getloadavg()}")
    print(
        "| backend | wall min / median (ms) | CPU min / median (ms) | speed vs " + base + " (wall min, median) "
        "| same label | mIoU delta |"
    )
    print("|---|---|---|---|---|---|")
    for name in backends:
        lab = labels_of(name)
        same = float(np.concatenate([a == b for a, b in zip(lab, ref)]).mean())
        w, c = np.array(wall[name]) * 1e3, np.array(cpu[name]) * 1e3
        bw = np.array(wall[base]) * 1e3
        print(
            f"| {name} | {w.min():.2f} / {np.median(w):.2f} | {c.min():.2f} / {np.median(c):.2f} "
            f"| {bw.min() / w.min():.2f}x, {np.median(bw) / np.median(w):.2f}x | {same:.4%} "
            f"| {miou(lab) - ref_miou:+.4f} |"
        )


if __name__ == "__main__":
    main()
