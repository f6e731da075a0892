"""One look for every lzbench figure: colours, site markers, scale bars, material names, file output.

Label colours come from the label YAML's `color_map` (lzbench/config/lz-labels.yaml: LZ blue,
non-LZ red, unlabelled grey), so the report, `lzbench sites` and coloured exports agree. "No
points" is black. The error map gives each outcome its own colour, none of them a label colour:
correct near-white, unsafe (predicted LZ on ground-truth non-LZ: the error that crashes aircraft)
yellow, missed (predicted non-LZ on LZ: safe ground thrown away) cyan, not labelled purple, not
scored (no ground truth) the unlabelled grey. Landing sites are outlined circles (the vehicle's
clear area, rank 1 solid, others dashed) with a centre cross and their rank, green when the ground
truth agrees, magenta when not, white when unchecked; every mark has a black outline, so it reads
on any background.

Matplotlib (Agg) is imported inside the functions, so importing lzbench.report stays light.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.fsutil import atomic_path
from lzbench.labels import LabelSchema
from lzbench.types import LZ, NON_LZ, UNLABELED

NO_POINTS = (0.0, 0.0, 0.0)
CORRECT = (0.93, 0.93, 0.93)
UNSAFE = (1.0, 0.84, 0.0)
MISSED = (0.0, 0.80, 0.85)
UNPREDICTED = (0.62, 0.30, 0.85)
SITE_COLOURS = {"safe": "#3ee63e", "unsafe": "#ff3df5", "unchecked": "#ffffff"}
SITE_NAMES = {"safe": "site, safe in ground truth", "unsafe": "site, unsafe in ground truth", "unchecked": "site"}
OUTLINE = "black"
RANK_CORNERS = ((1, 1), (-1, 1), (1, -1), (-1, -1))
FIG_FORMATS = ("png", "pdf", "svg")
DEFAULT_DPI = 150
# A categorical palette for materials (tab20 then tab20b order, fixed here so figures do not depend
# on matplotlib's defaults); label blue/red are avoided where possible by the order.
MATERIAL_PALETTE = (
    "#2ca02c", "#98df8a", "#8c564b", "#c49c94", "#17becf", "#9edae5", "#bcbd22", "#dbdb8d",
    "#e377c2", "#f7b6d2", "#7f7f7f", "#c7c7c7", "#ff7f0e", "#ffbb78", "#9467bd", "#c5b0d5",
    "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#5254a3", "#8ca252", "#bd9e39",
    "#ad494a", "#a55194", "#6b6ecf", "#b5cf6b", "#e7ba52", "#d6616b", "#ce6dbd", "#9c9ede",
)  # fmt: skip


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ---- colours -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Palette:
    """The label and error colours (RGB, 0-1) of one label schema."""

    unlabelled: tuple[float, float, float]
    lz: tuple[float, float, float]
    non_lz: tuple[float, float, float]

    @classmethod
    def of(cls, schema: LabelSchema | None = None) -> Palette:
        s = schema or LabelSchema.default()
        return cls(s.rgb(UNLABELED), s.rgb(LZ), s.rgb(NON_LZ))

    @property
    def labels(self) -> dict[int, tuple[float, float, float]]:
        return {UNLABELED: self.unlabelled, LZ: self.lz, NON_LZ: self.non_lz}

    @property
    def errors(self) -> dict[str, tuple[float, float, float]]:
        """Colour per error kind, in the order of `error_classes`."""
        return {
            "correct": CORRECT,
            "unsafe": UNSAFE,
            "missed": MISSED,
            "unpredicted": UNPREDICTED,
            "ignored": self.unlabelled,
        }

    def label_rgb(self, labels: np.ndarray) -> np.ndarray:
        """(N, 3) colours of internal labels 0/1/2 (anything else drawn as unlabelled)."""
        lut = np.array([self.unlabelled, self.lz, self.non_lz])
        lab = np.asarray(labels).astype(np.int64)
        return lut[np.where((lab >= 0) & (lab <= 2), lab, 0)]

    def error_rgb(self, pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
        rgb = np.zeros((len(gt), 3))
        colours = self.errors
        for kind, mask in error_classes(pred, gt).items():
            rgb[mask] = colours[kind]
        return rgb


ERROR_NAMES = {
    "correct": "correct",
    "unsafe": "unsafe: predicted LZ on non-LZ",
    "missed": "missed: predicted non-LZ on LZ",
    "unpredicted": "not labelled by the method",
    "ignored": "not scored (no ground truth)",
}


def error_classes(pred: np.ndarray, gt: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean masks per error kind; they do not overlap and cover every point."""
    return {
        "correct": (gt != UNLABELED) & (pred == gt),
        "unsafe": (gt == NON_LZ) & (pred == LZ),
        "missed": (gt == LZ) & (pred == NON_LZ),
        "unpredicted": (gt != UNLABELED) & (pred == UNLABELED),
        "ignored": gt == UNLABELED,
    }


# Families of material names and their shades, so a legend reads at a glance (water blue-green,
# vegetation dark green, grass light green, built surfaces brown/orange...); a name in no family
# takes the next free colour of MATERIAL_PALETTE.
MATERIAL_FAMILIES = (
    (("water", "sea", "ocean", "pond", "lake", "river"), ("#1f9fb4", "#6fd3e6", "#0b6e80")),
    (("tree", "forest", "shrub", "vegetation", "bush", "hedge"), ("#1b5e20", "#558b2f", "#2e7d32", "#7cb342")),
    (("grass", "field", "lawn", "meadow", "turf"), ("#9ccc65", "#c5e1a5", "#aed581")),
    (("roof", "building", "wall", "house"), ("#a0522d", "#d2691e", "#8b4513", "#cd853f")),
    (("asphalt", "road", "runway", "tarmac", "street"), ("#5d6d7e", "#85929e", "#34495e", "#aab7b8")),
    (("concrete", "pavement", "helipad", "paved", "marking"), ("#e0c097", "#f5deb3", "#fff3b0", "#c9a66b")),
    (("rock", "stone", "slope", "gravel", "cliff"), ("#8d6e63", "#bcaaa4", "#6d4c41", "#a1887f", "#5d4037")),
    (("ground", "soil", "sand", "earth", "dirt", "snow"), ("#d7ccc8", "#bfa58a", "#f0e6d2", "#e6c79c")),
    (("vehicle", "car", "pole", "fence", "wire", "tower"), ("#e377c2", "#ff7f0e", "#9467bd", "#f7b6d2")),
)


def material_colours(ids: Iterable[int], names: dict[int, str] | None = None) -> dict[int, str]:
    """A colour per material id in `ids`, the same in every figure of a dataset: by the family its
    name belongs to (MATERIAL_FAMILIES), else by its place among the dataset's named ids, then
    among the others present."""
    names = names or {}
    order = sorted(set(names) | {int(i) for i in ids})
    out: dict[int, str] = {}
    taken: dict[int, int] = {}
    spare = iter(MATERIAL_PALETTE * 4)
    for m in order:
        name = names.get(m, "").lower()
        fam = next((f for f, (keys, _) in enumerate(MATERIAL_FAMILIES) if any(k in name for k in keys)), None)
        shades = MATERIAL_FAMILIES[fam][1] if fam is not None else ()
        if fam is not None and taken.get(fam, 0) < len(shades):
            out[m] = shades[taken.get(fam, 0)]
            taken[fam] = taken.get(fam, 0) + 1
        else:
            out[m] = next(spare)
    return {int(m): out[int(m)] for m in ids}


# ---- material names ------------------------------------------------------------------------------


def _names_in(path: Path) -> dict[int, str]:
    """Material names from a labels.yaml (`materials:`) or a dataset.json (`materials`)."""
    if path.suffix == ".yaml":
        return LabelSchema.from_yaml(path).materials or {}
    try:
        legend = json.loads(path.read_text()).get("materials") or {}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as exc:
        raise DataError(path, f"unreadable dataset card: {exc}") from exc
    return {int(k): str(v["name"] if isinstance(v, dict) else v) for k, v in legend.items()}


def material_names(folders: Sequence[Path], synthetic: bool = False) -> dict[int, str]:
    """Names of material ids for a figure's legend: the first labels.yaml with `materials:` or
    dataset.json with `materials` in `folders` (an eval folder and its parents), else, for
    synthetic data, the simulator's material table (lzbench.sim.materials: its ids are the ones
    the generator writes). Ids with no name are shown as "material N" by the caller."""
    for folder in folders:
        for name in ("labels.yaml", "dataset.json"):
            p = folder / name
            if not p.is_file():
                continue
            try:
                names = _names_in(p)
            except DataError:  # a file of another tool's shape: it names no materials for us
                continue
            if names:
                return names
    if synthetic:
        from lzbench.sim.materials import MATERIALS

        return {m.id: m.name.replace("_", " ") for m in MATERIALS}
    return {}


# ---- marks on a top-down axis --------------------------------------------------------------------


def _outlined(width: float) -> list[Any]:
    from matplotlib import patheffects

    return [patheffects.Stroke(linewidth=width, foreground=OUTLINE), patheffects.Normal()]


def site_kind(safe: bool | None) -> str:
    return "unchecked" if safe is None else ("safe" if safe else "unsafe")


def draw_site_markers(
    ax: Any,
    sites: Sequence[Any],
    safe: Sequence[bool | None],
    offset: tuple[float, float] = (0.0, 0.0),
    linewidth: float = 1.8,
) -> set[str]:
    """Outlined clear-area circles with a centre cross and a rank label; returns the kinds drawn.

    `sites` are lzbench.sites.Site (centre, radius, rank); `safe[i]` says whether the ground truth
    agrees with site i (None: unchecked). `offset` is subtracted from the centres (figures draw a
    crop relative to its corner)."""
    from matplotlib.patches import Circle

    used = set()
    for s, ok in zip(sites, safe):
        kind = site_kind(ok)
        used.add(kind)
        colour = SITE_COLOURS[kind]
        cx, cy = float(s.centre[0]) - offset[0], float(s.centre[1]) - offset[1]
        circle = Circle(
            (cx, cy),
            float(s.radius),
            fill=False,
            edgecolor=colour,
            linewidth=linewidth,
            linestyle="-" if s.rank == 1 else (0, (4, 2)),
            zorder=5,
        )
        circle.set_path_effects(_outlined(linewidth + 2.0))
        ax.add_patch(circle)
        ax.plot(
            [cx],
            [cy],
            marker="P",
            markersize=7,
            color=colour,
            markeredgecolor=OUTLINE,
            markeredgewidth=0.8,
            linestyle="none",
            zorder=6,
        )
        d = float(s.radius) / math.sqrt(2)
        # ranks go round the circle (upper right, upper left, lower right, lower left), so the
        # labels of sites close together do not print on top of each other
        sx, sy = RANK_CORNERS[(int(s.rank) - 1) % len(RANK_CORNERS)]
        text = ax.annotate(
            str(s.rank),
            (cx + sx * d, cy + sy * d),
            xytext=(3 * sx, 3 * sy),
            textcoords="offset points",
            ha="left" if sx > 0 else "right",
            va="bottom" if sy > 0 else "top",
            color=colour,
            fontsize=9,
            fontweight="bold",
            zorder=7,
        )
        text.set_path_effects(_outlined(2.5))
    return used


def site_handles(kinds: Iterable[str], vehicle: str = "") -> list[Any]:
    """Legend entries for the site kinds drawn, in a fixed order."""
    from matplotlib.lines import Line2D

    prefix = f"{vehicle} " if vehicle else ""
    return [
        Line2D(
            [],
            [],
            marker="o",
            markersize=9,
            markerfacecolor="none",
            markeredgecolor=SITE_COLOURS[k],
            markeredgewidth=1.8,
            linestyle="none",
            label=prefix + SITE_NAMES[k] + " (rank 1 solid)",
            path_effects=_outlined(3.5),
        )
        for k in ("safe", "unsafe", "unchecked")
        if k in set(kinds)
    ]


def nice_length(span: float) -> float:
    """A round scale-bar length (1, 2 or 5 x 10^k) near a fifth of `span`."""
    target = max(span / 5.0, 1e-9)
    base = 10 ** math.floor(math.log10(target))
    return float(max((m * base for m in (1, 2, 5) if m * base <= target), default=base))


def add_scale_bar(ax: Any, span: float, loc: str = "lower right") -> float:
    """A white, outlined scale bar in metres; returns its length."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar  # type: ignore[import-untyped]

    length = nice_length(span)
    label = f"{length:g} m"
    bar = AnchoredSizeBar(
        ax.transData,
        length,
        label,
        loc,
        pad=0.3,
        color="white",
        frameon=True,
        size_vertical=span / 150.0,
        fontproperties={"size": 7},
        label_top=True,
    )
    bar.patch.set_facecolor("black")
    bar.patch.set_alpha(0.55)
    bar.patch.set_edgecolor("none")
    ax.add_artist(bar)
    return length


# ---- output --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FigureOutput:
    """Which files each figure is written as: `formats` (png, pdf, svg; the first is the one pages
    embed, png where asked for) at `dpi` (raster formats and the raster parts of vector ones)."""

    formats: tuple[str, ...] = ("png",)
    dpi: int = DEFAULT_DPI

    def __post_init__(self) -> None:
        bad = [f for f in self.formats if f not in FIG_FORMATS]
        if bad or not self.formats:
            raise DataError(
                None, f"unknown figure format(s) {', '.join(bad) or '(none)'}; known: {', '.join(FIG_FORMATS)}"
            )
        if not 30 <= int(self.dpi) <= 1200:
            raise DataError(None, f"--dpi {self.dpi}: give 30 to 1200 (default {DEFAULT_DPI})")

    @classmethod
    def parse(cls, formats: str | Sequence[str] = "png", dpi: int = DEFAULT_DPI) -> FigureOutput:
        items = formats.split(",") if isinstance(formats, str) else list(formats)
        out = tuple(dict.fromkeys(f.strip().lower().lstrip(".") for f in items if f.strip()))
        if "png" in out:  # pages embed the PNG
            out = ("png", *(f for f in out if f != "png"))
        return cls(out, int(dpi))

    def save(self, fig: Any, path: Path) -> list[Path]:
        """Write `fig` as PATH.<format> for each format (atomically); the first path is the main one."""
        written = []
        for fmt in self.formats:
            p = path.with_suffix("." + fmt)
            with atomic_path(p) as tmp:
                fig.savefig(tmp, format=fmt, dpi=self.dpi, bbox_inches="tight")
            if p.stat().st_size == 0:  # pragma: no cover - matplotlib always writes something
                raise DataError(p, "figure was written empty")
            written.append(p)
        pyplot().close(fig)
        return written
