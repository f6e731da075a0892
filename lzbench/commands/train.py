"""Fit one method on one dataset and cache its checkpoint, where `lzbench run` will find it.

`lzbench run` trains what it has no checkpoint for, in one process. This command trains ahead of
it, and is the one to start under torchrun to train on several GPUs (or CPU processes) with
DistributedDataParallel: each process takes its share of every epoch's batches (batch_size is per
process), rank 0 validates and writes the checkpoint. The checkpoint's key is the one `lzbench run`
computes (method settings, dataset, scale, seed), so the next `lzbench run` evaluates it without
training; its `fit` record (in results.json) says how many processes trained it (world_size).
Methods that train without lzbench's Trainer (convpoint, scherer) run in one process only.

examples:
  lzbench train cenet-ortho --dataset holyrood-paradise-sim --scale quick
  torchrun --standalone --nproc_per_node=4 -m lzbench train cenet-ortho \\
      --dataset holyrood-paradise-sim --scale paper --device cuda
  lzbench run --methods cenet-ortho --datasets holyrood-paradise-sim --scale paper --out runs/paper
  lzbench train cenet-ortho --dataset holyrood-paradise-sim --set width=1.0 --set size=300
"""

from __future__ import annotations

import argparse
import json

from lzbench.cliargs import non_negative_int, positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("method", help="registered method name")
    p.add_argument("--dataset", required=True, help="dataset name; real data as semantickitti:PATH")
    p.add_argument("--scale", default="quick", help="smoke | quick | paper (default: quick)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument(
        "--device",
        default="auto",
        help="cpu, cuda or auto (default); under torchrun each process takes the GPU of its LOCAL_RANK",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="options",
        help="a method option over the scale's settings, e.g. --set width=1.0 --set epochs=2 "
        "(repeatable; values are Python literals). The options are part of the checkpoint key, "
        "so `lzbench run` does not pick such a checkpoint up; `lzbench export` takes it",
    )
    p.add_argument("--retrain", action="store_true", help="train even if a cached checkpoint exists")
    p.add_argument("--threads", type=positive_int, default=None, help="intra-op threads per process")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def parse_options(items: list[str]) -> dict:
    """KEY=VALUE pairs; values as Python literals (1.0, True, 'nearest'), else as plain strings."""
    import ast

    from lzbench.errors import LzbenchError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise LzbenchError(f"--set wants KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key.strip()] = value
    return out


def run(args: argparse.Namespace) -> int:
    from lzbench.errors import LzbenchError
    from lzbench.fsutil import cache_dir
    from lzbench.nn.distributed import DistContext
    from lzbench.nn.trainer import resolve_device
    from lzbench.registry import create_dataset, get_method_class
    from lzbench.runner import FitRunner, PipelineSource, build_method
    from lzbench.scales import get_scale
    from lzbench.timing import fix_threads

    ctx = DistContext.from_env()
    method_cls = get_method_class(args.method)
    if ctx.distributed and not method_cls.distributed:
        raise LzbenchError(
            f"{args.method} does not train with lzbench's Trainer, so it cannot train under "
            f"torchrun ({ctx.world_size} processes); run `lzbench train {args.method}` alone"
        )
    scale = get_scale(args.scale)
    fix_threads(args.threads)
    device = ctx.device_for(resolve_device(args.device))
    ctx.setup(device)  # join the process group before any rank touches the data
    dataset = create_dataset(args.dataset, scale=args.scale, seed=args.seed)
    if ctx.is_main:  # one process generates or checks the data; the others wait, then read it
        dataset.ensure_ready(progress=not args.no_progress)
    ctx.barrier()
    dataset.ensure_ready(progress=False)
    # the same build (and so the same checkpoint key) as `lzbench run`; bad options raise OptionError
    built = build_method(args.method, dataset, scale, args.seed, str(device), parse_options(args.options))
    source = PipelineSource()
    train = [i.cloud for i in source.items(dataset, built.method.input, "train", scale, args.seed)]
    val = [i.cloud for i in source.items(dataset, built.method.input, "val", scale, args.seed)]
    fitter = FitRunner(
        cache_dir() / "checkpoints", args.retrain, not args.no_progress and ctx.is_main, save=ctx.is_main
    )
    fit = fitter.run(built, train, val)
    ctx.barrier()  # the checkpoint is on disk before any rank exits
    if ctx.is_main:
        summary = {
            k: fit.get(k)
            for k in ("checkpoint", "cached", "best_val_miou", "best_epoch", "epochs", "seconds", "world_size")
        }
        print(
            json.dumps(
                {"method": args.method, "dataset": args.dataset, "scale": args.scale, "data": dataset.kind, **summary},
                indent=1,
            )
        )
    return 0
