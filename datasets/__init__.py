"""Datasets: synthetic presets and real-data adapters; importing registers them (lzbench.datasets.*)."""

import importlib

for _mod in ("synthetic", "real"):
    try:
        importlib.import_module(f"{__name__}.{_mod}")
    except ModuleNotFoundError as _exc:
        if _exc.name != f"{__name__}.{_mod}":
            raise
