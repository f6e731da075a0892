"""Top-down pictures of a simulated map: intensity, materials and LZ labels side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lzbench.sim.materials import BY_ID, MATERIALS

# one colour per material (RGB 0..1), grouped by family so the legend reads at a glance
_COLOURS = {
    "grass": (0.45, 0.75, 0.35),
    "sports_field": (0.30, 0.85, 0.30),
    "asphalt": (0.35, 0.35, 0.38),
    "concrete": (0.75, 0.75, 0.72),
    "helipad": (0.85, 0.80, 0.60),
    "helipad_marking": (1.0, 1.0, 0.2),
    "bare_ground": (0.70, 0.55, 0.35),
    "packed_snow": (0.92, 0.95, 1.0),
    "runway_marking": (1.0, 1.0, 1.0),
    "water_calm": (0.15, 0.45, 0.90),
    "water_ocean": (0.05, 0.25, 0.65),
    "tree": (0.05, 0.40, 0.10),
    "shrub": (0.30, 0.55, 0.15),
    "forest_floor": (0.35, 0.30, 0.15),
    "roof_flat": (0.80, 0.20, 0.20),
    "roof_pitched": (0.90, 0.45, 0.25),
    "building_wall": (0.55, 0.15, 0.15),
    "vehicle": (0.95, 0.10, 0.85),
    "rock": (0.50, 0.45, 0.45),
    "rock_armour": (0.60, 0.50, 0.55),
    "snowy_rock": (0.80, 0.80, 0.90),
    "steep_slope": (0.55, 0.40, 0.30),
    "rough_ground": (0.60, 0.50, 0.25),
    "road": (0.15, 0.15, 0.15),
    "pole": (1.0, 0.55, 0.0),
    "fence": (0.85, 0.65, 0.0),
}


def material_colours() -> np.ndarray:
    lut = np.zeros((256, 3))
    for m in MATERIALS:
        lut[m.id] = _COLOURS.get(m.name, (0.5, 0.5, 0.5))
    return lut


def rasterise(xyz: np.ndarray, values: np.ndarray, cell: float, extent) -> np.ndarray:
    """Top-down raster keeping the highest point per cell (values of that point), NaN where empty."""
    x0, y0, x1, y1 = extent
    nx, ny = int(np.ceil((x1 - x0) / cell)), int(np.ceil((y1 - y0) / cell))
    j = np.clip(((xyz[:, 0] - x0) / cell).astype(np.int64), 0, nx - 1)
    i = np.clip(((y1 - xyz[:, 1]) / cell).astype(np.int64), 0, ny - 1)
    flat = i * nx + j
    order = np.lexsort((xyz[:, 2], flat))  # within a cell the highest point comes last
    last = np.r_[flat[order][1:] != flat[order][:-1], True]
    win = order[last]
    vals = np.asarray(values)
    out = np.full((ny * nx,) + vals.shape[1:], np.nan)
    out[flat[win]] = vals[win]
    return out.reshape((ny, nx) + vals.shape[1:])


def preview_png(
    path: str | Path,
    world: np.ndarray,
    intensity: np.ndarray,
    materials: np.ndarray,
    labels: np.ndarray,
    title: str = "",
    cell: float = 0.5,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from lzbench.fsutil import atomic_path

    x0, y0 = np.percentile(world[:, 0], 0.5), np.percentile(world[:, 1], 0.5)
    x1, y1 = np.percentile(world[:, 0], 99.5), np.percentile(world[:, 1], 99.5)
    ext = (x0, y0, x1, y1)
    inten = rasterise(world, intensity.astype(np.float64), cell, ext)
    mats = rasterise(world, materials.astype(np.float64), cell, ext)
    labs = rasterise(world, labels.astype(np.float64), cell, ext)
    lut = material_colours()
    mat_rgb = np.zeros(mats.shape + (3,))
    ok = np.isfinite(mats)
    mat_rgb[ok] = lut[mats[ok].astype(np.int64)]
    lab_rgb = np.zeros(labs.shape + (3,))
    lab_rgb[labs == 1] = (0.15, 0.35, 1.0)  # LZ blue, non-LZ red, no points black (as the paper's figures)
    lab_rgb[labs == 2] = (0.9, 0.1, 0.1)
    fig, axes = plt.subplots(1, 3, figsize=(18, 6.6), constrained_layout=True)
    axes[0].imshow(
        np.nan_to_num(np.sqrt(np.clip(inten, 0, 1)), nan=0.0),
        cmap="gray",
        vmin=0,
        vmax=1,
        extent=(0, x1 - x0, 0, y1 - y0),
    )
    axes[0].set_title("intensity (sqrt), highest point per 0.5 m cell")
    axes[1].imshow(mat_rgb, extent=(0, x1 - x0, 0, y1 - y0))
    axes[1].set_title("materials")
    present = sorted(int(m) for m in np.unique(materials))
    axes[1].legend(
        handles=[Patch(color=lut[m], label=BY_ID[m].name) for m in present],
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
    )
    axes[2].imshow(lab_rgb, extent=(0, x1 - x0, 0, y1 - y0))
    share = float((labels == 1).mean()) if len(labels) else 0.0
    axes[2].set_title(f"ground truth: LZ blue, non-LZ red ({share:.0%} LZ of points)")
    for a in axes:
        a.set_xlabel("m")
    fig.suptitle(title)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
