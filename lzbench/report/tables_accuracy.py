"""The accuracy tables: the paper's Tables I-V and "paper vs lzbench" (see lzbench.report.table_base)."""

from __future__ import annotations

from typing import Any

from lzbench.report.table_base import (
    HEURISTIC,
    NAN,
    PROPOSED,
    Table,
    backend_label,
    hardware_of,
    make_table,
    method_category,
    method_order,
    num,
    paper_dataset,
    paper_numbers,
    paper_value,
    primary_records,
    row_marks,
    stat_of,
)
from lzbench.results import ResultSet, RunRecord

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
                "Training crops": stat_of(r, "fit", "train_crops"),
                "Validation crops": stat_of(r, "fit", "val_crops"),
                "Epochs": stat_of(r, "fit", "epochs"),
                **row_marks(r),
            }
        )
    paper = paper_numbers()["table_i"]
    cap = (
        "Training and validation map crops and training epochs of the proposed method per dataset. "
        "Paper (real data): "
        + "; ".join(f"{d} {v['train_crops']} / {v['val_crops']} / {v['epochs']} epochs" for d, v in paper.items())
        + "."
    )
    return make_table(
        "table1_data",
        "Table I: training and validation crops",
        rows,
        ["Dataset", "Data", "Scale", "Method", "Training crops", "Validation crops", "Epochs"],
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
        row: dict[str, Any] = {
            "Source": "lzbench",
            "Dataset": r.dataset,
            "Data": r.data,
            "Scale": r.scale,
            **row_marks(r),
        }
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
    return make_table(
        "table2_thresholds",
        "Table II: the heuristic's tuned thresholds",
        rows,
        cols,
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
                "Backend": backend_label(r),
                "Input": r.input,
                "Correct (TP+TN)": stat_of(r, "metrics", "correct"),
                "Points": stat_of(r, "metrics", "points"),
                "mIoU": stat_of(r, "metrics", "miou"),
                "Accuracy": stat_of(r, "metrics", "accuracy"),
                "Throughput (pts/s)": stat_of(r, "timing", "throughput_pts_s"),
                "Hardware": hardware_of(r),
                **row_marks(r),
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
    return make_table(
        "table3_comparison",
        "Table III: performance comparison on the validation data",
        rows,
        cols,
        cap,
        T3_FORMATS,
    )


def table_paper_vs_lzbench(rs: ResultSet) -> Table:
    pn = paper_numbers()
    paper_rows = {(e["method"], e["dataset"]): e for e in pn["table_iii"]}
    ours: dict[tuple[str, str], list[RunRecord]] = {}
    for g in primary_records(rs):
        pd_name = paper_dataset(g.dataset)
        if pd_name is not None:
            ours.setdefault((g.method, pd_name), []).append(g)
    ran = {d for (_, d) in ours}
    datasets = [d for d in pn["datasets"] if d in ran] or list(pn["datasets"])
    rows = []
    for method in method_order(sorted({m for m, _ in paper_rows} | {m for m, _ in ours})):
        for d in datasets:
            paper = paper_rows.get((method, d))
            mine: list[RunRecord | None] = list(ours.get((method, d), [])) or [None]
            if paper is None and mine == [None]:
                continue
            for r in mine:
                rows.append(
                    {
                        "Method": method,
                        "Paper dataset": d,
                        "Our dataset": r.dataset if r else "—",
                        "mIoU (paper)": paper_value(paper, "miou"),
                        "mIoU (lzbench)": stat_of(r, "metrics", "miou") if r else NAN,
                        "Accuracy (paper)": paper_value(paper, "accuracy"),
                        "Accuracy (lzbench)": stat_of(r, "metrics", "accuracy") if r else NAN,
                        "Throughput pts/s (paper)": paper_value(paper, "throughput_pts_s"),
                        "Throughput pts/s (lzbench)": stat_of(r, "timing", "throughput_pts_s") if r else NAN,
                        "lzbench data": r.data if r else "—",
                        "lzbench scale": r.scale if r else "—",
                        "lzbench backend": r.backend if r else "—",
                        "lzbench hardware": hardware_of(r) if r else "—",
                        **(row_marks(r) if r else {}),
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
    return make_table(
        "table3_paper_vs_lzbench",
        "Paper vs lzbench (beside Table III)",
        rows,
        cols,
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
        row: dict[str, Any] = {
            "Dataset": r.dataset,
            "Data": r.data,
            "Scale": r.scale,
            "Backend": backend_label(r),
            **row_marks(r),
        }
        row.update({c: stat_of(r, "metrics", key) for c, key in metrics.items()})
        row["Paper dataset"] = name or "—"
        row.update({f"{c} (paper)": num(p.get(key)) for c, key in metrics.items()})
        rows.append(row)
    return rows, cols


def table_iv(rs: ResultSet) -> Table:
    rows, cols = _proposed_rows(
        rs, paper_numbers()["table_iv"], {"mIoU": "miou", "LZ IoU": "iou_lz", "non-LZ IoU": "iou_non_lz"}
    )
    return make_table(
        "table4_iou",
        "Table IV: mIoU and class-wise IoU of the proposed method",
        rows,
        cols,
        f"{PROPOSED} per dataset; the paper's columns are its real-data results for the dataset this one stands for.",
        {c: ".3f" for c in cols if "IoU" in c},
    )


def table_v(rs: ResultSet) -> Table:
    rows, cols = _proposed_rows(rs, paper_numbers()["table_v"], {"Accuracy": "accuracy"})
    return make_table(
        "table5_accuracy",
        "Table V: accuracy of the proposed method",
        rows,
        cols,
        f"{PROPOSED} per dataset, beside the paper's real-data accuracy.",
        {"Accuracy": ".3f", "Accuracy (paper)": ".3f"},
    )
