"""Compiled kernels for the per-point hot paths (numba), with numpy as the reference and fallback.

A few loops cannot reach the memory-speed goals of issue 17 as sequences of numpy calls: each call
is one more pass over the points and one more temporary, so a crop, a projection or a per-cell
reduction costs 5-10 passes where one would do. Those loops are written once more as plain Python
loops and compiled by numba (`kernel`), next to the numpy code they replace. The numpy code stays:
it is the reference the compiled kernel is tested against (the same floating-point operations in
the same order, so the results are bit for bit the same; tests/test_jit.py and each module's tests),
and the fallback where numba is missing or switched off.

    LZBENCH_JIT=0        use the numpy code everywhere (read at every call, so a test can switch it)

Threads: `set_threads(n)` (called by `lzbench.timing.fix_threads`, so the pipeline uses the
thread count the runner gives the network) lets a kernel split its points into `n` contiguous parts
run at once (`run_parts`, a persistent thread pool; the kernels release the GIL). Each part writes
its own slice or its own partial result, merged in part order, so the output does not depend on the
thread count (tests/test_jit.py runs 1, 2 and 3 threads). The default is one thread;
LZBENCH_JIT_THREADS=N sets N and overrides `set_threads` (for A/B timings).

Kernels compile on their first call (about a second each; `cache=True` keeps the machine code under
`__pycache__` for the next process), never at import, so `import lzbench` does not load numba.
Each call of a kernel runs on the thread that makes it and releases the GIL; they use no fast-math:
IEEE arithmetic in the written order, which is what makes them bit-identical to numpy.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import numpy as np

F = TypeVar("F", bound=Callable[..., Any])

ENV = "LZBENCH_JIT"


@functools.cache
def _numba_available() -> bool:
    return importlib.util.find_spec("numba") is not None


def env_switch(name: str) -> bool:
    """An on/off environment switch that is on unless set to 0 / false / no / off."""
    return os.environ.get(name, "1").strip().lower() not in ("0", "false", "no", "off")


def jit_enabled() -> bool:
    """True when the compiled kernels run: numba is installed and LZBENCH_JIT is not 0."""
    return env_switch(ENV) and _numba_available()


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
            from numba.core import config as numba_config

            # LLVM's SLP vectoriser packs independent scalar operations into vector ones (off in numba
            # by default): element-wise IEEE, so the same bits; about a quarter off scherer's kernel
            numba_config.SLP_VECTORIZE = 1  # type: ignore[attr-defined]
            self._compiled = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(self.py)
        return self._compiled(*args)


def kernel(func: F) -> F:
    """Decorator: `func` becomes a `Kernel`, compiled by numba when first called. Callers check
    `jit_enabled()` first and take their numpy path when it is False."""
    return Kernel(func)  # type: ignore[return-value]


THREADS_ENV = "LZBENCH_JIT_THREADS"


def _forced_threads() -> int | None:
    value = os.environ.get(THREADS_ENV, "").strip()
    return int(value) if value.isdigit() else None


_THREADS = max(_forced_threads() or 1, 1)
_POOL: ThreadPoolExecutor | None = None
_POOL_PID = 0
# below this many points per part, a thread's start-up costs more than it saves
MIN_PART = 1 << 16


def set_threads(n: int | None) -> None:
    """Let the kernels use `n` threads (None or < 1: one); LZBENCH_JIT_THREADS, when set, wins."""
    global _THREADS, _POOL
    n = max(_forced_threads() or int(n or 1), 1)
    if n != _THREADS and _POOL is not None:
        _POOL.shutdown(wait=True)
        _POOL = None
    _THREADS = n


def threads() -> int:
    return _THREADS


def parts(n: int, min_part: int | None = None) -> list[tuple[int, int]]:
    """[start, end) ranges that split range(n) into at most `threads()` near-equal contiguous parts of
    at least `min_part` (default `MIN_PART`) items; one part when n is small."""
    k = max(min(_THREADS, n // max(MIN_PART if min_part is None else min_part, 1)), 1)
    edges = [n * i // k for i in range(k + 1)]
    return list(zip(edges[:-1], edges[1:]))


def run_parts(func: Callable[..., Any], calls: Sequence[tuple[Any, ...]]) -> list[Any]:
    """[func(*args) for args in calls], the calls run at once on the pool (the first on this thread)."""
    if len(calls) <= 1 or _THREADS == 1:
        return [func(*args) for args in calls]
    global _POOL, _POOL_PID
    if _POOL is None or _POOL_PID != os.getpid():  # a forked child has none of the parent's threads
        _POOL = ThreadPoolExecutor(max_workers=_THREADS - 1, thread_name_prefix="lzbench-jit")
        _POOL_PID = os.getpid()
    futures = [_POOL.submit(func, *args) for args in calls[1:]]
    first = func(*calls[0])
    return [first, *(f.result() for f in futures)]


@kernel
def _gather_kernel(table, index, out):  # pragma: no cover - compiled
    for i in range(index.shape[0]):
        out[i] = table[index[i]]


def take(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``table.take(index)`` of a 1-D table, for indices known to lie in range (no check): one gather
    split over the kernels' threads where they are on, numpy's take otherwise or for short input."""
    if not jit_enabled() or len(index) < MIN_PART:
        return table.take(index)
    out = np.empty(len(index), table.dtype)
    run_parts(_gather_kernel, [(table, index[a:b], out[a:b]) for a, b in parts(len(index))])
    return out


__all__ = [
    "ENV",
    "MIN_PART",
    "THREADS_ENV",
    "Kernel",
    "env_switch",
    "jit_enabled",
    "kernel",
    "parts",
    "run_parts",
    "set_threads",
    "take",
    "threads",
]
