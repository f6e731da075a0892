"""Run the benchmark: fit each method on each dataset, evaluate it under each backend, write OUT/.

Writes OUT/results.json (rewritten after every finished cell), per-frame timings in OUT/timings/,
the evaluated clouds in OUT/eval/ and the predictions in OUT/predictions/ (SemanticKITTI layout).
Checkpoints are cached, so re-running does not retrain; --resume skips finished cells.
OUT is locked (OUT/.lock) for the whole run: a second run, merge or report on it exits at once,
naming the process that holds it; an OUT that cannot be written fails before any data or fitting.
Timing definitions (paper eqs. 6-8 and the honest end-to-end figure): docs/running.md.

examples:
  lzbench run --scale smoke --datasets holyrood-paradise-sim --out runs/smoke
  lzbench run --methods 'cenet-*' --backend torch,cpu-bf16,onnxruntime --out runs/cenet --resume
  lzbench run --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT --out runs/shard-$SLURM_ARRAY_TASK_ID
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _shard(text: str) -> tuple[int, int]:
    from lzbench.errors import LzbenchError
    from lzbench.runner import parse_shard

    try:
        return parse_shard(text)
    except LzbenchError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lzbench.backends import backends_help
    from lzbench.cliargs import non_negative_int, positive_int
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
    p.add_argument("--scale", default="quick", help="smoke | quick | paper (default: quick)")
    p.add_argument(
        "--backend",
        "--backends",
        dest="backends",
        default="torch",
        help=f"comma list of {backends_help()} (default: torch); methods without a network run once, "
        f"as their own code, recorded under backend {NO_NETWORK!r}",
    )
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--out", type=Path, required=True, help="run folder")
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
    p.add_argument(
        "--metric-mode",
        default="strict",
        choices=["strict", "reference"],
        help="strict: predicting 'unlabeled' is an error (default); reference: the paper code's ioueval",
    )
    p.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda when available) for training")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from lzbench.envinfo import usable_cores
    from lzbench.errors import LzbenchError
    from lzbench.nn.distributed import DistContext
    from lzbench.registry import list_datasets, list_methods
    from lzbench.runner import DEFAULT_DATASETS, Benchmark, RunConfig, resolve_names
    from lzbench.scales import get_scale

    if DistContext.from_env().distributed:  # every rank would run (and write) the whole matrix
        raise LzbenchError(
            "`lzbench run` runs in one process; under torchrun use `lzbench train` to train, "
            "then `lzbench run` alone to evaluate (docs/running.md)"
        )
    get_scale(args.scale)
    methods = resolve_names("method", [args.methods] if args.methods else None, list_methods(), list_methods())
    datasets = resolve_names("dataset", [args.datasets] if args.datasets else None, list_datasets(), DEFAULT_DATASETS)
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    device = args.device
    if device == "auto":
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    config = RunConfig(
        methods=methods,
        datasets=datasets,
        backends=backends,
        scale=args.scale,
        seed=args.seed,
        out=args.out,
        resume=args.resume,
        force=args.force,
        retrain=args.retrain,
        shard=args.shard,
        threads=args.threads or usable_cores(),
        metric_mode=args.metric_mode,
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
            f"PARITY FAILED: {r['method']} / {r['dataset']} / {r['backend']}: label agreement "
            f"{p['label_agreement']:.4%}, mIoU delta {p['miou_delta']:.4f}"
        )
    for sk in doc.get("skipped", []):
        print(f"skipped: {sk['method']} / {sk['dataset']} / {sk['backend']}: {sk['reason']}")
    for f in errors:
        print(f"FAILED: {f['method']} / {f['dataset']} / {f['backend']}: {f['error']}")
    return 1 if failed or errors else 0
