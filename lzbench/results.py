"""The results document and the run folder around it: the one owner of both formats.

A run folder (docs/contracts.md) holds

    results.json                                   the document: schema, env, config, runs, failures, skipped
    eval/<dataset>/<input>/sequences/00/           the clouds a method was scored on (SemanticKITTI)
    predictions/<method>/<dataset>/<backend>/sequences/00/predictions/   its labels
    timings/<method>__<dataset>__<backend>.csv     per-frame timings

Seed 0 (the default) has exactly these paths; another seed N puts its files under a `seed-N`
folder after the dataset (`eval/<dataset>/seed-N/<input>`, `predictions/<method>/<dataset>/seed-N/<backend>`)
and `__seedN` at the end of its timing file's stem, so the seeds of one cell never share a file.

`RunFolder` spells every one of those paths; `read_results`, `write_results`, `load_results` and
`new_document` are the only code that knows the schema. The runner writes through them, and the
report, the regression gate, `lzbench merge` and `lzbench time` read and write through them.

One rule for a measurement found twice (`identity`): inside one file, or across the files one
reads together (a report, a merge), it is an error that names both places. Results are never
dropped or overwritten silently.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from lzbench.errors import DataError
from lzbench.fsutil import read_json, write_json

SCHEMA = "lzbench-results/1"
RESULTS_FILE = "results.json"
DATA_KINDS = ("synthetic", "real")
TIMING_ONLY = "timing-only"  # a record from `lzbench time`: network timing alone, no metrics
FINISHED = ("ok", "parity-failed")  # statuses of a cell that need not be computed again
# The backend field of a cell whose method has no network: it runs once, as its own numpy code.
NO_NETWORK = "numpy"
EVAL_SEQUENCE = "00"  # the one sequence of eval/ and predictions/ folders

# Record fields checked for type when present; the report prints "—" for any that are absent.
METRIC_FIELDS = (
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
TIMING_FIELDS = (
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
SITE_FIELDS = ("unsafe_site_rate", "site_found_rate", "site_offset_m", "crops")
# Files a record names, relative to its run folder.
FILE_FIELDS = ("timing_csv", "predictions", "eval")


def now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


# ---- the run folder ---------------------------------------------------------------------------------
def slug(name: str) -> str:
    """A file-name-safe form of a dataset argument (`semantickitti:/data/x` -> `semantickitti_data_x`).

    Lossy: two names may give one slug; `check_dataset_slugs` refuses such a pair in one run folder.
    """
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "dataset"


def check_dataset_slugs(names: Iterable[str], where: str | Path | None = None) -> None:
    """Refuse two different dataset names that would share one folder of a run folder (`slug`).

    Their eval/, predictions/ and timings/ files would land in one place and belong to whichever
    dataset wrote last. Refused rather than renamed with a hash: the folder of a name must not
    depend on which other names a run (or a later resume or merge) holds.
    """
    seen: dict[str, str] = {}
    for name in dict.fromkeys(names):
        other = seen.setdefault(slug(name), name)
        if other != name:
            raise DataError(
                where,
                f"datasets {other!r} and {name!r} would share the folder name {slug(name)!r} in a run folder "
                "(eval/, predictions/, timings/); run them into separate --out folders that are never merged, "
                "or give one a path of plain characters (e.g. a symbolic link)",
            )


def rel_path_problem(rel: Any) -> str | None:
    """Why `rel` is not a relative path inside a run folder (as results.json stores them), or None."""
    if not isinstance(rel, str) or not rel:
        return "is not a non-empty string"
    if "\0" in rel:
        return "holds a NUL character"
    p = Path(rel)
    if p.is_absolute() or ".." in p.parts:
        return "leaves the run folder (absolute or '..')"
    return None


def _seed_dir(seed: int) -> str:
    """The folder level a seed adds: none for seed 0, so single-seed run folders keep their layout.

    `seed-N` can be neither an input kind nor a backend name, so it never meets a seed-0 path.
    """
    return f"seed-{int(seed)}/" if seed else ""


@dataclass(frozen=True)
class RunFolder:
    """Every path inside a run folder. Relative paths (`*_rel`) are what results.json stores."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def results(self) -> Path:
        return self.root / RESULTS_FILE

    @staticmethod
    def cell_stem(method: str, dataset: str, backend: str, seed: int = 0) -> str:
        return f"{method}__{slug(dataset)}__{backend}" + (f"__seed{int(seed)}" if seed else "")

    @staticmethod
    def eval_rel(dataset: str, input_kind: str, seed: int = 0) -> str:
        # the data itself depends on the seed (a synthetic preset is generated per seed)
        return f"eval/{slug(dataset)}/{_seed_dir(seed)}{input_kind}"

    @staticmethod
    def cross_name(dataset: str, train: str) -> str:
        """The folder name of a cell's dataset: "D" or, trained on another dataset T, "D.from.T"."""
        return f"{dataset}.from.{slug(train)}" if train and train != dataset else dataset

    @staticmethod
    def predictions_rel(method: str, dataset: str, backend: str, seed: int = 0) -> str:
        return f"predictions/{method}/{slug(dataset)}/{_seed_dir(seed)}{backend}"

    @classmethod
    def timing_rel(cls, method: str, dataset: str, backend: str, seed: int = 0) -> str:
        return f"timings/{cls.cell_stem(method, dataset, backend, seed)}.csv"

    def path(self, rel: str) -> Path:
        """`rel` (as results.json stores it) inside this folder; a path that leaves it is refused.

        Refused are absolute paths, `..`, and paths that leave the folder through a symbolic link
        on the way: results files come from other machines and people, and merge and resume write
        where they point.
        """
        problem = rel_path_problem(rel)
        if problem:
            raise DataError(self.results, f"file path {rel!r} {problem}")
        full = self.root / rel
        if not full.resolve().is_relative_to(self.root.resolve()):
            raise DataError(self.results, f"file path {rel!r} leads out of the run folder through a symbolic link")
        return full

    def sequence(self, rel: str) -> Path:
        """The SemanticKITTI sequence folder of an eval/ or predictions/ entry."""
        return self.path(rel) / "sequences" / EVAL_SEQUENCE

    def eval_complete(self, rel: str, frames: int | None = None) -> bool:
        """poses.txt is written last, so its presence marks a complete eval folder."""
        seq = self.sequence(rel)
        if not (seq / "poses.txt").exists():
            return False
        return frames is None or len(list((seq / "velodyne").glob("*.bin"))) == frames

    def prediction_dir(self, rel: str) -> Path:
        return self.sequence(rel) / "predictions"


# ---- records ----------------------------------------------------------------------------------------
def record_seed(rec: dict[str, Any]) -> int:
    """The seed of a record, a failure or a skipped cell (0 where none is written: the default)."""
    seed = rec.get("seed")
    return 0 if seed is None else int(seed)


def cell_key(rec: dict[str, Any]) -> tuple[str, str, str, int, str]:
    """(method, dataset, backend, seed, trained_on) of a record, a failure or a skipped cell.

    The seed is part of it: three seeds of one cell are three records, resumed and merged apart.
    trained_on is "" for a method fitted on the dataset it is evaluated on, else its training
    dataset (`lzbench run --train-on`), so cross-dataset cells are records of their own.
    """
    return (rec["method"], rec.get("dataset") or "", rec["backend"], record_seed(rec), trained_on(rec))


def trained_on(rec: dict[str, Any]) -> str:
    """The training dataset of a record when it is not the evaluated one, else ""."""
    train = rec.get("train_dataset") or ""
    return "" if train == (rec.get("dataset") or "") else str(train)


def _backend_rank(name: str) -> tuple[int, int, str]:
    from lzbench.backends import backend_rank

    # the method's own code first, then the backends in their run order
    return (0, 0, "") if name == NO_NETWORK else (1, *backend_rank(name))


def cell_sort_key(method: str, dataset: str, backend: str, seed: int = 0, train: str = "") -> tuple:
    # a seed's backends stay together (one fit per method, dataset and seed)
    return (method, dataset, train, int(seed), _backend_rank(backend))


def record_sort_key(rec: dict[str, Any]) -> tuple:
    return (rec.get("kind") == TIMING_ONLY, *cell_sort_key(*cell_key(rec)))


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
    def seed(self) -> int:
        return record_seed(self.raw)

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
    def folder(self) -> RunFolder:
        return RunFolder(self.source.parent)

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

    @property
    def identity(self) -> tuple:
        """Two records are the same measurement when these agree (the one duplicate rule).

        Timing-only records also carry their hardware: `lzbench time` on two machines gives two
        measurements of one network.
        """
        return (
            self.timing_only,
            self.method,
            self.dataset,
            self.backend,
            self.raw.get("scale"),
            self.seed,
            self.hardware if self.timing_only else "",
            trained_on(self.raw),  # `run --train-on`: one record per training dataset
        )

    def number(self, section: str, key: str) -> float:
        """A numeric field as float, NaN when absent or null (so tables print '—')."""
        value = (self.raw.get(section) or {}).get(key)
        return math.nan if value is None else float(value)

    def path(self, key: str) -> Path | None:
        """`predictions`, `eval` or `timing_csv` resolved against the record's run folder."""
        rel = self.raw.get(key)
        return None if not rel else self.folder.path(str(rel))


# ---- reading ------------------------------------------------------------------------------------------
def resolve_results_path(path: str | Path) -> Path:
    """A run folder means its results.json; a file is taken as given."""
    p = Path(path)
    if p.is_dir():
        p = p / RESULTS_FILE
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
    seed = rec.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise DataError(path, f"{where}: seed is {seed!r}, not a whole number >= 0")
    timing_only = rec.get("kind") == TIMING_ONLY or "metrics" not in rec
    if timing_only:
        if not isinstance(rec.get("timing"), dict):
            raise DataError(path, f"{where} has neither 'metrics' nor 'timing'")
    else:
        for key in ("dataset", "data", "scale"):
            if not isinstance(rec.get(key), str) or not rec.get(key):
                raise DataError(path, f"{where} has no {key!r} (a non-empty string)")
        if rec["data"] not in DATA_KINDS:
            raise DataError(path, f"{where}: data is {rec['data']!r}, expected one of {', '.join(DATA_KINDS)}")
        metrics = rec["metrics"]
        if not isinstance(metrics, dict):
            raise DataError(path, f"{where}: metrics is not an object")
        for key in ("miou", "accuracy"):
            if key not in metrics:
                raise DataError(path, f"{where}: metrics has no {key!r}")
        for key in METRIC_FIELDS:
            _check_number(path, where, f"metrics.{key}", metrics.get(key))
        per_material = metrics.get("per_material", {})
        if not isinstance(per_material, dict):
            raise DataError(path, f"{where}: metrics.per_material is not an object")
        for name, entry in per_material.items():
            if not isinstance(entry, dict):
                raise DataError(path, f"{where}: metrics.per_material.{name} is not an object")
            for key in ("points", "accuracy"):
                _check_number(path, where, f"metrics.per_material.{name}.{key}", entry.get(key))
    for section, keys in (("timing", TIMING_FIELDS), ("fit", ())):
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
            for key in SITE_FIELDS:
                _check_number(path, where, f"sites.{vehicle}.{key}", entry.get(key))
    for key in FILE_FIELDS:
        rel = rec.get(key)
        problem = None if rel is None or rel == "" else rel_path_problem(rel)
        if problem:
            raise DataError(path, f"{where}: {key} {rel!r} is not a path inside the run folder: it {problem}")


def read_results(path: str | Path) -> tuple[dict[str, Any], list[RunRecord]]:
    """Parse and check one results.json (or run folder); return its top level and its records.

    A measurement found twice in the file is an error (`RunRecord.identity`).
    """
    p = resolve_results_path(path)
    doc = read_json(p)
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
    for key in ("failures", "skipped"):
        entries = doc.get(key, [])
        if not isinstance(entries, list) or not all(
            isinstance(e, dict) and isinstance(e.get("method"), str) and isinstance(e.get("backend"), str)
            for e in entries
        ):
            raise DataError(p, f"'{key}' is not a list of cells (objects with method, dataset, backend)")
    config = doc.get("config")
    if config is not None and not isinstance(config, dict):
        raise DataError(p, "'config' (the resolved experiment config) is not an object")
    records: list[RunRecord] = []
    seen: dict[tuple, RunRecord] = {}
    for i, rec in enumerate(runs):
        _check_record(p, i, rec)
        own_env = rec.get("env") if isinstance(rec.get("env"), dict) else None
        record = RunRecord(raw=rec, source=p.resolve(), env={**env, **(own_env or {})}, index=i)
        if record.identity in seen:
            raise DataError(
                p,
                f"runs[{seen[record.identity].index}] and runs[{i}] are both {record.label}: "
                "a results file holds one record per measurement",
            )
        seen[record.identity] = record
        records.append(record)
    _fill_cell_seeds(doc)
    return doc, records


def _fill_cell_seeds(doc: dict[str, Any]) -> None:
    """Give the failures and skipped cells of an older file the seed of its records.

    Files written before `--seeds` held one seed and wrote it on the records only; without this
    a skipped cell of a `--seed 1` run would read as seed 0 and be run again on resume.
    """
    seeds = {record_seed(r) for r in doc["runs"] if r.get("kind") != TIMING_ONLY}
    seed = next(iter(seeds)) if len(seeds) == 1 else 0
    for key in ("failures", "skipped"):
        for entry in doc.get(key, []):
            entry.setdefault("seed", seed)


@dataclass
class ResultSet:
    """The records of one or several results files, read together (`load_results`)."""

    records: list[RunRecord] = field(default_factory=list)
    sources: list[Path] = field(default_factory=list)
    documents: dict[Path, dict[str, Any]] = field(default_factory=dict)
    failures: list[dict[str, Any]] = field(default_factory=list)  # the runner's failed cells, with "source"
    skipped: list[dict[str, Any]] = field(default_factory=list)

    @property
    def envs(self) -> dict[Path, dict[str, Any]]:
        return {src: doc.get("env") or {} for src, doc in self.documents.items()}

    @property
    def created(self) -> dict[Path, str]:
        return {src: str(doc.get("updated") or doc.get("created") or "") for src, doc in self.documents.items()}

    @property
    def benchmark(self) -> list[RunRecord]:
        return [r for r in self.records if not r.timing_only]

    @property
    def timing_only(self) -> list[RunRecord]:
        return [r for r in self.records if r.timing_only]

    def values(self, attr: str) -> list[str]:
        """Distinct values of a record attribute (scale, data, hardware, commit), in order of appearance."""
        return list(dict.fromkeys(getattr(r, attr) for r in self.records))


def load_results(paths: str | Path | Sequence[str | Path]) -> ResultSet:
    """Read one or several results.json files (or run folders) as one set of records.

    A measurement in two files (`RunRecord.identity`) is an error naming both: a report or a
    merge never picks one copy silently; nor is a file given twice.
    """
    items: Iterable[str | Path] = [paths] if isinstance(paths, (str, Path)) else paths
    out = ResultSet()
    seen: dict[tuple, RunRecord] = {}
    for item in items:
        src = resolve_results_path(item).resolve()
        if src in out.sources:
            raise DataError(src, "given twice: its records would be in both inputs")
        doc, records = read_results(src)
        out.sources.append(src)
        out.documents[src] = doc
        out.failures += [{**f, "source": str(src)} for f in doc.get("failures", [])]
        out.skipped += [{**s, "source": str(src)} for s in doc.get("skipped", [])]
        for rec in records:
            if rec.identity in seen:
                old = seen[rec.identity]
                raise DataError(
                    src,
                    f"{rec.label} ({rec.scale}, seed {rec.raw.get('seed')}) is in both {old.source} and {src}: "
                    "give each measurement once (drop one of the inputs)",
                )
            seen[rec.identity] = rec
            out.records.append(rec)
    if not out.sources:
        raise DataError(None, "no results.json given")
    return out


# ---- writing ------------------------------------------------------------------------------------------
def new_document(
    env: dict[str, Any],
    runs: Sequence[dict[str, Any]],
    *,
    created: str | None = None,
    updated: str | None = None,
    failures: Sequence[dict[str, Any]] = (),
    skipped: Sequence[dict[str, Any]] = (),
    config: dict[str, Any] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """A results document in canonical form: records sorted, empty failure/skip lists left out.

    `config` is the resolved experiment config of the run that wrote the file (`lzbench.experiment`,
    what `--dump-config` prints); files without one (older, or merged from runs that disagree) read too.
    """
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "created": created or now(),
        "updated": updated or now(),
        "env": env,
        **({"config": config} if config is not None else {}),
        **extra,
    }
    doc["runs"] = sorted(runs, key=record_sort_key)
    if failures:
        doc["failures"] = sorted(failures, key=lambda f: cell_sort_key(*cell_key(f)))
    if skipped:
        doc["skipped"] = sorted(skipped, key=lambda f: cell_sort_key(*cell_key(f)))
    return doc


def write_results(path: str | Path, doc: dict[str, Any]) -> Path:
    """Write a results document atomically (a reader never sees half a file)."""
    if doc.get("schema") != SCHEMA:
        raise ValueError(f"not a results document (schema {doc.get('schema')!r})")
    write_json(path, doc)
    return Path(path)
