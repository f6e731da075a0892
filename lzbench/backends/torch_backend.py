"""PyTorch backends: eager fp32 (the paper's "unoptimised" column) and bf16 + channels-last on CPU.

`cpu-bf16` is the CPU counterpart of TensorRT's reduced precision: on an AVX-512-BF16 / AMX CPU
oneDNN runs bf16 convolutions several times faster than fp32. It works on a private copy of the
network, so the fp32 module the runner hands to the next backend stays untouched.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from lzbench.backends.base import Backend


def _first(out: Any) -> Any:
    # Networks without auxiliary heads return one tensor; tolerate (main, aux...) all the same.
    return out[0] if isinstance(out, (tuple, list)) else out


class TorchBackend(Backend):
    name = "torch"
    precision = "fp32"

    def load(self, network: Any, example_inputs: tuple[np.ndarray, ...]) -> None:
        import torch

        self._torch = torch
        if self.threads:
            torch.set_num_threads(int(self.threads))
        self.network = network.eval().to(self.device)

    def _tensors(self, inputs: tuple[np.ndarray, ...]) -> list[Any]:
        torch = self._torch
        return [torch.from_numpy(np.ascontiguousarray(a)).to(self.device) for a in inputs]

    def predict(self, inputs: tuple[np.ndarray, ...]) -> np.ndarray:
        with self._torch.inference_mode():
            out = _first(self.network(*self._tensors(inputs)))
            return out.float().cpu().numpy()

    def synchronize(self) -> None:
        if self.device.startswith("cuda"):
            self._torch.cuda.synchronize()

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["torch_threads"] = int(self._torch.get_num_threads()) if hasattr(self, "_torch") else None
        d["mode"] = "eager, inference_mode"
        return d


class TorchBf16Backend(TorchBackend):
    """bf16 autocast + channels_last + inference_mode (CPU; on CUDA the same code runs in bf16)."""

    name = "cpu-bf16"
    precision = "bf16"

    def load(self, network: Any, example_inputs: tuple[np.ndarray, ...]) -> None:
        import torch

        self._torch = torch
        if self.threads:
            torch.set_num_threads(int(self.threads))
        net = copy.deepcopy(network).eval().to(self.device)
        self.network = net.to(memory_format=torch.channels_last)
        self._device_type = "cuda" if self.device.startswith("cuda") else "cpu"

    def _tensors(self, inputs: tuple[np.ndarray, ...]) -> list[Any]:
        torch = self._torch
        out = []
        for a in inputs:
            t = torch.from_numpy(np.ascontiguousarray(a)).to(self.device)
            out.append(t.contiguous(memory_format=torch.channels_last) if t.dim() == 4 else t)
        return out

    def predict(self, inputs: tuple[np.ndarray, ...]) -> np.ndarray:
        torch = self._torch
        with torch.inference_mode(), torch.autocast(self._device_type, dtype=torch.bfloat16):
            out = _first(self.network(*self._tensors(inputs)))
        return out.float().cpu().numpy()

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["mode"] = "autocast bf16, channels_last, inference_mode"
        return d
