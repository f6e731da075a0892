"""The pre-labeller of Section III-C: geometric LZ labels on 3 x 3 m patches, to speed up annotation.

The paper (adapted from Scherer et al. via [7]) divides the map into 3 x 3 m patches in x-y and
labels a patch LZ when its z standard deviation is below 0.5 m, its maximum z deviation below 6 m,
it holds more than 15 points and the slope of its least-squares plane is below 5 degrees. Every
threshold is a parameter. A patch with too few points (or none) is *unknown* (label 0), not safe:
absence of evidence must not become a landing zone. A patch whose plane fit is degenerate (all its
points on a line) fails the slope test and is non-LZ.

Definitions (the paper leaves them open; these are ours, and options where it matters):
* patches: ``floor((x - x0) / patch)``, ``floor((y - y0) / patch)`` with (x0, y0) the cloud's minimum
  x and y by default, or a fixed ``origin`` so patches align across scans (the `prelabel` command
  labels a whole map at once, so its patches are consistent anyway);
* std_z: population standard deviation (ddof 0) of z in the patch;
* max deviation: ``max |z - mean z|`` (``deviation="from-mean"``) or the z range max - min
  (``deviation="range"``);
* slope: ``atan(sqrt(a^2 + b^2))`` of the plane ``z = a x + b y + c`` fitted by least squares.

Everything is computed with `np.bincount` over the points (sums of local coordinates, float64), so the
cost is a fixed number of passes over N, with no per-patch Python loop.
"""

from __future__ import annotations

import numpy as np

from lzbench.errors import DataError
from lzbench.pipeline.grids import check_span, dense_cell_limit
from lzbench.types import LZ, NON_LZ, UNLABELED

DEVIATIONS = ("from-mean", "range")


def _cells(xyz: np.ndarray, patch: float, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Compact patch id per point, the (M, 2) grid coordinates of the occupied patches, and each
    point's x, y relative to its patch corner (0..patch), which keeps the float64 sums well conditioned."""
    x0, y0 = (xyz[:, 0].min(), xyz[:, 1].min()) if origin is None else (float(origin[0]), float(origin[1]))
    fx = (xyz[:, 0] - x0) / patch
    fy = (xyz[:, 1] - y0) / patch
    # before the int cast: a far outlier (or a far origin) must not wrap a patch coordinate or key
    for name, f in (("x", fx), ("y", fy)):
        check_span(min(float(f.min()), 0.0) * patch, max(float(f.max()), 0.0) * patch, patch, name, what="patches")
    ix = np.floor(fx).astype(np.int64)
    iy = np.floor(fy).astype(np.int64)
    ix_lo, iy_lo = ix.min(), iy.min()
    ix -= ix_lo
    iy -= iy_lo
    nx = int(ix.max()) + 1
    key = iy * nx + ix
    dense = nx * (int(iy.max()) + 1)
    if dense <= dense_cell_limit(len(xyz)):  # a dense grid: O(N) with bincount (same ids as np.unique)
        counts = np.bincount(key, minlength=dense)
        occupied = np.flatnonzero(counts)
        lut = np.full(dense, -1, np.int64)
        lut[occupied] = np.arange(len(occupied))
        cell = lut[key]
    else:  # a sparse, huge extent: fall back to sorting
        occupied, cell = np.unique(key, return_inverse=True)
    grid = np.column_stack([occupied % nx + ix_lo, occupied // nx + iy_lo])
    lx = (fx - np.floor(fx)) * patch
    ly = (fy - np.floor(fy)) * patch
    return cell, grid, lx, ly


def patch_stats(xyz: np.ndarray, patch: float = 3.0, origin=None) -> dict[str, np.ndarray]:
    """Per-patch statistics of a cloud (z up).

    Returns a dict: ``cell`` (N,) int64 patch id per point, and per occupied patch (M,): ``grid``
    (M, 2) integer patch coordinates, ``n`` point count, ``mean_z``, ``std_z``, ``min_z``, ``max_z``,
    ``max_dev`` (max |z - mean|), ``z_range``, ``slope_deg`` (NaN where the fit is degenerate) and
    ``fit_ok`` (bool: at least 3 points not on one line).
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise DataError(None, f"xyz must have shape (N, 3), got {xyz.shape}")
    if not patch > 0:
        raise ValueError(f"patch size must be positive, got {patch}")
    if len(xyz) == 0:
        empty = np.zeros(0)
        return {
            "cell": np.zeros(0, np.int64),
            "grid": np.zeros((0, 2), np.int64),
            "n": np.zeros(0, np.int64),
            "mean_z": empty,
            "std_z": empty,
            "min_z": empty,
            "max_z": empty,
            "max_dev": empty,
            "z_range": empty,
            "slope_deg": empty,
            "fit_ok": np.zeros(0, bool),
        }
    xyz = xyz.astype(np.float64, copy=False)
    cell, grid, lx, ly = _cells(xyz, float(patch), origin)
    m = len(grid)
    z = xyz[:, 2] - xyz[:, 2].min()  # shift so the sums of squares do not cancel at large altitudes
    n = np.bincount(cell, minlength=m)
    s = {
        name: np.bincount(cell, weights=w, minlength=m)
        for name, w in (
            ("x", lx),
            ("y", ly),
            ("z", z),
            ("xx", lx * lx),
            ("yy", ly * ly),
            ("xy", lx * ly),
            ("xz", lx * z),
            ("yz", ly * z),
            ("zz", z * z),
        )
    }
    mx, my, mz = s["x"] / n, s["y"] / n, s["z"] / n
    # centred second moments (sums)
    cxx = s["xx"] - n * mx * mx
    cyy = s["yy"] - n * my * my
    cxy = s["xy"] - n * mx * my
    cxz = s["xz"] - n * mx * mz
    cyz = s["yz"] - n * my * mz
    var_z = np.maximum(s["zz"] / n - mz * mz, 0.0)
    det = cxx * cyy - cxy * cxy
    # a plane needs 3 points off one line: the 2x2 x-y scatter must be well conditioned
    fit_ok = (n >= 3) & (det > 1e-9 * np.maximum((cxx + cyy) ** 2, 1e-12))
    safe_det = np.where(fit_ok, det, 1.0)
    a = (cyy * cxz - cxy * cyz) / safe_det
    b = (cxx * cyz - cxy * cxz) / safe_det
    slope = np.where(fit_ok, np.degrees(np.arctan(np.hypot(a, b))), np.nan)
    zmin = np.full(m, np.inf)
    zmax = np.full(m, -np.inf)
    np.minimum.at(zmin, cell, z)
    np.maximum.at(zmax, cell, z)
    shift = xyz[:, 2].min()
    return {
        "cell": cell,
        "grid": grid,
        "n": n,
        "mean_z": mz + shift,
        "std_z": np.sqrt(var_z),
        "min_z": zmin + shift,
        "max_z": zmax + shift,
        "max_dev": np.maximum(zmax - mz, mz - zmin),
        "z_range": zmax - zmin,
        "slope_deg": slope,
        "fit_ok": fit_ok,
    }


def patch_labels(
    stats: dict[str, np.ndarray],
    max_std: float = 0.5,
    max_dev: float = 6.0,
    min_points: int = 15,
    max_slope_deg: float = 5.0,
    deviation: str = "from-mean",
) -> np.ndarray:
    """(M,) uint8 label per patch from `patch_stats`: LZ if every test passes, 0 if the patch has
    `min_points` points or fewer (the paper's "more than 15"), else non-LZ."""
    if deviation not in DEVIATIONS:
        raise ValueError(f"deviation must be one of {DEVIATIONS}, got {deviation!r}")
    dev = stats["max_dev"] if deviation == "from-mean" else stats["z_range"]
    with np.errstate(invalid="ignore"):  # slope is NaN where the fit failed; NaN < x is False
        safe = (stats["std_z"] < max_std) & (dev < max_dev) & stats["fit_ok"] & (stats["slope_deg"] < max_slope_deg)
    out = np.where(safe, LZ, NON_LZ).astype(np.uint8)
    out[stats["n"] <= min_points] = UNLABELED
    return out


def prelabel(
    xyz: np.ndarray,
    patch: float = 3.0,
    max_std: float = 0.5,
    max_dev: float = 6.0,
    min_points: int = 15,
    max_slope_deg: float = 5.0,
    deviation: str = "from-mean",
    origin=None,
) -> np.ndarray:
    """(N,) uint8 per point: 1 LZ, 2 non-LZ, 0 unknown (sparse patch). See the module docstring."""
    stats = patch_stats(xyz, patch, origin)
    if not len(stats["cell"]):
        return np.zeros(0, np.uint8)
    return patch_labels(stats, max_std, max_dev, min_points, max_slope_deg, deviation)[stats["cell"]]
