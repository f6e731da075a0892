"""The clouds a method is fitted and scored on: map crops or raw scans, from the pipeline.

At a streamed scale (`--scale paper`) the map crops come from the on-disk crop cache and
`PipelineSource.items` returns a lazy `CropItems`: each item is built when indexed, its cloud
memory-mapped, so neither fitting nor evaluation holds every crop in memory.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from lzbench.dataset import Dataset
from lzbench.errors import DataError
from lzbench.lazyseq import LazySequence
from lzbench.scales import Scale
from lzbench.types import Crop, PointCloud


@dataclass
class EvalItem:
    """One cloud a method sees, with what the runner needs around it."""

    cloud: PointCloud
    index: int
    crop_ms: float = 0.0
    pose: np.ndarray | None = None  # local/sensor -> world, for the eval folder's poses.txt
    gravity: np.ndarray | None = None  # (3, 3) rotation into a gravity-aligned frame (raw scans)


def crop_item(crop: Crop, i: int) -> EvalItem:
    pose = np.eye(4)
    pose[:3, 3] = crop.cloud.origin
    return EvalItem(crop.cloud, i, float(crop.crop_ms), pose)


class CropItems(LazySequence[EvalItem]):
    """EvalItems over a sequence of crops, made when indexed (nothing is kept between calls)."""

    def __init__(self, crops: Sequence[Crop]):
        self.crops = crops

    def __len__(self) -> int:
        return len(self.crops)

    def item(self, i: int) -> EvalItem:
        return crop_item(self.crops[i], i)


class ConcatItems(LazySequence[EvalItem]):
    """The items of several sequences one after the other, numbered 0..n-1 (a mixture's parts); a
    lazy part stays lazy."""

    def __init__(self, parts: Sequence[Sequence[EvalItem]]):
        self.parts = list(parts)
        self.starts = np.cumsum([0, *(len(p) for p in self.parts)])

    def __len__(self) -> int:
        return int(self.starts[-1])

    def item(self, i: int) -> EvalItem:
        part = int(np.searchsorted(self.starts, i, side="right")) - 1
        it = self.parts[part][i - int(self.starts[part])]
        return EvalItem(it.cloud, i, it.crop_ms, it.pose, it.gravity)


class DataSource(Protocol):
    def items(self, dataset: Dataset, input_kind: str, split: str, scale: Scale, seed: int) -> Sequence[EvalItem]: ...


class PipelineSource:
    """The real thing: map crops or raw scans from lzbench.pipeline.splits (docs/contracts.md)."""

    def __init__(self, progress: bool = False):
        self.progress = progress  # bars for the map and crop stages of a streamed split

    def items(self, dataset: Dataset, input_kind: str, split: str, scale: Scale, seed: int) -> Sequence[EvalItem]:
        from lzbench.mixture import MixedDataset, mixed_sensor_refusal
        from lzbench.pipeline import splits

        if isinstance(dataset, MixedDataset):  # its parts' items, in the order the name gives
            refusal = mixed_sensor_refusal(dataset) if input_kind != "map-crop" else None
            if refusal:  # the runners skip such a fit first (training_refusal); a direct caller gets this
                raise DataError(dataset.root, refusal)
            parts = [self.items(p, input_kind, split, scale, seed) for p in dataset.parts]
            joined = ConcatItems(parts)
            return list(joined) if all(isinstance(p, list) for p in parts) else joined
        if input_kind == "map-crop":
            crops = splits.map_crops(dataset, split, scale, seed, progress=self.progress)
            if isinstance(crops, list):  # in memory already: the items as a list, as before
                return [crop_item(c, i) for i, c in enumerate(crops)]
            return CropItems(crops)
        return [
            EvalItem(f.cloud, i, 0.0, f.pose, f.pose[:3, :3])
            for i, f in enumerate(splits.raw_scans(dataset, split, scale))
        ]


class ItemClouds(LazySequence[PointCloud]):
    """The clouds of lazy items, each made when indexed: `[i.cloud for i in items]` without the list."""

    def __init__(self, items: Sequence[EvalItem]):
        self.items = items

    def __len__(self) -> int:
        return len(self.items)

    def item(self, i: int) -> PointCloud:
        return self.items[i].cloud


def clouds_of(items: Sequence[EvalItem]) -> Sequence[PointCloud]:
    """The items' clouds for `FitRunner.run`: a list for in-memory items (as before), a lazy view of
    streamed ones, so no caller keeps every crop of a paper-scale split mapped at once."""
    if isinstance(items, list):
        return [i.cloud for i in items]
    return ItemClouds(items)


def training_refusal(method: Any, dataset: Dataset, name: str) -> str | None:
    """Why `method` cannot be fitted on `dataset` (a skipped group, not a failed run), or None.

    A raw-scan method needs raw scans in every training part (an imported map has none), and, for a
    mixture (lzbench.mixture), scans of one sensor: it projects them all with one spherical image.
    """
    from lzbench.dataset import has_flight
    from lzbench.mixture import MixedDataset, mixed_sensor_refusal

    if method.input != "raw-scan":
        return None
    parts = dataset.parts if isinstance(dataset, MixedDataset) else [dataset]
    for part in parts:
        if not has_flight(part.card()):
            return (
                f"{method.name} reads raw sensor scans, and its training data {name} holds an imported map "
                "(tiles, no scans): it is not fitted"
            )
    return mixed_sensor_refusal(dataset) if isinstance(dataset, MixedDataset) else None


def raw_scan_refusal(method: Any, dataset: Dataset, name: str) -> str | None:
    """Why a raw-scan method cannot be scored on `dataset` (an imported map has no raw scans), or None."""
    from lzbench.dataset import has_flight

    if method.input == "raw-scan" and not has_flight(dataset.card()):
        return (
            f"{method.name} reads raw sensor scans, and {name} is an imported map (tiles, no scans): "
            "its spherical projection of a map tile is meaningless, so the cell is not run"
        )
    return None


def scored_share(dataset: Dataset, input_kind: str, items: Sequence[EvalItem], scale: Scale) -> float | None:
    """Share of the evaluation split's labelled points that the evaluation scores.

    Map crops: the labelled points of each validation map that lie in at least one evaluation crop's
    box (1.0 for the whole-tile evaluation of an imported map). Raw scans: the evaluated scans'
    labelled points over the labelled points of every validation scan, estimated from the evaluated
    scans' mean (reading every scan again would cost as much as evaluating it). None at streamed
    scales (`--scale paper`), where the maps are not kept in memory.
    """
    from lzbench.pipeline import splits

    if scale.name in splits.STREAMED_SCALES:
        return None
    labelled = [int(np.count_nonzero(i.cloud.labels)) for i in items if i.cloud.labels is not None]
    if input_kind != "map-crop":
        frames = sum(len(s) for s in dataset.sequences("val"))
        if not labelled or not frames:
            return None
        return float(min(1.0, len(labelled) / frames))
    crops = splits.map_crops(dataset, "val", scale)
    covered, total = 0, 0
    for seq in dataset.sequences("val"):
        pts = splits.split_map(dataset, "val", seq.name).points()
        mine = [c for c in crops if c.sequence == seq.name]
        keep = np.flatnonzero(pts.labels != 0) if pts.labels is not None else np.arange(len(pts))
        xy = pts.xyz[keep, :2]
        total += len(keep)
        if not mine or not len(xy):
            continue
        inside = np.zeros(len(xy), bool)
        for c in mine:  # a box test per crop: quick scale has a dozen crops
            half = np.asarray(c.size, np.float64) / 2
            lo, hi = c.centre[:2] - half, c.centre[:2] + half
            inside |= (xy[:, 0] >= lo[0]) & (xy[:, 0] < hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] < hi[1])
        covered += int(inside.sum())
    return float(covered / total) if total else None
