"""The paper's Tables I-VI, the safety tables it lacks, and "paper vs lzbench", as pandas DataFrames.

Every number in a table is copied from a results.json record (or from paper_numbers.json, in
columns and rows labelled "paper"): nothing is recomputed, so a table can be checked against the
file it came from. Missing and undefined values (absent, or null in results.json: lzbench.metrics)
are NaN in the DataFrames, print as "—" and are empty cells in the CSV files.

Where one method and dataset were run on several backends, the accuracy tables use one record:
the backend the run's parity check used as reference, else `torch`, else the first. Table VI and
the timing table show every backend.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from typing import Any

import pandas as pd

from lzbench.results import TIMING_ONLY, ResultSet, RunRecord

PROPOSED = "cenet-ortho"
HEURISTIC = "scherer"
UNOPTIMISED_BACKEND = "torch"
NAN = math.nan


@dataclass
class Table:
    """A table ready for rendering: `formats` maps a column to a format spec (".3f", ",.0f")."""

    key: str  # file stem under tables/
    title: str
    df: pd.DataFrame
    caption: str = ""
    formats: dict[str, str] = field(default_factory=dict)

    @property
    def empty(self) -> bool:
        return self.df.empty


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


def _sort_key(r: RunRecord) -> tuple:
    order = {m: i for i, m in enumerate(paper_numbers()["methods"])}
    return (r.dataset, order.get(r.method, len(order)), r.method, r.data, r.scale, r.backend)


def primary_records(rs: ResultSet) -> list[RunRecord]:
    """One benchmark record per (method, dataset, data, scale): the reference backend's."""
    groups: dict[tuple, list[RunRecord]] = {}
    for r in rs.benchmark:
        groups.setdefault((r.method, r.dataset, r.data, r.scale, r.raw.get("seed")), []).append(r)
    chosen = []
    for recs in groups.values():
        refs = {str((r.raw.get("parity") or {}).get("reference_backend") or "") for r in recs} - {""}
        pick = next((r for r in recs if r.backend in refs), None)
        pick = pick or next((r for r in recs if r.backend == UNOPTIMISED_BACKEND), None) or recs[0]
        chosen.append(pick)
    return sorted(chosen, key=_sort_key)


def _num(value: Any) -> float:
    return NAN if value is None else float(value)


def _paper(entry: dict[str, Any] | None, key: str) -> float:
    return NAN if entry is None else _num(entry.get(key))


# ---- Table I ---------------------------------------------------------------------------------


def table_i(rs: ResultSet) -> Table:
    rows = []
    for r in primary_records(rs):
        if r.method != PROPOSED:
            continue
        rows.append(
            {
                "Dataset": r.dataset,
                "Data": r.data,
                "Scale": r.scale,
                "Method": r.method,
                "Training crops": r.number("fit", "train_crops"),
                "Validation crops": r.number("fit", "val_crops"),
                "Epochs": r.number("fit", "epochs"),
            }
        )
    paper = paper_numbers()["table_i"]
    cap = (
        "Training and validation map crops and training epochs of the proposed method per dataset. "
        "Paper (real data): "
        + "; ".join(f"{d} {v['train_crops']} / {v['val_crops']} / {v['epochs']} epochs" for d, v in paper.items())
        + "."
    )
    return Table(
        "table1_data",
        "Table I: training and validation crops",
        pd.DataFrame(
            rows,
            columns=["Dataset", "Data", "Scale", "Method", "Training crops", "Validation crops", "Epochs"],
        ),
        cap,
        {"Training crops": ",.0f", "Validation crops": ",.0f", "Epochs": ",.0f"},
    )


# ---- Table II --------------------------------------------------------------------------------

THRESHOLD_COLUMNS = {
    "n_min": "Rule 1: points for a plane fit (>)",
    "sigma_max": "Rule 2: vertical std (m, <)",
    "plane_fit": "Rule 3: plane fit successful",
    "rho_max": "Rule 4: residual (<)",
    "theta_max_deg": "Rule 5: slope (deg, <)",
}


def table_ii(rs: ResultSet) -> Table:
    rows: list[dict[str, Any]] = []
    extra: list[str] = []
    for r in primary_records(rs):
        if r.method != HEURISTIC or not isinstance(r.fit.get("thresholds"), dict):
            continue
        th = r.fit["thresholds"]
        row: dict[str, Any] = {"Source": "lzbench", "Dataset": r.dataset, "Data": r.data, "Scale": r.scale}
        for key, col in THRESHOLD_COLUMNS.items():
            # Rule 3 is a condition, not a tuned number: lzbench's heuristic always requires it.
            row[col] = th.get(key, True if key == "plane_fit" else NAN)
        for key, value in th.items():
            if key not in THRESHOLD_COLUMNS:
                row[key] = value
                if key not in extra:
                    extra.append(key)
        rows.append(row)
    for name, th in paper_numbers()["table_ii"].items():
        if name == "units":
            continue
        row = {"Source": "paper (real data)", "Dataset": name, "Data": "real", "Scale": "paper"}
        row.update({col: th.get(key, NAN) for key, col in THRESHOLD_COLUMNS.items()})
        rows.append(row)
    cols = ["Source", "Dataset", "Data", "Scale", *THRESHOLD_COLUMNS.values(), *extra]
    cap = (
        "Thresholds of the heuristic (Scherer et al.) per dataset, from fit.thresholds of the scherer runs, "
        "with the paper's original and tuned values (the paper prints rule 2 in cm; here in m)."
    )
    fmts = {
        THRESHOLD_COLUMNS["n_min"]: "g",
        THRESHOLD_COLUMNS["sigma_max"]: "g",
        THRESHOLD_COLUMNS["rho_max"]: "g",
        THRESHOLD_COLUMNS["theta_max_deg"]: "g",
    }
    return Table(
        "table2_thresholds",
        "Table II: the heuristic's tuned thresholds",
        pd.DataFrame(rows, columns=cols),
        cap,
        fmts,
    )


# ---- Table III and paper vs lzbench ------------------------------------------------------------

T3_FORMATS = {
    "Correct (TP+TN)": ",.0f",
    "Points": ",.0f",
    "mIoU": ".3f",
    "Accuracy": ".3f",
    "Throughput (pts/s)": ",.1f",
}


def table_iii(rs: ResultSet) -> Table:
    rows = []
    for r in primary_records(rs):
        rows.append(
            {
                "Category": method_category(r.method),
                "Method": r.method,
                "Dataset": r.dataset,
                "Data": r.data,
                "Scale": r.scale,
                "Backend": r.backend,
                "Input": r.input,
                "Correct (TP+TN)": r.number("metrics", "correct"),
                "Points": r.number("metrics", "points"),
                "mIoU": r.number("metrics", "miou"),
                "Accuracy": r.number("metrics", "accuracy"),
                "Throughput (pts/s)": r.number("timing", "throughput_pts_s"),
                "Hardware": r.hardware,
            }
        )
    cols = [
        "Category",
        "Method",
        "Dataset",
        "Data",
        "Scale",
        "Backend",
        "Input",
        "Correct (TP+TN)",
        "Points",
        "mIoU",
        "Accuracy",
        "Throughput (pts/s)",
        "Hardware",
    ]
    cap = (
        "Correct predictions (total over all evaluated clouds), mIoU, accuracy and throughput (eq. 6: "
        "points / "
        "inference time, mean over timed frames) per method and dataset."
    )
    return Table(
        "table3_comparison",
        "Table III: performance comparison on the validation data",
        pd.DataFrame(rows, columns=cols),
        cap,
        T3_FORMATS,
    )


def table_paper_vs_lzbench(rs: ResultSet) -> Table:
    pn = paper_numbers()
    paper_rows = {(e["method"], e["dataset"]): e for e in pn["table_iii"]}
    ours: dict[tuple[str, str], list[RunRecord]] = {}
    for r in primary_records(rs):
        pd_name = paper_dataset(r.dataset)
        if pd_name is not None:
            ours.setdefault((r.method, pd_name), []).append(r)
    ran = {d for (_, d) in ours}
    datasets = [d for d in pn["datasets"] if d in ran] or list(pn["datasets"])
    rows = []
    for method in method_order(sorted({m for m, _ in paper_rows} | {m for m, _ in ours})):
        for d in datasets:
            paper = paper_rows.get((method, d))
            mine = ours.get((method, d)) or [None]
            if paper is None and mine == [None]:
                continue
            for r in mine:
                rows.append(
                    {
                        "Method": method,
                        "Paper dataset": d,
                        "Our dataset": r.dataset if r else "—",
                        "mIoU (paper)": _paper(paper, "miou"),
                        "mIoU (lzbench)": r.number("metrics", "miou") if r else NAN,
                        "Accuracy (paper)": _paper(paper, "accuracy"),
                        "Accuracy (lzbench)": r.number("metrics", "accuracy") if r else NAN,
                        "Throughput pts/s (paper)": _paper(paper, "throughput_pts_s"),
                        "Throughput pts/s (lzbench)": r.number("timing", "throughput_pts_s") if r else NAN,
                        "lzbench data": r.data if r else "—",
                        "lzbench scale": r.scale if r else "—",
                        "lzbench backend": r.backend if r else "—",
                        "lzbench hardware": r.hardware if r else "—",
                    }
                )
    cols = [
        "Method",
        "Paper dataset",
        "Our dataset",
        "mIoU (paper)",
        "mIoU (lzbench)",
        "Accuracy (paper)",
        "Accuracy (lzbench)",
        "Throughput pts/s (paper)",
        "Throughput pts/s (lzbench)",
        "lzbench data",
        "lzbench scale",
        "lzbench backend",
        "lzbench hardware",
    ]
    cap = (
        f"Paper: real data ({', '.join(pn['datasets'])}), measured on a {pn['hardware']['table_iii']}. "
        "lzbench: the data kind (synthetic stand-ins or real), scale and hardware of each row, as "
        "recorded in "
        "results.json. Synthetic presets imitate the paper's datasets; their numbers are not the paper's "
        "and are not expected to match."
    )
    fmts = {c: ".3f" for c in cols if c.startswith(("mIoU", "Accuracy"))}
    fmts.update({c: ",.1f" for c in cols if c.startswith("Throughput")})
    return Table(
        "table3_paper_vs_lzbench",
        "Paper vs lzbench (beside Table III)",
        pd.DataFrame(rows, columns=cols),
        cap,
        fmts,
    )


# ---- Tables IV and V -------------------------------------------------------------------------


def _proposed_rows(rs: ResultSet, paper: dict[str, dict], metrics: dict[str, str]) -> tuple[list[dict], list[str]]:
    """One row per dataset of the proposed method: our `metrics` (column -> metrics key), then the
    paper's value of the same key for the dataset ours stands for."""
    ours = list(metrics)
    cols = ["Dataset", "Data", "Scale", "Backend", *ours, "Paper dataset", *(f"{c} (paper)" for c in ours)]
    rows = []
    for r in primary_records(rs):
        if r.method != PROPOSED:
            continue
        name = paper_dataset(r.dataset)
        p = paper.get(name or "", {})
        row = {"Dataset": r.dataset, "Data": r.data, "Scale": r.scale, "Backend": r.backend}
        row.update({c: r.number("metrics", key) for c, key in metrics.items()})
        row["Paper dataset"] = name or "—"
        row.update({f"{c} (paper)": _num(p.get(key)) for c, key in metrics.items()})
        rows.append(row)
    return rows, cols


def table_iv(rs: ResultSet) -> Table:
    rows, cols = _proposed_rows(
        rs, paper_numbers()["table_iv"], {"mIoU": "miou", "LZ IoU": "iou_lz", "non-LZ IoU": "iou_non_lz"}
    )
    return Table(
        "table4_iou",
        "Table IV: mIoU and class-wise IoU of the proposed method",
        pd.DataFrame(rows, columns=cols),
        f"{PROPOSED} per dataset; the paper's columns are its real-data results for the dataset this one stands for.",
        {c: ".3f" for c in cols if "IoU" in c},
    )


def table_v(rs: ResultSet) -> Table:
    rows, cols = _proposed_rows(rs, paper_numbers()["table_v"], {"Accuracy": "accuracy"})
    return Table(
        "table5_accuracy",
        "Table V: accuracy of the proposed method",
        pd.DataFrame(rows, columns=cols),
        f"{PROPOSED} per dataset, beside the paper's real-data accuracy.",
        {"Accuracy": ".3f", "Accuracy (paper)": ".3f"},
    )


# ---- Table VI and timing ---------------------------------------------------------------------

T6_COLUMNS = [
    "Source",
    "Method",
    "Dataset",
    "Hardware",
    "Crop (ms)",
    "Network (ms)",
    "Inference (ms)",
    "Runtime (ms)",
    "Throughput (pts/s)",
    "Timed backend",
    "Unoptimised rate (Hz)",
    "Unoptimised backend",
    "Optimised rate (Hz)",
    "Optimised backend",
    "End-to-end (Hz)",
    "Data",
    "Scale",
]


def _speed(r: RunRecord) -> float:
    """Frames per second for picking the fastest backend: the processing rate, else (records that
    time the network alone) the network's rate."""
    for key in ("rate_hz", "network_hz"):
        if r.timing.get(key) is not None:
            return float(r.timing[key])
    ms = r.timing.get("network_ms")
    return 1000.0 / float(ms) if ms else NAN


def table_vi(rs: ResultSet, method: str = PROPOSED) -> Table:
    """Per dataset and hardware: cropping, inference, runtime, throughput of the fastest backend, and
    the processing rate of `torch` (unoptimised) beside the fastest other backend (optimised)."""
    groups: dict[tuple[str, str, bool], list[RunRecord]] = {}
    for r in rs.records:
        if r.method == method and r.timing:
            groups.setdefault((r.dataset, r.hardware, r.timing_only), []).append(r)
    rows = []
    for (dataset, hardware, timing_only), recs in sorted(groups.items()):
        unopt = next((r for r in recs if r.backend == UNOPTIMISED_BACKEND), None)
        others = [r for r in recs if r.backend != UNOPTIMISED_BACKEND and not math.isnan(_speed(r))]
        # a full processing rate beats a network-only one: the two do not measure the same thing
        with_rate = [r for r in others if r.timing.get("rate_hz") is not None]
        opt = max(with_rate or others, key=_speed) if others else None
        shown = opt or unopt or recs[0]
        rows.append(
            {
                "Source": "lzbench timing-only" if timing_only else "lzbench",
                "Method": method,
                "Dataset": dataset,
                "Hardware": hardware,
                "Crop (ms)": shown.number("timing", "crop_ms"),
                "Network (ms)": shown.number("timing", "network_ms"),
                "Inference (ms)": shown.number("timing", "inference_ms"),
                "Runtime (ms)": shown.number("timing", "runtime_ms"),
                "Throughput (pts/s)": shown.number("timing", "throughput_pts_s"),
                "Timed backend": shown.backend,
                "Unoptimised rate (Hz)": unopt.number("timing", "rate_hz") if unopt else NAN,
                "Unoptimised backend": unopt.backend if unopt else "—",
                "Optimised rate (Hz)": opt.number("timing", "rate_hz") if opt else NAN,
                "Optimised backend": opt.backend if opt else "—",
                "End-to-end (Hz)": shown.number("timing", "end_to_end_hz"),
                "Data": shown.data,
                "Scale": shown.scale,
            }
        )
    pn = paper_numbers()
    for d, p in pn["table_vi"].items():
        rows.append(
            {
                "Source": "paper (real data)",
                "Method": method,
                "Dataset": d,
                "Hardware": "Jetson AGX Xavier",
                "Crop (ms)": _num(p["crop_ms"]),
                "Network (ms)": NAN,
                "Inference (ms)": _num(p["inference_ms"]),
                "Runtime (ms)": _num(p["runtime_ms"]),
                "Throughput (pts/s)": _num(p["throughput_pts_s"]),
                "Timed backend": "TensorRT",
                "Unoptimised rate (Hz)": _num(p["unoptimised_rate_hz"]),
                "Unoptimised backend": "PyTorch",
                "Optimised rate (Hz)": _num(p["optimised_rate_hz"]),
                "Optimised backend": "TensorRT",
                "End-to-end (Hz)": NAN,
                "Data": "real",
                "Scale": "paper",
            }
        )
    cap = (
        "Times of the fastest backend on each hardware (inference = network + re-projection; runtime = "
        "inference "
        "+ cropping; rate = 1 / mean runtime, eq. 8). Unoptimised = torch; optimised = the fastest other "
        "backend on the same hardware. The paper leaves the projection out of every figure; End-to-end "
        "(Hz) includes it. Timing-only records of `lzbench time` time the network alone, so only their "
        f"network column is filled. Paper: {pn['hardware']['table_vi']}."
    )
    fmts = {
        "Crop (ms)": ".4g",
        "Network (ms)": ".1f",
        "Inference (ms)": ".1f",
        "Runtime (ms)": ".1f",
        "Throughput (pts/s)": ",.1f",
        "Unoptimised rate (Hz)": ".3f",
        "Optimised rate (Hz)": ".3f",
        "End-to-end (Hz)": ".3f",
    }
    return Table(
        "table6_timing",
        "Table VI: cropping, inference, runtime and processing rates",
        pd.DataFrame(rows, columns=T6_COLUMNS),
        cap,
        fmts,
    )


TIMING_FIELDS = {
    "crop_ms": "Crop (ms)",
    "projection_ms": "Projection (ms)",
    "network_ms": "Network (ms)",
    "network_hz": "Network (Hz)",
    "reprojection_ms": "Re-projection (ms)",
    "inference_ms": "Inference (ms)",
    "runtime_ms": "Runtime (ms)",
    "end_to_end_ms": "End-to-end (ms)",
    "p50_ms": "p50 (ms)",
    "p90_ms": "p90 (ms)",
    "p99_ms": "p99 (ms)",
    "throughput_pts_s": "Throughput (pts/s)",
    "rate_hz": "Rate (Hz)",
    "end_to_end_hz": "End-to-end (Hz)",
    "points_per_frame": "Points per frame",
    "frames": "Frames",
}


def record_kind(r: RunRecord) -> str:
    """What a record is, as the timing table says it: a record without metrics that `lzbench time`
    did not mark timing-only is a damaged benchmark record, and says so (build.untabulated)."""
    if not r.timing_only:
        return "benchmark"
    return "timing-only" if r.raw.get("kind") == TIMING_ONLY else "no metrics"


def table_timing(rs: ResultSet) -> Table:
    rows = []
    for r in sorted((r for r in rs.records if r.timing), key=_sort_key):
        row: dict[str, Any] = {
            "Method": r.method,
            "Dataset": r.dataset,
            "Backend": r.backend,
            "Hardware": r.hardware,
            "Record": record_kind(r),
        }
        row.update({col: r.number("timing", key) for key, col in TIMING_FIELDS.items()})
        rows.append(row)
    cols = ["Method", "Dataset", "Backend", "Hardware", "Record", *TIMING_FIELDS.values()]
    fmts = {c: ".2f" for c in TIMING_FIELDS.values() if c.endswith("(ms)")}
    fmts.update(
        {
            "Throughput (pts/s)": ",.0f",
            "Rate (Hz)": ".2f",
            "Network (Hz)": ".2f",
            "End-to-end (Hz)": ".2f",
            "Points per frame": ",.0f",
            "Frames": ".0f",
        }
    )
    return Table(
        "timing_all",
        "Timing of every method, backend and hardware",
        pd.DataFrame(rows, columns=cols),
        "Every timed record, timing-only ones (from `lzbench time` on other machines) included; "
        "percentiles are of the runtime.",
        fmts,
    )


# ---- Safety ----------------------------------------------------------------------------------


def table_safety(rs: ResultSet) -> Table:
    rows = []
    for r in primary_records(rs):
        rows.append(
            {
                "Method": r.method,
                "Dataset": r.dataset,
                "Data": r.data,
                "Scale": r.scale,
                "Backend": r.backend,
                "Unsafe-LZ rate": r.number("metrics", "unsafe_lz_rate"),
                "Missed-LZ rate": r.number("metrics", "missed_lz_rate"),
                "Precision": r.number("metrics", "precision"),
                "Recall": r.number("metrics", "recall"),
                "Mode": str(r.metrics.get("mode", "—")),
            }
        )
    cols = [
        "Method",
        "Dataset",
        "Data",
        "Scale",
        "Backend",
        "Unsafe-LZ rate",
        "Missed-LZ rate",
        "Precision",
        "Recall",
        "Mode",
    ]
    return Table(
        "safety_points",
        "Safety: unsafe and missed landing zones (point level)",
        pd.DataFrame(rows, columns=cols),
        "Unsafe-LZ rate = non-LZ points predicted LZ / points predicted LZ (how often 'land here' is "
        "wrong: lower is safer). Missed-LZ rate = LZ points not predicted LZ / LZ points.",
        {c: ".4f" for c in cols[5:9]},
    )


SITE_FIELDS = {
    "unsafe_site_rate": "unsafe site",
    "site_found_rate": "site found",
    "site_offset_m": "offset (m)",
}


def table_sites(rs: ResultSet) -> Table:
    """One row per method and dataset; per vehicle its unsafe-site rate, site-found rate and offset."""
    prim = primary_records(rs)
    vehicles = list(dict.fromkeys(v for r in prim for v in r.sites))
    rows = []
    for r in prim:
        if not r.sites:
            continue
        row: dict[str, Any] = {
            "Method": r.method,
            "Dataset": r.dataset,
            "Data": r.data,
            "Scale": r.scale,
            "Crops": max((_num(s.get("crops")) for s in r.sites.values()), default=NAN),
        }
        for v in vehicles:
            s = r.sites.get(v, {})
            row.update({f"{v} {label}": _num(s.get(key)) for key, label in SITE_FIELDS.items()})
        rows.append(row)
    cols = [
        "Method",
        "Dataset",
        "Data",
        "Scale",
        "Crops",
        *(f"{v} {label}" for v in vehicles for label in SITE_FIELDS.values()),
    ]
    fmts = {c: (".2f" if c.endswith("(m)") else ".3f") for c in cols[5:]}
    fmts["Crops"] = ".0f"
    cap = (
        "Per vehicle: unsafe site = share of crops whose top-1 site's clear area holds "
        "ground-truth non-LZ or "
        "unknown cells; site found = share of crops with a safe ground-truth site where the method chose a "
        "safe one; offset = mean distance from the chosen site to the nearest ground-truth-safe site centre."
    )
    return Table(
        "safety_sites",
        "Safety: the landing site each method would choose, per vehicle",
        pd.DataFrame(rows, columns=cols),
        cap,
        fmts,
    )


def table_materials(rs: ResultSet) -> Table:
    """Accuracy per material (rows) and method (columns), per dataset."""
    prim = primary_records(rs)
    methods = method_order(sorted({r.method for r in prim}))
    cells: dict[tuple[str, str], dict[str, Any]] = {}
    for r in prim:
        for material, entry in (r.metrics.get("per_material") or {}).items():
            row = cells.setdefault((r.dataset, material), {"Dataset": r.dataset, "Material": material})
            row[r.method] = _num(entry.get("accuracy"))
            # map-crop methods all see the same crops, so their point count is the material's size
            if r.input == "map-crop" and "Points (map crops)" not in row:
                row["Points (map crops)"] = _num(entry.get("points"))
    rows = [cells[k] for k in sorted(cells)]
    cols = ["Dataset", "Material", "Points (map crops)", *methods]
    return Table(
        "safety_materials",
        "Accuracy per material",
        pd.DataFrame(rows, columns=cols),
        "Fraction of points of each material labelled correctly (water, flat roofs, vegetation, ...): "
        "where a method fails matters more than how often. Raw-scan methods see other points than "
        "map-crop ones.",
        {"Points (map crops)": ",.0f", **{m: ".3f" for m in methods}},
    )


def all_tables(rs: ResultSet) -> list[Table]:
    return [
        table_i(rs),
        table_ii(rs),
        table_iii(rs),
        table_paper_vs_lzbench(rs),
        table_iv(rs),
        table_v(rs),
        table_vi(rs),
        table_timing(rs),
        table_safety(rs),
        table_sites(rs),
        table_materials(rs),
    ]
