"""The clouds a method is fitted and scored on: map crops or raw scans, from the pipeline.

At a streamed scale (`--scale paper`) the map crops come from the on-disk crop cache and
`PipelineSource.items` returns a lazy `CropItems`: each item is built when indexed, its cloud
memory-mapped, so neither fitting nor evaluation holds every crop in memory.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from lzbench.dataset import Dataset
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


class DataSource(Protocol):
    def items(self, dataset: Dataset, input_kind: str, split: str, scale: Scale, seed: int) -> Sequence[EvalItem]: ...


class PipelineSource:
    """The real thing: map crops or raw scans from lzbench.pipeline.splits (docs/contracts.md)."""

    def __init__(self, progress: bool = False):
        self.progress = progress  # bars for the map and crop stages of a streamed split

    def items(self, dataset: Dataset, input_kind: str, split: str, scale: Scale, seed: int) -> Sequence[EvalItem]:
        from lzbench.pipeline import splits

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
