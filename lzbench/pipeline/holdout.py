"""The held-out part of a training split: where learned methods select, never on the evaluation split.

A benchmark that picks a network's best epoch (or a heuristic's thresholds, or a normalisation) on the
split it then reports is optimistically biased. The paper's code does that; lzbench's default
(`selection="holdout"`) selects on a part of each training sequence that is spatially separate from
the part the method is fitted on:

- each training sequence's world is cut across the longer axis (x or y) of its points' extent, at
  the `1 - HOLDOUT_FRACTION` quantile of the points along it: the far end (a quarter of the points)
  is the holdout region, the rest the fit region, with a `GUARD_M` band between them that belongs
  to neither;
- map methods get random crops from each region alone (every point of a fit crop lies in the fit
  region, every point of a holdout crop in the holdout region), so no point, and no neighbourhood
  closer than the guard, is on both sides;
- raw-scan methods get the training scans with the points outside the region (world frame, by the
  scan's pose) removed: a drone's scans overlap along the whole flight, so the regions split their
  points, not the scans. The holdout part has half as many scans.

Where the holdout region lies (`PLACEMENTS`, the selection names in `SELECTIONS`):

- ``"end"`` (selection ``"holdout"``, the default): the far end of the longer axis, as above;
- ``"matched"`` (selection ``"holdout-matched"``): a band of the same quarter of the points along
  the longer axis, placed where the mix of its points' classes (label x material, labels alone for
  data without materials) is closest, in total-variation distance, to the mix of the fit side. A
  flight's far end is one place with its own surfaces: on lighthouse-bell412-sim (quick) the end
  holds 28 % concrete, which the fit side lacks, and no asphalt or snow, which the evaluation split
  has (measured 2026-12-17), so the best held-out epoch is the best one for another terrain. The band
  is chosen from the training split's own labels only; the fit side is what lies on either side of it.

`selection="val"` (the paper's practice) fits on the whole training split and selects on the
evaluation split; results.json marks every record with its selection.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from lzbench.pipeline.mapping import PointMap
from lzbench.types import PointCloud

HOLDOUT_FRACTION = 0.25  # share of each training sequence's trajectory extent held out
GUARD_M = 10.0  # band between the two regions that neither side gets
MATCH_CANDIDATES = 16  # band positions tried by the "matched" placement, evenly spaced in quantile
FIT, HOLDOUT = "fit", "holdout"  # the two sides of the "train" split
PLACEMENTS = ("end", "matched")
# selection name -> where its holdout region lies (None: the paper's practice, no holdout)
SELECTION_PLACEMENT: dict[str, str | None] = {"holdout": "end", "holdout-matched": "matched", "val": None}
SELECTIONS = tuple(SELECTION_PLACEMENT)


def part_name(side: str, placement: str) -> str:
    """The split name of one side under a placement: "fit" / "holdout" for "end" (the names every
    earlier run used), "fit-matched" / "holdout-matched" for "matched"."""
    if side not in (FIT, HOLDOUT):
        raise ValueError(f"unknown side {side!r}; known: {FIT}, {HOLDOUT}")
    if placement not in PLACEMENTS:
        raise ValueError(f"unknown holdout placement {placement!r}; known: {', '.join(PLACEMENTS)}")
    return side if placement == "end" else f"{side}-{placement}"


PARTS = tuple(part_name(side, p) for p in PLACEMENTS for side in (FIT, HOLDOUT))  # every part's split name


def parse_part(split: str) -> tuple[str, str]:
    """(side, placement) of a part's split name ("holdout-matched" -> ("holdout", "matched"))."""
    for p in PLACEMENTS:
        for side in (FIT, HOLDOUT):
            if split == part_name(side, p):
                return side, p
    raise ValueError(f"{split!r} is not a part of the training split; known: {', '.join(PARTS)}")


def uses_holdout(selection: str) -> bool:
    """Whether a selection selects on a held-out part of the training split (not on the evaluation split)."""
    return SELECTION_PLACEMENT.get(selection) is not None


@dataclass(frozen=True)
class Region:
    """One side of a cut: points with coordinate `axis` beyond `cut` (holdout) or before it (fit)."""

    axis: int  # 0: x, 1: y
    cut: float  # world coordinate of the cut: where the holdout band starts
    part: str  # FIT or HOLDOUT (the side)
    guard: float = GUARD_M
    end: float = float("inf")  # where the holdout band ends ("end" placement: it runs to the map's end)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Boolean mask of the world-frame points (N, >=2) inside this region (guard bands excluded)."""
        return self.inside(np.asarray(xy)[:, self.axis])

    def inside(self, v: np.ndarray) -> np.ndarray:
        """`contains` for the points' coordinates along the region's axis alone."""
        half = self.guard / 2
        if self.end == float("inf"):  # one cut: the expressions every "end" run used, bit for bit
            return v >= self.cut + half if self.part == HOLDOUT else v < self.cut - half
        if self.part == HOLDOUT:
            return (v >= self.cut + half) & (v < self.end - half)
        return (v < self.cut - half) | (v >= self.end + half)

    def describe(self) -> dict[str, object]:
        d: dict[str, object] = {"axis": "xy"[self.axis], "cut_m": round(self.cut, 3), "part": self.part}
        if self.end != float("inf"):
            d["end_m"] = round(self.end, 3)
        return d | {"guard_m": self.guard}


def region(
    xy: np.ndarray,
    part: str,
    fraction: float = HOLDOUT_FRACTION,
    placement: str = "end",
    strata: np.ndarray | None = None,
) -> Region:
    """The `part` side (FIT or HOLDOUT) of a sequence's cut, from (a sample of) its world points' x, y
    (N, 2); "matched" also needs each point's class (`strata`, (N,) ints; module docstring)."""
    if part not in (FIT, HOLDOUT):
        raise ValueError(f"unknown part {part!r}; known: {FIT}, {HOLDOUT}")
    if placement not in PLACEMENTS:
        raise ValueError(f"unknown holdout placement {placement!r}; known: {', '.join(PLACEMENTS)}")
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if not len(xy):
        raise ValueError("a held-out region needs points")
    axis = int(np.argmax(xy.max(axis=0) - xy.min(axis=0)))
    v = xy[:, axis]
    if placement == "end":
        return Region(axis, float(np.quantile(v, 1.0 - fraction)), part)
    if strata is None or len(strata) != len(v):
        raise ValueError("the matched holdout placement needs one class per point (strata)")
    return _matched_band(v, np.asarray(strata, np.int64), axis, part, fraction)


def _matched_band(v: np.ndarray, strata: np.ndarray, axis: int, part: str, fraction: float) -> Region:
    """The band of `fraction` of the points along `v` whose class mix is closest to the fit side's."""
    codes, inverse = np.unique(strata, return_inverse=True)
    starts = np.linspace(0.0, 1.0 - fraction, MATCH_CANDIDATES)
    best: tuple[float, Region] | None = None
    for a in starts[::-1]:  # from the far end back, so an exact tie keeps the band nearest the end
        lo = float(np.quantile(v, a)) if a > 0 else -float("inf")
        hi = float(np.quantile(v, a + fraction)) if a + fraction < 1.0 - 1e-9 else float("inf")
        band = Region(axis, lo, HOLDOUT, end=hi)
        held, rest = band.inside(v), replace(band, part=FIT).inside(v)
        if not held.any() or not rest.any():
            continue
        p = np.bincount(inverse[held], minlength=len(codes)) / held.sum()
        q = np.bincount(inverse[rest], minlength=len(codes)) / rest.sum()
        tv = 0.5 * float(np.abs(p - q).sum())
        if best is None or tv < best[0] - 1e-12:
            best = (tv, band)
    if best is None:
        raise ValueError("no holdout band leaves points on both sides")
    return replace(best[1], part=part)


def _strata(cloud: PointCloud) -> np.ndarray:
    """Each point's class for the matched placement: label x material, or the label alone."""
    if cloud.labels is None:
        raise ValueError("the matched holdout placement needs labelled training points")
    labels = np.asarray(cloud.labels, np.int64)
    if cloud.materials is None:
        return labels
    return labels * 256 + np.asarray(cloud.materials, np.int64)


def map_region(pmap: PointMap, part: str, sample: int = 7, placement: str = "end") -> Region:
    """The region of a map's sequence, from every `sample`-th map point."""
    points = pmap.points()
    if placement == "end":
        return region(points.xyz[::sample, :2], part)
    return region(points.xyz[::sample, :2], part, placement=placement, strata=_strata(points)[::sample])


def scans_region(
    clouds: list[PointCloud], poses: list[np.ndarray], part: str, sample: int = 7, placement: str = "end"
) -> Region:
    """The region of a sequence from (every `sample`-th point of) its scans in the world frame."""
    xy = [
        np.asarray(c.xyz[::sample], np.float64) @ np.asarray(p)[:2, :3].T + np.asarray(p)[:2, 3]
        for c, p in zip(clouds, poses)
    ]
    xy_all = np.concatenate(xy) if xy else np.zeros((0, 2))
    if placement == "end":
        return region(xy_all, part)
    strata = np.concatenate([_strata(c)[::sample] for c in clouds]) if clouds else np.zeros(0, np.int64)
    return region(xy_all, part, placement=placement, strata=strata)


def world_xy(cloud: PointCloud) -> np.ndarray:
    """(N, 2) world x, y of a crop cloud (local frame + origin)."""
    return np.asarray(cloud.xyz[:, :2], np.float64) + np.asarray(cloud.origin[:2], np.float64)


class RegionMap:
    """A map seen through one region: what `crop.training_crops` needs (bounds, crop_box, len).

    Crops keep their box and frame; points outside the region are dropped, so a crop near the cut
    is partial, like an in-flight crop at the edge of what has been mapped.
    """

    def __init__(self, pmap: PointMap, region: Region):
        self.pmap, self.region = pmap, region
        self.sequence = pmap.sequence

    def __len__(self) -> int:
        return len(self.pmap)

    @property
    def bounds(self) -> tuple[float, float, float, float, float, float]:
        b = list(self.pmap.bounds)
        a, half = self.region.axis, self.region.guard / 2
        lo, hi = 2 * a, 2 * a + 1
        if self.region.part == HOLDOUT:
            b[lo] = max(b[lo], self.region.cut + half)
            b[hi] = min(b[hi], self.region.end - half)
        elif self.region.cut == -float("inf"):  # a band at the start: the fit side lies after it
            b[lo] = max(b[lo], self.region.end + half)
        elif self.region.end == float("inf"):
            b[hi] = min(b[hi], self.region.cut - half)
        # a band in the middle: the fit side spans the map, its crops lose the band's points
        if b[lo] > b[hi]:  # the map does not reach into the region: an empty extent at the cut
            b[lo] = b[hi] = self.region.cut if self.region.cut != -float("inf") else self.region.end
        x0, x1, y0, y1, z0, z1 = b
        return x0, x1, y0, y1, z0, z1

    def crop_box(self, centre_xy: np.ndarray, size=(100.0, 100.0)) -> PointCloud:
        cloud = self.pmap.crop_box(centre_xy, size)
        return cloud.subset(np.flatnonzero(self.region.contains(world_xy(cloud))))


def scan_in_region(cloud: PointCloud, pose: np.ndarray, reg: Region) -> PointCloud:
    """A raw scan (sensor frame) with the points whose world position lies outside `reg` removed."""
    pose = np.asarray(pose, np.float64)
    xy = np.asarray(cloud.xyz, np.float64) @ pose[:2, :3].T + pose[:2, 3]
    return cloud.subset(np.flatnonzero(reg.contains(xy)))
