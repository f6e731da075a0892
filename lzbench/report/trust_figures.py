"""Figures of a trustworthy comparison: time to accuracy (learning curves), unsafe-LZ rate against
LZ recall with the safety operating point, and the cross-dataset heatmap.

- learning curves: one figure per dataset, every learned method on it, held-out mIoU against
  training seconds on a log axis (the way MLPerf Training and DAWNBench report training), from
  `fit.learning_curve`; each seed is a line of the method's colour, dashed where the record says
  the curve did not converge;
- operating point: one figure per dataset, one curve per method from `pr_curve` (evaluation
  split; the lowest seed's with several), the target unsafe-LZ rate as a horizontal line and the
  evaluation point at the held-out threshold as a dot (`operating_point`). The unsafe-LZ axis is
  logarithmic; a rate of 0 is drawn at its floor (said on the axis);
- cross-dataset: one panel per method, training datasets by evaluation datasets, coloured by
  mIoU (0 to 1, one scale for every panel) and annotated with mIoU and unsafe-LZ rate.

Only values from results.json are drawn. Matplotlib is imported inside the functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lzbench.report.figures import slug
from lzbench.report.pareto import METHOD_PALETTE
from lzbench.report.render import Figure
from lzbench.report.style import FigureOutput, pyplot
from lzbench.report.table_base import SeedGroup, method_order, primary_records, train_dataset
from lzbench.report.tables_trust import cross_records
from lzbench.results import ResultSet, RunRecord

UNSAFE_FLOOR = 1e-4  # an unsafe-LZ rate of 0 is drawn here on the log axis


def _colours(rs: ResultSet) -> dict[str, str]:
    """The Pareto plot's colour per method (the paper's order of every method of the results), so a
    method has one colour in every figure of a report."""
    order = method_order(sorted({r.method for r in rs.benchmark}))
    return {m: METHOD_PALETTE[i % len(METHOD_PALETTE)] for i, m in enumerate(order)}


def _members(r: RunRecord) -> list[RunRecord]:
    return list(r.members) if isinstance(r, SeedGroup) and r.members else [r]


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _by_dataset(records: Sequence[SeedGroup]) -> dict[tuple[str, str, str], list[SeedGroup]]:
    out: dict[tuple[str, str, str], list[SeedGroup]] = {}
    for r in records:
        out.setdefault((r.dataset, r.data, r.scale), []).append(r)
    return out


# ---- learning curves -------------------------------------------------------------------------------


def curve_points(r: RunRecord) -> tuple[list[float], list[float]]:
    """(seconds, held-out mIoU) of a record's learning curve, the points with positive seconds."""
    curve = r.fit.get("learning_curve")
    xs: list[float] = []
    ys: list[float] = []
    for p in curve if isinstance(curve, list) else []:
        if isinstance(p, dict) and _finite(p.get("seconds")) and _finite(p.get("holdout_miou")) and p["seconds"] > 0:
            xs.append(float(p["seconds"]))
            ys.append(float(p["holdout_miou"]))
    return xs, ys


def learning_curve_figures(rs: ResultSet, out_dir: Path, output: FigureOutput) -> list[Figure]:
    recs = [r for r in primary_records(rs) if any(curve_points(m)[0] for m in _members(r))]
    colour = _colours(rs)
    figures = []
    for (dataset, data, scale), group in sorted(_by_dataset(recs).items()):
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
        order = method_order([r.method for r in group])
        for r in sorted(group, key=lambda r: order.index(r.method)):
            for i, m in enumerate(_members(r)):
                xs, ys = curve_points(m)
                if not xs:
                    continue
                converged = m.fit.get("converged")
                ax.plot(
                    xs,
                    ys,
                    color=colour[r.method],
                    linestyle="-" if converged is not False else "--",
                    linewidth=1.8 if i == 0 else 1.0,
                    alpha=1.0 if i == 0 else 0.6,
                    marker="o",
                    markersize=3,
                    label=(r.method + ("" if converged is not False else " (not converged)")) if i == 0 else None,
                )
        ax.set_xscale("log")
        ax.set_xlabel("training time (s, log scale)", fontsize=9)
        ax.set_ylabel("held-out mIoU", fontsize=9)
        ax.set_ylim(0.0, 1.0)
        ax.grid(True, which="major", color="#ddd", linewidth=0.6)
        ax.grid(True, which="minor", axis="x", color="#f0f0f0", linewidth=0.4)
        ax.tick_params(labelsize=8)
        ax.legend(fontsize=8, frameon=False, loc="lower right")
        ax.set_title(f"Time to accuracy: {dataset} ({data}, scale {scale})", fontsize=10)
        seeds = max(len(_members(r)) for r in group)
        paths = output.save(fig, out_dir / f"learning_{slug(dataset)}_{slug(scale)}.png")
        figures.append(
            Figure(
                paths[0],
                f"Time to accuracy: {dataset}",
                f"Held-out mIoU (the held-out part of the training split) against training seconds (log scale) "
                f"of every learned method on {dataset} ({data} data, scale {scale}), as MLPerf Training and "
                "DAWNBench report training; dashed: the record says the curve did not converge."
                + (f" One line per seed (up to {seeds}); the lowest seed's is the bold one." if seeds > 1 else ""),
                "learning",
                paths[1:],
            )
        )
    return figures


# ---- operating point -----------------------------------------------------------------------------


def pr_points(r: RunRecord) -> tuple[list[float], list[float]]:
    """(LZ recall, unsafe-LZ rate) of a record's pr_curve, by recall; pairs with a non-finite value
    are left out."""
    pr = r.raw.get("pr_curve")
    if not isinstance(pr, dict):
        return [], []
    rec, uns = pr.get("lz_recall"), pr.get("unsafe_lz_rate")
    if not isinstance(rec, list) or not isinstance(uns, list):
        return [], []
    pts = sorted((float(a), float(b)) for a, b in zip(rec, uns) if _finite(a) and _finite(b))
    return [p[0] for p in pts], [p[1] for p in pts]


def operating_figures(rs: ResultSet, out_dir: Path, output: FigureOutput) -> list[Figure]:
    recs = [r for r in primary_records(rs) if pr_points(r)[0]]
    colour = _colours(rs)
    figures = []
    for (dataset, data, scale), group in sorted(_by_dataset(recs).items()):
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
        order = method_order([r.method for r in group])
        targets = []
        for r in sorted(group, key=lambda r: order.index(r.method)):
            xs, ys = pr_points(r)  # the lowest seed's (SeedGroup fields are its)
            ax.plot(xs, [max(y, UNSAFE_FLOOR) for y in ys], color=colour[r.method], linewidth=1.6, label=r.method)
            op = r.raw.get("operating_point")
            if isinstance(op, dict):
                if _finite(op.get("target_unsafe_lz")):
                    targets.append(float(op["target_unsafe_lz"]))
                if _finite(op.get("lz_recall")) and _finite(op.get("unsafe_lz_rate")):
                    ax.plot(
                        [float(op["lz_recall"])],
                        [max(float(op["unsafe_lz_rate"]), UNSAFE_FLOOR)],
                        marker="o",
                        markersize=7,
                        color=colour[r.method],
                        markeredgecolor="black",
                        linestyle="none",
                        zorder=4,
                    )
        for t in sorted(set(targets)):
            ax.axhline(max(t, UNSAFE_FLOOR), color="#444", linestyle="--", linewidth=1.0, label=f"target {t:g}")
        ax.set_yscale("log")
        ax.set_xlim(0.0, 1.0)
        ax.set_xlabel("LZ recall (share of landable points kept)", fontsize=9)
        ax.set_ylabel(f"unsafe-LZ rate (log; 0 drawn at {UNSAFE_FLOOR:g})", fontsize=9)
        ax.grid(True, which="major", color="#ddd", linewidth=0.6)
        ax.tick_params(labelsize=8)
        fig.legend(fontsize=8, frameon=False, loc="outside right center")
        ax.set_title(f"Unsafe-LZ rate against LZ recall: {dataset} ({data}, scale {scale})", fontsize=10)
        paths = output.save(fig, out_dir / f"operating_{slug(dataset)}_{slug(scale)}.png")
        figures.append(
            Figure(
                paths[0],
                f"Safety operating point: {dataset}",
                f"Unsafe-LZ rate (non-LZ points predicted LZ / points predicted LZ) against LZ recall on the "
                f"evaluation split of {dataset} as the threshold on each method's LZ score moves (pr_curve; the "
                "lowest seed's). Dashed line: the target unsafe-LZ rate; dot: the evaluation split at the "
                "threshold chosen on the held-out training part (the operating-point table).",
                "operating",
                paths[1:],
            )
        )
    return figures


# ---- cross-dataset heatmap -------------------------------------------------------------------------


def cross_matrix(records: Sequence[SeedGroup]) -> tuple[list[str], list[str], dict[tuple[str, str], SeedGroup]]:
    """Training datasets, evaluation datasets (first-seen order) and the record of each pair."""
    trains = list(dict.fromkeys(train_dataset(r) for r in records))
    evals = list(dict.fromkeys(r.dataset for r in records))
    return trains, evals, {(train_dataset(r), r.dataset): r for r in records}


def cross_figure(rs: ResultSet, out_dir: Path, output: FigureOutput) -> Figure | None:
    recs = cross_records(rs)
    if not recs:
        return None
    import numpy as np

    plt = pyplot()
    methods = method_order(sorted({r.method for r in recs}))
    n = len(methods)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    trains_all = list(dict.fromkeys(train_dataset(r) for r in recs))
    evals_all = list(dict.fromkeys(r.dataset for r in recs))
    w = 1.2 + 1.3 * len(evals_all)
    h = 1.2 + 0.7 * len(trains_all)
    fig, axs = plt.subplots(nrows, ncols, figsize=(w * ncols + 1.0, h * nrows), squeeze=False, layout="constrained")
    image = None
    for ax, method in zip(axs.ravel(), methods):
        trains, evals, cells = cross_matrix([r for r in recs if r.method == method])
        grid = np.full((len(trains), len(evals)), np.nan)
        for (t, e), r in cells.items():
            grid[trains.index(t), evals.index(e)] = r.number("metrics", "miou")
        image = ax.imshow(grid, cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
        for (t, e), r in cells.items():
            miou, unsafe = r.number("metrics", "miou"), r.number("metrics", "unsafe_lz_rate")
            text = (
                ("—" if math.isnan(miou) else f"{miou:.2f}")
                + "\nunsafe "
                + ("—" if math.isnan(unsafe) else f"{unsafe:.2f}")
            )
            ax.text(
                evals.index(e),
                trains.index(t),
                text,
                ha="center",
                va="center",
                fontsize=7,
                color="black" if not math.isnan(miou) and miou > 0.6 else "white",
            )
        ax.set_xticks(range(len(evals)), evals, rotation=30, ha="right", fontsize=7)
        ax.set_yticks(range(len(trains)), trains, fontsize=7)
        ax.set_xlabel("evaluated on", fontsize=8)
        ax.set_ylabel("trained on", fontsize=8)
        ax.set_title(method, fontsize=9)
    for ax in axs.ravel()[n:]:
        ax.set_axis_off()
    if image is not None:
        fig.colorbar(image, ax=axs.ravel().tolist(), shrink=0.8, label="mIoU")
    fig.suptitle("Cross-dataset: mIoU (colour) and unsafe-LZ rate, trained on (rows) x evaluated on", fontsize=10)
    paths = output.save(fig, out_dir / "cross_dataset.png")
    return Figure(
        paths[0],
        "Cross-dataset matrix",
        "Per method: each training dataset (rows) against each evaluation dataset (columns), coloured by mIoU "
        "(0 to 1, one scale for all panels) and annotated with mIoU and the unsafe-LZ rate (reference backend; "
        "means over seeds). The cross-dataset table gives the intervals, the share of points scored and input "
        "drift.",
        "cross",
        paths[1:],
    )


def trust_figures(rs: ResultSet, out_dir: Path, output: FigureOutput) -> list[Figure]:
    """Every figure of this module that has data (older results files give none)."""
    figs = learning_curve_figures(rs, out_dir, output) + operating_figures(rs, out_dir, output)
    cross = cross_figure(rs, out_dir, output)
    return figs + ([cross] if cross is not None else [])
