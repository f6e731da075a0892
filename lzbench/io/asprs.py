"""The ASPRS-class rule that turns classified airborne LiDAR (LAS/LAZ, PLY with ASPRS classes) into
landing-zone ground truth.

The ASPRS rule (`AsprsLabelRule`, LAS 1.4 R15 codes) states the synthetic ground truth's definition of
a landing zone (`lzbench.pipeline.lzrule`, side by side in docs/synthetic-world.md):

- **LZ** only where the class is a landable surface, ground (2) by default (road surface, 11, is
  not: roads carry traffic, as the synthetic roads do; add it with `landable_classes`), AND the
  point is geometrically safe by the default geometry "window": on the grid of mean point heights
  per 0.5 m cell, the least-squares plane over a 3 m window tilts <= 5 deg with a residual std <=
  0.10 m, and the point lies farther than 1.5 m from every cell that fails this or holds an obstacle
  (`lzbench.pipeline.lzrule.point_lz_labels`). Obstacles are buildings, water, rail, road surface
  and bridge decks (6, 9, 10, 11, 17) wherever they are, and any other non-candidate point
  `low_vegetation_m` or more above the ground (trees, vehicles, poles, wires); a stray unassigned
  point lying on the ground is not LZ but keeps no clearance.
  Geometry "prelabel" keeps the earlier rule: `lzbench.pipeline.prelabel.prelabel` (the paper's
  Section III-C: 3 x 3 m patches, std(z) < 0.5 m, max z deviation < 6 m, > 15 points, slope
  < 5 deg) calls the point's patch LZ, with no clearance.
- Vegetation (3, 4, 5) lower than `low_vegetation_m` (0.3 m) above the local ground is treated like
  ground (short grass classified as vegetation); taller vegetation is non-LZ.
- **Non-LZ**: everything else, notably water (9, a flat but unlandable surface, and one the
  geometric rule misses: the paper's reason for manual correction), buildings (6) even when flat
  (a flat roof passes the geometric rule), rail (10), wires (13, 14), towers (15), connectors (16),
  bridge decks (17), reserved (19-63) and user-defined codes (64+: structures, vehicles), and
  never-classified / unassigned points (0, 1), whose surface is not known.
- **Ignored** (label 0): noise, low point (7) and high noise (18). IGN LiDAR HD's artefacts (65) and
  virtual points (66) can be added with `ignore_classes`.
- A landable-class point whose window (or patch) holds `min_points` (15) points or fewer is unknown:
  non-LZ by default (`unknown="non-lz"`: unknown is not safe), or ignored with `unknown="ignore"`.

The geometry is evaluated on all non-ignored points together, so noise does not spoil a window but
every real object in it does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.pipeline.lzrule import CELL_M, CLEARANCE_M, MAX_ROUGHNESS_M, MAX_SLOPE_DEG, MIN_POINTS, WINDOW_M, LabelRule
from lzbench.types import LZ, NON_LZ, UNLABELED

# ASPRS LAS 1.4 R15 standard classes (codes 19-63 reserved, 64-255 user definable).
ASPRS_CLASSES: dict[int, str] = {
    0: "never classified",
    1: "unassigned",
    2: "ground",
    3: "low vegetation",
    4: "medium vegetation",
    5: "high vegetation",
    6: "building",
    7: "low point (noise)",
    8: "reserved (model key)",
    9: "water",
    10: "rail",
    11: "road surface",
    12: "reserved (overlap)",
    13: "wire, guard",
    14: "wire, conductor",
    15: "transmission tower",
    16: "wire-structure connector",
    17: "bridge deck",
    18: "high noise",
}


def asprs_name(code: int) -> str:
    if code in ASPRS_CLASSES:
        return ASPRS_CLASSES[code]
    return "reserved" if code < 64 else "user defined"


# classes whose points are obstacles wherever they are, even at ground level (window geometry): building,
# water, rail, road surface, bridge deck; any other non-candidate point is one from low_vegetation_m up
ALWAYS_UNSAFE_CLASSES: tuple[int, ...] = (6, 9, 10, 11, 17)
GEOMETRIES = ("window", "prelabel")


@dataclass
class AsprsLabelRule:
    """ASPRS class + geometry -> internal labels (0 ignored, 1 LZ, 2 non-LZ); see the module doc.

    The geometry's numbers default to `lzbench.pipeline.lzrule`'s, the synthetic ground truth's."""

    landable_classes: tuple[int, ...] = (2,)
    vegetation_classes: tuple[int, ...] = (3, 4, 5)
    low_vegetation_m: float = 0.3
    ignore_classes: tuple[int, ...] = (7, 18)
    unknown: str = "non-lz"  # a landable point in an empty/sparse window or patch: "non-lz" or "ignore"
    ground_cell_m: float = 1.0  # grid cell of the ground surface used for height above ground
    geometry: str = "window"  # "window": lzrule.point_lz_labels; "prelabel": prelabel()'s 3 m patches
    max_slope_deg: float = MAX_SLOPE_DEG
    max_roughness_m: float = MAX_ROUGHNESS_M
    window_m: float = WINDOW_M
    clearance_m: float = CLEARANCE_M
    cell_m: float = CELL_M
    min_points: int = MIN_POINTS
    prelabel: dict[str, Any] = field(default_factory=dict)  # geometry "prelabel": overrides of its parameters

    def __post_init__(self) -> None:
        self.landable_classes = tuple(int(c) for c in self.landable_classes)
        self.vegetation_classes = tuple(int(c) for c in self.vegetation_classes)
        self.ignore_classes = tuple(int(c) for c in self.ignore_classes)
        if self.unknown not in ("non-lz", "ignore"):
            raise DataError(None, f"unknown={self.unknown!r}: expected 'non-lz' or 'ignore'")
        if self.geometry not in GEOMETRIES:
            raise DataError(None, f"geometry={self.geometry!r}: expected one of {', '.join(GEOMETRIES)}")
        for name in ("ground_cell_m", "window_m", "cell_m", "max_roughness_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise DataError(None, f"{name} must be a positive number of metres, got {value!r}")
        if not (isinstance(self.clearance_m, (int, float)) and np.isfinite(self.clearance_m) and self.clearance_m >= 0):
            raise DataError(None, f"clearance_m must be a non-negative number of metres, got {self.clearance_m!r}")
        if not (isinstance(self.max_slope_deg, (int, float)) and 0 < self.max_slope_deg < 90):
            raise DataError(None, f"max_slope_deg must be in (0, 90) degrees, got {self.max_slope_deg!r}")
        if (
            isinstance(self.min_points, bool)
            or not isinstance(self.min_points, (int, np.integer))
            or self.min_points < 0
        ):
            raise DataError(None, f"min_points must be a non-negative integer, got {self.min_points!r}")
        self.min_points = int(self.min_points)
        if self.window_m < 2 * self.cell_m:
            raise DataError(
                None, f"window_m ({self.window_m} m) must span at least two cells of cell_m ({self.cell_m} m)"
            )
        if self.prelabel and self.geometry != "prelabel":
            raise DataError(None, f"prelabel overrides {sorted(self.prelabel)} need geometry='prelabel'")
        both = set(self.landable_classes) & set(self.ignore_classes)
        if both:
            raise DataError(None, f"classes {sorted(both)} are both landable and ignored")

    def label_rule(self) -> LabelRule:
        """The window geometry's limits as the synthetic world's `LabelRule`."""
        return LabelRule(self.max_slope_deg, self.max_roughness_m, self.window_m, self.clearance_m)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["rule"] = "asprs"
        if self.geometry == "window":
            d["description"] = (
                "LZ = class in landable_classes (or vegetation under low_vegetation_m above ground) AND, on "
                "the grid of mean point heights per cell_m cell, the least-squares plane over a window_m "
                "square tilts <= max_slope_deg with residual std <= max_roughness_m AND the point is farther "
                f"than clearance_m from every cell failing that or holding an obstacle (classes "
                f"{', '.join(map(str, ALWAYS_UNSAFE_CLASSES))}, or any other non-candidate point "
                "low_vegetation_m above ground); a window of min_points "
                "points or fewer is unknown; ignore_classes -> 0; every other class -> non-LZ "
                "(the synthetic ground truth's definition, lzbench.pipeline.lzrule)"
            )
        else:
            d["description"] = (
                "LZ = class in landable_classes (or vegetation under low_vegetation_m above "
                "ground) AND prelabel() calls its 3 x 3 m patch LZ; ignore_classes -> 0; "
                "every other class (water, buildings, structures, unclassified) -> non-LZ"
            )
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AsprsLabelRule:
        """The rule `to_dict` wrote. A record without "geometry" was written before the window
        geometry existed, when every rule used prelabel's patches: it reads as geometry "prelabel"."""
        keys = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in keys}
        kw.setdefault("geometry", "prelabel")
        return cls(**kw)

    def _height_above_ground(self, xyz: np.ndarray, classes: np.ndarray, source: str | Path | None) -> np.ndarray:
        ground = np.isin(classes, (2, *self.landable_classes))
        return height_above_ground(xyz, ground, self.ground_cell_m, source)

    def candidates(
        self,
        xyz: np.ndarray,
        classes: np.ndarray,
        source: str | Path | None = None,
        hag: np.ndarray | None = None,
    ) -> np.ndarray:
        """Points whose class allows a landing: landable classes and vegetation lower than the limit
        (`hag`: heights above ground when already computed)."""
        cand = np.isin(classes, self.landable_classes)
        veg = np.isin(classes, self.vegetation_classes)
        if veg.any() and self.low_vegetation_m > 0:
            hag = self._height_above_ground(xyz, classes, source) if hag is None else hag
            cand |= veg & (hag < self.low_vegetation_m)
        return cand

    def apply(self, xyz: np.ndarray, classes: np.ndarray, source: str | Path | None = None) -> np.ndarray:
        """(N,) uint8 internal labels for points `xyz` (local frame, metres) with ASPRS `classes`."""
        xyz = np.asarray(xyz)
        classes = np.asarray(classes)
        if len(xyz) != len(classes):
            raise DataError(source, f"{len(classes)} classes for {len(xyz)} points")
        labels = np.full(len(xyz), NON_LZ, np.uint8)
        ignored = np.isin(classes, self.ignore_classes)
        labels[ignored] = UNLABELED
        kept = ~ignored
        if not kept.any():
            return labels
        if self.geometry == "window":
            labels[kept] = self._apply_window(xyz[kept].astype(np.float64), classes[kept], source)
        else:
            labels[kept] = self._apply_prelabel(xyz[kept], classes[kept], source)
        return labels

    def _apply_window(self, xyz: np.ndarray, classes: np.ndarray, source: str | Path | None) -> np.ndarray:
        """The synthetic ground truth's rule (`lzrule.point_lz_labels`) on the kept points. Obstacles,
        which keep the clearance: points of ALWAYS_UNSAFE_CLASSES and any other non-candidate point
        `low_vegetation_m` or more above the ground (a stray unassigned point lying on the ground is
        not LZ itself but keeps no clearance around it)."""
        hag = self._height_above_ground(xyz, classes, source)
        cand = self.candidates(xyz, classes, source, hag)
        unsafe = ~cand & (np.isin(classes, ALWAYS_UNSAFE_CLASSES) | (hag >= self.low_vegetation_m))
        out = _window_by_pieces(xyz, cand, unsafe, self.label_rule(), self.cell_m, self.min_points, source)
        if self.unknown == "non-lz":
            out[out == UNLABELED] = NON_LZ
        return out

    def _apply_prelabel(self, xyz: np.ndarray, classes: np.ndarray, source: str | Path | None) -> np.ndarray:
        from lzbench.pipeline.prelabel import prelabel

        # patches anchored at the local origin, so they do not move with whichever points are ignored
        try:
            geometric = np.asarray(prelabel(xyz, **{"origin": (0.0, 0.0), **self.prelabel}))
        except DataError as exc:  # prelabel knows no file name
            raise type(exc)(source, exc.problem) from exc
        if geometric.shape != (len(xyz),):
            raise DataError(source, f"prelabel gave {geometric.shape} labels for {len(xyz)} points")
        cand = self.candidates(xyz, classes, source)
        sub = np.full(len(xyz), NON_LZ, np.uint8)
        sub[cand & (geometric == LZ)] = LZ
        if self.unknown == "ignore":
            sub[cand & (geometric == UNLABELED)] = UNLABELED
        return sub


def _window_by_pieces(
    xyz: np.ndarray,
    cand: np.ndarray,
    unsafe: np.ndarray,
    rule: LabelRule,
    cell: float,
    min_points: int,
    source: str | Path | None,
) -> np.ndarray:
    """`lzrule.point_lz_labels`, on pieces cut along empty strips when the cloud's grid would be too
    large (a far outlier, tiles far apart), as `height_above_ground` does: the piece holding everything
    but a far outlier is labelled exactly as that cloud without it. A piece without candidates is
    non-LZ without a grid."""
    from lzbench.pipeline.grids import GridTooLarge, check_span
    from lzbench.pipeline.lzrule import point_lz_labels

    out = np.full(len(xyz), NON_LZ, np.uint8)
    pending: list[np.ndarray | None] = [None]
    while pending:
        idx = pending.pop()
        pts, c, u = (xyz, cand, unsafe) if idx is None else (xyz[idx], cand[idx], unsafe[idx])
        if not c.any():
            continue
        try:
            lab = point_lz_labels(pts, c, rule, cell=cell, unsafe=u, min_points=min_points, source=source)
        except GridTooLarge:
            lo = pts[:, :2].min(axis=0)
            for a, name in ((0, "x"), (1, "y")):
                check_span(float(lo[a]), float(pts[:, a].max()), cell, name, source, "landing-zone grid")
            pieces = _split_at_gaps(np.floor((pts[:, :2] - lo) / cell).astype(np.int64))
            if pieces is None:
                raise
            pending.extend(p if idx is None else idx[p] for p in pieces)
            continue
        if idx is None:
            return lab
        out[idx] = lab
    return out


def height_above_ground(
    xyz: np.ndarray, ground: np.ndarray, cell: float = 1.0, source: str | Path | None = None
) -> np.ndarray:
    """Height of every point above the lowest ground point of its grid cell.

    Cells without ground take the nearest cell that has some (Euclidean distance transform), so
    vegetation under a canopy gap still gets a height. With no ground point at all, heights are +inf
    (nothing can be called low).

    The grid spans the points' bounding box, anchored at their minimum x and y. When it would hold
    more than `lzbench.pipeline.grids.dense_cell_limit(N)` cells (a far outlier, or tiles far apart),
    the cloud is cut along empty strips (`_split_at_gaps`) and each piece is treated as a cloud of its
    own, recursively, until every piece fits: ground is then looked up within a piece only, and a piece
    without ground gets +inf. The piece holding everything but a far outlier is the cloud without it,
    so its heights are exactly those of that cloud. A piece over the limit that has no empty strip
    (points spread thinly over a huge area) is a `GridTooLarge` error.
    """
    from lzbench.pipeline.grids import check_dense, check_span, dense_cell_limit

    xyz = np.asarray(xyz, dtype=np.float64)
    ground = np.asarray(ground, bool)
    if not ground.any():
        return np.full(len(xyz), np.inf)
    out = np.full(len(xyz), np.inf)
    pending: list[np.ndarray | None] = [None]  # point indices of the pieces to do; None = all (no copy)
    while pending:
        idx = pending.pop()
        pts, gnd = (xyz, ground) if idx is None else (xyz[idx], ground[idx])
        if not gnd.any():
            continue  # +inf: no ground in this piece
        lo = pts[:, :2].min(axis=0)
        hi = pts[:, :2].max(axis=0)
        check_span(lo[0], hi[0], cell, "x", source, "height-above-ground grid")
        check_span(lo[1], hi[1], cell, "y", source, "height-above-ground grid")
        ij = np.floor((pts[:, :2] - lo) / cell).astype(np.int64)
        shape = (int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1)
        if shape[0] * shape[1] <= dense_cell_limit(len(pts)):
            h = _height_dense(pts, gnd, ij, shape)
            if idx is None:
                return h
            out[idx] = h
            continue
        pieces = _split_at_gaps(ij)
        if pieces is None:
            check_dense(shape, len(pts), cell, source, "height-above-ground grid", "remove far outliers")
        assert pieces is not None  # check_dense raised otherwise
        pending.extend(piece if idx is None else idx[piece] for piece in pieces)
    return out


def _height_dense(xyz: np.ndarray, ground: np.ndarray, ij: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """height_above_ground on one dense grid (`ij` the cell of every point, `shape` the grid's)."""
    from scipy import ndimage

    flat = ij[:, 0] * shape[1] + ij[:, 1]
    ground_z = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(ground_z, flat[ground], xyz[ground, 2])
    grid = ground_z.reshape(shape)
    empty = ~np.isfinite(grid)
    if empty.any():
        _, (ni, nj) = ndimage.distance_transform_edt(empty, return_indices=True)
        grid = grid[ni, nj]
    return xyz[:, 2] - grid.ravel()[flat]


# An over-limit cloud is cut at every empty strip this many cells wide at once (parts that far apart
# are unrelated for a ground lookup), else at its widest strip: a chain of outliers at growing
# distances then costs a few passes, not one pass per outlier.
_ALWAYS_SPLIT_CELLS = 2048


def _split_at_gaps(ij: np.ndarray) -> list[np.ndarray] | None:
    """Index arrays of the pieces of a cloud cut along empty cell rows or columns, or None if none.

    On the axis with the widest empty strip: cut at every strip at least `_ALWAYS_SPLIT_CELLS` wide,
    or, when there is none that wide, at the widest one.
    """
    best: tuple[int, int, np.ndarray] | None = None  # (widest gap, axis, occupied coordinates)
    for axis in (0, 1):
        used = np.unique(ij[:, axis])
        if len(used) > 1:
            widest = int(np.diff(used).max())
            if widest > 1 and (best is None or widest > best[0]):
                best = (widest, axis, used)
    if best is None:
        return None
    widest, axis, used = best
    gaps = np.diff(used)
    cut = gaps >= min(widest, _ALWAYS_SPLIT_CELLS)
    edges = used[1:][cut]  # the first occupied coordinate after each cut
    piece = np.searchsorted(edges, ij[:, axis], side="right")
    order = np.argsort(piece, kind="stable")  # stable: each piece keeps the points' order
    bounds = np.searchsorted(piece[order], np.arange(len(edges) + 2))
    return [order[a:b] for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
