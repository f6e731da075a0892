"""Generalisation sweeps: score trained methods on perturbed copies of the evaluation data.

Each method is built and fitted as `lzbench run` builds it, on the --train-on dataset (default: the
evaluation dataset itself), so a cached checkpoint is reused and a missing one is trained first.
It is then scored on the evaluation split of each --datasets dataset (the crops `run` scores),
perturbed in turn by:
  density         a seeded random share of each cloud's points (x1, 0.5, 0.25, 0.1)
  range_noise     Gaussian range noise along each point's ray from the sensor (0, 0.02, 0.05, 0.10 m)
  intensity_gain  intensity times a gain, clipped to the common [0, 1] scale (0.1, 1, 10)
  sensor          the same dataset generated with another sensor (vlp16, avia, als), where its
                  generator offers that; a point it cannot make is listed under "skipped" with why
Every method sees the same perturbed clouds (seeded by seed, dataset and crop). Writes
OUT/sweep.json (one record per method x training dataset x dataset x seed x perturbation value:
metrics, share of the labelled points scored, per-crop confusion matrices; docs/sweeps.md),
rewritten after every record; an existing one is kept unless --resume (continue it) or --force.

examples:
  lzbench sweep --methods cenet-ortho,scherer --datasets holyrood-paradise-sim --scale quick --out runs/sweep
  lzbench sweep --methods scherer --datasets hkairport-amtown-sim --perturb density,intensity_gain \\
      --density 1,0.5 --out runs/sweep-scherer
  lzbench sweep --methods cenet-ortho --train-on holyrood-paradise-sim --datasets semantickitti:data/tile \\
      --perturb range_noise --range-noise 0,0.05 --out runs/sweep-tile --resume
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def _numbers(text: str) -> list[float]:
    from lzbench.cliargs import finite_float

    out = [finite_float(t.strip()) for t in text.split(",") if t.strip()]
    if not out:
        raise argparse.ArgumentTypeError(f"expected a comma list of numbers, got {text!r}")
    return out


def _names(text: str) -> list[str]:
    out = [t.strip() for t in text.split(",") if t.strip()]
    if not out:
        raise argparse.ArgumentTypeError(f"expected a comma list of names, got {text!r}")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lzbench.cliargs import positive_int
    from lzbench.commands.run import add_metric_mode_argument, add_seed_arguments, add_selection_argument
    from lzbench.pipeline.perturb import DEFAULT_VALUES, NAMES

    def shown(name: str) -> str:
        return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in DEFAULT_VALUES[name])

    p.add_argument("--methods", default=None, help="comma list or globs (default: every registered method)")
    p.add_argument(
        "--datasets",
        default=None,
        help="evaluation datasets, comma list; real data as semantickitti:PATH (default: the three synthetic presets)",
    )
    p.add_argument(
        "--train-on",
        default=None,
        metavar="A[,B,...]",
        help="fit (or load) each method on these datasets and score it on every --datasets dataset "
        "(default: each evaluation dataset is its own training dataset)",
    )
    p.add_argument(
        "--perturb",
        default=",".join(NAMES),
        metavar="P[,P,...]",
        help=f"perturbations to sweep: {', '.join(NAMES)} (default: all)",
    )
    p.add_argument("--density", type=_numbers, default=None, help=f"shares of points kept (default {shown('density')})")
    p.add_argument(
        "--range-noise",
        type=_numbers,
        default=None,
        metavar="SIGMAS",
        help=f"range noise standard deviations in metres (default {shown('range_noise_m')})",
    )
    p.add_argument("--gain", type=_numbers, default=None, help=f"intensity gains (default {shown('intensity_gain')})")
    p.add_argument("--sensors", type=_names, default=None, help=f"sensors to swap in (default {shown('sensor')})")
    p.add_argument("--scale", default=None, help="smoke | quick | paper (default: quick)")
    add_seed_arguments(p, "several seeds")
    p.add_argument(
        "--backend",
        default=None,
        help="backend of the learned methods (default: torch, eager); the others run as their own code",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="METHOD.OPTION=VALUE",
        dest="options",
        help="a method option, as `lzbench run --set` takes it (part of the checkpoint key); repeatable",
    )
    add_metric_mode_argument(p)
    add_selection_argument(p)
    p.add_argument("--out", type=Path, required=True, help="folder for sweep.json (created)")
    p.add_argument("--resume", action="store_true", help="continue the sweep in OUT, skipping its records")
    p.add_argument("--force", action="store_true", help="replace an existing OUT/sweep.json")
    p.add_argument("--retrain", action="store_true", help="ignore cached checkpoints and fit again")
    p.add_argument("--threads", type=positive_int, default=None, help="intra-op threads (default: usable CPUs)")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda when available)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from lzbench.envinfo import usable_cores
    from lzbench.errors import LzbenchError
    from lzbench.experiment import Experiment, parse_set, resolve
    from lzbench.registry import list_methods
    from lzbench.runner import DEFAULT_DATASETS
    from lzbench.runner.sweep import Sweep, SweepConfig, parse_perturbations

    if args.resume and args.force:
        raise LzbenchError("--resume continues OUT/sweep.json and --force replaces it: give one of them")
    perturbations = parse_perturbations(args.perturb)
    seeds = args.seeds if args.seeds is not None else [args.seed if args.seed is not None else 0]
    exp = resolve(
        Experiment(
            methods=[args.methods] if args.methods else None,
            datasets=[args.datasets] if args.datasets else None,
            scale=args.scale,
            seeds=seeds,
            metric_mode=args.metric_mode,
            selection=args.selection,
            train_on=[args.train_on] if args.train_on else None,
        ),
        parse_set(args.options),
        default_methods=list_methods(),
        default_datasets=DEFAULT_DATASETS,
        what="sweep",
    )
    values: dict[str, Any] = {
        "density": args.density,
        "range_noise_m": args.range_noise,
        "intensity_gain": args.gain,
        "sensor": args.sensors,
    }
    for name, given in values.items():
        if given and name not in perturbations:
            raise LzbenchError(f"values for {name} were given, but --perturb {args.perturb} does not sweep it")
    from lzbench.nn.trainer import resolve_device

    device = resolve_device(args.device).type  # "auto": cuda when there is one
    config = SweepConfig(
        methods=list(exp.methods),
        datasets=list(exp.datasets),
        train_on=list(exp.train_on) if exp.train_on else None,
        perturbations=perturbations,
        values={k: v for k, v in values.items() if v},
        scale=exp.scale,
        seeds=list(exp.seeds),
        backend=args.backend,
        metric_mode=exp.metric_mode,
        selection=exp.selection,
        device=device,
        threads=args.threads or usable_cores(),
        out=args.out,
        force=args.force,
        resume=args.resume,
        retrain=args.retrain,
        progress=not args.no_progress,
        options=exp.options,
    )
    doc = Sweep(config).run()
    print(f"sweep: {args.out / 'sweep.json'} ({len(doc['records'])} records, {len(doc['skipped'])} skipped)")
    for s in doc["skipped"]:
        print(f"skipped: {s['method']} / {s['dataset']} / {s['perturbation']} {s['value']}: {s['reason']}")
    return 0
