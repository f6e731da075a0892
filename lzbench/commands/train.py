"""Fit one method on one dataset and cache its checkpoint, where `lzbench run` will find it.

`lzbench run` trains what it has no checkpoint for, in one process. This command trains ahead of
it, and is the one to start under torchrun to train on several GPUs (or CPU processes) with
DistributedDataParallel: each process takes its share of every epoch's batches (batch_size is per
process), rank 0 validates and writes the checkpoint. The checkpoint's key is the one `lzbench run`
computes (method settings, dataset, scale, seed), so the next `lzbench run` evaluates it without
training; its `fit` record (in results.json) says how many processes trained it (world_size).
Methods that train without lzbench's Trainer (convpoint, scherer) run in one process only.

With --config (an experiment config, docs/configs.md) it trains every method x dataset x seed of
the config (the backends are `lzbench run`'s business); METHOD, --dataset, --scale, --seed and
--seeds override the file, and --set OPTION=VALUE (every method) or METHOD.OPTION=VALUE over its
options. One training prints one JSON summary; several print a JSON list of them.

examples:
  lzbench train cenet-ortho --dataset holyrood-paradise-sim --scale quick
  torchrun --standalone --nproc_per_node=4 -m lzbench train cenet-ortho \\
      --dataset holyrood-paradise-sim --scale paper --device cuda
  lzbench run --methods cenet-ortho --datasets holyrood-paradise-sim --scale paper --out runs/paper
  lzbench train cenet-ortho --dataset holyrood-paradise-sim --set width=1.0 --set size=300
  lzbench train --config docs/configs/example.yaml
  lzbench run --config docs/configs/example.yaml --out runs/example    # evaluates those checkpoints
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from lzbench.cliargs import positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lzbench.commands.run import add_config_arguments, add_seed_arguments

    p.add_argument("method", nargs="?", default=None, help="registered method name (or methods: in --config)")
    p.add_argument("--dataset", default=None, help="dataset name; real data as semantickitti:PATH")
    p.add_argument("--scale", default=None, help="smoke | quick | paper (default: quick)")
    add_seed_arguments(p, "train once per seed")
    p.add_argument(
        "--device",
        default="auto",
        help="cpu, cuda or auto (default); under torchrun each process takes the GPU of its LOCAL_RANK",
    )
    add_config_arguments(p)
    p.add_argument("--retrain", action="store_true", help="train even if a cached checkpoint exists")
    p.add_argument("--threads", type=positive_int, default=None, help="intra-op threads per process")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def parse_options(items: list[str]) -> dict[str, Any]:
    """OPTION=VALUE pairs (no method prefix) as a dict; values as `lzbench.experiment.parse_value`."""
    from lzbench.errors import LzbenchError
    from lzbench.experiment import parse_set

    out: dict[str, Any] = {}
    for method, option, value in parse_set(items):
        if method is not None:
            raise LzbenchError(f"--set {method}.{option}: this form names a method; give OPTION=VALUE here")
        out[option] = value
    return out


def run(args: argparse.Namespace) -> int:
    from lzbench.commands.run import experiment_from_args
    from lzbench.errors import LzbenchError
    from lzbench.experiment import parse_set, resolve
    from lzbench.nn.distributed import DistContext
    from lzbench.nn.trainer import resolve_device
    from lzbench.registry import get_method_class
    from lzbench.timing import fix_threads

    exp = resolve(experiment_from_args(args, args.method, args.dataset), parse_set(args.options), what="train")
    if args.dump_config:
        print(exp.to_yaml(), end="")
        return 0
    ctx = DistContext.from_env()
    for name in exp.methods:
        if ctx.distributed and not get_method_class(name).distributed:
            raise LzbenchError(
                f"{name} does not train with lzbench's Trainer, so it cannot train under "
                f"torchrun ({ctx.world_size} processes); run `lzbench train {name}` alone"
            )
    fix_threads(args.threads)
    device = ctx.device_for(resolve_device(args.device))
    ctx.setup(device)  # join the process group before any rank touches the data
    summaries = [
        _train_one(args, ctx, str(device), name, dname, seed, exp.scale, exp.options.get(name, {}), exp.selection)
        for name in exp.methods
        for dname in exp.datasets
        for seed in exp.seeds
    ]
    if ctx.is_main:
        print(json.dumps(summaries[0] if len(summaries) == 1 else summaries, indent=1))
    return 0


def _train_one(
    args: argparse.Namespace,
    ctx: Any,
    device: str,
    name: str,
    dname: str,
    seed: int,
    scale_name: str,
    overrides: dict[str, Any],
    selection: str = "holdout",
) -> dict[str, Any]:
    from lzbench.fsutil import cache_dir
    from lzbench.pipeline.splits import STREAMED_SCALES
    from lzbench.registry import create_dataset
    from lzbench.runner import FitRunner, PipelineSource, build_method
    from lzbench.runner.sources import clouds_of
    from lzbench.scales import get_scale

    scale = get_scale(scale_name)
    dataset = create_dataset(dname, scale=scale_name, seed=seed)
    if ctx.is_main:  # one process generates or checks the data; the others wait, then read it
        dataset.ensure_ready(progress=not args.no_progress)
    ctx.barrier()
    dataset.ensure_ready(progress=False)
    # the same build (and so the same checkpoint key) as `lzbench run`; bad options raise OptionError
    built = build_method(name, dataset, scale, seed, device, overrides, selection)
    # clouds_of: a view that maps each cached crop when it is read (paper scale streams from disk)
    source = PipelineSource(progress=not args.no_progress and ctx.is_main)
    if ctx.distributed and scale.name in STREAMED_SCALES:  # rank 0 fills the crop cache, the others read it
        if ctx.is_main:
            for split in built.splits:
                source.items(dataset, built.method.input, split, scale, seed)
        ctx.barrier()
    # the fit part and the held-out part of the training split (or train and val with --selection val)
    fit_split, select_split = built.splits
    train = clouds_of(source.items(dataset, built.method.input, fit_split, scale, seed))
    val = clouds_of(source.items(dataset, built.method.input, select_split, scale, seed))
    fitter = FitRunner(
        cache_dir() / "checkpoints", args.retrain, not args.no_progress and ctx.is_main, save=ctx.is_main
    )
    fit = fitter.run(built, train, val)
    ctx.barrier()  # the checkpoint is on disk before any rank exits
    summary = {
        k: fit.get(k)
        for k in (
            "checkpoint",
            "cached",
            "best_val_miou",
            "best_epoch",
            "keep",
            "kept_epoch",
            "kept_val_miou",
            "epochs",
            "steps",
            "cut_short",
            "seconds",
            "world_size",
        )
    }
    return {
        "method": name,
        "dataset": dname,
        "scale": scale_name,
        "seed": seed,
        "options": overrides,
        "data": dataset.kind,
        "data_path": str(dataset.root),
        **summary,
    }
