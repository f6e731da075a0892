"""The Backend interface. A backend runs a method's network (the `forward` stage) and nothing else."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from lzbench.errors import LzbenchError


class BackendUnavailableError(LzbenchError):
    """The backend's runtime is not installed or finds no device here (e.g. TensorRT on a CPU box)."""

    def __init__(self, backend: str, reason: str):
        self.backend, self.reason = backend, reason
        super().__init__(f"backend {backend!r} is unavailable here: {reason}")


class Backend(ABC):
    """Runs a method's network: `load` it once at a fixed input shape, then `predict` frame by frame."""

    name: str = ""
    precision: str = "fp32"
    # How many training frames `load` wants as `calibration` (static int8 quantisers); 0: none, and the
    # runner spends no time preparing frames this backend would ignore.
    calibration_frames: ClassVar[int] = 0

    def __init__(self, threads: int | None = None, device: str = "cpu"):
        self.threads = threads
        self.device = device

    @classmethod
    def unavailable_reason(cls) -> str | None:
        """None when this backend can run here, else why not (checked before a run starts)."""
        return None

    @abstractmethod
    def load(
        self, network: Any, example: tuple[np.ndarray, ...], calibration: Sequence[tuple[np.ndarray, ...]] = ()
    ) -> None:
        """Take a torch.nn.Module (eval mode, no auxiliary heads) and example inputs of the fixed shape.

        `calibration`: network inputs of up to `calibration_frames` training frames, for backends that
        calibrate; the others ignore it.
        """

    @abstractmethod
    def predict(self, inputs: tuple[np.ndarray, ...]) -> np.ndarray:
        """Network outputs (logits) as a numpy array, for the method's `finish` stage."""

    def describe(self) -> dict[str, Any]:
        """Provider, precision, threads: recorded in results.json."""
        return {
            "backend": self.name,
            "precision": self.precision,
            "threads": self.threads,
            "device": self.device,
        }

    def synchronize(self) -> None:
        """Wait for queued device work (CUDA); timing calls this around every measured step."""
        return None  # CPU backends run synchronously
