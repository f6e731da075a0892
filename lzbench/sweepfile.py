"""sweep.json, the document of a generalisation sweep: the one owner of its format (docs/sweeps.md).

    {"schema": "lzbench-sweep/1", "kind": "sweep", "scale", "metric_mode", "seeds", "perturbations",
     "records": [{"method", "dataset", "train_dataset", "seed", "perturbation", "value",
                  "metrics": {"miou", "unsafe_lz_rate", "accuracy", ...}, "share_scored", ...}, ...],
     "skipped": [{"method", "dataset", "train_dataset", "seed", "perturbation", "value", "reason"}, ...],
     "env": {...}}

`perturbation` is a sweep.json name of `lzbench.pipeline.perturb.NAMES` (density, range_noise_m,
intensity_gain, sensor); `value` a number (the density factor, the noise sigma in m, the gain) or,
for sensor, a name. `new_sweep`, `write_sweep`, `read_sweep`, `find_sweep` and `point_key` are the
only code that knows the format: `lzbench sweep` (lzbench.runner.sweep) writes and resumes through
them, the report (lzbench.report.sweep) reads through them. Files written before the schema field
(no "schema"; records without "train_dataset" or "seed") read as trained on their own dataset, seed 0.

One sweep point (`point_key`) is one record: a point found twice in a file is an error naming both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lzbench.errors import DataError
from lzbench.fsutil import read_json, write_json
from lzbench.pipeline.perturb import NAMES, SENSOR

SCHEMA = "lzbench-sweep/1"
KIND = "sweep"
SWEEP_FILE = "sweep.json"
PERTURBATIONS = tuple(NAMES.values())  # the sweep.json names, in the order of `lzbench sweep --perturb`
RATE_METRICS = ("miou", "unsafe_lz_rate", "accuracy")  # checked to be rates in [0, 1] (or null)

PointKey = tuple[str, str, str, int, str, str]


def point_key(rec: dict[str, Any]) -> PointKey:
    """(method, dataset, training dataset, seed, perturbation, value): what makes a record one sweep
    point. A record without `train_dataset` was trained on its own dataset, one without `seed` is seed 0."""
    value = rec["value"]
    shown = repr(float(value)) if isinstance(value, int | float) else str(value)
    return (
        str(rec["method"]),
        str(rec["dataset"]),
        str(rec.get("train_dataset") or rec["dataset"]),
        int(rec.get("seed") or 0),
        str(rec["perturbation"]),
        shown,
    )


def find_sweep(path: str | Path) -> Path | None:
    """The sweep.json a report argument names: the file itself, or a folder's sweep.json."""
    p = Path(path)
    if p.is_dir():
        p = p / SWEEP_FILE
    return p if p.name == SWEEP_FILE and p.is_file() else None


# ---- writing ------------------------------------------------------------------------------------------
def new_sweep(
    *,
    scale: str,
    metric_mode: str,
    seeds: Sequence[int],
    perturbations: dict[str, list[Any]],
    records: list[dict[str, Any]],
    skipped: list[dict[str, Any]],
    env: dict[str, Any],
) -> dict[str, Any]:
    """A sweep document: records and skipped points in the order they were made."""
    return {
        "schema": SCHEMA,
        "kind": KIND,
        "scale": scale,
        "metric_mode": metric_mode,
        "seeds": [int(s) for s in seeds],
        "perturbations": perturbations,
        "records": records,
        "skipped": skipped,
        "env": env,
    }


def write_sweep(path: str | Path, doc: dict[str, Any]) -> Path:
    """Write a sweep document atomically (a reader, or a resumed sweep, never sees half a file)."""
    if doc.get("schema") != SCHEMA:
        raise ValueError(f"not a sweep document (schema {doc.get('schema')!r})")
    write_json(path, doc)
    return Path(path)


# ---- reading ------------------------------------------------------------------------------------------
def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_point(path: Path, entry: str, rec: Any) -> tuple[dict[str, Any], str]:
    """The fields every record and skipped point has: the entry with train_dataset and seed filled
    in, and how an error names it."""
    if not isinstance(rec, dict):
        raise DataError(path, f"{entry} is a {type(rec).__name__}, not an object")
    for key in ("method", "dataset", "perturbation"):
        if not isinstance(rec.get(key), str) or not rec[key]:
            raise DataError(path, f"{entry} has no {key!r} (a non-empty string)")
    where = f"{entry} ({rec['method']}/{rec['dataset']}/{rec['perturbation']})"
    if rec["perturbation"] not in PERTURBATIONS:
        raise DataError(path, f"{where}: unknown perturbation; known: {', '.join(PERTURBATIONS)}")
    value = rec.get("value")
    if rec["perturbation"] == SENSOR:
        if not isinstance(value, str) or not value:
            raise DataError(path, f"{where}: value {value!r} is not a sensor name")
    elif not _number(value):
        raise DataError(path, f"{where}: value {value!r} is not a finite number")
    train = rec.get("train_dataset")
    if train is not None and (not isinstance(train, str) or not train):
        raise DataError(path, f"{where}: train_dataset is {train!r}, not a dataset name")
    seed = rec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise DataError(path, f"{where}: seed is {seed!r}, not a whole number >= 0")
    return {**rec, "train_dataset": train or rec["dataset"], "seed": seed}, where


def _check_record(path: Path, i: int, rec: Any) -> dict[str, Any]:
    rec, where = _check_point(path, f"records[{i}]", rec)
    metrics = rec.get("metrics")
    if not isinstance(metrics, dict):
        raise DataError(path, f"{where}: metrics is not an object")
    for key in RATE_METRICS:
        v = metrics.get(key)
        if v is not None and not _number(v):
            raise DataError(path, f"{where}: metrics.{key} is {v!r}, not a number")
        if v is not None and not 0.0 <= v <= 1.0:
            raise DataError(path, f"{where}: metrics.{key} = {v} is not a rate in [0, 1]")
    share = rec.get("share_scored")
    if share is not None and not _number(share):
        raise DataError(path, f"{where}: share_scored is {share!r}, not a number")
    return rec


def read_sweep(path: str | Path) -> dict[str, Any]:
    """Parse and check one sweep.json; its records and skipped points have train_dataset and seed.

    Bad input (not JSON, another schema, a malformed record, one sweep point twice) raises
    DataError naming the file and the problem."""
    p = Path(path)
    doc = read_json(p)
    if not isinstance(doc, dict) or not isinstance(doc.get("records"), list):
        raise DataError(p, "not a sweep document: expected an object with a 'records' list")
    if doc.get("schema", SCHEMA) != SCHEMA:
        raise DataError(p, f"schema is {doc.get('schema')!r}, expected {SCHEMA!r}")
    skipped = doc.get("skipped", [])
    if not isinstance(skipped, list):
        raise DataError(p, "'skipped' is not a list of sweep points")
    records = [_check_record(p, i, r) for i, r in enumerate(doc["records"])]
    seen: dict[PointKey, int] = {}
    for i, r in enumerate(records):
        key = point_key(r)
        if key in seen:
            raise DataError(p, f"records[{seen[key]}] and records[{i}] are the same sweep point {key}")
        seen[key] = i
    points = [_check_point(p, f"skipped[{i}]", s)[0] for i, s in enumerate(skipped)]
    return {**doc, "records": records, "skipped": points}
