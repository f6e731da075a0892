"""Map to tensor and back at quick scale, and the heuristic end to end (issue 17 items 1, 2, 5).

Run with:  .venv/bin/python -m pytest tests/benchmarks/test_bench_map_to_tensor.py --benchmark-enable
(on a shared, busy machine add --benchmark-timer=time.process_time). Disabled by default.

A 570k-point 100 x 100 m crop, as quick scale's holyrood-paradise-sim crops hold on average:
* cenet-ortho's per-crop pipeline at quick width: metric 128 x 128 projection, normalisation,
  back-projection (goal with the crop: >= 100 M pts/s);
* scherer end to end: cell statistics (plane fits), rules, labels (goal >= 20 M pts/s/core);
* the Algorithm-1 crop of that many points from a map.
Each test runs three ways (`kernels`): the numpy reference (LZBENCH_JIT=0) and the compiled
kernels (lzbench.jit) on one and two threads; it records Mpts_per_s from the best round in
extra_info. With two threads, time with the default wall-clock timer (process_time would add the
second thread's CPU time).
"""

from __future__ import annotations

import numpy as np
import pytest
from lzbench.methods.scherer import Scherer

from lzbench.pipeline.mapping import PointMap, _Chunk
from lzbench.pipeline.ortho import KITTI_MEAN, KITTI_STD, backproject_ortho, normalise, project_ortho
from lzbench.types import PointCloud

N = 570_000


@pytest.fixture(params=["numpy", "jit-x1", "jit-x2"])
def kernels(request, monkeypatch):
    from lzbench import jit

    monkeypatch.setenv(jit.ENV, "0" if request.param == "numpy" else "1")
    jit.set_threads(2 if request.param == "jit-x2" else 1)
    yield request.param
    jit.set_threads(1)


@pytest.fixture(scope="module")
def quick_crop() -> PointCloud:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-50, 50, (N, 2))
    z = 5 + 0.3 * np.sin(xy[:, 0] / 7) + rng.normal(0, 0.02, N) + 6.0 * (np.abs(xy[:, 1]) < 8)
    return PointCloud(np.c_[xy, z].astype(np.float32), intensity=rng.random(N, dtype=np.float32))


def _rate(benchmark, points: int) -> None:
    benchmark.extra_info["points"] = points
    if benchmark.stats:
        benchmark.extra_info["Mpts_per_s"] = points / benchmark.stats.stats.min / 1e6


def test_quick_ortho_project_normalise_backproject(benchmark, quick_crop, kernels):
    labels = np.ones((128, 128), np.uint8)

    def pipeline() -> np.ndarray:
        proj = project_ortho(quick_crop.xyz, quick_crop.intensity, size=128, scale="metric", pixel_m=100 / 128)
        normalise(proj.image, proj.mask, KITTI_MEAN, KITTI_STD)
        return backproject_ortho(labels, proj)

    assert len(benchmark(pipeline)) == N
    _rate(benchmark, N)


def test_scherer_end_to_end(benchmark, quick_crop, kernels):
    method = Scherer(preset="holyrood-paradise", tune=False)

    def run() -> np.ndarray:
        inputs = method.prepare(quick_crop)
        return method.finish(method.forward(inputs), inputs, quick_crop)

    labels = benchmark(run)
    assert len(labels) == N and set(np.unique(labels)) <= {1, 2}
    _rate(benchmark, N)


def test_crop_of_a_quick_sized_box(benchmark, kernels):
    """A compacted map holding 57 points/m^2 over 300 x 300 m: one 100 m box holds ~570k points."""
    rng = np.random.default_rng(2)
    n = 9 * N
    pmap = PointMap(cell=5.0)
    x, y = rng.uniform(0, 300, n), rng.uniform(0, 300, n)
    keys = pmap._keys(x, y)
    order = np.argsort(keys)
    fields = {"intensity": rng.random(n, dtype=np.float32), "labels": rng.integers(0, 3, n, dtype=np.uint8)}
    pmap._chunks = [_Chunk.from_sorted(keys[order], x[order], y[order], rng.uniform(0, 30, n)[order], fields)]
    pmap.fields = tuple(fields)
    pmap.z_min, pmap.z_max = 0.0, 30.0
    crop = benchmark(lambda: pmap.crop_box(np.array([150.0, 150.0]), (100.0, 100.0)))
    assert abs(len(crop) - N) < 0.02 * N
    _rate(benchmark, len(crop))
