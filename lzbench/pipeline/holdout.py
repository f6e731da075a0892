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

`selection="val"` (the paper's practice) fits on the whole training split and selects on the
evaluation split; results.json marks every record with its selection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lzbench.pipeline.mapping import PointMap
from lzbench.types import PointCloud

HOLDOUT_FRACTION = 0.25  # share of each training sequence's trajectory extent held out
GUARD_M = 10.0  # band between the two regions that neither side gets
SELECTIONS = ("holdout", "val")
FIT, HOLDOUT = "fit", "holdout"  # the two parts of the "train" split
PARTS = (FIT, HOLDOUT)


@dataclass(frozen=True)
class Region:
    """One side of a cut: points with coordinate `axis` beyond `cut` (holdout) or before it (fit)."""

    axis: int  # 0: x, 1: y
    cut: float  # world coordinate of the cut
    part: str  # FIT or HOLDOUT
    guard: float = GUARD_M

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Boolean mask of the world-frame points (N, >=2) inside this region (guard band excluded)."""
        v = np.asarray(xy)[:, self.axis]
        half = self.guard / 2
        return v >= self.cut + half if self.part == HOLDOUT else v < self.cut - half

    def describe(self) -> dict[str, object]:
        return {"axis": "xy"[self.axis], "cut_m": round(self.cut, 3), "part": self.part, "guard_m": self.guard}


def region(xy: np.ndarray, part: str, fraction: float = HOLDOUT_FRACTION) -> Region:
    """The fit or holdout region of a sequence from (a sample of) its world points' x, y (N, 2)."""
    if part not in PARTS:
        raise ValueError(f"unknown part {part!r}; known: {', '.join(PARTS)}")
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if not len(xy):
        raise ValueError("a held-out region needs points")
    axis = int(np.argmax(xy.max(axis=0) - xy.min(axis=0)))
    cut = float(np.quantile(xy[:, axis], 1.0 - fraction))
    return Region(axis, cut, part)


def map_region(pmap: PointMap, part: str, sample: int = 7) -> Region:
    """The region of a map's sequence, from every `sample`-th map point."""
    return region(pmap.points().xyz[::sample, :2], part)


def scans_region(clouds: list[PointCloud], poses: list[np.ndarray], part: str, sample: int = 7) -> Region:
    """The region of a sequence from (every `sample`-th point of) its scans in the world frame."""
    xy = [
        np.asarray(c.xyz[::sample], np.float64) @ np.asarray(p)[:2, :3].T + np.asarray(p)[:2, 3]
        for c, p in zip(clouds, poses)
    ]
    return region(np.concatenate(xy) if xy else np.zeros((0, 2)), part)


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
        else:
            b[hi] = min(b[hi], self.region.cut - half)
        if b[lo] > b[hi]:  # the map does not reach into the region: an empty extent at the cut
            b[lo] = b[hi] = self.region.cut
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
