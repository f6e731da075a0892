"""The landing-zone methods; importing this package registers each of them (lzbench.methods.*)."""

import importlib

# One module per method; a network shared by two registrations (CENet) lives in one module.
for _mod in ("scherer", "cenet", "fidnet", "convpoint"):
    try:
        importlib.import_module(f"{__name__}.{_mod}")
    except ModuleNotFoundError as _exc:  # a method module not written yet
        if _exc.name != f"{__name__}.{_mod}":
            raise
