"""Radar charts (the paper's Fig. 5) and qualitative top-down figures (Figs. 6-8).

Matplotlib with the Agg backend, imported inside the functions so importing lzbench.report stays
light. Colours, site markers and output formats are lzbench.report.style's (one scheme, from the
label YAML's color_map): LZ blue, non-LZ red, unlabelled grey, no points black; the error map
gives each outcome its own colour, the dangerous error (predicted LZ where the ground truth is
non-LZ) yellow. Top-down panels are in metres from the crop's lower-left corner, with a scale bar,
colourbars for height and intensity, and the materials by name.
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
from lzbench.report.render import Figure
from lzbench.report.style import (
    ERROR_NAMES,
    NO_POINTS,
    FigureOutput,
    Palette,
    add_scale_bar,
    draw_site_markers,
    error_classes,
    material_colours,
    material_names,
    pyplot,
    site_handles,
)
from lzbench.report.tables import PROPOSED, hardware_of, method_order, paper_dataset, primary_records
from lzbench.results import ResultSet, RunRecord
from lzbench.types import UNLABELED

DEFAULT_OUTPUT = FigureOutput()
# The vehicle each of the paper's datasets was flown with (lzbench.vehicles), for the drawn sites.
DEFAULT_VEHICLES = {"Holyrood-Paradise": "m600", "Lighthouse-Bell412": "bell412", "HKairport-AMtown": "m300"}
METHOD_COLOURS = ["#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666"]


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "x"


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


def radar_chart(
    records: Sequence[RunRecord], path: Path, title: str, output: FigureOutput = DEFAULT_OUTPUT
) -> list[Path]:
    plt = pyplot()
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
    return output.save(fig, path)


def radar_figures(rs: ResultSet, out_dir: Path, output: FigureOutput = DEFAULT_OUTPUT) -> list[Figure]:
    groups: dict[tuple[str, str, str], list[RunRecord]] = {}
    for r in primary_records(rs):
        groups.setdefault((r.dataset, r.data, r.scale), []).append(r)
    figures = []
    for (dataset, data, scale), recs in groups.items():
        order = method_order([r.method for r in recs])
        recs = sorted(recs, key=lambda r: order.index(r.method))
        hardware = ", ".join(dict.fromkeys(hardware_of(r) for r in recs))
        paper = paper_dataset(dataset)
        title = f"{dataset} ({data}, scale {scale})" + (f"\nstands for the paper's {paper}" if paper else "")
        paths = radar_chart(recs, out_dir / f"radar_{slug(dataset)}_{slug(scale)}.png", title, output)
        figures.append(
            Figure(
                paths[0],
                f"Radar chart: {dataset}",
                f"As the paper's Fig. 5: mIoU, accuracy and throughput per method on {dataset} "
                f"({data} data, scale {scale}, timed on {hardware}); throughput normalised to the "
                "best method on a log scale.",
                "radar",
                paths[1:],
            )
        )
    return figures


# ---- qualitative top-down figures ------------------------------------------------------------


@dataclass
class TopDown:
    """A top-down raster of one cloud: each pixel shows its highest point."""

    extent: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax (imshow, origin lower)
    index: np.ndarray  # (H, W) index of the pixel's top point, -1 where no point landed

    @property
    def origin(self) -> tuple[float, float]:
        """The lower-left corner: figures draw metres from here."""
        return (self.extent[0], self.extent[2])

    @property
    def span(self) -> float:
        return self.extent[1] - self.extent[0]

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


def _site_cell(n_points: int, extent: tuple[float, float, float, float]) -> float:
    """0.5 m (the site selector's default) unless the cloud is too sparse for it: empty cells are
    unknown, hence unsafe, so a sparse cloud would show no site at all."""
    area = max((extent[1] - extent[0]) * (extent[3] - extent[2]), 1e-6)
    density = n_points / area
    return max(0.5, math.ceil(math.sqrt(8.0 / max(density, 1e-9)) * 2) / 2)


@dataclass
class SiteContext:
    """What every panel's sites are checked against: the ground truth's label grid."""

    xyz: np.ndarray
    vehicle: str
    cell: float
    gt_grid: Any  # lzbench.sites.LabelGrid
    origin: tuple[float, float]


def _site_context(xyz: np.ndarray, gt: np.ndarray, vehicle: str, cell: float, td: TopDown) -> SiteContext | None:
    try:
        from lzbench.sites import label_grid
    except ImportError:  # pragma: no cover - lzbench.sites is part of the package
        return None
    return SiteContext(xyz, vehicle, cell, label_grid(xyz, gt, cell=cell), td.origin)


def _mark_sites(ax: Any, ctx: SiteContext, labels: np.ndarray) -> set[str]:
    """The top 3 sites `labels` lead to, checked against the ground truth; says so when none."""
    from lzbench.sites import disc_is_safe, select_sites

    sites = select_sites(ctx.xyz, labels, ctx.vehicle, cell=ctx.cell, k=3)
    safe: list[bool | None] = [disc_is_safe(ctx.gt_grid, s.centre, s.radius) for s in sites]
    kinds = draw_site_markers(ax, sites, safe, offset=ctx.origin)
    if not sites:  # say so: an empty panel would read as "not computed"
        ax.text(
            0.02,
            0.02,
            f"no {ctx.vehicle} site",
            transform=ax.transAxes,
            fontsize=7,
            color="white",
            bbox={"facecolor": "black", "alpha": 0.6, "pad": 2},
        )
    return kinds


@dataclass
class QualitativeInput:
    dataset: str
    input: str
    eval_dir: Path
    records: list[RunRecord]  # one per method, with predictions


def _sequence_dirs(eval_dir: Path) -> list[Path]:
    return sorted(p for p in (eval_dir / "sequences").glob("*") if (p / "velodyne").is_dir())


def _layout(plt: Any, ncols: int, width_m: float, height_m: float) -> tuple[Any, np.ndarray]:
    """2 x ncols panels shaped like the crop's footprint (3.2 in on its long side, 1.9 in at least)."""
    aspect = height_m / max(width_m, 1e-9)
    panel_w = float(np.clip(3.2 / max(aspect, 1.0), 1.9, 3.2))
    panel_h = float(np.clip(3.2 * min(aspect, 1.0), 1.9, 3.2))
    fig, axs = plt.subplots(
        2,
        ncols,
        figsize=(panel_w * ncols + 3.2, 2 * panel_h + 1.9),
        squeeze=False,
        layout="constrained",
        sharex=True,
        sharey=True,
    )
    for (i, j), ax in np.ndenumerate(axs):
        ax.set_facecolor(NO_POINTS)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7, labelbottom=i == 1, labelleft=j == 0, length=2)
        if i == 1:
            ax.set_xlabel("x (m)", fontsize=8)
        if j == 0:
            ax.set_ylabel("y (m)", fontsize=8)
    return fig, axs


def _scalar_panel(
    fig: Any, ax: Any, image: np.ndarray, cmap: str, label: str, pct: tuple[float, float], imshow: dict[str, Any]
) -> None:
    """A height or intensity raster with its colourbar (percentiles `pct`: outliers do not wash
    out the scale; the bar's pointed ends say values lie beyond)."""
    plt = pyplot()
    finite = image[np.isfinite(image)]
    lo, hi = (float(v) for v in np.percentile(finite, pct)) if len(finite) else (0.0, 1.0)
    hi = max(hi, lo + 1e-6)
    cm = plt.get_cmap(cmap).with_extremes(bad=NO_POINTS)
    im = ax.imshow(np.ma.masked_invalid(image), cmap=cm, vmin=lo, vmax=hi, **imshow)
    bar = fig.colorbar(im, ax=ax, location="right", shrink=0.85, aspect=22, pad=0.02, extend="both")
    bar.set_label(label, fontsize=8)
    bar.ax.tick_params(labelsize=7)


def qualitative_figure(
    q: QualitativeInput,
    seq: Path,
    index: int,
    path: Path,
    vehicle: str | None,
    title: str,
    output: FigureOutput = DEFAULT_OUTPUT,
    palette: Palette | None = None,
) -> tuple[list[Path], list[str]]:
    """One crop: aerial views, ground truth, materials, each method's prediction (with its sites)
    and error map. Returns the files written and notes (predictions left out, the site grid)."""
    from lzbench.io.semantickitti import SequenceDir, read_label

    plt = pyplot()
    pal = palette or Palette.of()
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
    # the panels show the points' footprint (the raster is square, the crop may not be)
    width_m, height_m = (float(v) for v in np.ptp(cloud.xyz[:, :2].astype(np.float64), axis=0))
    fig, axs = _layout(plt, 2 + len(preds), width_m, height_m)
    imshow = {"origin": "lower", "extent": (0.0, td.span, 0.0, td.span), "interpolation": "nearest"}
    _scalar_panel(
        fig, axs[0, 0], td.values(cloud.xyz[:, 2].astype(np.float64)), "viridis", "height (m)", (2, 98), imshow
    )
    axs[0, 0].set_title("aerial view: height", fontsize=9)
    _scalar_panel(
        fig, axs[1, 0], td.values(cloud.intensity_or_zero.astype(np.float64)), "gray", "intensity", (1, 99), imshow
    )
    axs[1, 0].set_title("aerial view: intensity", fontsize=9)
    add_scale_bar(axs[0, 0], max(width_m, height_m))
    axs[0, 1].imshow(td.colours(pal.label_rgb(gt)), **imshow)
    axs[0, 1].set_title("ground truth", fontsize=9)
    ctx = _site_context(cloud.xyz, gt, vehicle, cell, td) if vehicle else None
    kinds: set[str] = set()
    if ctx is not None:
        kinds |= _mark_sites(axs[0, 1], ctx, gt)
    mat_handles = _materials_panel(axs[1, 1], td, cloud, q, imshow)
    for j, (r, pred) in enumerate(preds, start=2):
        axs[0, j].imshow(td.colours(pal.label_rgb(pred)), **imshow)
        axs[0, j].set_title(f"{r.method} ({r.backend})", fontsize=9)
        if ctx is not None:
            kinds |= _mark_sites(axs[0, j], ctx, pred)
        axs[1, j].imshow(td.colours(pal.error_rgb(pred, gt)), **imshow)
        classes = error_classes(pred, gt)
        scored = int((gt != UNLABELED).sum())
        acc = float(classes["correct"].sum()) / max(scored, 1)
        axs[1, j].set_title(f"errors: acc {acc:.3f}, {int(classes['unsafe'].sum()):,} unsafe pts", fontsize=9)
    for ax in axs.ravel():
        ax.set_xlim(0, max(width_m, 1e-6))
        ax.set_ylim(0, max(height_m, 1e-6))
    fig.legend(
        handles=_legend_handles(pal, kinds, vehicle or ""),
        loc="outside lower center",
        ncol=5,
        fontsize=8,
        frameon=False,
    )
    if mat_handles:
        fig.legend(
            handles=mat_handles,
            loc="outside right upper",
            fontsize=7,
            frameon=False,
            title="materials",
            title_fontsize=8,
            ncol=1 if len(mat_handles) <= 22 else 2,
            handlelength=1.2,
        )
    fig.suptitle(title, fontsize=10)
    if ctx is not None:
        notes.append(f"sites for {vehicle} on a {cell:g} m grid")
    return output.save(fig, path), notes


def _legend_handles(pal: Palette, kinds: set[str], vehicle: str) -> list[Any]:
    from matplotlib.patches import Patch

    handles = [
        Patch(color=pal.lz, label="LZ"),
        Patch(color=pal.non_lz, label="non-LZ"),
        Patch(color=pal.unlabelled, label="unlabelled"),
        Patch(facecolor=NO_POINTS, edgecolor="#888", label="no points"),
    ]
    errors = pal.errors
    handles += [Patch(facecolor=errors[k], edgecolor="#888", label=f"error map: {ERROR_NAMES[k]}") for k in errors]
    return handles + site_handles(kinds, vehicle)


def _materials_panel(ax: Any, td: TopDown, cloud: Any, q: QualitativeInput, imshow: dict[str, Any]) -> list[Any]:
    """Materials by name, every one present; returns their legend entries (empty: no materials)."""
    if cloud.materials is None:
        ax.set_axis_off()
        return []
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Patch

    mats = cloud.materials.astype(np.int64)
    ids = [int(m) for m in np.unique(mats)]
    synthetic = any(r.data == "synthetic" for r in q.records)
    names = material_names([q.eval_dir, *q.eval_dir.parents][:4], synthetic=synthetic)
    colours = material_colours(ids, names)
    lut = np.zeros((max(ids) + 1, 3))
    for m, c in colours.items():
        lut[m] = to_rgb(c)
    ax.imshow(td.colours(lut[mats]), **imshow)
    ax.set_title("materials", fontsize=9)
    return [Patch(color=colours[m], label=names.get(m, f"material {m}")) for m in ids]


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


def qualitative_jobs(
    rs: ResultSet, crops: Sequence[int] | None = None
) -> tuple[list[tuple[QualitativeInput, Path, int]], list[str]]:
    """(input, sequence, crop) per figure to draw, and notes on the datasets left out."""
    jobs = []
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
        jobs += [(q, seq, c) for c in (crops if crops is not None else default_crops(n)) if c < n]
    return jobs, notes


def qualitative_one(
    q: QualitativeInput,
    seq: Path,
    c: int,
    out_dir: Path,
    vehicle: str | None = None,
    output: FigureOutput = DEFAULT_OUTPUT,
) -> tuple[Figure, list[str]]:
    """The figure of one crop, with its caption, and notes on what it left out."""
    v = vehicle or DEFAULT_VEHICLES.get(paper_dataset(q.dataset) or "", "m600")
    r0 = q.records[0]
    title = (
        f"{q.dataset} ({r0.data}, scale {r0.scale}), {q.input} {seq.name}/{c:06d}: top-down, highest point per pixel"
    )
    path = out_dir / f"qualitative_{slug(q.dataset)}_{slug(r0.scale)}_{q.input}_{seq.name}_{c:06d}.png"
    paths, fig_notes = qualitative_figure(q, seq, c, path, v, title, output)
    notes = [n_ for n_ in fig_notes if not n_.startswith("sites for")]
    site_note = next((n_ for n_ in fig_notes if n_.startswith("sites for")), None)
    caption = (
        "As the paper's Figs. 6-8: top-down views in metres from the crop's corner (height and "
        "intensity with their colourbars, the materials by name), ground truth and each method's "
        "prediction (LZ blue, non-LZ red, unlabelled grey, no points black); below each prediction "
        "its error map: correct near-white, predicted LZ on non-LZ (the dangerous error) yellow, "
        "missed LZ cyan, not labelled purple, not scored grey."
        + (
            f" Circles: the clear areas of the top 3 landing sites each labelling leads to ({site_note}; "
            "rank 1 solid, others dashed, the rank beside each), green where the ground truth agrees, "
            "magenta where not."
            if site_note
            else ""
        )
    )
    return Figure(
        paths[0], f"Qualitative: {q.dataset}, {q.input} {seq.name}/{c:06d}", caption, "qualitative", paths[1:]
    ), notes


def qualitative_figures(
    rs: ResultSet,
    out_dir: Path,
    crops: Sequence[int] | None = None,
    vehicle: str | None = None,
    output: FigureOutput = DEFAULT_OUTPUT,
) -> tuple[list[Figure], list[str]]:
    """Figures for the chosen crops of every evaluated dataset; notes say what was left out."""
    jobs, notes = qualitative_jobs(rs, crops)
    figures = []
    for q, seq, c in jobs:
        fig, more = qualitative_one(q, seq, c, out_dir, vehicle, output)
        figures.append(fig)
        notes += more
    return figures, notes
