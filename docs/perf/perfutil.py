"""Measurement helpers of the docs/perf scripts (not part of lzbench: the benchmark never needs them).

The scripts run from the repository root as `python docs/perf/SCRIPT.py`, which puts this folder on
sys.path, so they import this module as `perfutil`.
"""

from __future__ import annotations

import time
from typing import Any


def conv_flops(net: Any, x: Any) -> float:
    """Multiply-adds x 2 of every Conv2d for input `x` (the rest of the network is elementwise)."""
    import torch

    total = [0.0]

    def hook(m: torch.nn.Conv2d, _inp: Any, out: torch.Tensor) -> None:
        k = m.kernel_size[0] * m.kernel_size[1] * m.in_channels // m.groups
        total[0] += 2.0 * k * out.numel()

    hs = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.inference_mode():
        net(x)
    for h in hs:
        h.remove()
    return total[0]


def gemm_rate(dtype: Any, n: int = 2048, reps: int = 4) -> float:
    """GFLOP/s of an n^3 matmul in CPU time (best of `reps`)."""
    import torch

    a = torch.randn(n, n).to(dtype)
    a @ a
    best = float("inf")
    for _ in range(reps):
        c = time.process_time()
        a @ a
        best = min(best, time.process_time() - c)
    return 2.0 * n**3 / best / 1e9
