"""Generalisation sweeps (`lzbench sweep`): tabulate sweep.json, draw mIoU and unsafe-LZ rate
against each perturbation.

sweep.json's format, and reading it, are `lzbench.sweepfile`'s. One figure per perturbation kind: a
row of panels per dataset, mIoU and unsafe-LZ rate against the value, one curve per method (and
training dataset, when several); several seeds are averaged, with error bars of the sample
standard deviation. Numeric axes are logarithmic when every value is positive and they span a
factor of 10 or more; sensor names are categories in the order of the file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lzbench.report.figures import slug
from lzbench.report.pareto import METHOD_PALETTE
from lzbench.report.render import Figure
from lzbench.report.style import FigureOutput, pyplot
from lzbench.report.table_base import Stat, Table, make_table, method_order, stat_from
from lzbench.sweepfile import PERTURBATIONS, SENSOR, read_sweep
from lzbench.sweepfile import find_sweep as find_sweep  # the report's inputs (lzbench.report.build)

# the axis label of each sweep.json perturbation (lzbench.sweepfile.PERTURBATIONS)
PERTURBATION_LABELS = {
    "density": "point density (x)",
    "range_noise_m": "range noise sigma (m)",
    "intensity_gain": "intensity gain (x)",
    "sensor": "sensor",
}
SWEEP_METRICS = {"miou": "mIoU", "unsafe_lz_rate": "Unsafe-LZ rate", "accuracy": "Accuracy"}


@dataclass
class SweepSet:
    """The sweep records of one or several sweep.json files."""

    records: list[dict[str, Any]] = field(default_factory=list)
    sources: list[Path] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not self.records


def load_sweeps(paths: Sequence[Path]) -> SweepSet:
    """The records of the sweep.json files `paths` (`lzbench.sweepfile.read_sweep`), each with its "source"."""
    out = SweepSet()
    for p in paths:
        out.records += [{**r, "source": str(p)} for r in read_sweep(p)["records"]]
        out.sources.append(Path(p).resolve())
    return out


def label(kind: str) -> str:
    """The axis label of a perturbation."""
    return PERTURBATION_LABELS.get(kind, kind)


def _key(r: dict[str, Any]) -> tuple:
    return (
        r["method"],
        r["dataset"],
        r["train_dataset"],  # read_sweep fills it in
        r["perturbation"],
        str(r["value"]) if r["perturbation"] == SENSOR else float(r["value"]),
    )


@dataclass(frozen=True)
class SweepPoint:
    method: str
    dataset: str
    train_dataset: str
    perturbation: str
    value: float | str
    metrics: dict[str, float | Stat]
    share_scored: float | Stat
    seeds: int
    data: str = "—"  # the records' "data" and "scale", where the sweep wrote them
    scale: str = "—"


def sweep_points(sweeps: SweepSet) -> list[SweepPoint]:
    """One point per (method, dataset, training dataset, perturbation, value), over its seeds, in
    the order of the file (values of a numeric perturbation sorted)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in sweeps.records:
        groups.setdefault(_key(r), []).append(r)
    out = []
    for key, recs in groups.items():
        method, dataset, train, kind, value = key
        # read_sweep has checked these: a finite number or None
        metrics = {
            m: stat_from([r["metrics"][m] for r in recs if r["metrics"].get(m) is not None]) for m in SWEEP_METRICS
        }
        share = stat_from([r["share_scored"] for r in recs if r.get("share_scored") is not None])
        data, scale = (str(recs[0].get(k) or "—") for k in ("data", "scale"))
        out.append(SweepPoint(method, dataset, train, kind, value, metrics, share, len(recs), data, scale))
    order = method_order(sorted({p.method for p in out}))
    kinds = list(PERTURBATIONS)
    return sorted(
        out,
        key=lambda p: (
            kinds.index(p.perturbation),
            p.dataset,
            order.index(p.method),
            p.train_dataset,
            0.0 if isinstance(p.value, str) else p.value,
        ),
    )


def table_sweep(sweeps: SweepSet) -> Table:
    rows = []
    pts = sweep_points(sweeps)
    for p in pts:
        rows.append(
            {
                "Perturbation": label(p.perturbation),
                "Value": str(p.value) if isinstance(p.value, str) else f"{p.value:g}",
                "Method": p.method,
                "Trained on": p.train_dataset,
                "Dataset": p.dataset,
                "Data": p.data,
                "Scale": p.scale,
                **{col: p.metrics[m] for m, col in SWEEP_METRICS.items()},
                "Share scored": p.share_scored,
            }
        )
    kind = [c for c in ("Data", "Scale") if any(getattr(p, c.lower()) != "—" for p in pts)]
    cols = ["Perturbation", "Value", "Method", "Trained on", "Dataset", *kind, *SWEEP_METRICS.values(), "Share scored"]
    return make_table(
        "sweep",
        "Generalisation sweeps: perturbed evaluation data",
        rows,
        cols,
        "Each trained method scored on perturbed copies of the evaluation data (lzbench sweep, sweep.json): "
        "point density, range noise, intensity gain and sensor swap. Value 1 (density, gain) and 0 (noise) "
        "are the unperturbed data.",
        {c: ".3f" for c in (*SWEEP_METRICS.values(), "Share scored")},
        keys=["Perturbation", "Value", "Method"],
    )


def _mean_std(v: float | Stat) -> tuple[float, float]:
    return (v.mean, v.std) if isinstance(v, Stat) else (float(v), math.nan)


def sweep_figures(sweeps: SweepSet, out_dir: Path, output: FigureOutput, methods: Sequence[str] = ()) -> list[Figure]:
    """One figure per perturbation kind present; `methods` (the report's other methods) keep each
    method's colour the same as in the report's other figures."""
    pts = sweep_points(sweeps)
    order = method_order(sorted({p.method for p in pts}))
    palette = method_order(sorted({*methods, *order}))
    colour = {m: METHOD_PALETTE[palette.index(m) % len(METHOD_PALETTE)] for m in order}
    styles = ("-", "--", ":", "-.")
    figures = []
    for kind in PERTURBATIONS:
        mine = [p for p in pts if p.perturbation == kind]
        if not mine:
            continue
        plt = pyplot()
        datasets = list(dict.fromkeys(p.dataset for p in mine))
        trains = list(dict.fromkeys(p.train_dataset for p in mine))
        categories = list(dict.fromkeys(str(p.value) for p in mine)) if kind == SENSOR else []
        numeric = [float(p.value) for p in mine if not isinstance(p.value, str)]
        log_x = bool(numeric) and min(numeric) > 0 and max(numeric) / min(numeric) >= 10
        fig, axs = plt.subplots(
            len(datasets), 2, figsize=(9.5, 3.2 * len(datasets)), squeeze=False, layout="constrained"
        )
        for row, dataset in zip(axs, datasets):
            for ax, metric in zip(row, ("miou", "unsafe_lz_rate")):
                for method in order:
                    for t_i, train in enumerate(trains):
                        line = [
                            p for p in mine if p.dataset == dataset and p.method == method and p.train_dataset == train
                        ]
                        if not line:
                            continue
                        xs = [categories.index(str(p.value)) if categories else float(p.value) for p in line]
                        ms = [_mean_std(p.metrics[metric]) for p in line]
                        ax.errorbar(
                            xs,
                            [m for m, _ in ms],
                            yerr=[0.0 if math.isnan(s) else s for _, s in ms]
                            if any(p.seeds > 1 for p in line)
                            else None,
                            color=colour[method],
                            linestyle=styles[t_i % len(styles)],
                            marker="o",
                            markersize=4,
                            capsize=2,
                            label=method + (f" (trained on {train})" if len(trains) > 1 else ""),
                        )
                if categories:
                    ax.set_xticks(range(len(categories)), categories, fontsize=8)
                elif log_x:
                    ax.set_xscale("log")
                ax.set_xlabel(label(kind) + (" (log)" if log_x else ""), fontsize=8)
                ax.set_ylabel(SWEEP_METRICS[metric], fontsize=8)
                ax.set_ylim(0.0, 1.0)
                ax.set_title(dataset, fontsize=9)
                ax.tick_params(labelsize=7)
                ax.grid(True, color="#ddd", linewidth=0.6)
        handles, labels = axs[0][0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside right center", fontsize=8, frameon=False, title="method")
        fig.suptitle(f"Generalisation: {label(kind)}", fontsize=10)
        paths = output.save(fig, out_dir / f"sweep_{slug(kind)}.png")
        seeds = max(p.seeds for p in mine)
        figures.append(
            Figure(
                paths[0],
                f"Sweep: {label(kind)}",
                f"mIoU and unsafe-LZ rate of each trained method on evaluation data perturbed by "
                f"{label(kind)} (lzbench sweep), one curve per method."
                + (f" Means over up to {seeds} seeds, error bars the sample std." if seeds > 1 else ""),
                "sweep",
                paths[1:],
            )
        )
    return figures
