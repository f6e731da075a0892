"""KNN speed for ConvPoint's neighbourhoods: chunked torch distances + topk versus scipy's cKDTree,
at the paper's block sampling (3,000 points, K = 16) and the LZ code's (8,192 points).

Run with `pytest tests/benchmarks/test_bench_knn.py --benchmark-enable`; by default (pyproject's
--benchmark-disable) each case runs once, as a smoke check that also asserts the two backends agree.
"""

from __future__ import annotations

import pytest
import torch

from lzbench.nn.ptconv import knn, least_used_sample

torch.set_num_threads(1)


def _block(n: int, batch: int = 2, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand((batch, n, 3), generator=g)
    return pts * torch.tensor([16.0, 16.0, 2.0])  # a 16 m block with 2 m of relief


@pytest.mark.parametrize("n", [3000, 8192])
@pytest.mark.parametrize("backend", ["torch", "kdtree"])
def test_bench_self_knn(benchmark, n, backend):
    pts = _block(n)
    idx = benchmark(knn, pts, pts, 16, backend=backend)
    assert idx.shape == (2, n, 16)
    assert torch.equal(idx[:, :, 0], torch.arange(n).expand(2, n))  # every point is its own nearest


def test_bench_backends_agree():
    pts = _block(3000, seed=1)
    a, b = knn(pts, pts, 16, backend="torch"), knn(pts, pts, 16, backend="kdtree")
    # exact ties are absent in random data; allow the float32 expansion to swap a rare near-tie
    assert (a == b).float().mean() > 0.999


def test_bench_least_used_sampler(benchmark):
    pts = _block(3000)
    table = knn(pts, pts, 16)
    picks = benchmark(least_used_sample, table, 2048, torch.Generator().manual_seed(0))
    assert picks.shape == (2, 2048)
