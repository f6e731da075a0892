"""Landing-site selection from per-point labels, and site-level safety metrics.

A VTOL autopilot lands on a site, not on a point label: a disc the size of the vehicle's clear
area (`lzbench.vehicles`), all of it landing zone and within the slope limit, preferably far from
hazards. Scherer et al. follow their coarse evaluation with such a choice; the LZDM paper stops
at per-point labels. The steps, all vectorised over cells:

1. `rasterise`: a top-down grid (cell size `cell`, one ring of padding cells around the data) with
   per-cell point moments and a per-cell slope: a least-squares plane fit over the points of the
   `slope_window` x `slope_window` cells around it (closed form from summed moments). The grid is
   dense, so one over `lzbench.pipeline.grids.dense_cell_limit` cells (a far outlier) is refused
   with `GridTooLarge` before anything is allocated.
2. `label_cells`: a cell is LZ when it has points and all of them are labelled LZ; any non-LZ
   point makes it non-LZ; a cell with no points, or with unlabelled points, is unknown.
   Unknown is unsafe: water often returns nothing (sensors-and-ground-truth.md §3.2).
3. `sites_from_grid`: safe = LZ and slope known and under the vehicle's limit. The clearance of
   every safe cell is its distance to the nearest unsafe or unknown cell
   (`scipy.ndimage.distance_transform_edt`), lowered by half a cell diagonal so that it bounds the
   distance to every point of every unsafe cell: a disc of radius <= clearance touches no unsafe
   cell. Candidates have clearance >= the clear-area radius. They are ranked by clearance (in whole
   cells: finer differences are below the grid's resolution), then by distance from `position`
   (default: the centre of the data), then by the area of their connected safe region; greedy
   non-maximum suppression keeps the k best whose clear areas do not overlap.

`site_metrics` scores a method's labels by the sites they lead to, against the ground truth.
Coordinates are those of the input `xyz` (the crop's local frame for map crops), so sites can be
drawn over a top-down scatter of the same points (`draw_sites`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from lzbench.errors import DataError
from lzbench.pipeline.grids import check_dense, check_span
from lzbench.types import LZ, NON_LZ, UNLABELED
from lzbench.vehicles import VEHICLES, Vehicle, get_vehicle

HALF_DIAGONAL = math.sqrt(0.5)  # in cells: the farthest a point of a cell lies from its centre
UNKNOWN = UNLABELED  # cell state: no evidence


@dataclass
class Site:
    """One landing site: the centre of its clear area in the cloud's x/y frame, and its figures.

    radius: the clear-area radius (m).  clearance_m: guaranteed distance from the centre to the
    nearest unsafe or unknown cell.  slope_deg: of a plane fitted to the points of the clear area.
    score: clearance / radius (>= 1; larger is farther from hazards).  rank: 1 = chosen site.
    distance_m: from the reference position.  area_m2: of the connected safe region it lies in.
    safe: whether the ground truth agrees (set by `evaluate_sites`; None when not evaluated).
    """

    centre: tuple[float, float]
    radius: float
    clearance_m: float
    slope_deg: float
    score: float
    rank: int
    distance_m: float = 0.0
    area_m2: float = 0.0
    vehicle: str = ""
    safe: bool | None = None

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["centre"] = [float(v) for v in self.centre]
        return d


@dataclass
class SiteGrid:
    """Top-down grid geometry and per-cell point moments (shape (ny, nx), row = y, column = x).

    origin: x, y of the lower-left corner of cell (0, 0), a padding cell. Moments are sums over the
    points of each cell of 1, x, y, z, xx, xy, yy, xz, yz, with x, y relative to `origin` and z
    relative to `z_ref`. slope_deg: per-cell slope from the windowed plane fit, NaN where the
    window holds too few points or they are collinear.
    """

    origin: np.ndarray
    cell: float
    shape: tuple[int, int]
    cell_of_point: np.ndarray
    moments: np.ndarray  # (9, ny, nx) float64
    slope_deg: np.ndarray
    bounds: np.ndarray  # xmin, ymin, xmax, ymax of the points
    z_ref: float = 0.0

    @property
    def count(self) -> np.ndarray:
        return self.moments[0]

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x (nx,) and y (ny,) of the cell centres."""
        ny, nx = self.shape
        return (self.origin[0] + (np.arange(nx) + 0.5) * self.cell, self.origin[1] + (np.arange(ny) + 0.5) * self.cell)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """left, right, bottom, top, for matplotlib's imshow(origin="lower")."""
        ny, nx = self.shape
        return (
            float(self.origin[0]),
            float(self.origin[0] + nx * self.cell),
            float(self.origin[1]),
            float(self.origin[1] + ny * self.cell),
        )


@dataclass
class LabelGrid:
    """Cell states (0 unknown, 1 LZ, 2 non-LZ) on a `SiteGrid`."""

    grid: SiteGrid
    states: np.ndarray  # (ny, nx) uint8
    source: str = ""

    @property
    def origin(self) -> np.ndarray:
        return self.grid.origin

    @property
    def cell(self) -> float:
        return self.grid.cell


@dataclass
class _Candidates:
    """Internal: the safe cells of one label grid for one slope limit, and their clearances.

    d2: squared distance (in cells, int) from every cell centre to the nearest unsafe cell centre,
    kept squared so that the whole grid never needs a square root: only candidates get one.
    """

    safe: np.ndarray
    d2: np.ndarray
    regions: np.ndarray
    region_area_m2: np.ndarray
    cell: float

    def candidates(self, radius: float) -> np.ndarray:
        """Flat indices (ascending) of the cells whose clearance is at least `radius`."""
        need = radius / self.cell + HALF_DIAGONAL
        return np.flatnonzero(self.safe.ravel() & (self.d2.ravel() >= need * need - 1e-9))

    def clearance_m(self, flat: np.ndarray) -> np.ndarray:
        return (np.sqrt(self.d2.ravel()[flat]) - HALF_DIAGONAL) * self.cell


# ---- 1. the grid ----------------------------------------------------------------------------------
def _check_xyz(xyz: np.ndarray, source: str | None = None) -> np.ndarray:
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise DataError(source, f"xyz must have shape (N, 3), got {xyz.shape}")
    if len(xyz) == 0:
        raise DataError(source, "no points: cannot select landing sites")
    xyz = xyz[:, :3].astype(np.float64, copy=False)
    if not np.isfinite(xyz.sum()):  # one cheap sum is NaN/inf iff some coordinate is
        bad = int((~np.isfinite(xyz).all(axis=1)).sum())
        raise DataError(source, f"{bad} points have NaN/inf coordinates")
    return xyz


def _plane_slope_deg(m: np.ndarray) -> np.ndarray:
    """Slope (degrees) of the least-squares plane z = a x + b y + c from summed moments (9, ...).

    Central moments from raw sums, then the 2 x 2 normal equations in closed form; NaN where fewer
    than 3 points or the points are (nearly) collinear.
    """
    n, sx, sy, sz, sxx, sxy, syy, sxz, syz = m
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_n = np.where(n > 0, 1.0 / np.maximum(n, 1e-300), 0.0)
        cxx = sxx - sx * sx * inv_n
        cyy = syy - sy * sy * inv_n
        cxy = sxy - sx * sy * inv_n
        cxz = sxz - sx * sz * inv_n
        cyz = syz - sy * sz * inv_n
        det = cxx * cyy - cxy * cxy
        ok = (n >= 3 - 1e-9) & (det > 1e-9 * np.square(cxx + cyy)) & (cxx + cyy > 0)
        a = np.where(ok, (cyy * cxz - cxy * cyz) / np.where(ok, det, 1.0), np.nan)
        b = np.where(ok, (cxx * cyz - cxy * cxz) / np.where(ok, det, 1.0), np.nan)
    return np.degrees(np.arctan(np.hypot(a, b)))


def rasterise(xyz: np.ndarray, cell: float = 0.5, slope_window: int = 3, source: str | None = None) -> SiteGrid:
    """Bin points into a padded top-down grid and compute per-cell moments and slopes."""
    if not (cell > 0 and math.isfinite(cell)):
        raise DataError(source, f"cell size must be positive, got {cell}")
    if slope_window < 1 or slope_window % 2 == 0:
        raise DataError(source, f"slope_window must be an odd number of cells, got {slope_window}")
    xyz = _check_xyz(xyz, source)
    # per column: numpy's axis-0 reduction over a strided (N, 2) view is ten times slower
    lo = np.array([xyz[:, 0].min(), xyz[:, 1].min()])
    hi = np.array([xyz[:, 0].max(), xyz[:, 1].max()])
    # Cells on multiples of `cell` (a translated cloud keeps its grid), plus one padding ring:
    # beyond the data is unknown, so clearance stops at its edge.
    origin = np.floor(lo / cell) * cell - cell
    # The grid must be dense (distance transform, connected regions), so its size is checked before
    # anything is cast or allocated: one far outlier would otherwise ask for many GiB.
    check_span(origin[0], hi[0] + cell, cell, "x", source, "landing-site grid")
    check_span(origin[1], hi[1] + cell, cell, "y", source, "landing-site grid")
    x = xyz[:, 0] - origin[0]  # contiguous columns: faster bincount weights
    y = xyz[:, 1] - origin[1]
    ix = np.floor(x / cell).astype(np.int64)
    iy = np.floor(y / cell).astype(np.int64)
    nx = int(ix.max()) + 2
    ny = int(iy.max()) + 2
    check_dense((ny, nx), len(xyz), cell, source, "landing-site grid", "use a larger cell or crop the cloud")
    flat = iy * nx + ix
    z_ref = float(xyz[:, 2].mean())
    z = xyz[:, 2] - z_ref
    size = ny * nx
    weights = (None, x, y, z, x * x, x * y, y * y, x * z, y * z)
    moments = np.stack([np.bincount(flat, weights=w, minlength=size) for w in weights]).reshape(9, ny, nx)
    if slope_window > 1:
        area = float(slope_window * slope_window)
        windowed = np.stack([ndimage.uniform_filter(m, size=slope_window, mode="constant") * area for m in moments])
    else:
        windowed = moments
    return SiteGrid(
        origin=origin,
        cell=float(cell),
        shape=(ny, nx),
        cell_of_point=flat,
        moments=moments,
        slope_deg=_plane_slope_deg(windowed),
        bounds=np.concatenate([lo, hi]),
        z_ref=z_ref,
    )


def label_cells(
    grid: SiteGrid, labels: np.ndarray, ignore_unlabeled: bool = False, source: str | None = None
) -> LabelGrid:
    """Cell states from per-point labels: LZ only if every point of the cell is LZ.

    ignore_unlabeled: count unlabelled points as absent instead of as unknown evidence.
    """
    labels = np.asarray(labels).ravel()
    if len(labels) != len(grid.cell_of_point):
        raise DataError(source, f"{len(labels)} labels for {len(grid.cell_of_point)} points")
    if labels.size and (int(labels.max()) > NON_LZ or int(labels.min()) < 0):
        bad = int(labels.max()) if int(labels.max()) > NON_LZ else int(labels.min())
        raise DataError(source, f"labels must be internal ids 0/1/2, found {bad}")
    size = grid.shape[0] * grid.shape[1]
    keyed = grid.cell_of_point * 3 + labels.astype(np.int64)
    counts = np.bincount(keyed, minlength=size * 3).reshape(size, 3)
    n_unlabeled, n_lz, n_non_lz = counts[:, UNLABELED], counts[:, LZ], counts[:, NON_LZ]
    states = np.full(size, UNKNOWN, np.uint8)
    lz = (n_lz > 0) & (ignore_unlabeled | (n_unlabeled == 0))
    states[lz] = LZ
    states[n_non_lz > 0] = NON_LZ
    return LabelGrid(grid, states.reshape(grid.shape), source or "")


def label_grid(
    xyz: np.ndarray,
    labels: np.ndarray,
    cell: float = 0.5,
    slope_window: int = 3,
    ignore_unlabeled: bool = False,
    source: str | None = None,
) -> LabelGrid:
    return label_cells(rasterise(xyz, cell, slope_window, source), labels, ignore_unlabeled, source)


# ---- 2. candidates and ranking --------------------------------------------------------------------
def _candidates(lg: LabelGrid, max_slope_deg: float) -> _Candidates:
    grid = lg.grid
    with np.errstate(invalid="ignore"):
        flat_enough = grid.slope_deg < max_slope_deg  # NaN (slope unknown) is not flat enough
    safe = (lg.states == LZ) & flat_enough
    # The padding ring keeps every safe cell off the array's edge, so the transform sees unknown
    # cells beyond the data and a cloud with no unsafe cell at all still gets finite clearances.
    safe[0, :] = safe[-1, :] = safe[:, 0] = safe[:, -1] = False
    # The feature transform gives each cell its nearest unsafe cell; squared integer distances
    # from it are cheaper than the float distances distance_transform_edt would derive.
    nearest = ndimage.distance_transform_edt(safe, return_distances=False, return_indices=True)
    ny, nx = safe.shape
    dy = nearest[0] - np.arange(ny, dtype=np.int32)[:, None]
    dx = nearest[1] - np.arange(nx, dtype=np.int32)[None, :]
    d2 = dy * dy + dx * dx
    regions, n_regions = ndimage.label(safe)
    area = np.bincount(regions.ravel(), minlength=n_regions + 1).astype(np.float64) * grid.cell**2
    area[0] = 0.0
    return _Candidates(safe, d2, regions, area, grid.cell)


def _disc_slope_deg(grid: SiteGrid, cx: float, cy: float, radius: float) -> float:
    """Plane-fit slope over the points of the cells whose centres lie inside the disc."""
    xs, ys = grid.centres()
    c = grid.cell
    i0, i1 = np.searchsorted(xs, [cx - radius - c, cx + radius + c])
    j0, j1 = np.searchsorted(ys, [cy - radius - c, cy + radius + c])
    inside = (xs[i0:i1][None, :] - cx) ** 2 + (ys[j0:j1][:, None] - cy) ** 2 <= radius**2
    m = grid.moments[:, j0:j1, i0:i1][:, inside].sum(axis=1)
    return float(_plane_slope_deg(m))


def sites_from_grid(
    lg: LabelGrid,
    vehicle: str | Vehicle,
    k: int = 5,
    position: Sequence[float] | None = None,
    min_separation_m: float | None = None,
    _cand: _Candidates | None = None,
) -> list[Site]:
    """The k best distinct sites for `vehicle` on a label grid (see the module docstring)."""
    vehicle = get_vehicle(vehicle)
    grid = lg.grid
    cand = _cand or _candidates(lg, vehicle.max_slope_deg)
    radius = vehicle.clear_radius_m
    idx = cand.candidates(radius)
    if len(idx) == 0 or k <= 0:
        return []
    xs, ys = grid.centres()
    nx = grid.shape[1]
    if position is None:
        px, py = (grid.bounds[0] + grid.bounds[2]) / 2, (grid.bounds[1] + grid.bounds[3]) / 2
    else:
        px, py = float(position[0]), float(position[1])
    root_d2 = np.sqrt(cand.d2.ravel()[idx])
    # Rank key 1, clearance in whole cells: differences finer than the grid are not evidence, so
    # distance decides them. Candidates are visited level by level, best level first (a stable
    # integer sort); only the visited levels pay for the finer keys, so a large field costs about
    # as little as a small one.
    level = np.floor(root_d2 - HALF_DIAGONAL + 1e-9)
    # int16 keys sort by radix (several times faster than int32's merge sort)
    key_type = np.int16 if level.max(initial=0) < np.iinfo(np.int16).max else np.int32
    by_level = np.argsort((-level).astype(key_type), kind="stable")
    level_sorted = level[by_level]
    starts = np.r_[0, np.flatnonzero(np.diff(level_sorted)) + 1, len(by_level)]
    separation2 = (2 * radius if min_separation_m is None else float(min_separation_m)) ** 2
    chosen_xy = np.empty((0, 2))
    sites: list[Site] = []
    for s0, s1 in zip(starts[:-1], starts[1:]):
        if len(sites) >= k:
            break
        members = by_level[s0:s1]
        flat = idx[members]
        cx, cy = xs[flat % nx], ys[flat // nx]
        if len(chosen_xy):  # drop the members whose clear area would overlap a chosen site's
            d2_chosen = (cx[:, None] - chosen_xy[:, 0]) ** 2 + (cy[:, None] - chosen_xy[:, 1]) ** 2
            keep = (d2_chosen >= separation2).all(axis=1)
            members, flat, cx, cy = members[keep], flat[keep], cx[keep], cy[keep]
        if len(members) == 0:
            continue
        dist2 = (cx - px) ** 2 + (cy - py) ** 2
        area = cand.region_area_m2[cand.regions.ravel()[flat]]
        order = np.lexsort((flat, -area, dist2))  # keys 2 and 3: nearer, then larger region; then index
        members, cx, cy, dist2, area = members[order], cx[order], cy[order], dist2[order], area[order]
        alive = np.ones(len(members), bool)
        while len(sites) < k and alive.any():  # greedy suppression inside the level
            i = int(np.argmax(alive))
            clearance = float((root_d2[members[i]] - HALF_DIAGONAL) * grid.cell)
            sites.append(
                Site(
                    centre=(float(cx[i]), float(cy[i])),
                    radius=radius,
                    clearance_m=clearance,
                    slope_deg=_disc_slope_deg(grid, cx[i], cy[i], radius),
                    score=clearance / radius,
                    rank=len(sites) + 1,
                    distance_m=float(np.sqrt(dist2[i])),
                    area_m2=float(area[i]),
                    vehicle=vehicle.name,
                )
            )
            alive &= (cx - cx[i]) ** 2 + (cy - cy[i]) ** 2 >= separation2
        chosen_xy = np.array([s.centre for s in sites])
    return sites


def select_sites(
    xyz: np.ndarray,
    labels: np.ndarray,
    vehicle: str | Vehicle,
    cell: float = 0.5,
    k: int = 5,
    position: Sequence[float] | None = None,
    *,
    slope_window: int = 3,
    ignore_unlabeled: bool = False,
    min_separation_m: float | None = None,
) -> list[Site]:
    """The k best distinct landing sites for `vehicle` from per-point labels (0/1/2) of a cloud.

    Returns [] when no disc of the vehicle's clear area is all LZ and flat enough. Sites are in the
    x/y frame of `xyz`, best first (rank 1 is the one to land on).
    """
    lg = label_grid(xyz, labels, cell, slope_window, ignore_unlabeled)
    return sites_from_grid(lg, vehicle, k, position, min_separation_m)


# ---- 3. checking sites against the ground truth ---------------------------------------------------
def disc_is_safe(lg: LabelGrid, centre: Sequence[float], radius: float) -> bool:
    """True when every cell the disc overlaps is LZ in `lg` (no non-LZ, no unknown, inside the grid)."""
    grid = lg.grid
    cx, cy = float(centre[0]), float(centre[1])
    x0, x1, y0, y1 = grid.extent
    if cx - radius < x0 or cx + radius > x1 or cy - radius < y0 or cy + radius > y1:
        return False  # part of the disc lies outside everything we know
    xs, ys = grid.centres()
    half = grid.cell / 2
    # distance from the centre to the nearest point of each cell square; overlap if under the radius
    dx = np.maximum(np.abs(xs - cx) - half, 0.0)
    dy = np.maximum(np.abs(ys - cy) - half, 0.0)
    cols = np.flatnonzero(dx < radius)
    rows = np.flatnonzero(dy < radius)
    overlap = dx[cols][None, :] ** 2 + dy[rows][:, None] ** 2 < radius**2 * (1 - 1e-9)
    return bool((lg.states[np.ix_(rows, cols)][overlap] == LZ).all())


def evaluate_sites(sites: Iterable[Site], gt: LabelGrid) -> list[Site]:
    """Set `safe` on each site from a ground-truth label grid; returns the same sites."""
    out = list(sites)
    for s in out:
        s.safe = disc_is_safe(gt, s.centre, s.radius)
    return out


def site_metrics(
    xyz: np.ndarray,
    pred: np.ndarray,
    gt: np.ndarray,
    vehicles: Iterable[str | Vehicle] = tuple(VEHICLES),
    cell: float = 0.5,
    position: Sequence[float] | None = None,
) -> dict[str, dict[str, Any]]:
    """Per vehicle: {"unsafe_site", "site_found", "site_offset_m"} for one evaluated cloud.

    unsafe_site: 1 if the top-1 site chosen from `pred` overlaps a ground-truth non-LZ or unknown
    cell (0 when no site is chosen). site_found: None if the ground truth holds no safe site, else
    1 if the chosen site is safe in the ground truth. site_offset_m: distance from the chosen site
    to the nearest ground-truth-safe site centre (None if either is missing). Ground-truth sites
    use the same selector on `gt`, so predictions equal to the ground truth score 0 / 1 / 0.0.
    """
    grid = rasterise(xyz, cell)
    pred_lg = label_cells(grid, pred, source="predictions")
    gt_lg = label_cells(grid, gt, source="ground truth")
    xs, ys = grid.centres()
    nx = grid.shape[1]
    cache: dict[float, tuple[_Candidates, _Candidates]] = {}
    out: dict[str, dict[str, Any]] = {}
    for v in vehicles:
        vehicle = get_vehicle(v)
        if vehicle.max_slope_deg not in cache:
            cache[vehicle.max_slope_deg] = (
                _candidates(pred_lg, vehicle.max_slope_deg),
                _candidates(gt_lg, vehicle.max_slope_deg),
            )
        pred_cand, gt_cand = cache[vehicle.max_slope_deg]
        chosen = sites_from_grid(pred_lg, vehicle, k=1, position=position, _cand=pred_cand)
        gt_ok = gt_cand.candidates(vehicle.clear_radius_m)
        result: dict[str, Any] = {"unsafe_site": 0, "site_found": None if len(gt_ok) == 0 else 0, "site_offset_m": None}
        if chosen:
            site = chosen[0]
            safe = disc_is_safe(gt_lg, site.centre, site.radius)
            result["unsafe_site"] = int(not safe)
            if len(gt_ok):
                result["site_found"] = int(safe)
                d = np.hypot(xs[gt_ok % nx] - site.centre[0], ys[gt_ok // nx] - site.centre[1])
                result["site_offset_m"] = float(d.min())
        out[vehicle.name] = result
    return out


def aggregate_site_metrics(per_crop: Iterable[dict[str, dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Runner helper: per vehicle {unsafe_site_rate, site_found_rate, site_offset_m, crops}.

    site_found_rate is over the crops whose ground truth holds a safe site; site_offset_m is the
    mean over crops where it is defined (None when never).
    """
    sums: dict[str, dict[str, list]] = {}
    for crop in per_crop:
        for name, m in crop.items():
            s = sums.setdefault(name, {"unsafe": [], "found": [], "offset": []})
            s["unsafe"].append(m["unsafe_site"])
            if m["site_found"] is not None:
                s["found"].append(m["site_found"])
            if m["site_offset_m"] is not None:
                s["offset"].append(m["site_offset_m"])
    return {
        name: {
            "unsafe_site_rate": float(np.mean(s["unsafe"])) if s["unsafe"] else 0.0,
            "site_found_rate": float(np.mean(s["found"])) if s["found"] else None,
            "site_offset_m": float(np.mean(s["offset"])) if s["offset"] else None,
            "crops": len(s["unsafe"]),
        }
        for name, s in sums.items()
    }


# ---- 4. figures -----------------------------------------------------------------------------------
SITE_COLOURS = {"safe": "#1a9850", "unsafe": "#d73027", "unchecked": "#2c7bb6"}
STATE_COLOURS = {UNKNOWN: (0.80, 0.80, 0.80), LZ: (0.78, 0.92, 0.76), NON_LZ: (0.96, 0.76, 0.73)}


def draw_sites(
    ax: Any,
    sites: Sequence[Site],
    gt_labels_grid: LabelGrid | None = None,
    *,
    show_grid: bool = False,
    annotate: bool = True,
    linewidth: float = 1.8,
    colours: dict[str, str] | None = None,
    legend: bool = True,
) -> list[Any]:
    """Draw sites' clear areas as circles on a matplotlib axis, in the x/y frame of the cloud.

    With `gt_labels_grid` each site is checked against the ground truth and drawn safe (green) or
    unsafe (red); otherwise a site's own `safe` decides, and unchecked sites are blue.
    show_grid: paint the grid's cell states (unknown grey, LZ green, non-LZ red) underneath.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    colours = {**SITE_COLOURS, **(colours or {})}
    artists: list[Any] = []
    if show_grid and gt_labels_grid is not None:
        lut = np.array([STATE_COLOURS[UNKNOWN], STATE_COLOURS[LZ], STATE_COLOURS[NON_LZ]])
        artists.append(
            ax.imshow(
                lut[gt_labels_grid.states],
                origin="lower",
                interpolation="nearest",
                extent=gt_labels_grid.grid.extent,
                zorder=0,
            )
        )
    used = set()
    for s in sites:
        safe = disc_is_safe(gt_labels_grid, s.centre, s.radius) if gt_labels_grid is not None else s.safe
        kind = "unchecked" if safe is None else ("safe" if safe else "unsafe")
        used.add(kind)
        colour = colours[kind]
        circle = Circle(
            s.centre,
            s.radius,
            fill=False,
            edgecolor=colour,
            linewidth=linewidth,
            linestyle="-" if s.rank == 1 else "--",
            zorder=5,
        )
        ax.add_patch(circle)
        artists.append(circle)
        artists.extend(ax.plot([s.centre[0]], [s.centre[1]], marker="+", color=colour, markersize=8, zorder=6))
        if annotate:
            artists.append(
                ax.annotate(
                    str(s.rank),
                    s.centre,
                    xytext=(4, 4),
                    textcoords="offset points",
                    color=colour,
                    fontsize=8,
                    fontweight="bold",
                    zorder=6,
                )
            )
    if legend and used:
        handles = [
            Line2D(
                [],
                [],
                color=colours[k],
                marker="o",
                linestyle="none",
                markerfacecolor="none",
                label={"safe": "safe site", "unsafe": "unsafe site", "unchecked": "site"}[k],
            )
            for k in ("safe", "unsafe", "unchecked")
            if k in used
        ]
        artists.append(ax.legend(handles=handles, loc="upper right", fontsize=8))
    return artists


def sites_geojson(
    sites: Sequence[Site],
    offset: Sequence[float] = (0.0, 0.0),
    crs_urn: str | None = None,
    segments: int = 64,
    properties: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A GeoJSON FeatureCollection of the sites' clear areas: one Polygon per site, best first.

    Each circle of `radius` is a regular `segments`-gon inscribed in it (counter-clockwise, closed
    ring), its centre shifted by `offset` (x, y) into the survey's coordinates (sites are found in a
    local frame). Properties: rank, score, radius_m, clearance_m, slope_deg, distance_m, area_m2,
    vehicle, centre_x, centre_y, plus `properties`. With `crs_urn` (urn:ogc:def:crs:EPSG::CODE)
    the collection carries the named-CRS "crs" member (GeoJSON 2008) that QGIS and GDAL read;
    RFC 7946 drops that member and assumes WGS 84, so without a known CRS it is left out.
    """
    if segments < 3:
        raise DataError(None, f"a site polygon needs at least 3 segments, got {segments}")
    angle = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ox, oy = float(offset[0]), float(offset[1])
    features = []
    for s in sites:
        cx, cy = s.centre[0] + ox, s.centre[1] + oy
        ring = np.column_stack([cx + s.radius * np.cos(angle), cy + s.radius * np.sin(angle)])
        coords = [[float(x), float(y)] for x, y in ring] + [[float(ring[0, 0]), float(ring[0, 1])]]
        props = {
            "rank": s.rank,
            "score": s.score,
            "radius_m": s.radius,
            "clearance_m": s.clearance_m,
            "slope_deg": s.slope_deg,
            "distance_m": s.distance_m,
            "area_m2": s.area_m2,
            "vehicle": s.vehicle,
            "centre_x": float(cx),
            "centre_y": float(cy),
            **(properties or {}),
        }
        features.append(
            {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [coords]}, "properties": props}
        )
    out: dict[str, Any] = {"type": "FeatureCollection", "features": features}
    if crs_urn:
        out["crs"] = {"type": "name", "properties": {"name": crs_urn}}
    return out
