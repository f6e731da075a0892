"""Pipeline speed (issue 4 item 8): run with `pytest tests/benchmarks/test_bench_pipeline.py
--benchmark-enable`. Goals on one core: orthographic projection + back-projection >= 50 M points/s;
an Algorithm-1 crop < 1 ms from a 10-million-point map. Disabled by default (pyproject addopts)."""

from __future__ import annotations

import numpy as np
import pytest

from lzbench.pipeline.crop import inference_crops
from lzbench.pipeline.mapping import PointMap, _Chunk
from lzbench.pipeline.ortho import backproject_ortho, project_ortho
from lzbench.pipeline.prelabel import prelabel
from lzbench.pipeline.spherical import knn_backproject, nla_backproject, project_spherical
from lzbench.types import Frame, PointCloud

torch = pytest.importorskip("torch")
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def crop_cloud():
    """A 2-million-point 100 x 100 m crop (a dense paper-scale map crop)."""
    rng = np.random.default_rng(0)
    xyz = rng.uniform([-50, -50, 0], [50, 50, 25], (2_000_000, 3)).astype(np.float32)
    return xyz, rng.random(len(xyz)).astype(np.float32)


@pytest.fixture(scope="module")
def raw_scan():
    """A VLP-16-sized scan: 16 rings x 1800 points around a sensor 40 m above ground."""
    rng = np.random.default_rng(1)
    az = np.radians(np.tile(np.linspace(-180, 180, 1800, endpoint=False), 16))
    el = np.radians(np.repeat(np.linspace(-15, 15, 16), 1800)) + rng.normal(0, 1e-3, 16 * 1800)
    r = rng.uniform(5, 80, len(az))
    xyz = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])
    return xyz.astype(np.float32), rng.random(len(az)).astype(np.float32)


@pytest.fixture(scope="module")
def ten_million_map():
    """A 10-million-point map over 1 x 1 km (10 points/m^2, about 100 k points per 100 m crop)."""
    rng = np.random.default_rng(2)
    n = 10_000_000
    pmap = PointMap(cell=5.0)
    x, y = rng.uniform(0, 1000, n), rng.uniform(0, 1000, n)
    keys = pmap._keys(x, y)
    order = np.argsort(keys)
    fields = {
        "intensity": rng.random(n, dtype=np.float32),
        "labels": rng.integers(0, 3, n, dtype=np.uint8),
        "materials": rng.integers(0, 9, n, dtype=np.uint8),
    }
    # built directly as one compacted chunk: adding 10 M points scan by scan takes minutes on 2 cores
    pmap._chunks = [_Chunk.from_sorted(keys[order], x[order], y[order], rng.uniform(0, 30, n), fields)]
    pmap.fields = tuple(fields)
    pmap.z_min, pmap.z_max = 0.0, 30.0
    pmap.x_min, pmap.x_max, pmap.y_min, pmap.y_max = 0.0, 1000.0, 0.0, 1000.0
    poses = np.tile(np.eye(4), (400, 1, 1))
    poses[:, 0, 3] = np.linspace(100, 900, 400)
    poses[:, 1, 3] = 500 + 300 * np.sin(np.linspace(0, 6, 400))
    pmap._poses = list(poses)
    return pmap


@pytest.mark.parametrize("winner", ["highest", "nearest"])
def test_ortho_project_and_backproject(benchmark, crop_cloud, winner):
    xyz, inten = crop_cloud
    labels = np.ones((300, 300), np.uint8)
    out = benchmark(lambda: backproject_ortho(labels, project_ortho(xyz, inten, winner=winner)))
    assert len(out) == len(xyz)
    benchmark.extra_info["points"] = len(xyz)
    if benchmark.stats:
        benchmark.extra_info["Mpts_per_s"] = len(xyz) / benchmark.stats.stats.min / 1e6


def test_spherical_project(benchmark, raw_scan):
    xyz, inten = raw_scan
    proj = benchmark(lambda: project_spherical(xyz, inten))
    assert proj.mask.any()


def test_knn_backproject(benchmark, raw_scan):
    xyz, inten = raw_scan
    proj = project_spherical(xyz, inten)
    pred = np.random.default_rng(3).integers(0, 3, proj.mask.shape).astype(np.uint8)
    assert len(benchmark(lambda: knn_backproject(pred, proj))) == len(xyz)


def test_nla_backproject(benchmark, raw_scan):
    xyz, inten = raw_scan
    proj = project_spherical(xyz, inten)
    pred = np.random.default_rng(4).integers(0, 3, proj.mask.shape).astype(np.uint8)
    assert len(benchmark(lambda: nla_backproject(pred, proj))) == len(xyz)


def test_algorithm1_crop_from_ten_million_points(benchmark, ten_million_map):
    assert len(ten_million_map) == 10_000_000
    poses = ten_million_map.trajectory
    state = {"k": 0}

    def one_crop():
        k = 10 + state["k"] % (len(poses) - 10)
        state["k"] += 1
        return ten_million_map.crop_box(poses[k - 10, :3, 3][:2], (100.0, 100.0))

    crop = benchmark(one_crop)
    assert len(crop) > 50_000
    crops = list(inference_crops(ten_million_map, poses[:40]))
    benchmark.extra_info["points_per_crop"] = int(np.mean([len(c.cloud) for c in crops]))


def test_accumulate_scans(benchmark):
    rng = np.random.default_rng(5)
    frames = [
        Frame(
            PointCloud(
                rng.uniform(-60, 60, (30_000, 3)).astype(np.float32),
                intensity=rng.random(30_000).astype(np.float32),
                time=np.linspace(0, 0.1, 30_000),
            ),
            np.eye(4),
            end_pose=np.eye(4) @ np.diag([1.0, 1, 1, 1]),
        )
        for _ in range(20)
    ]
    for i, f in enumerate(frames):
        f.pose[:3, 3] = [i * 1.2, 0, 40]
        f.end_pose = f.pose.copy()
        f.end_pose[:3, 3] += [1.2, 0, 0]

    def build():
        pmap = PointMap(scan_period=0.1)
        for f in frames:
            pmap.add(f)
        return pmap

    assert len(benchmark(build)) == 600_000


def test_prelabel(benchmark, crop_cloud):
    xyz, _ = crop_cloud
    labels = benchmark(lambda: prelabel(xyz[:1_000_000]))
    assert len(labels) == 1_000_000
