"""The benchmark runner: methods x datasets x backends -> a run folder (`lzbench.results.RunFolder`).

In the style of timm's benchmark.py, one job per module, each producing a flat block of the record:

    plan.py       the cells (method x dataset x seed x backend), their order, shards, name resolution
    sources.py    the clouds a method sees (map crops or raw scans, from the pipeline)
    fit.py        build a method for a dataset; fit it, or load the checkpoint cached under a hash
                  of (method config, dataset card, seed, scale)                          -> "fit"
    evaluate.py   validation frames through prepare / network (a backend) / finish, timed per step;
                  confusion matrix, per-material accuracy, landing sites, backend parity
                                                              -> "metrics", "sites", "timing", "parity"
    store.py      results.json of a run in progress: refuse to overwrite, resume, save per cell
    benchmark.py  the orchestration
    merge.py      shard outputs into one run folder (`lzbench merge`)
"""

from lzbench.runner.benchmark import Benchmark, RunConfig
from lzbench.runner.evaluate import EvalResult, EvalRunner, NotDeployable, Stages, deploy, parity
from lzbench.runner.fit import BuiltMethod, FitRunner, build_method, checkpoint_key, keyed_card, load_checkpoint_method
from lzbench.runner.merge import merge_runs
from lzbench.runner.plan import DEFAULT_DATASETS, Cell, parse_shard, plan_cells, resolve_names, shard_cells
from lzbench.runner.sources import DataSource, EvalItem, PipelineSource

__all__ = [
    "DEFAULT_DATASETS",
    "Benchmark",
    "BuiltMethod",
    "Cell",
    "DataSource",
    "EvalItem",
    "EvalResult",
    "EvalRunner",
    "FitRunner",
    "NotDeployable",
    "PipelineSource",
    "RunConfig",
    "Stages",
    "build_method",
    "checkpoint_key",
    "deploy",
    "keyed_card",
    "load_checkpoint_method",
    "merge_runs",
    "parity",
    "parse_shard",
    "plan_cells",
    "resolve_names",
    "shard_cells",
]
