"""Speed of site selection and of the Scherer heuristic (pytest-benchmark; disabled by default).

Run with:  .venv/bin/python -m pytest tests/benchmarks/test_bench_heuristic_sites.py --benchmark-enable
(on a shared, busy machine add --benchmark-timer=time.process_time: CPU time, not queueing).
Goal (issue 8): site selection on a 300 x 300 grid under 10 ms on one core. The grid stage
(`sites_from_grid`: slope gate, distance transform, ranking, suppression) is what an autopilot
repeats per vehicle; `rasterise` + `label_cells` bin the points once per cloud.
Goal (issue 17 item 2): Scherer's per-crop work (prepare + forward + finish) at >= 20 M pts/s on
one core, on a 570k-point crop as quick holyrood-paradise-sim crops hold; timed with the compiled
moment kernel (lzbench.jit) and with the numpy reference path. Mpts_per_s (best round) is in
extra_info.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from lzbench.methods.scherer import Scherer

from lzbench.sites import label_grid, rasterise, select_sites, sites_from_grid
from lzbench.types import LZ, NON_LZ, PointCloud

GRID = 300  # cells per side
CELL = 0.5  # a 150 m x 150 m area


def _scene(points_per_cell: int = 4, seed: int = 0):
    """Gently rolling LZ ground with round non-LZ obstacles and a few holes without returns."""
    rng = np.random.default_rng(seed)
    # a jittered lattice, as a dense map crop is: every cell holds points (a uniform draw would
    # leave ~2 % of cells empty, i.e. unknown, and no large site anywhere)
    side = int(np.sqrt(points_per_cell))
    pitch = CELL / side
    lattice = (np.arange(GRID * side) + 0.5) * pitch
    gx, gy = np.meshgrid(lattice, lattice)
    xy = np.c_[gx.ravel(), gy.ravel()] + rng.uniform(-pitch / 2, pitch / 2, (gx.size, 2))
    n = len(xy)
    z = 0.3 * np.sin(xy[:, 0] / 20) + 0.2 * np.cos(xy[:, 1] / 15) + rng.normal(0, 0.02, n)
    labels = np.full(n, LZ, np.uint8)
    keep = np.ones(n, bool)
    for centre, radius, kind in zip(
        rng.uniform(0, GRID * CELL, (16, 2)),
        rng.uniform(1, 8, 16),
        rng.choice(["obstacle", "hole"], 16, p=[0.75, 0.25]),
    ):
        inside = np.hypot(*(xy - centre).T) < radius
        if kind == "obstacle":
            labels[inside] = NON_LZ
        else:
            keep &= ~inside
    return np.c_[xy, z][keep], labels[keep]


@pytest.fixture(scope="module")
def scene():
    return _scene()


@pytest.fixture(scope="module")
def grid(scene):
    xyz, labels = scene
    lg = label_grid(xyz, labels, cell=CELL)
    assert abs(lg.states.shape[0] - GRID) <= 3 and abs(lg.states.shape[1] - GRID) <= 3
    return lg


@pytest.mark.parametrize("vehicle", ["m600", "bell412"])
def test_bench_sites_from_grid_300(benchmark, grid, vehicle):
    sites = benchmark(sites_from_grid, grid, vehicle, 5)
    assert sites and sites[0].rank == 1


def test_bench_label_grid_from_points(benchmark, scene):
    xyz, labels = scene
    lg = benchmark(label_grid, xyz, labels, CELL)
    assert (lg.states == LZ).any()


def test_bench_select_sites_end_to_end(benchmark, scene):
    xyz, labels = scene
    sites = benchmark(select_sites, xyz, labels, "m300", CELL, 5)
    assert len(sites) == 5


def test_bench_rasterise(benchmark, scene):
    xyz, _ = scene
    benchmark(rasterise, xyz, CELL)


def test_bench_scherer_predict_100m_crop(benchmark):
    """The heuristic on a 100 m map crop of 200,000 points (the paper reports ~1e7 pts/s)."""
    rng = np.random.default_rng(1)
    xyz = np.c_[rng.uniform(0, 100, (200_000, 2)), rng.normal(0, 0.05, 200_000)].astype(np.float32)
    method = Scherer(tune=False)
    labels = benchmark(method.predict, PointCloud(xyz))
    assert (labels == LZ).mean() > 0.9


QUICK_POINTS = 570_000


@pytest.fixture(scope="module")
def quick_crop() -> PointCloud:
    """100 m x 100 m, 57 points/m^2: rolling ground and a 6 m high strip of roofs."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-50, 50, (QUICK_POINTS, 2))
    z = 5 + 0.3 * np.sin(xy[:, 0] / 7) + rng.normal(0, 0.02, QUICK_POINTS) + 6.0 * (np.abs(xy[:, 1]) < 8)
    return PointCloud(np.c_[xy, z].astype(np.float32))


@pytest.mark.parametrize("path", ["compiled", "numpy"])
def test_bench_scherer_per_crop_work(benchmark, monkeypatch, quick_crop, path):
    """prepare (cell statistics) + forward (rules) + finish (labels), as the runner times them."""
    if path == "compiled" and importlib.util.find_spec("numba") is None:
        pytest.skip("numba is not installed")
    monkeypatch.setenv("LZBENCH_JIT", "1" if path == "compiled" else "0")
    method = Scherer(preset="holyrood-paradise", tune=False)

    def run() -> np.ndarray:
        inputs = method.prepare(quick_crop)
        return method.finish(method.forward(inputs), inputs, quick_crop)

    run()  # the kernels compile (or load from numba's cache) outside the timed rounds
    labels = benchmark(run)
    assert len(labels) == QUICK_POINTS and set(np.unique(labels)) == {LZ, NON_LZ}
    benchmark.extra_info["points"] = QUICK_POINTS
    if benchmark.stats:
        benchmark.extra_info["Mpts_per_s"] = QUICK_POINTS / benchmark.stats.stats.min / 1e6
