"""TensorRT, for users with an NVIDIA GPU or a Jetson: the paper's "optimised" column.

Two routes, the first importable one wins: onnxruntime's TensorrtExecutionProvider (fp16, engine
cache beside the exported model) or Torch-TensorRT (`torch_tensorrt.compile`, fp16). Where neither
exists this backend raises BackendUnavailableError before a run starts; it never falls back to
another runtime under TensorRT's name. `get_available_providers()` is a compile-time list, so the
runner's parity check on real frames is what shows the engine really works (ecosystem.md §4.1).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from typing import Any

import numpy as np

from lzbench.backends.base import Backend, BackendUnavailableError
from lzbench.backends.ort_backend import OrtBackend


def _ort_has_trt() -> bool:
    try:
        import onnxruntime as ort
    except ImportError:
        return False
    return "TensorrtExecutionProvider" in ort.get_available_providers()


def _torch_trt_importable() -> bool:
    return importlib.util.find_spec("torch_tensorrt") is not None


class TensorRTBackend(Backend):
    """TensorRT fp16 on an NVIDIA GPU, via onnxruntime's TensorRT provider or Torch-TensorRT."""

    name = "tensorrt"
    precision = "fp16"

    def __init__(self, threads: int | None = None, device: str = "cuda", fp16: bool = True):
        super().__init__(threads, "cuda" if device == "cpu" else device)
        self.fp16 = fp16
        self.precision = "fp16" if fp16 else "fp32"
        self.route = ""

    @classmethod
    def unavailable_reason(cls) -> str | None:
        if _ort_has_trt() or _torch_trt_importable():
            return None
        providers = "onnxruntime not installed"
        try:
            import onnxruntime as ort

            providers = "onnxruntime providers: " + ", ".join(ort.get_available_providers())
        except ImportError:
            pass
        return (
            f"neither onnxruntime's TensorrtExecutionProvider ({providers}) nor torch_tensorrt is "
            "installed; install onnxruntime-gpu with TensorRT or torch-tensorrt on a CUDA machine"
        )

    def load(
        self, network: Any, example: tuple[np.ndarray, ...], calibration: Sequence[tuple[np.ndarray, ...]] = ()
    ) -> None:
        reason = self.unavailable_reason()
        if reason:
            raise BackendUnavailableError(self.name, reason)
        if _ort_has_trt():
            self.route = "onnxruntime TensorrtExecutionProvider"
            self._ort = OrtBackend(
                self.threads,
                self.device,
                providers=[
                    ("TensorrtExecutionProvider", {"trt_fp16_enable": self.fp16}),
                    "CUDAExecutionProvider",
                    "CPUExecutionProvider",
                ],
            )
            self._ort.load(network, example)
            return
        import torch
        import torch_tensorrt

        self.route = "torch_tensorrt"
        self._torch = torch
        net = network.eval().to("cuda")
        precisions = {torch.half, torch.float} if self.fp16 else {torch.float}
        self._trt = torch_tensorrt.compile(
            net,
            inputs=[torch_tensorrt.Input(tuple(a.shape), dtype=torch.float32) for a in example],
            enabled_precisions=precisions,
        )

    def predict(self, inputs: tuple[np.ndarray, ...]) -> np.ndarray:
        if hasattr(self, "_ort"):
            return self._ort.predict(inputs)
        torch = self._torch
        with torch.inference_mode():
            out = self._trt(*[torch.from_numpy(np.ascontiguousarray(a)).to("cuda") for a in inputs])
            out = out[0] if isinstance(out, (tuple, list)) else out
            return out.float().cpu().numpy()

    def synchronize(self) -> None:
        if hasattr(self, "_torch"):
            self._torch.cuda.synchronize()

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["route"] = self.route
        if hasattr(self, "_ort"):
            d["providers"] = self._ort.describe().get("providers")
        return d
