"""Sweep cenet-ortho training settings at the quick scale on the synthetic presets (issue 5).

    python docs/perf/cenet_quick_sweep.py --set epochs=24 --set lr=0.002 [--presets a,b] [--threads 2]

Each run fits `cenet-ortho` (quick settings plus the --set overrides) on the preset's quick training
crops, selects on its validation crops, and prints one JSON line: settings, best val mIoU (point
level, strict), best epoch, per-epoch val mIoU and the process CPU and wall seconds of fit().
The crops are built through the benchmark's own pipeline (lzbench.runner.PipelineSource).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import time

import torch

from lzbench.commands.train import parse_options
from lzbench.registry import create_dataset, create_method
from lzbench.runner import PipelineSource
from lzbench.scales import get_scale

PRESETS = ("holyrood-paradise-sim", "lighthouse-bell412-sim", "hkairport-amtown-sim")


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a method option")
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--method", default="cenet-ortho")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-crops", type=int, default=None, help="training crops (default: the quick scale's)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    overrides = parse_options(args.set)  # the same KEY=VALUE rules as `lzbench train --set`
    scale = get_scale("quick")
    if args.train_crops:
        scale = dataclasses.replace(scale, train_crops=args.train_crops)
    source = PipelineSource()
    for name in args.presets.split(","):
        ds = create_dataset(name, scale="quick", seed=args.seed)
        ds.ensure_ready(progress=False)
        method = create_method(args.method, scale="quick", seed=args.seed, **overrides)
        kind = method.input
        train = [i.cloud for i in source.items(ds, kind, "train", scale, args.seed)]
        val = [i.cloud for i in source.items(ds, kind, "val", scale, args.seed)]
        c0, w0 = cpu_seconds(), time.perf_counter()
        rep = method.fit(train, val, progress=False)
        history = [round(h.get("val_miou", float("nan")), 3) for h in getattr(method, "train_history", [])]
        print(
            json.dumps(
                {
                    "preset": name,
                    "set": overrides,
                    "best_val_miou": round(rep["best_val_miou"], 4),
                    "best_epoch": rep["best_epoch"],
                    "cpu_s": round(cpu_seconds() - c0, 1),
                    "wall_s": round(time.perf_counter() - w0, 1),
                    "history": history,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
