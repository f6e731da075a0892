"""Inference backends behind one small interface (mlcommons style): load, predict, describe.

Each backend's module is imported only when that backend is chosen, so onnxruntime or TensorRT
are never needed by someone who does not use them.
"""

from __future__ import annotations

import importlib

from lzbench.registry import register_backend

_BUILTIN = {
    "torch": "lzbench.backends.torch_backend:TorchBackend",
    "onnxruntime": "lzbench.backends.ort_backend:OrtBackend",
    "cpu-bf16": "lzbench.backends.torch_backend:TorchBf16Backend",
    "ort-int8": "lzbench.backends.ort_backend:OrtInt8Backend",
    "tensorrt": "lzbench.backends.trt_backend:TensorRTBackend",
}


def _loader(target: str):
    def load():
        module, _, cls = target.partition(":")
        return getattr(importlib.import_module(module), cls)

    return load


for _name, _target in _BUILTIN.items():
    register_backend(_name, _loader(_target))
