"""The benchmarks measure under a timed run's conditions (docs/running.md): freed memory kept for
reuse, as `lzbench run` keeps it (lzbench.timing.keep_freed_memory), so that a benchmark round does
not time the first-touch page faults of arrays the previous round freed."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def run_conditions() -> None:
    from lzbench.timing import keep_freed_memory

    keep_freed_memory()
