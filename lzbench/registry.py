"""Registries of methods and datasets, in the style of timm's `_registry.py`.

Backends have their own table in `lzbench.backends` (this module knows nothing of them, so the
backends can be imported without the plugin machinery and the other way round).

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
from typing import Any, TypeVar

from lzbench.errors import UnknownNameError

_T = TypeVar("_T")

_METHODS: dict[str, Any] = {}
_DATASETS: dict[str, Any] = {}
_loaded = False


def _register(table: dict[str, Any], kind: str, name: str) -> Callable[[_T], _T]:
    def deco(obj: _T) -> _T:
        if name in table and table[name] is not obj:
            raise ValueError(f"{kind} {name!r} is registered twice")
        table[name] = obj
        obj.name = name  # type: ignore[attr-defined]
        return obj

    return deco


def register_method(name: str) -> Callable[[_T], _T]:
    return _register(_METHODS, "method", name)


def register_dataset(name: str) -> Callable[[_T], _T]:
    return _register(_DATASETS, "dataset", name)


def unregister_method(name: str) -> None:
    """Remove a method (tests that register toy ones); a name that is not registered is ignored."""
    _METHODS.pop(name, None)


def unregister_dataset(name: str) -> None:
    """Remove a dataset (tests that register toy ones); a name that is not registered is ignored."""
    _DATASETS.pop(name, None)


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


def get_method_class(name: str) -> Any:
    load_plugins()
    if name not in _METHODS:
        raise UnknownNameError("method", name, sorted(_METHODS))
    return _METHODS[name]


def create_method(name: str, **kwargs: Any) -> Any:
    return get_method_class(name)(**kwargs)


def get_dataset_class(name: str) -> Any:
    """The class (or factory) registered as `name`; an argument after a colon (`semantickitti:PATH`) is
    stripped, so `lzbench datasets` and `create_dataset` accept the same names."""
    load_plugins()
    base = name.partition(":")[0]
    if base not in _DATASETS:
        raise UnknownNameError("dataset", name, sorted(_DATASETS))
    return _DATASETS[base]


def create_dataset(name: str, **kwargs: Any) -> Any:
    """Dataset names may carry an argument after a colon, e.g. `semantickitti:/data/mun-frl`; `A+B`
    is a mixture to train on (lzbench.mixture), each part created with the same arguments."""
    from lzbench.mixture import MixedDataset, is_mixture, mixture_parts

    known = list_datasets()
    if is_mixture(name, known):
        return MixedDataset(name, [create_dataset(part, **kwargs) for part in mixture_parts(name, known)])
    cls = get_dataset_class(name)
    arg = name.partition(":")[2]
    if arg:
        kwargs.setdefault("root", arg)
    return cls(**kwargs)
