"""Compiled kernels for the per-point hot paths (numba), with numpy as the reference and fallback.

A few loops cannot reach the memory-speed goals of issue 17 as sequences of numpy calls: each call
is one more pass over the points and one more temporary, so a crop, a projection or a per-cell
reduction costs 5-10 passes where one would do. Those loops are written once more as plain Python
loops and compiled by numba (`kernel`), next to the numpy code they replace. The numpy code stays:
it is the reference the compiled kernel is tested against (the same floating-point operations in
the same order, so the results are bit for bit the same; tests/test_jit.py and each module's tests),
and the fallback where numba is missing or switched off.

    LZBENCH_JIT=0        use the numpy code everywhere (read at every call, so a test can switch it)

Kernels compile on their first call (about a second each; `cache=True` keeps the machine code under
`__pycache__` for the next process), never at import, so `import lzbench` does not load numba.
They run on one thread, release the GIL, and use no fast-math: IEEE arithmetic in the written order,
which is what makes them bit-identical to numpy.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

ENV = "LZBENCH_JIT"


@functools.cache
def _numba_available() -> bool:
    return importlib.util.find_spec("numba") is not None


def jit_enabled() -> bool:
    """True when the compiled kernels run: numba is installed and LZBENCH_JIT is not 0."""
    return os.environ.get(ENV, "1").strip().lower() not in ("0", "false", "no", "off") and _numba_available()


class Kernel:
    """A function compiled by numba on its first call (module docstring); `py` is the plain
    Python function, for reading and for tests of tiny inputs."""

    def __init__(self, func: Callable[..., Any]):
        self.py = func
        self._compiled: Callable[..., Any] | None = None
        functools.update_wrapper(self, func)

    def __call__(self, *args: Any) -> Any:
        if self._compiled is None:
            import numba

            self._compiled = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(self.py)
        return self._compiled(*args)


def kernel(func: F) -> F:
    """Decorator: `func` becomes a `Kernel`, compiled by numba when first called. Callers check
    `jit_enabled()` first and take their numpy path when it is False."""
    return Kernel(func)  # type: ignore[return-value]


__all__ = ["ENV", "Kernel", "jit_enabled", "kernel"]
