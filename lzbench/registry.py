"""Registries of methods and datasets, in the style of timm's `_registry.py`.

`@register_method("name")` on a Method subclass, `@register_dataset("name")` on a Dataset class (or
a factory). Listing takes fnmatch patterns. The core never imports `lzbench.methods` or
`lzbench.datasets` by module path: it loads them as plugins (their packages and the entry-point
groups `lzbench.methods` / `lzbench.datasets`), so third-party packages can register too.
"""

from __future__ import annotations

import fnmatch
import importlib
from collections.abc import Callable
from importlib import metadata
from typing import Any

from lzbench.errors import UnknownNameError

_METHODS: dict[str, Any] = {}
_DATASETS: dict[str, Any] = {}
_BACKENDS: dict[str, Callable[[], Any]] = {}
_loaded = False


def _register(table: dict[str, Any], kind: str, name: str):
    def deco(obj):
        if name in table and table[name] is not obj:
            raise ValueError(f"{kind} {name!r} is registered twice")
        table[name] = obj
        obj.name = name
        return obj

    return deco


def register_method(name: str):
    return _register(_METHODS, "method", name)


def register_dataset(name: str):
    return _register(_DATASETS, "dataset", name)


def register_backend(name: str, loader: Callable[[], Any]) -> None:
    """`loader` imports the backend's module only when the backend is chosen."""
    _BACKENDS[name] = loader


def load_plugins() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for pkg in ("lzbench.methods", "lzbench.datasets"):
        importlib.import_module(pkg)
    for group in ("lzbench.methods", "lzbench.datasets"):
        for ep in metadata.entry_points(group=group):
            ep.load()


def _list(table: dict[str, Any], pattern: str | list[str] = "*") -> list[str]:
    load_plugins()
    patterns = [pattern] if isinstance(pattern, str) else pattern
    return sorted(n for n in table if any(fnmatch.fnmatchcase(n, p) for p in patterns))


def list_methods(pattern: str | list[str] = "*") -> list[str]:
    return _list(_METHODS, pattern)


def list_datasets(pattern: str | list[str] = "*") -> list[str]:
    return _list(_DATASETS, pattern)


def list_backends() -> list[str]:
    import lzbench.backends  # noqa: F401  (registers the built-in backends, without heavy imports)

    return sorted(_BACKENDS)


def get_method_class(name: str):
    load_plugins()
    if name not in _METHODS:
        raise UnknownNameError("method", name, sorted(_METHODS))
    return _METHODS[name]


def create_method(name: str, **kwargs):
    return get_method_class(name)(**kwargs)


def create_dataset(name: str, **kwargs):
    """Dataset names may carry an argument after a colon, e.g. `semantickitti:/data/mun-frl`."""
    load_plugins()
    base, _, arg = name.partition(":")
    if base not in _DATASETS:
        raise UnknownNameError("dataset", name, sorted(_DATASETS))
    if arg:
        kwargs.setdefault("root", arg)
    return _DATASETS[base](**kwargs)


def create_backend(name: str, **kwargs):
    names = list_backends()
    if name not in _BACKENDS:
        raise UnknownNameError("backend", name, names)
    return _BACKENDS[name]()(**kwargs)
