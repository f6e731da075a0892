"""What every report table shares: the Table type, the paper's numbers, record choice and seed groups.

Every number in a table is copied from a results.json record (or from paper_numbers.json, in
columns and rows labelled "paper"): nothing is recomputed but the mean and sample standard
deviation over seeds, where one (method, dataset, backend) was run with several seeds
(`lzbench run --seeds`). Missing and undefined values (absent, or null in results.json:
lzbench.metrics) are NaN in the DataFrames, print as "—" and are empty cells in the CSV files.

Where one method and dataset were run on several backends, the accuracy tables use one record:
the backend the run's parity check used as reference, else `torch`, else the first.

Intervals: a metric cell of a record with `ci95` (results.json: the 95 % bootstrap interval over
evaluation crops) carries it (`Stat.lo`, `Stat.hi`), printed "0.862 [0.845, 0.879]"; with several
seeds it is the lowest seed's interval, beside the mean ± std over seeds. Records selected on the
evaluation split (`"selection": "val"`, the paper's practice) are marked † in every table, with a
footnote. The paper's tables, the safety and timing tables show records trained on the dataset
they are scored on; records trained on another dataset (`train_dataset`, `run --train-on`) are
shown in the cross-dataset table (lzbench.report.tables_trust).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from typing import Any

import pandas as pd

from lzbench.results import ResultSet, RunRecord

PROPOSED = "cenet-ortho"
CI_FIELD = "ci95"
# A row key of make_table's row dicts that is not a column: the marks of the row's record.
MARKS = "_marks"
VAL_MARK = "†"
VAL_NOTE = (
    f"{VAL_MARK} selected on the evaluation split (paper practice): epochs, checkpoint, thresholds and "
    "statistics were chosen on the data the row is scored on, so its figures are optimistic."
)
CI_NOTE = "Brackets: the 95 % bootstrap interval over evaluation crops (seeded; results.json ci95)."
CI_SEEDS_NOTE = " Where a row pools several seeds, the interval is the lowest seed's."
MARK_COLUMNS = ("Method", "Dataset")
HEURISTIC = "scherer"
UNOPTIMISED_BACKEND = "torch"
NAN = math.nan
SEEDS_COLUMN = "Seeds"


@dataclass
class Table:
    """A table ready for rendering: `formats` maps a column to a format spec (".3f", ",.0f").

    `spread` (same shape as `df`, or None) holds the sample standard deviation over seeds of the
    cells that are means over several seeds; `ci_lo` / `ci_hi` (same shape, or None) the 95 %
    interval of cells that have one; `marks` a mark per row (e.g. "†", or ""), printed after the
    `mark_column` cell; `keys` are the columns that name a row, repeated in every part when a wide
    table is split for LaTeX."""

    key: str  # file stem under tables/
    title: str
    df: pd.DataFrame
    caption: str = ""
    formats: dict[str, str] = field(default_factory=dict)
    spread: pd.DataFrame | None = None
    keys: list[str] = field(default_factory=list)
    ci_lo: pd.DataFrame | None = None
    ci_hi: pd.DataFrame | None = None
    marks: list[str] | None = None
    mark_column: str | None = None

    @property
    def empty(self) -> bool:
        return self.df.empty

    @property
    def max_seeds(self) -> int:
        if SEEDS_COLUMN not in self.df.columns or self.df.empty:
            return 1
        return int(pd.to_numeric(self.df[SEEDS_COLUMN], errors="coerce").fillna(1).max())


@dataclass(frozen=True)
class Stat:
    """A mean over `n` seeds with its sample standard deviation (NaN when n < 2), and the 95 %
    interval `lo`, `hi` (NaN when the record has none; the lowest seed's with several seeds)."""

    mean: float
    std: float
    n: int
    lo: float = NAN
    hi: float = NAN

    @property
    def has_interval(self) -> bool:
        return math.isfinite(self.lo) and math.isfinite(self.hi)


def stat_from(values: Sequence[float]) -> float | Stat:
    """The mean ± sample std of per-seed values (a plain float for one, NaN for none)."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return NAN
    if len(vals) == 1:
        return vals[0]
    if not all(math.isfinite(v) for v in vals):
        return Stat(NAN, NAN, len(vals))
    mean = math.fsum(vals) / len(vals)
    var = math.fsum((v - mean) ** 2 for v in vals) / (len(vals) - 1)
    return Stat(mean, math.sqrt(var), len(vals))


def make_table(
    key: str,
    title: str,
    rows: Sequence[dict[str, Any]],
    cols: Sequence[str],
    caption: str = "",
    formats: dict[str, str] | None = None,
    keys: Sequence[str] = (),
) -> Table:
    """A Table from row dicts whose cells may be `Stat`s: the mean goes to `df`, the deviation to
    `spread`, an interval to `ci_lo` / `ci_hi`; a "Seeds" column and a caption note appear only
    when some row pools several seeds, so single-seed reports are exactly as before. A row's
    `MARKS` entry (e.g. from `row_marks`) is its mark, not a column; a footnote says what it means."""
    cols = list(cols)
    marks = [str(row.get(MARKS, "")) for row in rows]
    rows = [{c: v for c, v in row.items() if c != MARKS} for row in rows]
    seeds = [max((v.n for v in row.values() if isinstance(v, Stat)), default=1) for row in rows]
    pooled = any(n > 1 for n in seeds)
    means = [{c: (v.mean if isinstance(v, Stat) else v) for c, v in row.items()} for row in rows]
    if pooled:
        cols.append(SEEDS_COLUMN)
        for row, n in zip(means, seeds):
            row[SEEDS_COLUMN] = n
    df = pd.DataFrame(means, columns=cols)
    spread = None
    if pooled:
        spread = pd.DataFrame(
            [{c: (v.std if isinstance(v, Stat) and v.n > 1 else NAN) for c, v in row.items()} for row in rows],
            columns=cols,
            dtype=float,
        )
        caption = (caption + " " if caption else "") + (
            f"Where a row pools several seeds (column {SEEDS_COLUMN}, up to {max(seeds)}), a cell is the "
            "mean ± the sample standard deviation over them."
        )
    ci_lo = ci_hi = None
    if any(isinstance(v, Stat) and v.has_interval for row in rows for v in row.values()):
        ci_lo, ci_hi = (
            pd.DataFrame(
                [{c: (getattr(v, side) if isinstance(v, Stat) else NAN) for c, v in row.items()} for row in rows],
                columns=cols,
                dtype=float,
            )
            for side in ("lo", "hi")
        )
        caption = (caption + " " if caption else "") + CI_NOTE + (CI_SEEDS_NOTE if pooled else "")
    mark_column = next((c for c in MARK_COLUMNS if c in cols), cols[0] if cols else None)
    if any(marks):
        caption = (caption + " " if caption else "") + VAL_NOTE
    fmts = dict(formats or {})
    if pooled:
        fmts.setdefault(SEEDS_COLUMN, ".0f")
    return Table(
        key,
        title,
        df,
        caption,
        fmts,
        spread,
        [k for k in keys if k in cols],
        ci_lo,
        ci_hi,
        marks if any(marks) else None,
        mark_column,
    )


@lru_cache(maxsize=1)
def paper_numbers() -> dict[str, Any]:
    """The paper's published figures (lzbench/report/paper_numbers.json)."""
    with resources.files("lzbench.report").joinpath("paper_numbers.json").open() as f:
        return json.load(f)


def method_order(names: list[str]) -> list[str]:
    """The paper's order (heuristic, point-based, projection-based, proposed), then any others."""
    known = list(paper_numbers()["methods"])
    return [m for m in known if m in names] + sorted(m for m in names if m not in known)


def method_category(name: str) -> str:
    entry = paper_numbers()["methods"].get(name)
    return entry["category"] if entry else "Other"


def paper_dataset(name: str) -> str | None:
    """The paper's dataset a (synthetic or real) dataset name stands for, by its name, or None."""
    low = name.lower()
    for paper_name, info in paper_numbers()["datasets"].items():
        if any(m in low for m in info["match"]):
            return paper_name
    return None


def table_sort_key(r: RunRecord) -> tuple:
    order = {m: i for i, m in enumerate(paper_numbers()["methods"])}
    return (r.dataset, order.get(r.method, len(order)), r.method, r.data, r.scale, r.backend)


def num(value: Any) -> float:
    return NAN if value is None else float(value)


def paper_value(entry: dict[str, Any] | None, key: str) -> float:
    return NAN if entry is None else num(entry.get(key))


def hardware_of(r: RunRecord) -> str:
    """The hardware line: env["hardware"]["summary"] (CPU model, cores, flags, memory, GPU) when the
    run recorded it, else the record's own note (RunRecord.hardware: timing, GPU or CPU name)."""
    hw = r.env.get("hardware")
    summary = hw.get("summary") if isinstance(hw, dict) else None
    return str(summary) if summary else r.hardware


# ---- several seeds -----------------------------------------------------------------------------


def _seed_key(r: RunRecord) -> tuple[int, str]:
    s = r.raw.get("seed")
    return (0, f"{int(s):012d}") if isinstance(s, (int, float)) else (1, str(s))


@dataclass
class SeedGroup(RunRecord):
    """The records of one cell over its seeds, read as one record: fields, paths and predictions
    are the lowest seed's; `number` is the mean over the seeds that have the value, and `stat`
    says the mean, deviation and count when there are several."""

    members: list[RunRecord] = field(default_factory=list)

    @classmethod
    def of(cls, records: Sequence[RunRecord]) -> SeedGroup:
        members = sorted(records, key=_seed_key)
        first = members[0]
        return cls(first.raw, first.source, first.env, first.index, members)

    @property
    def seeds(self) -> list[Any]:
        return [r.raw.get("seed") for r in self.members]

    def values_at(self, *path: str) -> list[float]:
        """The numbers at `path` of the seeds that have one (null and absent are left out)."""
        out = []
        for r in self.members:
            value: Any = r.raw
            for p in path:
                value = value.get(p) if isinstance(value, dict) else None
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                out.append(float(value))
        return out

    def stat(self, *path: str) -> float | Stat:
        """The value at `path` (e.g. "metrics", "miou"): a float for one seed, else a Stat."""
        # a value that is not finite is not a measurement: shown as "—" (build.untabulated)
        return stat_from(self.values_at(*path))

    def number(self, section: str, key: str) -> float:
        if len(self.members) <= 1:
            return super().number(section, key)
        s = self.stat(section, key)
        return s.mean if isinstance(s, Stat) else s


def seed_groups(records: Iterable[RunRecord], *extra: str) -> list[SeedGroup]:
    """Records grouped over seeds by method, dataset, data, scale, backend, input and kind (plus
    the record fields named in `extra`), in first-seen order."""
    groups: dict[tuple, list[RunRecord]] = {}
    for r in records:
        key: tuple = (r.method, r.dataset, r.data, r.scale, r.backend, r.input, r.timing_only, r.hardware)
        key += (train_dataset(r),) + tuple(str(r.raw.get(e)) for e in extra)
        groups.setdefault(key, []).append(r)
    return [SeedGroup.of(recs) for recs in groups.values()]


def _lowest_seed(r: RunRecord) -> RunRecord:
    return r.members[0] if isinstance(r, SeedGroup) and r.members else r


def interval_of(r: RunRecord, metric: str) -> tuple[float, float] | None:
    """The record's 95 % interval of `metric` (results.json ci95), the lowest seed's for a
    SeedGroup; None when absent, null or malformed (`ci_problems` names the malformed ones)."""
    ci = _lowest_seed(r).raw.get(CI_FIELD)
    value = ci.get(metric) if isinstance(ci, dict) else None
    if not _is_interval(value):
        return None
    return float(value[0]), float(value[1])


def _is_interval(value: Any) -> bool:
    return (
        isinstance(value, (list, tuple))
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        and value[0] <= value[1]
    )


def ci_problems(raw: dict[str, Any]) -> list[str]:
    """What is wrong with a record's ci95 (not an object; an entry that is neither null nor
    [lo, hi] with lo <= hi, both finite); empty when it is absent or well formed."""
    ci = raw.get(CI_FIELD)
    if ci is None:
        return []
    if not isinstance(ci, dict):
        return [f"{CI_FIELD} is a {type(ci).__name__}, not an object"]
    return [f"{CI_FIELD}.{k} = {v!r} is not [lo, hi]" for k, v in ci.items() if v is not None and not _is_interval(v)]


def stat_of(r: RunRecord, *path: str) -> float | Stat:
    """A cell for make_table: the mean ± deviation of a SeedGroup, the plain value of a record;
    a metric ("metrics", KEY) with a ci95 interval comes as a Stat that carries it."""
    if isinstance(r, SeedGroup):
        value = r.stat(*path)
    elif len(path) == 2:
        value = r.number(path[0], path[1])
    else:
        value = SeedGroup.of([r]).stat(*path)
    ci = interval_of(r, path[1]) if len(path) == 2 and path[0] == "metrics" else None
    if ci is None:
        return value
    if isinstance(value, Stat):
        return Stat(value.mean, value.std, value.n, *ci)
    return Stat(value, NAN, 1, *ci)


# ---- what a record was trained and selected on ---------------------------------------------------


def train_dataset(r: RunRecord) -> str:
    """The dataset the record's method was fitted on (`train_dataset`; older files: its own)."""
    value = r.raw.get("train_dataset")
    return str(value) if isinstance(value, str) and value else r.dataset


def cross_dataset(r: RunRecord) -> bool:
    """Trained on another dataset than the one it is scored on (`lzbench run --train-on`)."""
    return not r.timing_only and train_dataset(r) != r.dataset


def in_domain(records: Iterable[RunRecord]) -> list[RunRecord]:
    """The records trained on the dataset they are scored on (and timing-only ones)."""
    return [r for r in records if not cross_dataset(r)]


def selected_on_eval(r: RunRecord) -> bool:
    """Selected on the evaluation split (`"selection": "val"`, the paper's practice), in any seed."""
    members = r.members if isinstance(r, SeedGroup) else [r]
    return any(m.raw.get("selection") == "val" for m in members)


def backend_label(r: RunRecord) -> str:
    """The backend's name, with what its `backend_info` says it really ran where that differs from
    the name: "bf16 emulated" (cpu-bf16 on a CPU without bf16 arithmetic), "fp32: no int8 layer"
    (ort-int8 when no convolution passed its sensitivity check), so a table is not read as an AMX or
    int8 result that it is not."""
    info = r.raw.get("backend_info") or {}
    notes = []
    if info.get("native_bf16") is False:
        notes.append("bf16 emulated")
    if info.get("fp32_fallback"):
        notes.append("fp32: no int8 layer")
    return f"{r.backend} ({', '.join(notes)})" if notes else r.backend


def row_marks(r: RunRecord) -> dict[str, str]:
    """The `MARKS` entry of a make_table row built from `r` ({} when it has none)."""
    return {MARKS: VAL_MARK} if selected_on_eval(r) else {}


def primary_records(rs: ResultSet, cross: bool = False) -> list[SeedGroup]:
    """One record per (method, dataset, data, scale), over its seeds: the reference backend's.

    Only records trained on the dataset they are scored on, unless `cross`: then every training
    dataset (one record per method, training dataset, dataset, data and scale)."""
    groups: dict[tuple, list[RunRecord]] = {}
    for r in rs.benchmark:
        if cross_dataset(r) and not cross:
            continue
        groups.setdefault((r.method, train_dataset(r), r.dataset, r.data, r.scale), []).append(r)
    chosen = []
    for recs in groups.values():
        refs = {str((r.raw.get("parity") or {}).get("reference_backend") or "") for r in recs} - {""}
        pick = next((r for r in recs if r.backend in refs), None)
        pick = pick or next((r for r in recs if r.backend == UNOPTIMISED_BACKEND), None) or recs[0]
        same = [r for r in recs if r.backend == pick.backend and r.input == pick.input]
        chosen.append(SeedGroup.of(same))
    return sorted(chosen, key=table_sort_key)
