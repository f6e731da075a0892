"""Speed of the runner's hot paths (pytest-benchmark; disabled by default, each runs once then).

Run with:  .venv/bin/python -m pytest tests/benchmarks/test_bench_metrics.py --benchmark-enable
Covers what the runner adds per evaluated frame (confusion-matrix update on a 200,000-point crop,
label agreement for parity, the timing summary) and the network step under each CPU backend on a
small range-image net, so a regression in a backend's set-up (threads, layout, precision) shows.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lzbench.backends import create_backend
from lzbench.metrics import ConfusionMatrix
from lzbench.runner import parity
from lzbench.timing import FrameTiming, summarise

POINTS = 200_000  # the paper's minimum points per crop


@pytest.fixture(scope="module")
def crop_labels():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 3, POINTS).astype(np.uint8)
    pred = np.where(rng.uniform(size=POINTS) < 0.95, np.maximum(gt, 1), 3 - np.maximum(gt, 1)).astype(np.uint8)
    materials = rng.integers(0, 12, POINTS).astype(np.uint8)
    return pred, gt, materials


def test_bench_confusion_update(benchmark, crop_labels):
    pred, gt, materials = crop_labels

    def update():
        cm = ConfusionMatrix("strict")
        cm.update(pred, gt, materials)
        return cm.compute()

    out = benchmark(update)
    assert 0.9 < out["accuracy"] <= 1.0
    benchmark.extra_info["points"] = POINTS


def test_bench_parity_agreement(benchmark, crop_labels):
    pred, gt, _ = crop_labels
    out = benchmark(parity, [pred] * 10, [np.maximum(gt, 1)] * 10, 0.9, 0.9)
    assert out["points"] == 10 * POINTS


def test_bench_timing_summary(benchmark):
    rng = np.random.default_rng(0)
    frames = [FrameTiming(i, 200_000, *rng.uniform(1, 100, 4), warmup=i < 10) for i in range(1000)]
    out = benchmark(summarise, frames)
    assert out["frames"] == 990


class _Net(torch.nn.Module):
    def __init__(self, width: int = 32):
        super().__init__()
        self.body = torch.nn.Sequential(
            torch.nn.Conv2d(5, width, 3, padding=1),
            torch.nn.BatchNorm2d(width),
            torch.nn.Hardswish(),
            torch.nn.Conv2d(width, width, 3, padding=1),
            torch.nn.BatchNorm2d(width),
            torch.nn.Hardswish(),
            torch.nn.Conv2d(width, 3, 1),
        )

    def forward(self, x):
        return self.body(x)


@pytest.mark.parametrize("backend", ["torch", "cpu-bf16", "onnxruntime"])
def test_bench_backend_network_step(benchmark, backend):
    torch.manual_seed(0)
    net = _Net().eval()
    x = (np.random.default_rng(0).standard_normal((1, 5, 128, 128)).astype(np.float32),)
    b = create_backend(backend, threads=1)
    b.load(net, x)
    out = benchmark(b.predict, x)
    assert out.shape == (1, 3, 128, 128)
    benchmark.extra_info["backend"] = b.describe()
