"""The safety tables the paper lacks: unsafe and missed LZ, the chosen landing sites, accuracy per
material (see lzbench.report.table_base)."""

from __future__ import annotations

from typing import Any

from lzbench.report.table_base import (
    NAN,
    VAL_MARK,
    VAL_NOTE,
    Table,
    backend_label,
    make_table,
    method_order,
    num,
    primary_records,
    row_marks,
    selected_on_eval,
    stat_of,
)
from lzbench.results import ResultSet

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
                "Backend": backend_label(r),
                "Unsafe-LZ rate": stat_of(r, "metrics", "unsafe_lz_rate"),
                "Missed-LZ rate": stat_of(r, "metrics", "missed_lz_rate"),
                "Precision": stat_of(r, "metrics", "precision"),
                "Recall": stat_of(r, "metrics", "recall"),
                "Mode": str(r.metrics.get("mode", "—")),
                **row_marks(r),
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
    return make_table(
        "safety_points",
        "Safety: unsafe and missed landing zones (point level)",
        rows,
        cols,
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
            "Crops": max((num(s.get("crops")) for s in r.sites.values()), default=NAN),
            **row_marks(r),
        }
        for v in vehicles:
            row.update({f"{v} {label}": stat_of(r, "sites", v, key) for key, label in SITE_FIELDS.items()})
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
    return make_table(
        "safety_sites",
        "Safety: the landing site each method would choose, per vehicle",
        rows,
        cols,
        cap,
        fmts,
    )


def table_materials(rs: ResultSet) -> Table:
    """Accuracy per material (rows) and method (columns), per dataset."""
    prim = primary_records(rs)
    methods = method_order(sorted({r.method for r in prim}))
    # a method selected on the evaluation split (in any dataset) is marked in its column's name
    val = {r.method for r in prim if selected_on_eval(r)}
    name = {m: m + (VAL_MARK if m in val else "") for m in methods}
    cells: dict[tuple[str, str], dict[str, Any]] = {}
    for r in prim:
        for material in r.metrics.get("per_material") or {}:
            row = cells.setdefault(
                (r.dataset, material), {"Dataset": r.dataset, "Data": r.data, "Scale": r.scale, "Material": material}
            )
            row[name[r.method]] = stat_of(r, "metrics", "per_material", material, "accuracy")
            # map-crop methods all see the same crops, so their point count is the material's size
            if r.input == "map-crop" and "Points (map crops)" not in row:
                row["Points (map crops)"] = stat_of(r, "metrics", "per_material", material, "points")
    rows = [cells[k] for k in sorted(cells)]
    cols = ["Dataset", "Data", "Scale", "Material", "Points (map crops)", *(name[m] for m in methods)]
    return make_table(
        "safety_materials",
        "Accuracy per material",
        rows,
        cols,
        "Fraction of points of each material labelled correctly (water, flat roofs, vegetation, ...): "
        "where a method fails matters more than how often. Raw-scan methods see other points than "
        "map-crop ones." + (" " + VAL_NOTE if val else ""),
        {"Points (map crops)": ",.0f", **{name[m]: ".3f" for m in methods}},
    )
