"""Accuracy against throughput: mIoU over throughput (log scale) for every method and backend.

One panel per dataset (and scale), one colour per method, one marker per backend; the Pareto front
(the points no other point beats on both mIoU and throughput) is drawn as a step line. With several
seeds a point is their mean, with error bars of the sample standard deviation. Only values from
results.json are drawn (lzbench.report.table_base).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from lzbench.report.render import Figure
from lzbench.report.style import FigureOutput, pyplot
from lzbench.report.table_base import SeedGroup, Stat, hardware_of, in_domain, method_order, seed_groups
from lzbench.results import ResultSet

BACKEND_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "h", "<", ">")
# Colour-blind-safe (Okabe-Ito, then Dark2), one per method in the paper's order.
METHOD_PALETTE = (
    "#0072B2",
    "#D55E00",
    "#009E73",
    "#CC79A7",
    "#E69F00",
    "#56B4E9",
    "#000000",
    "#7570b3",
    "#66a61e",
    "#a6761d",
)


@dataclass(frozen=True)
class Point:
    method: str
    backend: str
    miou: float
    miou_std: float
    throughput: float
    throughput_std: float
    seeds: int


def _mean_std(value: float | Stat) -> tuple[float, float, int]:
    return (value.mean, value.std, value.n) if isinstance(value, Stat) else (float(value), math.nan, 1)


def points(records: Sequence[SeedGroup]) -> list[Point]:
    """A point per (method, backend) that has both a finite mIoU and a positive throughput."""
    out = []
    for r in records:
        miou, miou_sd, n = _mean_std(r.stat("metrics", "miou"))
        tp, tp_sd, _ = _mean_std(r.stat("timing", "throughput_pts_s"))
        if math.isfinite(miou) and math.isfinite(tp) and tp > 0:
            out.append(Point(r.method, r.backend, miou, miou_sd, tp, tp_sd, n))
    return out


def pareto_front(pts: Sequence[Point]) -> list[Point]:
    """The points no other point beats on both axes (higher mIoU and higher throughput), by throughput."""
    front = []
    best = -math.inf
    for p in sorted(pts, key=lambda p: (-p.throughput, -p.miou)):
        if p.miou > best:
            front.append(p)
            best = p.miou
    return sorted(front, key=lambda p: p.throughput)


def pareto_groups(rs: ResultSet) -> dict[tuple[str, str], list[Point]]:
    """(dataset, scale) -> its points, benchmark records only (timing-only ones have no mIoU)."""
    groups: dict[tuple[str, str], list[SeedGroup]] = {}
    for r in seed_groups(in_domain(rs.benchmark)):
        groups.setdefault((r.dataset, r.scale), []).append(r)
    out = {key: points(recs) for key, recs in sorted(groups.items())}
    return {k: v for k, v in out.items() if v}


def pareto_figure(rs: ResultSet, out_dir: Path, output: FigureOutput) -> Figure | None:
    """The plot, one panel per dataset and scale; None when no record has both numbers."""
    groups = pareto_groups(rs)
    if not groups:
        return None
    plt = pyplot()
    all_pts = [p for pts in groups.values() for p in pts]
    methods = method_order(sorted({p.method for p in all_pts}))
    backends = list(dict.fromkeys(sorted({p.backend for p in all_pts}, key=lambda b: (b != "torch", b))))
    colour = {m: METHOD_PALETTE[i % len(METHOD_PALETTE)] for i, m in enumerate(methods)}
    marker = {b: BACKEND_MARKERS[i % len(BACKEND_MARKERS)] for i, b in enumerate(backends)}
    n = len(groups)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig, axs = plt.subplots(nrows, ncols, figsize=(4.2 * ncols + 1.8, 3.6 * nrows), squeeze=False, layout="constrained")
    for ax, ((dataset, scale), pts) in zip(axs.ravel(), groups.items()):
        front = pareto_front(pts)
        xs = [p.throughput for p in pts]
        x_lo, x_hi = min(xs) / 2.5, max(xs) * 2.5
        lo = min(p.miou for p in pts)
        y_lo, y_hi = max(0.0, lo - 0.05), min(1.0, max(p.miou for p in pts) + 0.03)
        # the edge of the region the front dominates: from the left edge at the best mIoU, down each
        # step, to the bottom at the fastest point
        ax.step(
            [x_lo, *(p.throughput for p in front), front[-1].throughput],
            [front[0].miou, *(p.miou for p in front), y_lo],
            where="pre",
            color="#444",
            linewidth=1.0,
            linestyle="--",
            zorder=1,
        )
        for p in pts:
            on_front = p in front
            ax.errorbar(
                p.throughput,
                p.miou,
                yerr=None if math.isnan(p.miou_std) else p.miou_std,
                xerr=None if math.isnan(p.throughput_std) else p.throughput_std,
                marker=marker[p.backend],
                markersize=8 if on_front else 6.5,
                color=colour[p.method],
                markeredgecolor="black" if on_front else "white",
                markeredgewidth=1.2 if on_front else 0.6,
                linestyle="none",
                elinewidth=0.8,
                capsize=2,
                zorder=3,
            )
        ax.set_xscale("log")
        ax.set_title(f"{dataset} (scale {scale})", fontsize=9)
        ax.set_xlabel("throughput (points/s, log scale; eq. 6)", fontsize=8)
        ax.set_ylabel("mIoU", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="major", color="#ddd", linewidth=0.6)
        ax.grid(True, which="minor", axis="x", color="#f0f0f0", linewidth=0.4)
        ax.set_xlim(x_lo, x_hi)
        ax.set_ylim(y_lo, y_hi)
    for ax in axs.ravel()[n:]:
        ax.set_axis_off()
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colour[m], marker="o", linestyle="none", label=m) for m in methods]
    handles += [
        Line2D([], [], color="#777", marker=marker[b], linestyle="none", markeredgecolor="white", label=b)
        for b in backends
    ]
    handles.append(Line2D([], [], color="#444", linestyle="--", label="Pareto front (black edge: on it)"))
    fig.legend(handles=handles, loc="outside right center", fontsize=8, frameon=False, title="method / backend")
    seeds = max(p.seeds for p in all_pts)
    hardware = "; ".join(dict.fromkeys(hardware_of(r) for r in rs.benchmark))
    fig.suptitle(
        "Accuracy against throughput" + (f"\n(mean ± std over up to {seeds} seeds)" if seeds > 1 else ""), fontsize=10
    )
    paths = output.save(fig, out_dir / "pareto_miou_throughput.png")
    caption = (
        "mIoU against throughput (points / inference time, eq. 6, log scale) of every method (colour) "
        "and backend (marker), per dataset; the dashed step line is the Pareto front: no other point "
        f"has both a higher mIoU and a higher throughput. Timed on {hardware}."
        + (" Points with error bars are means over seeds (± sample std)." if seeds > 1 else "")
    )
    return Figure(paths[0], "Accuracy against throughput (Pareto)", caption, "pareto", paths[1:])
