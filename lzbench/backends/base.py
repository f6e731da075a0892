"""The Backend interface. A backend runs a method's network (the `forward` stage) and nothing else."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np


class Backend(ABC):
    name: str = ""

    def __init__(self, threads: int | None = None, device: str = "cpu"):
        self.threads = threads
        self.device = device

    @abstractmethod
    def load(self, network: Any, example_inputs: tuple[np.ndarray, ...]) -> None:
        """Take a torch.nn.Module (eval mode, no auxiliary heads) and example inputs of the fixed shape."""

    @abstractmethod
    def predict(self, inputs: tuple[np.ndarray, ...]) -> np.ndarray:
        """Network outputs (logits) as a numpy array, for the method's `finish` stage."""

    def describe(self) -> dict[str, Any]:
        """Provider, precision, threads: recorded in results.json."""
        return {"backend": self.name, "threads": self.threads, "device": self.device}

    def synchronize(self) -> None:
        """Wait for queued device work (CUDA); timing calls this around every measured step."""
