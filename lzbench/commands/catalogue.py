"""List the cached checkpoints: method, training dataset, scale, seed, options, fit metrics, size, path.

Reads only each file's metadata, without pickle (lzbench.checkpoints.read_checkpoint_meta), from the
cache's checkpoints/ folder ($LZBENCH_CACHE, else ~/.cache/lzbench) or --dir. A file that cannot be
read is listed with the reason. `lzbench predict --method M --trained-on D` resolves through the
same cache; `lzbench predict --checkpoint PATH` uses any listed file.

examples:
  lzbench checkpoints
  lzbench checkpoints --json --method cenet-ortho
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dir", type=Path, default=None, help="folder of checkpoints (default: CACHE/checkpoints)")
    p.add_argument("--method", help="only this method")
    p.add_argument("--dataset", help="only checkpoints trained on this dataset")
    p.add_argument("--json", action="store_true", help="print JSON records instead of a table")


def _metric(row: dict[str, Any]) -> str:
    metrics = row.get("metrics") or {}
    for key in ("best_val_miou", "val_miou", "miou", "train_miou"):
        if isinstance(metrics.get(key), int | float):
            return f"{key} {metrics[key]:.3f}"
    return next((f"{k} {v:.3f}" for k, v in metrics.items()), "-")


def run(args: argparse.Namespace) -> int:
    from lzbench.checkpoints import list_checkpoints
    from lzbench.fsutil import cache_dir

    folder = args.dir or cache_dir() / "checkpoints"
    rows = list_checkpoints(folder)
    if args.method:
        rows = [r for r in rows if r.get("method") == args.method]
    if args.dataset:
        rows = [r for r in rows if r.get("dataset") == args.dataset]
    if args.json:
        json.dump(rows, sys.stdout, indent=2, default=str)
        print()
        return 0
    if not rows:
        print(f"no checkpoints in {folder}")
        return 0
    print(f"{len(rows)} checkpoint(s) in {folder}")
    for r in rows:
        size = f"{r['size_bytes'] / 1e6:.1f} MB"
        if r.get("error"):
            print(f"  UNREADABLE  {r['path']}  ({size}): {r['error']}")
            continue
        given = r.get("given_options") or {}
        opts = ", ".join(f"{k}={v}" for k, v in given.items()) or "preset options"
        print(
            f"  {r['method']:<16} {str(r['dataset']):<24} {r['scale']:<6} seed {r['seed']:<3} {_metric(r):<22} "
            f"{size:>8}  {opts}"
        )
        print(f"    {r['path']}")
    return 0
