"""Read, check and merge results.json files (schema `lzbench-results/1`, docs/contracts.md).

Everything the report and the regression gate know comes through here: one `ResultSet` of
`RunRecord`s, each remembering the file it came from (so eval/predictions paths resolve against
its own run folder) and the environment it ran in (timing-only records carry their own).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lzbench.errors import DataError

SCHEMA = "lzbench-results/1"
DATA_KINDS = ("synthetic", "real")
TIMING_ONLY = "timing-only"

# Fields checked for type when present; the report prints "—" for any that are absent.
_NUMERIC_METRICS = (
    "miou",
    "accuracy",
    "iou_lz",
    "iou_non_lz",
    "correct",
    "points",
    "precision",
    "recall",
    "f1",
    "unsafe_lz_rate",
    "missed_lz_rate",
)
_NUMERIC_TIMING = (
    "crop_ms",
    "projection_ms",
    "network_ms",
    "reprojection_ms",
    "inference_ms",
    "runtime_ms",
    "end_to_end_ms",
    "end_to_end_hz",
    "throughput_pts_s",
    "rate_hz",
    "p50_ms",
    "p90_ms",
    "p99_ms",
    "frames",
    "warmup",
    "points_per_frame",
)
_NUMERIC_SITES = ("unsafe_site_rate", "site_found_rate", "site_offset_m", "crops")


@dataclass
class RunRecord:
    """One record of `runs`, plus where it came from."""

    raw: dict[str, Any]
    source: Path  # the results.json it was read from
    env: dict[str, Any]  # the file's env, or the record's own for timing-only records
    index: int  # position in that file's `runs`

    @property
    def method(self) -> str:
        return str(self.raw["method"])

    @property
    def dataset(self) -> str:
        return str(self.raw.get("dataset") or "—")

    @property
    def backend(self) -> str:
        return str(self.raw["backend"])

    @property
    def data(self) -> str:
        return str(self.raw.get("data") or "—")

    @property
    def scale(self) -> str:
        return str(self.raw.get("scale") or "—")

    @property
    def input(self) -> str:
        return str(self.raw.get("input") or "map-crop")

    @property
    def timing_only(self) -> bool:
        return self.raw.get("kind") == TIMING_ONLY or "metrics" not in self.raw

    @property
    def metrics(self) -> dict[str, Any]:
        return self.raw.get("metrics") or {}

    @property
    def timing(self) -> dict[str, Any]:
        return self.raw.get("timing") or {}

    @property
    def fit(self) -> dict[str, Any]:
        return self.raw.get("fit") or {}

    @property
    def sites(self) -> dict[str, dict[str, Any]]:
        return self.raw.get("sites") or {}

    @property
    def run_dir(self) -> Path:
        return self.source.parent

    @property
    def hardware(self) -> str:
        """What the timing ran on: the timing's own note, else the GPU, else the CPU of its env."""
        hw = self.timing.get("hardware") or self.env.get("gpu") or self.env.get("cpu")
        return str(hw) if hw else "unknown hardware"

    @property
    def commit(self) -> str:
        return str(self.env.get("git_commit") or "unknown")

    @property
    def cell(self) -> tuple[str, str, str]:
        """The regression gate's key."""
        return (self.method, self.dataset, self.backend)

    @property
    def label(self) -> str:
        return f"{self.method}/{self.dataset}/{self.backend}"

    def number(self, section: str, key: str) -> float:
        """A numeric field as float, NaN when absent or null (so tables print '—')."""
        value = (self.raw.get(section) or {}).get(key)
        return math.nan if value is None else float(value)

    def path(self, key: str) -> Path | None:
        """`predictions` or `eval` resolved against the record's run folder."""
        rel = self.raw.get(key)
        return None if not rel else self.run_dir / str(rel)


@dataclass
class ResultSet:
    records: list[RunRecord] = field(default_factory=list)
    sources: list[Path] = field(default_factory=list)
    envs: dict[Path, dict[str, Any]] = field(default_factory=dict)
    created: dict[Path, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    failures: list[dict[str, Any]] = field(default_factory=list)  # the runner's failed cells, with "source"

    @property
    def benchmark(self) -> list[RunRecord]:
        return [r for r in self.records if not r.timing_only]

    @property
    def timing_only(self) -> list[RunRecord]:
        return [r for r in self.records if r.timing_only]

    def values(self, attr: str) -> list[str]:
        """Distinct values of a record attribute (scale, data, hardware, commit), in order of appearance."""
        return list(dict.fromkeys(getattr(r, attr) for r in self.records))


def resolve_results_path(path: str | Path) -> Path:
    """A run folder means its results.json; a file is taken as given."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    if not p.exists():
        raise DataError(p, "results.json not found (give a run folder or a results.json file)")
    return p


def _check_number(path: Path, where: str, key: str, value: Any) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DataError(path, f"{where}: {key} is {value!r}, not a number")


def _check_record(path: Path, i: int, rec: Any) -> None:
    if not isinstance(rec, dict):
        raise DataError(path, f"runs[{i}] is a {type(rec).__name__}, not an object")
    for key in ("method", "backend"):
        if not isinstance(rec.get(key), str) or not rec.get(key):
            raise DataError(path, f"runs[{i}] has no {key!r} (a non-empty string)")
    where = f"runs[{i}] ({rec['method']}/{rec.get('dataset', '—')}/{rec['backend']})"
    timing_only = rec.get("kind") == TIMING_ONLY or "metrics" not in rec
    if timing_only:
        if not isinstance(rec.get("timing"), dict):
            raise DataError(path, f"{where} has neither 'metrics' nor 'timing'")
    else:
        for key in ("dataset", "data", "scale"):
            if not isinstance(rec.get(key), str) or not rec.get(key):
                raise DataError(path, f"{where} has no {key!r} (a non-empty string)")
        if rec["data"] not in DATA_KINDS:
            raise DataError(
                path, f"{where}: data is {rec['data']!r}, expected one of {', '.join(DATA_KINDS)}"
            )
        metrics = rec["metrics"]
        if not isinstance(metrics, dict):
            raise DataError(path, f"{where}: metrics is not an object")
        for key in ("miou", "accuracy"):
            if key not in metrics:
                raise DataError(path, f"{where}: metrics has no {key!r}")
        for key in _NUMERIC_METRICS:
            _check_number(path, where, f"metrics.{key}", metrics.get(key))
        per_material = metrics.get("per_material", {})
        if not isinstance(per_material, dict):
            raise DataError(path, f"{where}: metrics.per_material is not an object")
        for name, entry in per_material.items():
            if not isinstance(entry, dict):
                raise DataError(path, f"{where}: metrics.per_material.{name} is not an object")
            for key in ("points", "accuracy"):
                _check_number(path, where, f"metrics.per_material.{name}.{key}", entry.get(key))
    for section, keys in (("timing", _NUMERIC_TIMING), ("fit", ())):
        value = rec.get(section)
        if value is not None and not isinstance(value, dict):
            raise DataError(path, f"{where}: {section} is not an object")
        for key in keys:
            _check_number(path, where, f"{section}.{key}", (value or {}).get(key))
    sites = rec.get("sites")
    if sites is not None:
        if not isinstance(sites, dict):
            raise DataError(path, f"{where}: sites is not an object")
        for vehicle, entry in sites.items():
            if not isinstance(entry, dict):
                raise DataError(path, f"{where}: sites.{vehicle} is not an object")
            for key in _NUMERIC_SITES:
                _check_number(path, where, f"sites.{vehicle}.{key}", entry.get(key))


def read_results(path: str | Path) -> tuple[dict[str, Any], list[RunRecord]]:
    """Parse and check one results.json; return its top level and its records."""
    p = resolve_results_path(path)
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(p, f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(p, f"cannot read: {exc}") from exc
    if not isinstance(doc, dict):
        raise DataError(p, f"top level is a {type(doc).__name__}, not an object")
    if doc.get("schema") != SCHEMA:
        raise DataError(p, f"schema is {doc.get('schema')!r}, expected {SCHEMA!r}")
    runs = doc.get("runs")
    if not isinstance(runs, list):
        raise DataError(p, "'runs' is missing or not a list")
    env = doc.get("env") or {}
    if not isinstance(env, dict):
        raise DataError(p, "'env' is not an object")
    records = []
    for i, rec in enumerate(runs):
        _check_record(p, i, rec)
        own_env = rec.get("env") if isinstance(rec.get("env"), dict) else None
        records.append(RunRecord(raw=rec, source=p.resolve(), env={**env, **(own_env or {})}, index=i))
    return doc, records


def _identity(r: RunRecord) -> tuple:
    # Two records are the same measurement when all of these agree; the hardware is part of it so
    # timing-only records from other machines sit beside the ones they complement.
    return (r.method, r.dataset, r.backend, r.data, r.scale, r.raw.get("seed"), r.timing_only, r.hardware)


def load_results(paths: str | Path | Sequence[str | Path]) -> ResultSet:
    """Read one or several results.json files (or run folders) and merge their records.

    A record measured twice (same method, dataset, backend, data, scale, seed, hardware) keeps the
    later file's copy, and the merge says so in `warnings`: nothing is dropped silently.
    """
    items: Iterable[str | Path] = [paths] if isinstance(paths, (str, Path)) else paths
    out = ResultSet()
    seen: dict[tuple, int] = {}
    for item in items:
        doc, records = read_results(item)
        src = resolve_results_path(item).resolve()
        if src in out.sources:
            out.warnings.append(f"{src} given twice; read once")
            continue
        out.sources.append(src)
        out.envs[src] = doc.get("env") or {}
        out.created[src] = str(doc.get("updated") or doc.get("created") or "")
        failures = doc.get("failures") or []
        if not isinstance(failures, list):
            raise DataError(src, "'failures' is not a list")
        out.failures += [{**f, "source": str(src)} for f in failures if isinstance(f, dict)]
        for rec in records:
            key = _identity(rec)
            if key in seen:
                old = out.records[seen[key]]
                out.warnings.append(
                    f"{rec.label} ({rec.scale}, {rec.hardware}) appears in {old.source} and "
                    f"{rec.source}; the later one is used"
                )
                out.records[seen[key]] = rec
            else:
                seen[key] = len(out.records)
                out.records.append(rec)
    if not out.sources:
        raise DataError(None, "no results.json given")
    return out
