"""The clouds a method is fitted and scored on: map crops or raw scans, from the pipeline."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from lzbench.dataset import Dataset
from lzbench.scales import Scale
from lzbench.types import PointCloud


@dataclass
class EvalItem:
    """One cloud a method sees, with what the runner needs around it."""

    cloud: PointCloud
    index: int
    crop_ms: float = 0.0
    pose: np.ndarray | None = None  # local/sensor -> world, for the eval folder's poses.txt
    gravity: np.ndarray | None = None  # (3, 3) rotation into a gravity-aligned frame (raw scans)


class DataSource(Protocol):
    def items(self, dataset: Dataset, input_kind: str, split: str, scale: Scale, seed: int) -> list[EvalItem]: ...


class PipelineSource:
    """The real thing: map crops or raw scans from lzbench.pipeline.splits (docs/contracts.md)."""

    def items(self, dataset: Dataset, input_kind: str, split: str, scale: Scale, seed: int) -> list[EvalItem]:
        from lzbench.pipeline import splits

        if input_kind == "map-crop":
            out = []
            for i, crop in enumerate(splits.map_crops(dataset, split, scale, seed)):
                pose = np.eye(4)
                pose[:3, 3] = crop.cloud.origin
                out.append(EvalItem(crop.cloud, i, float(crop.crop_ms), pose))
            return out
        return [
            EvalItem(f.cloud, i, 0.0, f.pose, f.pose[:3, :3])
            for i, f in enumerate(splits.raw_scans(dataset, split, scale))
        ]
