"""Merge run folders (shards of one `lzbench run --shard i/n`) and timing records into one folder.

The merged folder is what the unsharded run would have written: one results.json with every
record, and the timings, predictions and evaluated clouds of every shard.

Nothing the inputs name leaves their folders (file paths with `..`, absolute ones and symbolic
links out are refused); inputs of other scales, seeds or metric modes are refused; the merged
folder is built beside --out and renamed into place, so a failed merge leaves --out as it was.
--out is locked (OUT/.lock) while the merge runs: a second merge, run or report on it exits at once.

example:
  lzbench merge runs/shard-0 runs/shard-1 runs/shard-2 xavier-timing.json --out runs/all
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", type=Path, help="run folders or results files")
    p.add_argument("--out", type=Path, required=True, help="merged run folder (must be new or empty)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out (its other files are kept)")


def run(args: argparse.Namespace) -> int:
    from lzbench.runner import merge_runs

    doc = merge_runs(args.inputs, args.out, args.force)
    print(f"merged {len(args.inputs)} inputs: {len(doc['runs'])} records -> {args.out / 'results.json'}")
    return 0
