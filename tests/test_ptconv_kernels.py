"""ConvPoint's compiled kernels (lzbench.nn.ptconv_kernels) against their references: the grid
neighbour search against a stable sort of every distance (ties to the lower index), the heap
least-used sampler against the one-pick-per-step loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lzbench import jit
from lzbench.nn.ptconv import knn, least_used_sample_loop
from lzbench.nn.ptconv_kernels import brute_knn, grid_knn, least_used_picks

pytestmark = pytest.mark.skipif(not jit._numba_available(), reason="numba is not installed")


def clouds(seed: int, b: int = 3, n: int = 500, scale=(16.0, 16.0, 2.0), dup: bool = True) -> np.ndarray:
    pts = np.random.default_rng(seed).random((b, n, 3)) * np.asarray(scale)
    if dup:  # exact duplicates, as sampling a block with replacement gives: ties everywhere
        pts[:, n // 2 :] = pts[:, : n - n // 2]
    return pts.astype(np.float32)


@pytest.mark.parametrize(
    ("name", "query", "ref", "k"),
    [
        ("self, duplicates", clouds(0), clouds(0), 16),
        ("decoder: more queries than points", clouds(1, n=700), clouds(2, n=90), 8),
        ("thin strip", clouds(3, scale=(0.5, 100.0, 1.0)), clouds(3, scale=(0.5, 100.0, 1.0)), 16),
        ("queries far outside", clouds(4) + np.float32(30.0), clouds(5), 4),
        ("every point", clouds(6, n=40), clouds(7, n=40), 40),
        ("one position", np.ones((2, 30, 3), np.float32), np.ones((2, 30, 3), np.float32), 8),
        ("far from the origin", clouds(8) + np.float32(5e3), clouds(8) + np.float32(5e3), 16),
    ],
)
def test_grid_knn_equals_the_stable_brute_force(name, query, ref, k):
    got = grid_knn(query, ref, k)
    assert got.shape == (query.shape[0], query.shape[1], k) and got.dtype == np.int64
    assert np.array_equal(got, brute_knn(query, ref, k)), name


def test_grid_backend_threads_and_fallback_agree(monkeypatch):
    pts = torch.from_numpy(clouds(9, b=5, n=300))
    want = torch.from_numpy(brute_knn(pts.numpy(), pts.numpy(), 16))
    for n in (1, 2, 3):
        jit.set_threads(n)
        try:
            assert torch.equal(knn(pts, pts, 16, backend="grid"), want)
        finally:
            jit.set_threads(1)
    monkeypatch.setenv(jit.ENV, "0")  # the numpy reference
    assert torch.equal(knn(pts, pts, 16, backend="grid"), want)


@pytest.mark.parametrize(("n", "k", "m"), [(30, 3, 30), (3000, 16, 2048), (64, 8, 16), (16, 4, 16), (5, 5, 5)])
def test_heap_sampler_equals_the_loop(n, k, m):
    pts = torch.from_numpy(clouds(n, b=2, n=n))
    table = knn(pts, pts, k)
    want = least_used_sample_loop(table, m, torch.Generator().manual_seed(1))
    tie = torch.rand((2, n), generator=torch.Generator().manual_seed(1)).numpy()  # the loop's draw
    assert np.array_equal(least_used_picks(table.numpy(), tie, m), want.numpy())
