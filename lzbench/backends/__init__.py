"""Inference backends behind one small interface (mlcommons style): load, predict, describe.

This package owns the backend table: name -> "module:Class", in run order (the order the runner
evaluates a method's backends in, and the order of `lzbench run --help`). A backend's module is
imported only when that backend is chosen, so onnxruntime or TensorRT are never needed by someone who
does not use them; importing this package imports neither torch nor onnxruntime.

    list_backends()                      names, in run order
    get_backend_class("ort-int8")        the class (imports its module), e.g. for unavailable_reason()
    create_backend("onnxruntime", threads=2)
    register_backend("my-npu", "mypkg.npu:NpuBackend")   third-party backends run after the built-ins
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from lzbench.errors import UnknownNameError

if TYPE_CHECKING:
    from lzbench.backends.base import Backend

REFERENCE_BACKEND = "torch"  # eager fp32: what every other backend is checked against

# Insertion order is the run order: the reference first, so the others can be checked against it.
_BUILTIN: dict[str, str] = {
    "torch": "lzbench.backends.torch_backend:TorchBackend",
    "cpu-bf16": "lzbench.backends.torch_backend:TorchBf16Backend",
    "onnxruntime": "lzbench.backends.ort_backend:OrtBackend",
    "ort-int8": "lzbench.backends.ort_backend:OrtInt8Backend",
    "tensorrt": "lzbench.backends.trt_backend:TensorRTBackend",
}

BackendTarget = str | Callable[[], type]
_TABLE: dict[str, BackendTarget] = dict(_BUILTIN)


def register_backend(name: str, target: BackendTarget) -> None:
    """Add a backend: `target` is "module:Class", a class, or a zero-argument callable returning the class.

    A new name runs after every backend registered before it. Registering a name again with the same
    target is a no-op (a plugin module imported twice); with another target it is a ValueError, so
    two plugins cannot silently shadow each other or a built-in.
    """
    if isinstance(target, str) and target.count(":") != 1:
        raise ValueError(f"backend target {target!r} is not of the form 'module:Class'")
    current = _TABLE.get(name)
    if current is not None and current != target:
        raise ValueError(f"backend {name!r} is registered twice ({current!r} and {target!r})")
    _TABLE[name] = target


def unregister_backend(name: str) -> None:
    """Remove a backend (tests that register a toy one); a name that is not registered is ignored."""
    _TABLE.pop(name, None)


def list_backends() -> list[str]:
    """Registered backend names, in run order."""
    return list(_TABLE)


def backend_rank(name: str) -> tuple[int, str]:
    """Sort key: position in run order; names not in the table after all of them, by name."""
    names = list(_TABLE)
    return (names.index(name) if name in _TABLE else len(names), name)


def backends_help() -> str:
    """The registered names for a one-line `--help`, e.g. "torch, cpu-bf16, onnxruntime"."""
    return ", ".join(_TABLE)


def _resolve(name: str, target: BackendTarget) -> type[Backend]:
    if isinstance(target, str):
        module, _, attr = target.partition(":")
        cls: Any = getattr(importlib.import_module(module), attr)
    elif isinstance(target, type):  # the class itself; calling it would make an instance
        cls = target
    else:
        cls = target()
    if not isinstance(cls, type):
        raise TypeError(f"backend {name!r} resolves to {cls!r}, not a class")
    return cls


def get_backend_class(name: str) -> type[Backend]:
    """The class registered as `name` (its module is imported now); UnknownNameError if there is none."""
    if name not in _TABLE:
        raise UnknownNameError("backend", name, list_backends())
    return _resolve(name, _TABLE[name])


def create_backend(name: str, **kwargs: Any) -> Backend:
    """An instance of backend `name`, e.g. create_backend("cpu-bf16", threads=2, mode="eager")."""
    return get_backend_class(name)(**kwargs)


__all__ = [
    "REFERENCE_BACKEND",
    "backend_rank",
    "backends_help",
    "create_backend",
    "get_backend_class",
    "list_backends",
    "register_backend",
    "unregister_backend",
]
