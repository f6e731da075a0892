"""Radar charts (the paper's Fig. 5) and qualitative top-down figures (Figs. 6-8).

Matplotlib with the Agg backend, imported inside the functions so importing lzbench.report stays
light. Colours follow the paper: LZ blue, non-LZ red, no points black. The error map gives the
dangerous error (predicted LZ where the ground truth is non-LZ) its own colour, yellow, which
appears nowhere else.
"""

from __future__ import annotations

import math
import re
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.fsutil import atomic_path
from lzbench.report.render import Figure
from lzbench.report.tables import PROPOSED, method_order, paper_dataset, primary_records
from lzbench.results import ResultSet, RunRecord
from lzbench.types import LZ, NON_LZ, UNLABELED

LABEL_COLOURS = {UNLABELED: (0.55, 0.55, 0.55), LZ: (0.13, 0.40, 0.95), NON_LZ: (0.90, 0.12, 0.10)}
NO_POINTS = (0.0, 0.0, 0.0)
ERROR_COLOURS = {
    "correct": (0.42, 0.42, 0.42),
    "unsafe": (1.0, 0.86, 0.0),  # predicted LZ on ground-truth non-LZ: the error that crashes aircraft
    "missed": (0.0, 0.80, 0.85),  # predicted non-LZ on ground-truth LZ: safe ground thrown away
    "unpredicted": (0.65, 0.25, 0.85),  # left unlabelled by the method (counted as an error, strict mode)
    "ignored": (0.20, 0.20, 0.20),  # ground truth unlabelled: not scored
}
ERROR_NAMES = {
    "correct": "correct",
    "unsafe": "predicted LZ on non-LZ (unsafe)",
    "missed": "missed LZ",
    "unpredicted": "not labelled",
    "ignored": "not scored (no ground truth)",
}
# The vehicle each of the paper's datasets was flown with (lzbench.vehicles), for the drawn sites.
DEFAULT_VEHICLES = {"Holyrood-Paradise": "m600", "Lighthouse-Bell412": "bell412", "HKairport-AMtown": "m300"}
METHOD_COLOURS = ["#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666"]


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "x"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    _pyplot().close(fig)
    if path.stat().st_size == 0:  # pragma: no cover - matplotlib always writes something
        raise DataError(path, "figure was written empty")
    return path


# ---- radar charts ----------------------------------------------------------------------------


@dataclass
class RadarAxes:
    """How each axis maps a value to a radius in [0, 1] (said on the chart)."""

    score_floor: float  # mIoU and accuracy: this value at the centre, 1.0 at the rim
    best_throughput: float  # at the rim
    decades: int  # throughput best / 10**decades at the centre


def radar_axes(records: Sequence[RunRecord]) -> RadarAxes:
    scores = [
        v for r in records for v in (r.number("metrics", "miou"), r.number("metrics", "accuracy")) if not math.isnan(v)
    ]
    floor = max(0.0, math.floor(min(scores, default=0.5) * 10) / 10 - 0.1)
    tps = [t for r in records if not math.isnan(t := r.number("timing", "throughput_pts_s")) and t > 0]
    best = max(tps, default=1.0)
    decades = max(1, math.ceil(math.log10(best / min(tps)))) if tps else 1
    return RadarAxes(floor, best, decades)


def radar_radii(record: RunRecord, axes: RadarAxes) -> list[float]:
    """[mIoU, accuracy, throughput] as radii; a missing value sits at the centre."""
    out = []
    for key in ("miou", "accuracy"):
        v = record.number("metrics", key)
        out.append(0.0 if math.isnan(v) else float(np.clip((v - axes.score_floor) / (1 - axes.score_floor), 0, 1)))
    t = record.number("timing", "throughput_pts_s")
    out.append(
        0.0
        if math.isnan(t) or t <= 0
        else float(np.clip(1 + math.log10(t / axes.best_throughput) / axes.decades, 0, 1))
    )
    return out


def radar_chart(records: Sequence[RunRecord], path: Path, title: str) -> Path:
    plt = _pyplot()
    axes = radar_axes(records)
    labels = ["mIoU", "Accuracy", "Throughput"]
    angles = np.linspace(0, 2 * np.pi, len(labels), endpoint=False) + np.pi / 2
    fig = plt.figure(figsize=(6.4, 6.4))
    ax = fig.add_subplot(projection="polar")
    for i, r in enumerate(records):
        radii = radar_radii(r, axes)
        colour = METHOD_COLOURS[i % len(METHOD_COLOURS)]
        a = np.r_[angles, angles[:1]]
        v = np.r_[radii, radii[:1]]
        ax.plot(a, v, color=colour, linewidth=2.2 if r.method == PROPOSED else 1.5, label=r.method)
        ax.fill(a, v, color=colour, alpha=0.12)
    ax.set_xticks(angles)
    ax.set_xticklabels(
        [
            f"mIoU\n({axes.score_floor:.1f} - 1.0)",
            f"Accuracy\n({axes.score_floor:.1f} - 1.0)",
            f"Throughput\n(log, best = {axes.best_throughput:,.0f} pts/s)",
        ],
        fontsize=9,
    )
    ax.tick_params(axis="x", pad=14)
    ax.set_ylim(0, 1)
    ax.set_yticks([0.25, 0.5, 0.75, 1.0])
    ax.set_yticklabels([])
    ax.set_title(title, fontsize=11, pad=28)
    ax.legend(loc="upper left", bbox_to_anchor=(1.08, 1.02), fontsize=9, frameon=False, title="method")
    note = (
        f"Rim = best. mIoU and accuracy: {axes.score_floor:.1f} at the centre, 1.0 at the rim. Throughput: "
        f"log10 scale normalised to the best method ({axes.best_throughput:,.0f} pts/s at the rim); the "
        f"centre is 1/{10**axes.decades:,} of it."
    )
    fig.text(0.5, -0.02, textwrap.fill(note, 90), ha="center", va="top", fontsize=8)
    return _save(fig, path)


def radar_figures(rs: ResultSet, out_dir: Path) -> list[Figure]:
    groups: dict[tuple[str, str, str], list[RunRecord]] = {}
    for r in primary_records(rs):
        groups.setdefault((r.dataset, r.data, r.scale), []).append(r)
    figures = []
    for (dataset, data, scale), recs in groups.items():
        order = method_order([r.method for r in recs])
        recs = sorted(recs, key=lambda r: order.index(r.method))
        hardware = ", ".join(dict.fromkeys(r.hardware for r in recs))
        paper = paper_dataset(dataset)
        title = f"{dataset} ({data}, scale {scale})" + (f"\nstands for the paper's {paper}" if paper else "")
        path = radar_chart(recs, out_dir / f"radar_{slug(dataset)}_{slug(scale)}.png", title)
        figures.append(
            Figure(
                path,
                f"Radar chart: {dataset}",
                f"As the paper's Fig. 5: mIoU, accuracy and throughput per method on {dataset} "
                f"({data} data, scale {scale}, timed on {hardware}); throughput normalised to the "
                "best method on a log scale.",
                "radar",
            )
        )
    return figures


# ---- qualitative top-down figures ------------------------------------------------------------


@dataclass
class TopDown:
    """A top-down raster of one cloud: each pixel shows its highest point."""

    extent: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax (imshow, origin lower)
    index: np.ndarray  # (H, W) index of the pixel's top point, -1 where no point landed

    def values(self, per_point: np.ndarray, empty: float = np.nan) -> np.ndarray:
        out = np.full(self.index.shape, empty, dtype=np.float64)
        hit = self.index >= 0
        out[hit] = per_point[self.index[hit]]
        return out

    def colours(self, per_point_rgb: np.ndarray) -> np.ndarray:
        img = np.zeros((*self.index.shape, 3))
        img[:] = NO_POINTS
        hit = self.index >= 0
        img[hit] = per_point_rgb[self.index[hit]]
        return img


def top_down(xyz: np.ndarray, pixels: int | None = None) -> TopDown:
    """`pixels` across; by default about 3 points per pixel (64 to 300), so a sparse cloud is not
    drawn as speckle and a dense one keeps its detail (the paper's images are 300 x 300)."""
    if pixels is None:
        pixels = int(np.clip(math.sqrt(len(xyz) / 3.0), 64, 300))
    xy = np.asarray(xyz[:, :2], dtype=np.float64)
    lo = xy.min(axis=0)
    span = float(max(np.ptp(xy[:, 0]), np.ptp(xy[:, 1]), 1e-6))
    px = span / pixels
    ij = np.minimum(((xy - lo) / px).astype(np.int64), pixels - 1)
    flat = ij[:, 1] * pixels + ij[:, 0]
    # sort by pixel, then by height, so the last point of each pixel is its highest (what a camera
    # looking down would see, as the orthographic projection's "highest" winner)
    order = np.lexsort((xyz[:, 2], flat))
    last = np.r_[flat[order][1:] != flat[order][:-1], True]
    index = np.full(pixels * pixels, -1, np.int64)
    index[flat[order][last]] = order[last]
    return TopDown((lo[0], lo[0] + span, lo[1], lo[1] + span), index.reshape(pixels, pixels))


def _label_rgb(labels: np.ndarray) -> np.ndarray:
    lut = np.array([LABEL_COLOURS[UNLABELED], LABEL_COLOURS[LZ], LABEL_COLOURS[NON_LZ]])
    return lut[np.clip(labels.astype(np.int64), 0, 2)]


def error_classes(pred: np.ndarray, gt: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean masks per error kind, in the order of ERROR_COLOURS."""
    return {
        "correct": (gt != UNLABELED) & (pred == gt),
        "unsafe": (gt == NON_LZ) & (pred == LZ),
        "missed": (gt == LZ) & (pred == NON_LZ),
        "unpredicted": (gt != UNLABELED) & (pred == UNLABELED),
        "ignored": gt == UNLABELED,
    }


def _error_rgb(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    rgb = np.zeros((len(gt), 3))
    for kind, mask in error_classes(pred, gt).items():
        rgb[mask] = ERROR_COLOURS[kind]
    return rgb


def _site_cell(n_points: int, extent: tuple[float, float, float, float]) -> float:
    """0.5 m (the site selector's default) unless the cloud is too sparse for it: empty cells are
    unknown, hence unsafe, so a sparse cloud would show no site at all."""
    area = max((extent[1] - extent[0]) * (extent[3] - extent[2]), 1e-6)
    density = n_points / area
    return max(0.5, math.ceil(math.sqrt(8.0 / max(density, 1e-9)) * 2) / 2)


def _draw_sites(ax: Any, xyz: np.ndarray, labels: np.ndarray, gt: np.ndarray, vehicle: str, cell: float) -> int | None:
    """Draw the top sites chosen from `labels`, green when the ground truth agrees, red when not.

    Returns how many were drawn, or None when lzbench.sites is not available."""
    try:
        from lzbench.sites import draw_sites, label_grid, select_sites
    except ImportError:
        return None
    sites = select_sites(xyz, labels, vehicle, cell=cell, k=3)
    draw_sites(ax, sites, label_grid(xyz, gt, cell=cell), annotate=True, legend=False, linewidth=1.6)
    return len(sites)


def _mark_sites(ax: Any, xyz: np.ndarray, labels: np.ndarray, gt: np.ndarray, vehicle: str, cell: float) -> int | None:
    n = _draw_sites(ax, xyz, labels, gt, vehicle, cell)
    if n == 0:  # say so: an empty panel would read as "not computed"
        ax.text(
            0.02,
            0.02,
            f"no {vehicle} site",
            transform=ax.transAxes,
            fontsize=8,
            color="white",
            bbox={"facecolor": "black", "alpha": 0.6, "pad": 2},
        )
    return n


@dataclass
class QualitativeInput:
    dataset: str
    input: str
    eval_dir: Path
    records: list[RunRecord]  # one per method, with predictions


def _sequence_dirs(eval_dir: Path) -> list[Path]:
    return sorted(p for p in (eval_dir / "sequences").glob("*") if (p / "velodyne").is_dir())


def qualitative_figure(
    q: QualitativeInput, seq: Path, index: int, path: Path, vehicle: str | None, title: str
) -> tuple[Path, list[str]]:
    """One crop: aerial views, ground truth, each method's prediction (with its sites) and error map."""
    from lzbench.io.semantickitti import SequenceDir, read_label

    plt = _pyplot()
    sd = SequenceDir(seq)
    if index >= len(sd):
        raise DataError(seq, f"crop {index} asked for, the sequence has {len(sd)}")
    cloud = sd.cloud(index)
    if cloud.labels is None:
        raise DataError(seq / "labels" / f"{index:06d}.label", "ground-truth labels missing for the figure")
    gt = cloud.labels
    preds: list[tuple[RunRecord, np.ndarray]] = []
    notes = []
    for r in q.records:
        rel = r.raw.get("predictions")
        p = r.folder.prediction_dir(str(rel)) / f"{index:06d}.label" if rel else None
        if p is None or not p.exists():
            notes.append(f"{r.label}: no prediction file for {seq.name}/{index:06d} ({p}); left out of the figure")
            continue
        preds.append((r, read_label(p, len(cloud))))
    td = top_down(cloud.xyz)
    cell = _site_cell(len(cloud), td.extent)
    ncols = 2 + len(preds)
    fig, axs = plt.subplots(2, ncols, figsize=(3.1 * ncols, 7.0), squeeze=False, layout="constrained")
    for ax in axs.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_facecolor(NO_POINTS)
    imshow = {"origin": "lower", "extent": td.extent, "interpolation": "nearest"}
    height = td.values(cloud.xyz[:, 2].astype(np.float64))
    finite = height[np.isfinite(height)]
    vmin, vmax = np.percentile(finite, [2, 98]) if len(finite) else (0, 1)
    cmap = plt.get_cmap("viridis").with_extremes(bad=NO_POINTS)
    axs[0, 0].imshow(np.ma.masked_invalid(height), cmap=cmap, vmin=vmin, vmax=vmax, **imshow)
    axs[0, 0].set_title("aerial view: height", fontsize=9)
    inten = td.values(cloud.intensity_or_zero.astype(np.float64))
    gcmap = plt.get_cmap("gray").with_extremes(bad=NO_POINTS)
    axs[1, 0].imshow(
        np.ma.masked_invalid(inten),
        cmap=gcmap,
        vmin=0,
        vmax=max(float(np.nanmax(inten)), 1e-6) if np.isfinite(inten).any() else 1,
        **imshow,
    )
    axs[1, 0].set_title("aerial view: intensity", fontsize=9)
    axs[0, 1].imshow(td.colours(_label_rgb(gt)), **imshow)
    axs[0, 1].set_title("ground truth", fontsize=9)
    sites_drawn = False
    if vehicle:
        sites_drawn = _mark_sites(axs[0, 1], cloud.xyz, gt, gt, vehicle, cell) is not None
    _materials_panel(axs[1, 1], td, cloud, imshow)
    for j, (r, pred) in enumerate(preds, start=2):
        axs[0, j].imshow(td.colours(_label_rgb(pred)), **imshow)
        unsafe = int(error_classes(pred, gt)["unsafe"].sum())
        axs[0, j].set_title(f"{r.method} ({r.backend})", fontsize=9)
        if vehicle:
            _mark_sites(axs[0, j], cloud.xyz, pred, gt, vehicle, cell)
        axs[1, j].imshow(td.colours(_error_rgb(pred, gt)), **imshow)
        scored = int((gt != UNLABELED).sum())
        acc = float(error_classes(pred, gt)["correct"].sum()) / max(scored, 1)
        axs[1, j].set_title(f"errors: acc {acc:.3f}, {unsafe:,} unsafe pts", fontsize=9)
    for ax in axs.ravel():
        ax.set_xlim(td.extent[0], td.extent[1])
        ax.set_ylim(td.extent[2], td.extent[3])
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(color=LABEL_COLOURS[LZ], label="LZ"),
        Patch(color=LABEL_COLOURS[NON_LZ], label="non-LZ"),
        Patch(color=LABEL_COLOURS[UNLABELED], label="unlabelled"),
        Patch(facecolor=NO_POINTS, edgecolor="#888", label="no points"),
    ]
    handles += [
        Patch(color=ERROR_COLOURS[k], label=ERROR_NAMES[k]) for k in ("correct", "unsafe", "missed", "unpredicted")
    ]
    if sites_drawn:
        handles += [
            Line2D([], [], color="#1a9850", lw=1.6, label=f"{vehicle} site, safe in ground truth"),
            Line2D([], [], color="#d73027", lw=1.6, label=f"{vehicle} site, unsafe in ground truth"),
        ]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=11)
    if sites_drawn:
        notes.append(f"sites for {vehicle} on a {cell:g} m grid")
    return _save(fig, path), notes


def _materials_panel(ax: Any, td: TopDown, cloud: Any, imshow: dict[str, Any]) -> None:
    if cloud.materials is None:
        ax.set_axis_off()
        return
    mats = cloud.materials.astype(np.int64)
    ids = np.unique(mats)
    palette = np.array(_pyplot().get_cmap("tab20").colors)
    lut = np.zeros((int(ids.max()) + 1, 3))
    for i, m in enumerate(ids):
        lut[m] = palette[i % len(palette)]
    ax.imshow(td.colours(lut[mats]), **imshow)
    ax.set_title("materials (id)", fontsize=9)
    from matplotlib.patches import Patch

    ax.legend(
        handles=[Patch(color=lut[m], label=str(m)) for m in ids[:10]],
        fontsize=6,
        loc="upper right",
        framealpha=0.7,
        handlelength=1,
    )


def qualitative_inputs(rs: ResultSet) -> list[QualitativeInput]:
    groups: dict[Path, QualitativeInput] = {}
    for r in primary_records(rs):
        eval_dir = r.path("eval")
        if eval_dir is None or r.path("predictions") is None:
            continue
        q = groups.setdefault(eval_dir.resolve(), QualitativeInput(r.dataset, r.input, eval_dir, []))
        q.records.append(r)
    for q in groups.values():
        order = method_order([r.method for r in q.records])
        q.records.sort(key=lambda r: order.index(r.method))
    return list(groups.values())


def default_crops(n: int) -> list[int]:
    """The first crop and the middle one."""
    return sorted({0, n // 2}) if n else []


def qualitative_figures(
    rs: ResultSet, out_dir: Path, crops: Sequence[int] | None = None, vehicle: str | None = None
) -> tuple[list[Figure], list[str]]:
    """Figures for the chosen crops of every evaluated dataset; notes say what was left out."""
    figures: list[Figure] = []
    notes: list[str] = []
    for q in qualitative_inputs(rs):
        seqs = _sequence_dirs(q.eval_dir)
        if not seqs:
            notes.append(
                f"{q.eval_dir}: no evaluated clouds on disk; qualitative figures for {q.dataset} ({q.input}) left out"
            )
            continue
        seq = seqs[0]
        n = len(list((seq / "velodyne").glob("*.bin")))
        chosen = [c for c in (crops if crops is not None else default_crops(n)) if c < n]
        v = vehicle or DEFAULT_VEHICLES.get(paper_dataset(q.dataset) or "", "m600")
        r0 = q.records[0]
        for c in chosen:
            title = (
                f"{q.dataset} ({r0.data}, scale {r0.scale}), {q.input} {seq.name}/{c:06d}: top-down, "
                "highest point per pixel"
            )
            path = out_dir / f"qualitative_{slug(q.dataset)}_{slug(r0.scale)}_{q.input}_{seq.name}_{c:06d}.png"
            fig_path, fig_notes = qualitative_figure(q, seq, c, path, v, title)
            notes += [n_ for n_ in fig_notes if not n_.startswith("sites for")]
            site_note = next((n_ for n_ in fig_notes if n_.startswith("sites for")), None)
            figures.append(
                Figure(
                    fig_path,
                    f"Qualitative: {q.dataset}, {q.input} {seq.name}/{c:06d}",
                    "As the paper's Figs. 6-8: top-down views, ground truth and each method's "
                    "prediction (LZ blue, non-LZ red, no points black); below each prediction its "
                    "error map, with predicted-LZ-on-non-LZ (the dangerous error) in yellow."
                    + (
                        f" Circles: the top landing sites each labelling leads to ({site_note}; rank 1 "
                        "solid), green where the ground truth agrees, red where not."
                        if site_note
                        else ""
                    ),
                    "qualitative",
                )
            )
    return figures, notes
