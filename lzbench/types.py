"""The data model: PointCloud, Frame (a scan with its pose) and Crop (a map box in a local frame).

World coordinates of real surveys are UTM-sized (6e5, 5e6 m): float32 keeps only ~0.5 m there, so
world-frame clouds are float64. Sensor- and crop-frame clouds are float32, with `origin` recording
the float64 world position of their local frame's origin.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

from lzbench.errors import DataError

# Internal label ids (on disk they are 0 / 44 / 70, see lzbench.labels).
UNLABELED, LZ, NON_LZ = 0, 1, 2
CLASS_NAMES = ("unlabeled", "LZ", "non-LZ")

_PER_POINT = ("intensity", "time", "ring", "labels", "materials")


@dataclass
class PointCloud:
    """Points and their optional per-point fields; every field has the same length N.

    xyz: (N, 3) float32 (sensor/crop frame) or float64 (world frame).
    intensity: (N,) float32 in [0, 1].  time: (N,) float64 seconds from the scan start.
    ring: (N,) uint16 laser ring (VLP-16) or line (Livox).  labels: (N,) uint8 internal 0/1/2.
    materials: (N,) uint8 material id (synthetic data and classified LAS), see `materials_legend`.
    """

    xyz: np.ndarray
    intensity: np.ndarray | None = None
    time: np.ndarray | None = None
    ring: np.ndarray | None = None
    labels: np.ndarray | None = None
    materials: np.ndarray | None = None
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self.xyz = np.asarray(self.xyz)
        if self.xyz.ndim != 2 or self.xyz.shape[1] != 3:
            raise DataError(None, f"xyz must have shape (N, 3), got {self.xyz.shape}")
        if self.xyz.dtype not in (np.float32, np.float64):
            self.xyz = self.xyz.astype(np.float64)
        n = len(self.xyz)
        for name in _PER_POINT:
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise DataError(None, f"{name} has {len(value)} entries for {n} points")
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)

    def __len__(self) -> int:
        return len(self.xyz)

    def validate(self, source: str | None = None) -> PointCloud:
        """Raise DataError (naming `source`) if any coordinate or intensity is NaN or infinite.

        Intensity is a network input channel like the coordinates: one NaN there turns the training
        loss into NaN many steps later, far from the file that held it.
        """
        # NaN and inf always reach the sum, so a finite sum clears the cloud in one fast pass; an
        # infinite one (a bad value, or an overflow of huge ones) takes the exact per-row test
        with np.errstate(over="ignore", invalid="ignore"):
            xyz_sum = self.xyz.sum()
            intensity_sum = 0.0 if self.intensity is None else float(self.intensity.sum())
        if not np.isfinite(xyz_sum):
            bad = ~np.isfinite(self.xyz).all(axis=1)
            if bad.any():
                first = int(np.flatnonzero(bad)[0])
                raise DataError(source, f"{int(bad.sum())} points have NaN/inf coordinates (first at index {first})")
        if self.intensity is not None and not np.isfinite(intensity_sum):
            bad = ~np.isfinite(self.intensity)
            if bad.any():
                first = int(np.flatnonzero(bad)[0])
                raise DataError(source, f"{int(bad.sum())} points have NaN/inf intensity (first at index {first})")
        return self

    def subset(self, index: np.ndarray) -> PointCloud:
        """Points selected by a boolean mask or an index array, with all their fields."""
        kw = {name: (None if getattr(self, name) is None else getattr(self, name)[index]) for name in _PER_POINT}
        return PointCloud(xyz=self.xyz[index], origin=self.origin.copy(), **kw)

    def with_fields(self, **changes) -> PointCloud:
        return replace(self, **changes)

    @property
    def intensity_or_zero(self) -> np.ndarray:
        return np.zeros(len(self), np.float32) if self.intensity is None else self.intensity

    @staticmethod
    def concat(clouds: Sequence[PointCloud]) -> PointCloud:
        """Concatenate clouds that share one frame; a field is kept only if every cloud has it."""
        if not clouds:
            return PointCloud(np.zeros((0, 3)))
        kw = {}
        for name in _PER_POINT:
            parts = [getattr(c, name) for c in clouds]
            kw[name] = None if any(p is None for p in parts) else np.concatenate(parts)
        return PointCloud(xyz=np.concatenate([c.xyz for c in clouds]), origin=clouds[0].origin.copy(), **kw)

    def field_names(self) -> list[str]:
        return [f.name for f in fields(self) if f.name in _PER_POINT and getattr(self, f.name) is not None]


@dataclass
class Frame:
    """One scan as the sensor reports it (sensor frame) and the sensor-to-world pose at its start.

    pose: (4, 4) float64.  stamp: seconds.  end_pose: the pose at the scan's end (the next scan's
    start pose when read from poses.txt), which lzbench.pipeline.mapping interpolates towards at
    per-point times for motion compensation.
    """

    cloud: PointCloud
    pose: np.ndarray
    stamp: float = 0.0
    index: int = 0
    sequence: str = "00"
    end_pose: np.ndarray | None = None  # pose at the scan's end, when known (for interpolation)

    def __post_init__(self) -> None:
        self.pose = np.asarray(self.pose, dtype=np.float64)
        if self.pose.shape != (4, 4):
            raise DataError(None, f"pose must be 4x4, got {self.pose.shape}")


@dataclass
class Crop:
    """A box cut from the map, in a local frame: `cloud.xyz` float32 relative to `cloud.origin`.

    centre: (3,) float64 world position the box was centred on.  pose: the pose it was cut for
    (Algorithm 1) or None for random training crops.  crop_ms: time spent cutting it.
    """

    cloud: PointCloud
    centre: np.ndarray
    size: tuple[float, float] = (100.0, 100.0)
    pose: np.ndarray | None = None
    index: int = 0
    sequence: str = "00"
    crop_ms: float = 0.0
