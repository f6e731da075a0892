"""`scherer`: the coarse landing-zone evaluation of Scherer, Chamberlain & Singh (RAS 2012).

The LZDM paper's heuristic baseline (its Table II / III; docs/reference.md §5). The cloud is
gridded in x-y into 3 m x 3 m cells (cell index floor((x - x_min) / 3)); a cell is LZ iff all five
rules pass, and every point takes its cell's label:

  1. points for a plane fit   n > n_min
  2. vertical spread          std(z) < sigma_max              (population std, metres)
  3. plane fit successful     z = a x + b y + c, see `fit_success`
  4. residual                 rho < rho_max, see `residual`
  5. slope                    atan(sqrt(a^2 + b^2)) < theta_max_deg

Cells failing rule 1 are non-LZ (docs/reference.md §5: a guess). No public code exists, so two definitions
are options (docs/reference.md §5 GUESSes and §7 item 10):

  residual="ssr"  (default) the sum of squared residuals in m^2, what numpy's lstsq returns; an
                  RMS could never exceed std(z), which would make rule 4 redundant beside rule 2.
  residual="rms"  sqrt(ssr / n) in metres.
  fit_success="lstsq" (default) full rank (the x-y points are not collinear) and n > 3, the case
                  in which lstsq reports a residual at all; "rank": full rank only (n >= 3).

Threshold presets (n_min / sigma_max / rho_max / theta_max_deg): `scherer-default`, Scherer's
values as the paper lists them (>15 / <0.50 m / <4 / <5 deg), and the paper's tuned values per
dataset, `holyrood-paradise`, `lighthouse-bell412`, `hkairport-amtown` (the `-sim` dataset names
are accepted too). Options n_min, sigma_max, rho_max, theta_max_deg override single values;
`search_grid` ({threshold: values}) replaces single axes of the tuning grid.

`fit` tunes the thresholds on the training split, as the paper did ("all of its parameters were
fine-tuned"): per-cell statistics are computed once, every cell is reduced to the first index at
which it passes each rule on a threshold grid, and one 4-D histogram of ground-truth LZ / non-LZ
points per index tuple, cumulated along the four axes, gives the confusion of every threshold
combination at once; the best training mIoU wins. tune=False keeps the preset.

Per-crop work: the points' x-y-z extrema (one pass), per-cell moment sums (1, u, v, w and their six
products, about each cell's corner so the raw sums lose almost nothing) in one pass, closed-form
plane fits per cell (numpy, O(cells)), and one gather of the cell labels per point. The moment
pass has two implementations (lzbench.jit): `_moments_kernel`, a loop compiled by numba that
reads each point once, computes its cell and offsets and adds its ten values to its cell's row,
and `_moment_sums`, the numpy reference and fallback (ten np.bincount reductions per cache-sized
block of points), used where numba is missing or LZBENCH_JIT=0. The kernel repeats the
reference's float64 operations and its summation order (per block of points a zeroed accumulator
summed in point order, then added to the totals), so both give the same sums, cells and labels bit
for bit (tests/test_scherer.py). Points keep their grid keys (`CellStats.point_key`), so labelling
a crop is one gather per point (`CellStats.spread`). Per-crop work with the kernel runs at about
2.5x the numpy path's speed on quick crops (docs/perf/pipeline.md). The labels are those of the
former two-pass formulation (checked on simulated crops).

LZ score (`Method.predict_scores`, `lzbench predict`): `cell_scores`, a logistic of the cell's smallest
normalised margin to its thresholds, > 0.5 exactly where the cell is LZ; only computed when asked for.

Timing: all of this is per-crop work, so the runner times `prepare` (the plane fits) inside the
heuristic's inference (`runner.evaluate.whole_method_stages`; docs/running.md). The kernels compile
on their first call (seconds; about 1 s when numba's on-disk cache holds them), which falls in the
runner's warm-up frames.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from lzbench.errors import DataError, OptionError, UnknownNameError
from lzbench.jit import jit_enabled, kernel, take
from lzbench.method import Method, MethodOptions, option
from lzbench.pipeline.grids import check_span, dense_cell_limit
from lzbench.pipeline.ortho import column_extrema
from lzbench.registry import register_method
from lzbench.types import LZ, NON_LZ, PointCloud

RESIDUALS = ("ssr", "rms")
FIT_SUCCESS = ("lstsq", "rank")
TUNE_METRICS = ("miou", "accuracy")
THRESHOLD_KEYS = ("n_min", "sigma_max", "rho_max", "theta_max_deg")


@dataclass(frozen=True)
class Thresholds:
    n_min: float  # rule 1: more than this many points
    sigma_max: float  # rule 2: std(z) below this (m)
    rho_max: float  # rule 4: residual below this (m^2 for "ssr", m for "rms")
    theta_max_deg: float  # rule 5: slope below this (degrees)

    def as_dict(self) -> dict[str, float]:
        return {k: (int(v) if k == "n_min" and float(v).is_integer() else float(v)) for k, v in asdict(self).items()}


PRESETS: dict[str, Thresholds] = {
    "scherer-default": Thresholds(15, 0.50, 4.0, 5.0),  # Scherer et al. as listed in Table II
    "holyrood-paradise": Thresholds(20, 0.60, 0.9, 4.0),  # Table II, tuned
    "lighthouse-bell412": Thresholds(20, 0.90, 2.0, 6.0),
    "hkairport-amtown": Thresholds(20, 0.50, 2.0, 8.0),
}

# Search grids for `fit`: each includes every preset's value, so tuning can return to any of them.
SEARCH_GRID: dict[str, tuple[float, ...]] = {
    "n_min": (3, 5, 8, 10, 12, 15, 20, 25, 30, 40, 50, 75, 100),
    "sigma_max": (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.25, 1.5, 2.0),
    "rho_max_ssr": (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.2, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 20.0, 35.0, 60.0),
    "rho_max_rms": (0.01, 0.02, 0.03, 0.05, 0.07, 0.1, 0.13, 0.16, 0.2, 0.25, 0.3, 0.4, 0.5, 0.75, 1.0),
    "theta_max_deg": (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 12, 15, 20, 25, 30),
}


def get_preset(name: str) -> Thresholds:
    key = name[:-4] if name.endswith("-sim") else name
    if key not in PRESETS:
        raise UnknownNameError("scherer preset", name, sorted(PRESETS))
    return PRESETS[key]


@dataclass(frozen=True)
class SchererOptions(MethodOptions):
    """The heuristic's options (module docstring); none depends on the benchmark scale."""

    preset: str = "scherer-default"  # a PRESETS name, "-sim" suffix allowed
    tune: bool = True
    residual: Literal["ssr", "rms"] = "ssr"  # RESIDUALS
    fit_success: Literal["lstsq", "rank"] = "lstsq"  # FIT_SUCCESS
    cell: float = option(3.0, normalise=float)
    tune_metric: Literal["miou", "accuracy"] = "miou"  # TUNE_METRICS
    # Single thresholds over the preset's. Out of config() while unset, as they always were, so
    # checkpoint keys of runs that set none stay the same.
    n_min: float | None = option(None, omit_none=True)
    sigma_max: float | None = option(None, omit_none=True)
    rho_max: float | None = option(None, omit_none=True)
    theta_max_deg: float | None = option(None, omit_none=True)
    search_grid: dict[str, tuple[float, ...]] | None = option(None, omit_none=True)

    def complete(self, method: str) -> SchererOptions:
        try:
            get_preset(self.preset)
        except UnknownNameError:
            raise OptionError(
                method, "preset", f"cannot be {self.preset!r}", [*map(repr, sorted(PRESETS)), "any of these + '-sim'"]
            ) from None
        if not self.cell > 0:
            raise OptionError(method, "cell", f"must be positive, got {self.cell}")
        return self


# ---- per-cell statistics ----------------------------------------------------------------------------
@dataclass
class CellStats:
    """Per-cell statistics of one cloud; `cell_of_point` indexes these arrays for every point.

    A point reaches its cell in two steps, `point_key` (its grid cell) and `cell_of_key` (the
    occupied cell of each key), so that the labels of a crop cost one gather per point (`spread`);
    `cell_of_point` itself is computed on first use (tuning, tests)."""

    point_key: np.ndarray  # (N,) int64 key per point: its grid cell (dense grid) or its cell (sparse)
    cell_of_key: np.ndarray  # (K,) int64 cell per key; meaningless for keys without points
    n: np.ndarray  # (C,) points per cell
    std_z: np.ndarray
    fit_ok: np.ndarray  # bool
    residual: np.ndarray  # inf where the fit failed
    slope_deg: np.ndarray  # 90 where the fit failed

    def __len__(self) -> int:
        return len(self.n)

    @functools.cached_property
    def cell_of_point(self) -> np.ndarray:
        """(N,) int64: each point's cell."""
        return self.cell_of_key.take(self.point_key)

    def spread(self, per_cell: np.ndarray) -> np.ndarray:
        """(N,) ``per_cell[cell_of_point]`` in one gather over the points."""
        per_key = np.asarray(per_cell).take(self.cell_of_key)
        return take(per_key, self.point_key)


_BLOCK = 1 << 15  # points per block: every temporary of a block stays in the L2 cache


def _moment_sums(
    xyz: np.ndarray, lo: np.ndarray, cell: float, nx: int, size: int, ids: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(10, size) float64 per-cell sums of 1, u, v, w, uu, vv, uv, uw, vw, ww, and (N,) int64 cell ids.

    One blocked pass over the points. u, v are the offsets from the point's cell corner (in [0, cell))
    and w = z - z_min, so the raw second moments carry almost no cancellation. The cell id is
    ``floor((y - y_min) / cell) * nx + floor((x - x_min) / cell)`` in float64 (the grid's own
    definition, bit for bit); `ids` given: those ids are used instead (the sparse path's compacted ids).
    """
    n = len(xyz)
    # a block's ten bincounts each add a `size`-long row: blocks stay long against the grid
    step = max(_BLOCK, 4 * size)
    m = min(n, step)
    c = np.empty((3, m), np.float64)  # the block's coordinates, one contiguous row per axis
    f = np.empty((3, m), np.float64)
    prod = np.empty((6, m), np.float64)
    flat = np.empty(n, np.int64) if ids is None else ids
    sums = np.zeros((10, size), np.float64)
    for s in range(0, n, step):
        k = min(n - s, step)
        blk = xyz[s : s + k]
        u, v, w = c[:, :k]
        for axis, out in enumerate((u, v, w)):  # the float64 cast and the shift in one strided pass
            np.subtract(blk[:, axis], lo[axis], out=out, dtype=np.float64)
        fx, fy = f[0, :k], f[1, :k]
        np.divide(u, cell, out=fx)
        np.floor(fx, out=fx)  # floor((x - x_min) / cell): the cell column
        np.divide(v, cell, out=fy)
        np.floor(fy, out=fy)
        fl = flat[s : s + k]
        if ids is None:  # iy * nx + ix, exact in float64: a dense grid holds far fewer than 2^53 cells
            g = f[2, :k]
            np.multiply(fy, nx, out=g)
            g += fx
            np.copyto(fl, g, casting="unsafe")
        fx *= cell  # u, v: offsets from the cell corner
        u -= fx
        fy *= cell
        v -= fy
        p = prod[:, :k]
        for j, (a, b) in enumerate(((u, u), (v, v), (u, v), (u, w), (v, w), (w, w))):
            np.multiply(a, b, out=p[j])
        sums[0] += np.bincount(fl, minlength=size)
        for j, weights in enumerate((u, v, w, *p)):
            sums[1 + j] += np.bincount(fl, weights, size)
    return sums, flat


_MOMENTS = 10  # 1, u, v, w, uu, vv, uv, uw, vw, ww


@kernel
def _moments_kernel(
    pts: np.ndarray, lo: np.ndarray, cell: float, nx: int, step: int, flat: np.ndarray, given: bool, total: np.ndarray
) -> None:  # pragma: no cover - compiled by numba; tests run it against `_moment_sums`
    """`_moment_sums` as one loop: adds into the zeroed (size, 10) `total`; writes `flat` unless `given`.

    The same float64 operations in the same order per point, and the same summation order per cell:
    within a block of `step` points a zeroed accumulator sums the point values in point order (what
    np.bincount does), then the block's accumulator is added into `total`. One block: `total` itself
    is the accumulator (0 + s is s bit for bit)."""
    n = pts.shape[0]
    size = total.shape[0]
    multi = n > step
    acc = np.zeros_like(total) if multi else total
    nxf = np.float64(nx)
    for s in range(0, n, step):
        for i in range(s, min(n, s + step)):
            u = np.float64(pts[i, 0]) - lo[0]
            v = np.float64(pts[i, 1]) - lo[1]
            w = np.float64(pts[i, 2]) - lo[2]
            fx = np.floor(u / cell)
            fy = np.floor(v / cell)
            if given:
                c = flat[i]
            else:
                c = np.int64(fy * nxf + fx)
                flat[i] = c
            if c < 0 or c >= size:
                raise ValueError("scherer: a cell id falls outside the grid")
            u = u - fx * cell
            v = v - fy * cell
            acc[c, 0] += 1.0
            acc[c, 1] += u
            acc[c, 2] += v
            acc[c, 3] += w
            acc[c, 4] += u * u
            acc[c, 5] += v * v
            acc[c, 6] += u * v
            acc[c, 7] += u * w
            acc[c, 8] += v * w
            acc[c, 9] += w * w
        if multi:
            for c in range(size):
                for j in range(10):
                    total[c, j] += acc[c, j]
                    acc[c, j] = 0.0


@kernel
def _sparse_ids_kernel(pts: np.ndarray, lo: np.ndarray, cell: float, nx: int) -> np.ndarray:  # pragma: no cover
    """The sparse path's grid keys ``floor((y - y_min) / cell) * nx + floor((x - x_min) / cell)`` in int64."""
    n = pts.shape[0]
    ids = np.empty(n, np.int64)
    for i in range(n):
        fx = np.floor((np.float64(pts[i, 0]) - lo[0]) / cell)
        fy = np.floor((np.float64(pts[i, 1]) - lo[1]) / cell)
        ids[i] = np.int64(fy) * nx + np.int64(fx)
    return ids


def _moment_sums_compiled(
    xyz: np.ndarray, lo: np.ndarray, cell: float, nx: int, size: int, ids: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """`_moment_sums` by the compiled kernel, bit for bit: (10, size) sums (a transposed view of the
    kernel's (size, 10) table) and (N,) int64 cell ids."""
    total = np.zeros((size, _MOMENTS), np.float64)
    flat = np.empty(len(xyz), np.int64) if ids is None else ids
    _moments_kernel(xyz, lo, float(cell), int(nx), max(_BLOCK, 4 * size), flat, ids is not None, total)
    return total.T, flat


def cell_statistics(
    xyz: np.ndarray, cell: float = 3.0, residual: str = "ssr", fit_success: str = "lstsq", source: str | None = None
) -> CellStats:
    """The five rules' statistics for every occupied cell.

    Per-cell moment sums in one pass over the points (`_moments_kernel` when lzbench.jit is on,
    else `_moment_sums`: the same sums bit for bit), then the closed-form plane fit per cell from
    the central moments. Cell numbering: the occupied cells in order of their flat grid index.
    """
    if residual not in RESIDUALS:
        raise UnknownNameError("residual definition", residual, list(RESIDUALS))
    if fit_success not in FIT_SUCCESS:
        raise UnknownNameError("fit-success definition", fit_success, list(FIT_SUCCESS))
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] < 3 or len(xyz) == 0:
        raise DataError(source, f"need a non-empty (N, 3) cloud, got shape {xyz.shape}")
    if xyz.dtype not in (np.float32, np.float64):
        xyz = xyz.astype(np.float64)
    cell = float(cell)
    pts = np.ascontiguousarray(xyz[:, :3])
    lo, hi = (e.astype(np.float64) for e in column_extrema(pts))  # (N, 3).min(axis=0) is ~10x slower
    # before the int casts: a far outlier (or NaN) must not wrap a cell coordinate or the flat key
    for axis, name in ((0, "x"), (1, "y")):
        check_span(lo[axis], hi[axis], cell, name, source, "Scherer cell grid")
    if not np.isfinite(lo[2]):  # NaN / inf z spoil only their own cells, as they always did
        lo[2] = 0.0
    # floor((x - x_min) / cell) is monotonic in x, so its maximum is the extreme point's
    nx = int(np.floor((hi[0] - lo[0]) / cell)) + 1
    n_cells = nx * (int(np.floor((hi[1] - lo[1]) / cell)) + 1)
    compiled = jit_enabled()
    if n_cells <= dense_cell_limit(len(xyz)):  # dense: sums over the full grid, then drop empty cells
        sums, keys = (_moment_sums_compiled if compiled else _moment_sums)(pts, lo, cell, nx, n_cells)
        occupied = sums[0] > 0
        cell_of_key = np.cumsum(occupied) - 1  # the points keep their grid keys (`CellStats.spread`)
        sums = sums[:, occupied]
    else:  # a sparse, wide cloud: number only the occupied cells, then sum over those
        if compiled:
            ids = _sparse_ids_kernel(pts, lo, cell, nx)
        else:
            ids = np.empty(len(xyz), np.int64)
            for s in range(0, len(xyz), _BLOCK):
                b = pts[s : s + _BLOCK, :2].astype(np.float64) - lo[:2]
                np.floor(b / cell, out=b)
                ids[s : s + len(b)] = b[:, 1].astype(np.int64) * nx + b[:, 0].astype(np.int64)
        _, keys = np.unique(ids, return_inverse=True)
        keys = keys.astype(np.int64, copy=False).reshape(-1)
        cell_of_key = np.arange(int(keys.max()) + 1)
        moment_sums = _moment_sums_compiled if compiled else _moment_sums
        sums, _ = moment_sums(pts, lo, cell, nx, len(cell_of_key), ids=keys)
    n, su, sv, sw, suu, svv, suv, suw, svw, sww = sums
    # central moments from the raw ones (cell-corner offsets, so no large cancellations)
    sxx = np.maximum(suu - su * su / n, 0.0)
    syy = np.maximum(svv - sv * sv / n, 0.0)
    sxy = suv - su * sv / n
    sxz = suw - su * sw / n
    syz = svw - sv * sw / n
    szz = np.maximum(sww - sw * sw / n, 0.0)
    det = sxx * syy - sxy * sxy
    # full rank of [x y 1] <=> the centred x-y points are not collinear (scale-free tolerance)
    full_rank = (sxx + syy > 0) & (det > 1e-10 * np.square(sxx + syy))
    fit_ok = full_rank & (n > 3) if fit_success == "lstsq" else full_rank
    safe_det = np.where(full_rank, det, 1.0)
    a = np.where(full_rank, (syy * sxz - sxy * syz) / safe_det, 0.0)
    b = np.where(full_rank, (sxx * syz - sxy * sxz) / safe_det, 0.0)
    ssr = np.maximum(szz - a * sxz - b * syz, 0.0)  # normal equations: sum r^2 = Szz - a Sxz - b Syz
    res = ssr if residual == "ssr" else np.sqrt(ssr / n)
    return CellStats(
        point_key=keys,
        cell_of_key=cell_of_key,
        n=n,
        std_z=np.sqrt(szz / n),
        fit_ok=fit_ok,
        residual=np.where(fit_ok, res, np.inf),
        slope_deg=np.where(fit_ok, np.degrees(np.arctan(np.hypot(a, b))), 90.0),
    )


def evaluate_rules(stats: CellStats, t: Thresholds) -> np.ndarray:
    """(C,) bool: the cells that pass all five rules."""
    return (
        (stats.n > t.n_min)
        & (stats.std_z < t.sigma_max)
        & stats.fit_ok
        & (stats.residual < t.rho_max)
        & (stats.slope_deg < t.theta_max_deg)
    )


SCORE_TEMPERATURE = 0.1  # a margin of 10 % of a threshold gives score 0.73 (pass) or 0.27 (fail)


def cell_scores(stats: CellStats, t: Thresholds, temperature: float = SCORE_TEMPERATURE) -> np.ndarray:
    """(C,) float32 LZ score per cell: logistic(min over the rules of its normalised margin / temperature).

    Margins (positive where the rule passes): (n - n_min) / max(n_min, 1), (sigma_max - std_z) /
    sigma_max, (rho_max - residual) / rho_max, (theta_max_deg - slope) / theta_max_deg; a failed plane
    fit is -inf. A cell passes all rules exactly where the smallest margin is > 0, so score > 0.5
    exactly where `evaluate_rules` says LZ (nudged past float32 rounding at 0.5 both ways).
    """

    def margin(slack: np.ndarray, scale: float) -> np.ndarray:
        return np.asarray(slack, np.float64) / max(abs(float(scale)), 1e-12)

    with np.errstate(invalid="ignore"):  # inf - inf cannot occur: thresholds are finite
        m = np.minimum.reduce(
            [
                margin(stats.n - t.n_min, max(t.n_min, 1.0)),
                margin(t.sigma_max - stats.std_z, t.sigma_max),
                np.where(stats.fit_ok, np.inf, -np.inf),
                margin(t.rho_max - stats.residual, t.rho_max),
                margin(t.theta_max_deg - stats.slope_deg, t.theta_max_deg),
            ]
        )
    # a NaN statistic fails its rule, as the comparison does; the clip keeps the division finite
    m = np.clip(np.where(np.isnan(m), -np.inf, m), -1e6, 1e6)
    score = (1.0 / (1.0 + np.exp(np.clip(-m / temperature, -80.0, 80.0)))).astype(np.float32)
    passed = evaluate_rules(stats, t)
    half = np.float32(0.5)
    score[passed & (score <= half)] = np.nextafter(half, np.float32(1))
    score[~passed & (score > half)] = half
    return score


def _score(tp_lz: np.ndarray, fp_lz: np.ndarray, total_lz: float, total_non: float, metric: str) -> np.ndarray:
    """mIoU or accuracy from LZ true/false positives (every point is predicted LZ or non-LZ)."""
    tn = total_non - fp_lz
    if metric == "accuracy":
        return (tp_lz + tn) / max(total_lz + total_non, 1.0)
    iou_lz = tp_lz / np.maximum(total_lz + fp_lz, 1e-15)
    iou_non = tn / np.maximum(total_non + total_lz - tp_lz, 1e-15)
    return (iou_lz + iou_non) / 2


def grid_search(
    stats: CellStats, n_lz: np.ndarray, n_non: np.ndarray, grid: Mapping[str, Sequence[float]], metric: str = "miou"
) -> tuple[Thresholds, float]:
    """Best thresholds on the grid and their score, from per-cell gt point counts.

    For each rule a cell gets the first grid index at which it passes (len(grid) if never); the
    4-D histogram of those index tuples, cumulated along every axis, holds at [i, j, k, l] the gt
    points inside the cells predicted LZ by that combination. Rule 1 is `n > n_min`, so its grid is
    walked from the largest n_min down to keep "passes from this index on" on every axis.
    """
    n_grid = np.sort(np.asarray(grid["n_min"], np.float64))[::-1]  # descending
    axes = [n_grid] + [np.sort(np.asarray(grid[k], np.float64)) for k in ("sigma_max", "rho_max", "theta_max_deg")]
    sizes = [len(a) for a in axes]
    # first passing index per rule: rule 1 (n > N[j], N descending) passes from the first j with N[j] < n
    first = [len(n_grid) - np.searchsorted(n_grid[::-1], stats.n, side="left")]
    for axis, value in zip(axes[1:], (stats.std_z, stats.residual, stats.slope_deg)):
        first.append(np.searchsorted(axis, value, side="right"))  # value < T[i] from this i on
    keep = stats.fit_ok.copy()
    for f, s in zip(first, sizes):
        keep &= f < s
    flat = np.ravel_multi_index(tuple(f[keep] for f in first), sizes)
    total = int(np.prod(sizes))
    tp = np.bincount(flat, weights=n_lz[keep], minlength=total).reshape(sizes)
    fp = np.bincount(flat, weights=n_non[keep], minlength=total).reshape(sizes)
    for ax in range(4):
        tp = np.cumsum(tp, axis=ax)
        fp = np.cumsum(fp, axis=ax)
    score = _score(tp, fp, float(n_lz.sum()), float(n_non.sum()), metric)
    best = np.unravel_index(int(np.argmax(score)), sizes)
    values = [float(a[i]) for a, i in zip(axes, best)]
    return Thresholds(*values), float(score[best])


def _gt_counts(stats: CellStats, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    size = len(stats)
    lab = np.asarray(labels, dtype=np.int64)
    n_lz = np.bincount(stats.cell_of_point[lab == LZ], minlength=size).astype(np.float64)
    n_non = np.bincount(stats.cell_of_point[lab == NON_LZ], minlength=size).astype(np.float64)
    return n_lz, n_non


def _concat(stats_list: list[CellStats]) -> CellStats:
    offsets = np.cumsum([0] + [len(s) for s in stats_list[:-1]])
    return CellStats(
        point_key=np.concatenate([s.cell_of_point + o for s, o in zip(stats_list, offsets)]),
        cell_of_key=np.arange(sum(len(s) for s in stats_list)),
        **{
            k: np.concatenate([getattr(s, k) for s in stats_list])
            for k in ("n", "std_z", "fit_ok", "residual", "slope_deg")
        },
    )


def _as_cloud(item: Any) -> PointCloud:
    return item.cloud if hasattr(item, "cloud") and not isinstance(item, PointCloud) else item


@register_method("scherer")
class Scherer(Method):
    input: ClassVar[str] = "map-crop"
    learned: ClassVar[bool] = False
    reference_params: ClassVar[int] = 0
    description: ClassVar[str] = "Scherer et al. 2012 coarse evaluation: 3 m cells, five plane-fit rules"
    Options: ClassVar[type[MethodOptions]] = SchererOptions
    SCALES: ClassVar[dict[str, dict[str, Any]]] = {"smoke": {}, "quick": {}, "paper": {}}
    settings: SchererOptions

    def __init__(self, scale: str = "quick", seed: int = 0, device: str = "cpu", **config: Any):
        super().__init__(scale, seed, device, **config)
        # Checkpoints have always recorded every resolved option here (init.options), not only those given.
        self.options = self.settings.as_dict()
        o = self.settings
        base = asdict(get_preset(o.preset))
        base.update({k: float(getattr(o, k)) for k in THRESHOLD_KEYS if getattr(o, k) is not None})
        self.thresholds = Thresholds(**base)
        self.residual, self.fit_success, self.cell = o.residual, o.fit_success, o.cell
        self.tune, self.tune_metric = o.tune, o.tune_metric

    # ---- training: a grid search over the thresholds ----------------------------------------------
    def search_grid(self) -> dict[str, tuple[float, ...]]:
        grid = {k: v for k, v in SEARCH_GRID.items() if not k.startswith("rho_max")}
        grid["rho_max"] = SEARCH_GRID[f"rho_max_{self.residual}"]
        custom = self.settings.search_grid or {}
        grid.update({k: tuple(float(x) for x in v) for k, v in custom.items()})
        return grid

    def _labelled_stats(self, clouds: Sequence[Any], split: str) -> tuple[CellStats, np.ndarray, np.ndarray]:
        stats_list, lz, non = [], [], []
        for i, item in enumerate(clouds):
            cloud = _as_cloud(item)
            if cloud.labels is None:
                raise DataError(f"{split}[{i}]", "scherer: a tuning cloud has no labels")
            s = self.prepare(cloud)["stats"]
            a, b = _gt_counts(s, cloud.labels)
            stats_list.append(s)
            lz.append(a)
            non.append(b)
        return _concat(stats_list), np.concatenate(lz), np.concatenate(non)

    def _split_score(self, stats: CellStats, n_lz: np.ndarray, n_non: np.ndarray, t: Thresholds) -> float:
        passed = evaluate_rules(stats, t)
        return float(
            _score(
                np.asarray(n_lz[passed].sum()),
                np.asarray(n_non[passed].sum()),
                float(n_lz.sum()),
                float(n_non.sum()),
                self.tune_metric,
            )
        )

    def fit(
        self,
        train: Sequence[PointCloud],
        val: Sequence[PointCloud],
        *,
        progress: bool = True,
        workdir: Path | None = None,
    ) -> dict[str, Any]:
        start = time.perf_counter()
        report: dict[str, Any] = {
            "train_crops": len(train),
            "val_crops": len(val),
            "tuned": False,
            "tune_metric": self.tune_metric,
            "residual": self.residual,
            "fit_success": self.fit_success,
        }
        preset = self.thresholds
        if train:
            stats, n_lz, n_non = self._labelled_stats(train, "train")
            report[f"preset_train_{self.tune_metric}"] = self._split_score(stats, n_lz, n_non, preset)
            if self.tune:
                best, score = grid_search(stats, n_lz, n_non, self.search_grid(), self.tune_metric)
                # keep the preset on a tie: tuning should only move the thresholds for a reason
                if score > report[f"preset_train_{self.tune_metric}"] + 1e-12:
                    self.thresholds = best
                report["tuned"] = True
            report[f"train_{self.tune_metric}"] = self._split_score(stats, n_lz, n_non, self.thresholds)
        if val:
            stats, n_lz, n_non = self._labelled_stats(val, "val")
            passed = evaluate_rules(stats, self.thresholds)
            report["best_val_miou"] = float(
                _score(
                    np.asarray(n_lz[passed].sum()),
                    np.asarray(n_non[passed].sum()),
                    float(n_lz.sum()),
                    float(n_non.sum()),
                    "miou",
                )
            )
        report["thresholds"] = self.thresholds.as_dict()
        report["seconds"] = time.perf_counter() - start
        return report

    # ---- prediction: statistics, rules, labels ------------------------------------------------------
    def prepare(self, cloud: PointCloud) -> dict[str, Any]:
        return {"stats": cell_statistics(cloud.xyz, self.cell, self.residual, self.fit_success)}

    def forward(self, inputs: dict[str, Any]) -> np.ndarray:
        return evaluate_rules(inputs["stats"], self.thresholds)

    def finish(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        cell_labels = np.where(np.asarray(outputs, bool), LZ, NON_LZ).astype(np.uint8)
        return inputs["stats"].spread(cell_labels)

    def scores(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        """Each point's cell's margin score (`cell_scores`): > 0.5 exactly where it is labelled LZ."""
        stats = inputs["stats"]
        return stats.spread(cell_scores(stats, self.thresholds))

    # ---- checkpoints --------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "thresholds": self.thresholds.as_dict(),
            "residual": self.residual,
            "fit_success": self.fit_success,
            "cell": self.cell,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        t = state.get("thresholds") if isinstance(state, dict) else None
        if not isinstance(t, dict) or any(k not in t for k in THRESHOLD_KEYS):
            raise DataError(None, f"scherer state needs thresholds with {', '.join(THRESHOLD_KEYS)}")
        for key, mine in (("residual", self.residual), ("fit_success", self.fit_success)):
            if key in state and state[key] != mine:
                raise DataError(None, f"scherer state was tuned with {key}={state[key]!r}, this instance uses {mine!r}")
        self.thresholds = Thresholds(**{k: float(t[k]) for k in THRESHOLD_KEYS})
