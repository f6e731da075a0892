"""ConvPoint speed at the quick scale (issue 15 item 3): sliding-block inference of a map crop and one
training step (batch 8 of 3,000 points, width 0.25), with the kdtree and the grid neighbour search,
plus the parts: the least-used reduction sampler (compiled heap, vectorised phases, the loop), the
batch's neighbour search (kdtree, grid) and one PtConv layer's forward and backward (chunked, as
`PtConv.forward` runs it, and the whole-layer tensor version it replaced).

    pytest tests/benchmarks/test_convpoint_speed.py --benchmark-enable

Goals on the project's 2-core CPU: quick inference >= 250k points/s, training >= 5x the steps per
second before issue 15. Figures and hardware: docs/perf/convpoint.md. Inference records points/s in
extra_info. By default (pyproject's --benchmark-disable) each case runs once, as a check that
asserts what it computed. They use torch's default threads (all cores).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from lzbench.methods.convpoint import BlockIndex, ConvPoint

from lzbench import jit
from lzbench.nn.ptconv import PtConv, knn, least_used_sample, least_used_sample_loop
from lzbench.nn.ptconv_kernels import least_used_picks
from lzbench.types import LZ, NON_LZ, PointCloud

pytestmark = pytest.mark.slow


def partial_crop(n: int = 200_000, seed: int = 0) -> PointCloud:
    """A 54 m x 100 m partial crop (in-flight maps are partial): flat LZ ground for x < 0, 0-1.5 m
    of roughness (non-LZ) for x >= 0, a density like the quick holyrood crops (~40 points/m^2)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([-27.0, -50.0], [27.0, 50.0], (n, 2))
    rough = xy[:, 0] >= 0
    z = np.where(rough, rng.uniform(0, 1.5, n), rng.normal(0, 0.01, n))
    labels = np.where(rough, NON_LZ, LZ).astype(np.uint8)
    return PointCloud(np.column_stack([xy, z]).astype(np.float32), labels=labels)


@pytest.mark.parametrize("knn_backend", ["auto", "grid"])
def test_bench_quick_inference(benchmark, knn_backend):
    crop = partial_crop()
    method = ConvPoint(scale="quick", seed=0, knn_backend=knn_backend)
    pred = benchmark.pedantic(method.predict, args=(crop,), rounds=3 if benchmark.enabled else 1, iterations=1)
    assert pred.shape == (len(crop),) and set(np.unique(pred)) <= {LZ, NON_LZ}
    if benchmark.enabled:
        benchmark.extra_info["points"] = len(crop)
        benchmark.extra_info["points_per_s"] = len(crop) / benchmark.stats.stats.mean


@pytest.mark.parametrize("knn_backend", ["auto", "grid"])
def test_bench_quick_training_step(benchmark, knn_backend):
    train = [partial_crop(60_000, seed=s) for s in range(2)]
    method = ConvPoint(scale="quick", seed=0, knn_backend=knn_backend)
    indexes = [BlockIndex(np.asarray(c.xyz)[:, :2]) for c in train]
    model, rng, gen = method.model, np.random.default_rng(0), torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()
    losses: list[float] = []

    def step() -> None:
        pts, tgt = method._training_batch(train, indexes, rng)
        p = torch.from_numpy(pts)
        logits = model(torch.ones((*p.shape[:2], 1)), p, gen)
        loss = F.cross_entropy(logits.reshape(-1, 2), torch.from_numpy(tgt).reshape(-1), ignore_index=-100)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss))

    before = model.fcout.weight.detach().clone()
    benchmark.pedantic(step, rounds=3 if benchmark.enabled else 1, iterations=1, warmup_rounds=1)
    assert all(np.isfinite(losses)) and not torch.equal(before, model.fcout.weight)
    if benchmark.enabled:
        benchmark.extra_info["steps_per_s"] = 1.0 / benchmark.stats.stats.mean


def _table(n: int = 3000, batch: int = 8) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    pts = torch.rand((batch, n, 3), generator=g) * torch.tensor([16.0, 16.0, 2.0])
    return knn(pts, pts, 16)


@pytest.mark.parametrize("impl", ["heap", "phases", "loop"])
def test_bench_least_used_sampler_batch(benchmark, impl, monkeypatch):
    table = _table()
    if impl == "heap" and not jit.jit_enabled():
        pytest.skip("the compiled kernels are off")
    monkeypatch.setenv(jit.ENV, "1" if impl == "heap" else "0")  # least_used_sample: heap or phases
    fn = least_used_sample_loop if impl == "loop" else least_used_sample
    picks = benchmark(lambda: fn(table, 2048, torch.Generator().manual_seed(0)))  # the same draw every round
    assert picks.shape == (8, 2048)
    if impl != "loop":  # the same picks as the loop they replace
        assert torch.equal(picks, least_used_sample_loop(table, 2048, torch.Generator().manual_seed(0)))
    if impl == "heap":
        tie = torch.rand((8, 3000), generator=torch.Generator().manual_seed(0)).numpy()
        assert np.array_equal(picks.numpy(), least_used_picks(table.numpy(), tie, 2048))


@pytest.mark.parametrize("backend", ["kdtree", "grid"])
def test_bench_batched_self_knn(benchmark, backend):
    g = torch.Generator().manual_seed(0)
    pts = torch.rand((8, 3000, 3), generator=g) * torch.tensor([16.0, 16.0, 2.0])
    idx = benchmark(knn, pts, pts, 16, backend=backend)
    assert idx.shape == (8, 3000, 16) and torch.equal(idx[:, :, 0], torch.arange(3000).expand(8, 3000))


@pytest.mark.parametrize("impl", ["chunked", "whole-layer"])
def test_bench_ptconv_layer_forward_backward(benchmark, impl):
    # cv1 at quick width: 8 blocks of 3,000 points -> 2,048, K = 16, 16 -> 16 channels
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    pts = torch.rand((8, 3000, 3), generator=g) * torch.tensor([16.0, 16.0, 2.0])
    nxt = pts[:, :2048]
    nbr = knn(nxt, pts, 16)
    conv = PtConv(16, 16, impl="chunked")
    x = torch.randn((8, 3000, 16), generator=g, requires_grad=True)
    forward = conv.forward if impl == "chunked" else conv.reference_forward

    def run() -> torch.Tensor:
        out = forward(x, pts, nbr, nxt)
        out.square().sum().backward()
        return out

    out = benchmark(run)
    assert out.shape == (8, 2048, 16) and x.grad is not None and torch.isfinite(x.grad).all()
