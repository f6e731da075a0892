"""The tables that say how far a comparison can be trusted (issues 14 and 15): which differences
are significant, what each method was trained with, the safety operating point, and how methods
trained on one dataset fare on another.

- significance: per dataset, input kind and seed (reference backend), the best method by mIoU
  against each other method, by a paired bootstrap over the same evaluation crops
  (lzbench.stats.paired_bootstrap on the records' `crop_confusion`, 1000 replicates, seed 0);
- training budget: steps, batch, samples, seconds, `converged` and the best held-out mIoU of the
  learning curve (`fit.budget`, `fit.learning_curve`, `fit.converged`, `fit.plateau_rule`);
- operating point: the threshold on the per-point LZ score chosen on the held-out training part
  for a target unsafe-LZ rate, and the unsafe-LZ rate and LZ recall it gives on the evaluation
  split (`operating_point`);
- cross-dataset: every (method, training dataset, evaluation dataset) when some record was
  trained on another dataset than it is scored on (`train_dataset`), with the share of labelled
  points scored (`share_scored`) and whether the input statistics were far from the training
  data's (`input_drift`).

Nothing is recomputed but means over seeds and, for the significance table, the paired bootstrap
(from the per-crop confusions the records hold). Records without these fields (older results.json
files) give empty tables, which the report leaves out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from lzbench.report.table_base import (
    NAN,
    SeedGroup,
    Stat,
    Table,
    cross_dataset,
    make_table,
    method_order,
    primary_records,
    row_marks,
    stat_from,
    stat_of,
    table_sort_key,
    train_dataset,
)
from lzbench.results import ResultSet, RunRecord

N_BOOT = 1000
BOOT_SEED = 0
ALPHA = 0.05


def _members(r: RunRecord) -> list[RunRecord]:
    return list(r.members) if isinstance(r, SeedGroup) and r.members else [r]


def _flag_share(values: Sequence[bool | None]) -> str:
    """'yes' / 'no' for one seed, 'k/n' over several; '—' when no seed says."""
    known = [v for v in values if v is not None]
    if not known:
        return "—"
    if len(known) == 1:
        return "yes" if known[0] else "no"
    return f"{sum(known)}/{len(known)}"


def _bool_at(raw: dict[str, Any], *path: str) -> bool | None:
    value: Any = raw
    for p in path:
        value = value.get(p) if isinstance(value, dict) else None
    return value if isinstance(value, bool) else None


# ---- significance --------------------------------------------------------------------------------


def significance_rows(rs: ResultSet) -> tuple[list[dict[str, Any]], list[str]]:
    """The significance table's rows (cells may be Stats carrying the delta's interval) and notes
    on pairs that could not be tested."""
    from lzbench.stats import crop_confusions, paired_bootstrap

    cells: dict[tuple[str, str, str, str, int], list[RunRecord]] = {}
    for g in primary_records(rs):
        for m in _members(g):
            if m.raw.get("crop_confusion") is not None and math.isfinite(m.number("metrics", "miou")):
                cells.setdefault((m.dataset, m.data, m.scale, m.input, m.seed), []).append(m)
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    for (dataset, data, scale, input_kind, seed), recs in sorted(cells.items()):
        if len(recs) < 2:
            continue
        order = method_order([r.method for r in recs])
        recs = sorted(recs, key=lambda r: (-r.number("metrics", "miou"), order.index(r.method)))
        best = recs[0]
        mode = str(best.metrics.get("mode") or "strict")
        try:
            best_conf = crop_confusions(best.raw["crop_confusion"], best.source)
        except Exception as exc:  # noqa: BLE001 - a damaged record is a note, not a crash
            notes.append(f"SIGNIFICANCE {best.label} seed {seed}: {exc}")
            continue
        for other in recs[1:]:
            row: dict[str, Any] = {
                "Dataset": dataset,
                "Data": data,
                "Scale": scale,
                "Input": input_kind,
                "Seed": seed,
                "Best": best.method,
                "Method": other.method,
                **(row_marks(best) or row_marks(other)),
            }
            try:
                res = paired_bootstrap(
                    best_conf,
                    crop_confusions(other.raw["crop_confusion"], other.source),
                    metric="miou",
                    mode=mode,
                    n_boot=N_BOOT,
                    seed=BOOT_SEED,
                )
            except Exception as exc:  # noqa: BLE001 - crops that differ: say so, test the others
                notes.append(f"SIGNIFICANCE {best.label} vs {other.label} seed {seed}: not tested ({exc})")
                continue
            ci = res.get("ci95")
            delta = NAN if res.get("delta") is None else float(res["delta"])
            row["mIoU difference (best - method)"] = Stat(delta, NAN, 1, *ci) if ci else delta
            row["p"] = NAN if res.get("p_value") is None else float(res["p_value"])
            row["Crops"] = res.get("n_crops", NAN)
            row["Significant"] = "yes" if res.get("significant") else ("no (tie)" if ci else "—")
            rows.append(row)
    return rows, notes


SIGNIFICANCE_COLUMNS = [
    "Dataset",
    "Data",
    "Scale",
    "Input",
    "Seed",
    "Best",
    "Method",
    "mIoU difference (best - method)",
    "p",
    "Crops",
    "Significant",
]


def table_significance(rs: ResultSet, notes: list[str] | None = None) -> Table:
    """The table; pairs that could not be tested are appended to `notes` (when given)."""
    rows, problems = significance_rows(rs)
    if notes is not None:
        notes += problems
    cap = (
        "Per dataset, input kind and seed (reference backend): the method with the best mIoU against each "
        "other method scored on the same crops. Difference and its 95 % interval from a paired bootstrap over "
        f"the evaluation crops ({N_BOOT} replicates, seed {BOOT_SEED}; each replicate resamples the same crop "
        f"indices for both methods); p is two-sided. 'no (tie)': p >= {ALPHA}, the difference is not "
        "significant and the two methods cannot be ranked on this data."
    )
    return make_table(
        "significance",
        "Significance: the best method against each other (paired bootstrap over crops)",
        rows,
        SIGNIFICANCE_COLUMNS,
        cap,
        {"mIoU difference (best - method)": ".3f", "p": ".3f", "Crops": ".0f", "Seed": ".0f"},
        keys=["Dataset", "Method"],
    )


# ---- training budget -----------------------------------------------------------------------------


def _best_holdout(r: RunRecord) -> float | None:
    curve = r.fit.get("learning_curve")
    if not isinstance(curve, list):
        return None
    vals = [p.get("holdout_miou") for p in curve if isinstance(p, dict)]
    vals = [float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
    return max(vals) if vals else None


def _trained(r: RunRecord) -> bool:
    return any(k in r.fit for k in ("budget", "learning_curve", "converged"))


def table_budget(rs: ResultSet) -> Table:
    rows = []
    rules: list[str] = []
    for r in primary_records(rs):
        if not _trained(r):
            continue
        members = _members(r)
        rule = r.fit.get("plateau_rule")
        if isinstance(rule, str) and rule and rule not in rules:
            rules.append(rule)
        rows.append(
            {
                "Method": r.method,
                "Dataset": r.dataset,
                "Data": r.data,
                "Scale": r.scale,
                "Unit": str(budget.get("unit") or "—") if isinstance(budget := r.fit.get("budget"), dict) else "—",
                "Steps": stat_of(r, "fit", "budget", "steps"),
                "Batch": stat_of(r, "fit", "budget", "batch_size"),
                "Samples": stat_of(r, "fit", "budget", "samples"),
                "Max samples": stat_of(r, "fit", "budget", "max_samples"),
                "Seconds": stat_of(r, "fit", "seconds"),
                "Converged": _flag_share([_bool_at(m.raw, "fit", "converged") for m in members]),
                "Best held-out mIoU": stat_from([v for m in members if (v := _best_holdout(m)) is not None]),
                **row_marks(r),
            }
        )
    cols = [
        "Method",
        "Dataset",
        "Data",
        "Scale",
        "Unit",
        "Steps",
        "Batch",
        "Samples",
        "Max samples",
        "Seconds",
        "Converged",
        "Best held-out mIoU",
    ]
    cap = (
        "What each method was trained with: optimiser steps, batch size, samples seen (steps x batch) against "
        "the budget (max samples), training seconds on the run's hardware, whether the learning curve reached "
        "its plateau, and the best held-out mIoU of the curve (measured on the held-out part of the training "
        "split, never the evaluation split). Converged over several seeds: how many of them."
    )
    if rules:
        cap += " Plateau rule: " + "; ".join(rules) + "."
    fmts = {c: ",.0f" for c in ("Steps", "Batch", "Samples", "Max samples")}
    fmts.update({"Seconds": ",.1f", "Best held-out mIoU": ".3f"})
    return make_table("training_budget", "Training budget and convergence", rows, cols, cap, fmts)


# ---- operating point -----------------------------------------------------------------------------


def table_operating_point(rs: ResultSet) -> Table:
    rows = []
    for r in primary_records(rs):
        if not isinstance(r.raw.get("operating_point"), dict):
            continue
        members = _members(r)
        rows.append(
            {
                "Method": r.method,
                "Dataset": r.dataset,
                "Data": r.data,
                "Scale": r.scale,
                "Target unsafe-LZ": stat_of(r, "operating_point", "target_unsafe_lz"),
                "Threshold": stat_of(r, "operating_point", "threshold"),
                "Held-out unsafe-LZ": stat_of(r, "operating_point", "holdout_unsafe_lz"),
                "Held-out LZ recall": stat_of(r, "operating_point", "holdout_lz_recall"),
                "Unsafe-LZ rate": stat_of(r, "operating_point", "unsafe_lz_rate"),
                "LZ recall": stat_of(r, "operating_point", "lz_recall"),
                "Reached": _flag_share([_bool_at(m.raw, "operating_point", "reached") for m in members]),
                **row_marks(r),
            }
        )
    cols = [
        "Method",
        "Dataset",
        "Data",
        "Scale",
        "Target unsafe-LZ",
        "Threshold",
        "Held-out unsafe-LZ",
        "Held-out LZ recall",
        "Unsafe-LZ rate",
        "LZ recall",
        "Reached",
    ]
    cap = (
        "The safety operating point: the threshold on the per-point LZ score, chosen on the held-out part of "
        "the training split as the smallest whose held-out unsafe-LZ rate is at most the target (the most "
        "landable ground kept); Unsafe-LZ rate and LZ recall are on the evaluation split at that threshold. "
        "How much landable ground is kept if 'land here' may be wrong at most target of the time. Reached: "
        "whether the held-out part met the target (no: the threshold with the lowest held-out rate)."
    )
    fmts = {c: ".4f" for c in cols[4:10]}
    return make_table("operating_point", "Safety operating point", rows, cols, cap, fmts)


# ---- cross-dataset -------------------------------------------------------------------------------


def _drift(r: RunRecord) -> str:
    far = [d.get("far") for m in _members(r) if isinstance(d := m.raw.get("input_drift"), dict)]
    far = [f for f in far if isinstance(f, bool)]
    if not far:
        return "—"
    if len(far) == 1:
        return "far" if far[0] else "near"
    return f"far in {sum(far)}/{len(far)}"


def cross_records(rs: ResultSet) -> list[SeedGroup]:
    """Every (method, training dataset, evaluation dataset) record when any record was trained on
    another dataset than it is scored on; none otherwise."""
    if not any(cross_dataset(r) for r in rs.benchmark):
        return []
    recs = primary_records(rs, cross=True)
    order = method_order(sorted({r.method for r in recs}))
    return sorted(recs, key=lambda r: (order.index(r.method), train_dataset(r), *table_sort_key(r)))


CROSS_COLUMNS = [
    "Method",
    "Trained on",
    "Evaluated on",
    "Data",
    "Scale",
    "mIoU",
    "Unsafe-LZ rate",
    "Accuracy",
    "Share scored",
    "Input drift",
]


def table_cross(rs: ResultSet) -> Table:
    rows = []
    for r in cross_records(rs):
        rows.append(
            {
                "Method": r.method,
                "Trained on": train_dataset(r),
                "Evaluated on": r.dataset,
                "Data": r.data,
                "Scale": r.scale,
                "mIoU": stat_of(r, "metrics", "miou"),
                "Unsafe-LZ rate": stat_of(r, "metrics", "unsafe_lz_rate"),
                "Accuracy": stat_of(r, "metrics", "accuracy"),
                "Share scored": stat_from(
                    [m.raw["share_scored"] for m in _members(r) if _is_num(m.raw.get("share_scored"))]
                ),
                "Input drift": _drift(r),
                **row_marks(r),
            }
        )
    cap = (
        "Train x evaluation matrix, one row per method, training dataset and evaluation dataset (reference "
        "backend; the diagonal, trained and scored on one dataset, included). Data and Scale are the "
        "evaluation dataset's. Share scored: the share of the evaluation split's labelled points that were "
        "scored (1.0 for whole-tile evaluation). Input drift: 'far' when the evaluation input's statistics "
        "(intensity, heights) were far from the checkpoint's training statistics (results.json input_drift)."
    )
    fmts = {"mIoU": ".3f", "Unsafe-LZ rate": ".3f", "Accuracy": ".3f", "Share scored": ".3f"}
    return make_table(
        "cross_dataset",
        "Cross-dataset: trained on one dataset, scored on another",
        rows,
        CROSS_COLUMNS,
        cap,
        fmts,
        keys=["Method", "Trained on", "Evaluated on"],
    )


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def trust_tables(rs: ResultSet, notes: list[str] | None = None) -> list[Table]:
    """The tables of this module that have rows (older results files give none); notes on what
    could not be tested are appended to `notes`."""
    tables = [table_significance(rs, notes), table_budget(rs), table_operating_point(rs), table_cross(rs)]
    return [t for t in tables if not t.empty]
