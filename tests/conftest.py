"""Shared test settings: small thread counts (CI has 2 cores) and an isolated cache folder."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    # Generated data and checkpoints of tests never mix with a user's cache; a run inside CI
    # may point LZBENCH_CACHE somewhere shared to reuse generated data across test files.
    if "LZBENCH_TEST_CACHE" in os.environ:
        os.environ["LZBENCH_CACHE"] = os.environ["LZBENCH_TEST_CACHE"]
    else:
        os.environ["LZBENCH_CACHE"] = str(tmp_path_factory.mktemp("lzbench-cache"))
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    yield
