"""The Method interface: what every landing-zone detector implements.

Prediction runs in three stages so that timing and backends see the same seams:

    inputs  = method.prepare(cloud)          # projection / sampling          (numpy, CPU)
    outputs = method.forward(inputs)         # the network: a backend replaces only this stage
    labels  = method.finish(outputs, inputs, cloud)   # back-projection, KNN  -> (N,) uint8 {1, 2}

`map-crop` methods receive map crops (local frame, float32, z up); `raw-scan` methods receive raw
scans in the sensor frame. Both receive `PointCloud`s with internal labels 0/1/2 for training.

Learned methods also provide `network()` (a torch.nn.Module without auxiliary heads, for export)
and `network_inputs(inputs)` (the tuple of arrays that module takes). A backend is handed those two.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lzbench.errors import DataError
from lzbench.types import NON_LZ, PointCloud

INPUT_KINDS = ("map-crop", "raw-scan")


class Method(ABC):
    name: ClassVar[str] = ""  # set by @register_method
    input: ClassVar[str] = "map-crop"
    reference_params: ClassVar[int] = 0  # parameter count at the paper's configuration
    learned: ClassVar[bool] = False
    # fit() trains through lzbench.nn.Trainer, so it runs data-parallel under torchrun (`lzbench train`)
    distributed: ClassVar[bool] = False
    description: ClassVar[str] = ""

    def __init__(self, scale: str = "quick", seed: int = 0, device: str = "cpu", **config: Any):
        self.scale = scale
        self.seed = int(seed)
        self.device = device
        self.options: dict[str, Any] = dict(config)

    # ---- description -------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        """Every setting that changes the result (JSON-able); part of the checkpoint cache key."""
        return {"method": self.name, "scale": self.scale, "seed": self.seed, **self.options}

    @classmethod
    def options_for_dataset(cls, card: dict[str, Any]) -> dict[str, Any]:
        """Options the runner passes when it builds this method for a dataset (from its card).

        Raw-scan methods use it to pick the projection of the dataset's sensor (a Livox Avia
        rosette needs another spherical image than a VLP-16); most methods need nothing.
        """
        return {}

    def num_params(self) -> int:
        """Parameters of this instance (which may be at a reduced width)."""
        net = self.network()
        return 0 if net is None else sum(p.numel() for p in net.parameters())

    # ---- training ----------------------------------------------------------------------------
    @abstractmethod
    def fit(self, train: Sequence[PointCloud], val: Sequence[PointCloud], *, progress: bool = True,
            workdir: Path | None = None) -> dict[str, Any]:
        """Train or tune on labelled clouds; return a flat report (epochs, seconds, val mIoU, ...)."""

    # ---- prediction --------------------------------------------------------------------------
    @abstractmethod
    def prepare(self, cloud: PointCloud) -> dict[str, Any]: ...

    @abstractmethod
    def forward(self, inputs: dict[str, Any]) -> Any: ...

    @abstractmethod
    def finish(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray: ...

    def predict(self, cloud: PointCloud) -> np.ndarray:
        """Labels (N,) uint8 in {1 LZ, 2 non-LZ} for every point of `cloud`."""
        check_cloud(cloud)
        inputs = self.prepare(cloud)
        return self.finish(self.forward(inputs), inputs, cloud)

    # ---- deployment --------------------------------------------------------------------------
    def network(self):
        """The inference network (torch.nn.Module, auxiliary heads off), or None for heuristics."""
        return None

    def network_inputs(self, inputs: dict[str, Any]) -> tuple[np.ndarray, ...]:
        raise NotImplementedError(f"{self.name} has no network to hand to a backend")

    # ---- checkpoints -------------------------------------------------------------------------
    @abstractmethod
    def state_dict(self) -> dict[str, Any]: ...

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def check_cloud(cloud: PointCloud, source: str | None = None) -> None:
    if len(cloud) == 0:
        raise DataError(source, "empty point cloud: nothing to label")
    cloud.validate(source)


def check_training_clouds(clouds: Sequence[PointCloud], what: str) -> list[PointCloud]:
    """The clouds as a list, after checking each is non-empty, finite and labelled 0/1/2.

    `what` names them in errors ("training crop", "val scan").
    """
    clouds = list(clouds)
    if not clouds:
        raise DataError(None, f"no {what}s")
    for i, c in enumerate(clouds):
        if c.labels is None:
            raise DataError(None, f"{what} {i} has no labels")
        if len(c) == 0:
            raise DataError(None, f"{what} {i} is empty")
        c.validate(f"{what} {i}")
        if c.labels.max(initial=0) > NON_LZ:
            raise DataError(None, f"{what} {i} has labels outside 0/1/2")
    return clouds


def evenly_spaced(items: list, n: int | None) -> list:
    """At most `n` items, evenly spaced over the list (n None: all)."""
    if n is None or len(items) <= n:
        return items
    pick = np.linspace(0, len(items) - 1, int(n)).round().astype(int)
    return [items[i] for i in pick]
