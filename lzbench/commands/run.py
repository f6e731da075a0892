"""Run the benchmark: fit each method on each dataset, evaluate it under each backend, write OUT/.

Writes OUT/results.json (rewritten after every finished cell), per-frame timings in OUT/timings/,
the evaluated clouds in OUT/eval/ and the predictions in OUT/predictions/ (SemanticKITTI layout).
Checkpoints are cached, so re-running does not retrain; --resume skips finished cells.
OUT is locked (OUT/.lock) for the whole run: a second run, merge or report on it exits at once,
naming the process that holds it; an OUT that cannot be written fails before any data or fitting.
Timing definitions (paper eqs. 6-8 and the honest end-to-end figure): docs/running.md.

An experiment config (--config, YAML: methods, datasets, backends, scale, seeds, metric_mode and
per-method options; docs/configs.md) gives the settings; flags given on the command line override
it, and --set METHOD.OPTION=VALUE overrides its options. --dump-config prints the resolved config
and exits; results.json stores it as "config". Method options key the checkpoints as `lzbench
train` keys them, so `train --set X` then `run --set X` evaluates that checkpoint without training.
Each seed of --seeds is its own data, training, checkpoint and records. The log names the data
folder and the checkpoint of every method, dataset and seed.

examples:
  lzbench run --scale smoke --datasets holyrood-paradise-sim --out runs/smoke
  lzbench run --methods 'cenet-*' --backend torch,cpu-bf16,onnxruntime --out runs/cenet --resume
  lzbench run --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT --out runs/shard-$SLURM_ARRAY_TASK_ID
  lzbench run --config docs/configs/example.yaml --out runs/example
  lzbench run --config docs/configs/example.yaml --seeds 0,1 --set cenet-ortho.width=0.25 --dump-config
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lzbench.experiment import Experiment


def _shard(text: str) -> tuple[int, int]:
    from lzbench.errors import LzbenchError
    from lzbench.runner import parse_shard

    try:
        return parse_shard(text)
    except LzbenchError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def seeds_arg(text: str) -> list[int]:
    from lzbench.errors import LzbenchError
    from lzbench.experiment import parse_seeds

    try:
        return parse_seeds(text)
    except LzbenchError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_seed_arguments(p: argparse.ArgumentParser, several: str = "several seeds: every cell once per seed") -> None:
    """--seed / --seeds, the same on `run`, `train` and `sweep`."""
    from lzbench.cliargs import non_negative_int

    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=non_negative_int, default=None, help="one seed (default: 0)")
    seeds.add_argument("--seeds", type=seeds_arg, default=None, metavar="S,S,...", help=several)


def add_metric_mode_argument(p: argparse.ArgumentParser) -> None:
    """--metric-mode, the same on `run` and `sweep`."""
    p.add_argument(
        "--metric-mode",
        default=None,
        choices=["strict", "reference"],
        help="strict: predicting 'unlabeled' is an error (default); reference: the paper code's ioueval",
    )


def add_selection_argument(p: argparse.ArgumentParser) -> None:
    """--selection, the same on `run`, `train` and `sweep` (the names: lzbench.pipeline.holdout.SELECTIONS)."""
    from lzbench.pipeline.holdout import SELECTIONS

    p.add_argument(
        "--selection",
        default=None,
        choices=list(SELECTIONS),
        help="where learned methods select epochs, thresholds and statistics: holdout (default: the far end of "
        "each training sequence, spatially separate from the part it fits on, lzbench.pipeline.holdout), "
        "holdout-matched (a band of the same size placed where its class mix matches the fit side's) or val "
        "(the paper's practice: the evaluation split); marked in every record and table",
    )


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """--config, --set and --dump-config: the same on `run` and `train`."""
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="experiment config (YAML; docs/configs.md); flags given here override its settings",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="METHOD.OPTION=VALUE",
        dest="options",
        help="a method option over the scale's preset and the config's options, e.g. --set cenet-ortho.width=0.5 "
        "(repeatable; OPTION=VALUE sets it for every method of the command). Values are YAML (0.5, true, "
        "nearest, [1, 2]); options are part of the checkpoint key",
    )
    add_selection_argument(p)
    p.add_argument("--dump-config", action="store_true", help="print the resolved config (YAML) and exit")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lzbench.backends import backends_help
    from lzbench.cliargs import positive_int
    from lzbench.results import NO_NETWORK

    p.add_argument(
        "--methods",
        default=None,
        help="comma list or globs, e.g. 'scherer,cenet-*' (default: every registered method)",
    )
    p.add_argument(
        "--datasets",
        default=None,
        help="comma list; real data as semantickitti:PATH (default: the three synthetic presets)",
    )
    p.add_argument(
        "--train-on",
        default=None,
        metavar="D[,D...]",
        help="fit each method on these datasets and evaluate it on each of --datasets (a dataset with only a "
        "val split is a valid evaluation target); A+B fits one model on A and B together (a mixture, "
        "docs/running.md); default: each dataset is fitted on itself",
    )
    p.add_argument("--scale", default=None, help="smoke | quick | paper (default: quick)")
    p.add_argument(
        "--backend",
        "--backends",
        dest="backends",
        default=None,
        help=f"comma list of {backends_help()} (default: torch); methods without a network run once, "
        f"as their own code, recorded under backend {NO_NETWORK!r}",
    )
    add_seed_arguments(p)
    add_config_arguments(p)
    p.add_argument("--out", type=Path, default=None, help="run folder (required, except with --dump-config)")
    p.add_argument("--resume", action="store_true", help="continue a run in OUT, skipping finished cells")
    p.add_argument("--force", action="store_true", help="recompute the cells even if OUT holds them")
    p.add_argument("--retrain", action="store_true", help="ignore cached checkpoints and fit again")
    p.add_argument(
        "--shard",
        type=_shard,
        default=(0, 1),
        metavar="I/N",
        help="run share I of N (0 <= I < N) of the (method, dataset) groups; combine with 'lzbench merge'",
    )
    p.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help="intra-op threads for torch and onnxruntime (default: the CPUs this process may use)",
    )
    add_metric_mode_argument(p)
    p.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda when available) for training")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def experiment_from_args(args: argparse.Namespace, methods: str | None, datasets: str | None) -> Experiment:
    """The config file (if any) with the flags given on the command line over it (`lzbench.experiment`)."""
    from lzbench.experiment import Experiment, load_experiment, merge

    seeds = args.seeds if args.seeds is not None else None if args.seed is None else [args.seed]
    backends = getattr(args, "backends", None)  # `lzbench train` has none
    flags = Experiment(
        methods=[methods] if methods else None,
        datasets=[datasets] if datasets else None,
        backends=[b.strip() for b in backends.split(",") if b.strip()] if backends else None,
        scale=args.scale,
        seeds=seeds,
        metric_mode=getattr(args, "metric_mode", None),
        selection=getattr(args, "selection", None),
        train_on=[args.train_on] if getattr(args, "train_on", None) else None,
    )
    return merge(load_experiment(args.config) if args.config else Experiment(), flags)


def run(args: argparse.Namespace) -> int:
    from lzbench.envinfo import usable_cores
    from lzbench.errors import LzbenchError
    from lzbench.experiment import parse_set, resolve
    from lzbench.nn.distributed import DistContext
    from lzbench.registry import list_methods
    from lzbench.runner import DEFAULT_DATASETS, Benchmark, RunConfig

    if DistContext.from_env().distributed:  # every rank would run (and write) the whole matrix
        raise LzbenchError(
            "`lzbench run` runs in one process; under torchrun use `lzbench train` to train, "
            "then `lzbench run` alone to evaluate (docs/running.md)"
        )
    exp = resolve(
        experiment_from_args(args, args.methods, args.datasets),
        parse_set(args.options),
        default_methods=list_methods(),
        default_datasets=DEFAULT_DATASETS,
        what="run",
    )
    if args.dump_config:
        print(exp.to_yaml(), end="")
        return 0
    if args.out is None:
        raise LzbenchError("`lzbench run` needs --out (the run folder)")
    from lzbench.nn.trainer import resolve_device

    device = resolve_device(args.device).type  # "auto": cuda when there is one
    config = RunConfig(
        methods=list(exp.methods),
        datasets=list(exp.datasets),
        backends=list(exp.backends),
        scale=exp.scale,
        seed=exp.seeds[0],
        seeds=list(exp.seeds),
        options=exp.options,
        experiment=exp.as_dict(),
        out=args.out,
        resume=args.resume,
        force=args.force,
        retrain=args.retrain,
        shard=args.shard,
        threads=args.threads or usable_cores(),
        metric_mode=exp.metric_mode,
        selection=exp.selection,
        train_on=list(exp.train_on) if exp.train_on else None,
        device=device,
        progress=not args.no_progress,
    )
    doc = Benchmark(config).run()
    failed = [r for r in doc["runs"] if r.get("status") == "parity-failed"]
    errors = doc.get("failures", [])
    print(f"results: {args.out / 'results.json'} ({len(doc['runs'])} records)")
    for r in failed:
        p = r["parity"]
        print(
            f"PARITY FAILED: {_cell(r)}: label agreement {p['label_agreement']:.4%}, mIoU delta {p['miou_delta']:.4f}"
        )
    for sk in doc.get("skipped", []):
        print(f"skipped: {_cell(sk)}: {sk['reason']}")
    for f in errors:
        print(f"FAILED: {_cell(f)}: {f['error']}")
    return 1 if failed or errors else 0


def _cell(entry: dict[str, Any]) -> str:
    return f"{entry['method']} / {entry.get('dataset')} / {entry['backend']} / seed {entry.get('seed', 0)}"
