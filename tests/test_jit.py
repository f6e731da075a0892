"""The compiled kernels (lzbench.jit) give bit for bit what the numpy code gives.

Each hot path is run twice on the same input, with LZBENCH_JIT=1 (numba) and LZBENCH_JIT=0 (the
numpy reference), and every output is compared exactly: float arrays through their bits.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from lzbench import jit
from lzbench.pipeline import ortho
from lzbench.pipeline.mapping import PointMap
from lzbench.types import Frame, PointCloud
from tests.test_ortho import assert_same_projection

pytestmark = pytest.mark.skipif(not jit._numba_available(), reason="numba is not installed")


def both(monkeypatch: pytest.MonkeyPatch, fn, *args, **kwargs):
    """fn's result with the numpy code, then with the compiled kernels."""
    out = []
    for flag in ("0", "1"):
        with monkeypatch.context() as m:
            m.setenv(jit.ENV, flag)
            assert jit.jit_enabled() is (flag == "1")
            out.append(fn(*args, **kwargs))
    return out


@pytest.fixture(params=[1, 2, 3], ids=lambda n: f"threads={n}")
def threads(request, monkeypatch):
    """Run the kernels on 1, 2 and 3 threads, with parts small enough that the test inputs split."""
    monkeypatch.setattr(jit, "MIN_PART", 1000)
    jit.set_threads(request.param)
    yield request.param
    jit.set_threads(1)


def bits(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    return a.view({4: np.uint32, 8: np.uint64, 1: np.uint8, 2: np.uint16}[a.dtype.itemsize])


def test_switch_reads_the_environment(monkeypatch):
    monkeypatch.setenv(jit.ENV, "0")
    assert not jit.jit_enabled()
    monkeypatch.setenv(jit.ENV, "off")
    assert not jit.jit_enabled()
    monkeypatch.setenv(jit.ENV, "1")
    assert jit.jit_enabled()


def test_importing_the_pipeline_does_not_load_numba():
    code = "import sys, lzbench.pipeline.ortho, lzbench.pipeline.mapping; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ---- column extrema ---------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 15, 16, 17, 47, 48, 1000, 70_001])
def test_column_extrema(monkeypatch, threads, n):
    rng = np.random.default_rng(n)
    base = rng.standard_normal((n, 3)).astype(np.float32) * 50
    cases = [base]
    for col, value in ((1, np.nan), (0, np.inf), (2, -np.inf)):
        c = base.copy()
        c[rng.integers(n), col] = value
        cases.append(c)
    for xyz in cases:
        (lo0, hi0), (lo1, hi1) = both(monkeypatch, ortho.column_extrema, xyz)
        assert lo1.dtype == hi1.dtype == np.float32
        np.testing.assert_array_equal(lo0, lo1)  # NaN compares equal to NaN here
        np.testing.assert_array_equal(hi0, hi1)


# ---- orthographic projection ------------------------------------------------------------------------


def aerial_cloud(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 100 m crop: sloped ground, a block, exact duplicates (ties), -0.0 beside +0.0 and points
    beyond a metric image, in map order (sorted by 5 m cells, as a crop comes out of the map)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-55, 55, (n, 2))
    z = 0.02 * xy[:, 0] + 0.05 * rng.normal(size=n) + 6.0 * ((np.abs(xy[:, 1] - 10) < 8) & (xy[:, 0] > 5))
    xyz = np.c_[xy, z - 1.0].astype(np.float32)  # negative z: the signed key packing
    order = np.lexsort((np.floor(xyz[:, 0] / 5), np.floor(xyz[:, 1] / 5)))
    xyz = xyz[order]
    k = n // 40
    xyz[:k] = xyz[k : 2 * k]  # exact ties: the larger index wins
    xyz[2 * k : 2 * k + 50, 2] = -0.0
    xyz[2 * k + 50 : 2 * k + 100, 2] = 0.0
    xyz[2 * k + 50 : 2 * k + 100, :2] = xyz[2 * k : 2 * k + 50, :2]  # -0.0 and +0.0 in one pixel
    return xyz, rng.random(n).astype(np.float32)


CASES = [
    dict(size=128, scale="metric", pixel_m=100.0 / 128),  # the quick preset
    dict(size=128, scale="metric", pixel_m=100.0 / 128, winner="nearest"),
    dict(size=128, scale="metric", pixel_m=100.0 / 128, winner="lowest"),
    dict(size=(40, 96), scale="metric", pixel_m=0.5, centre=(3.0, -2.0), winner="lowest"),
    dict(size=64, scale="metric"),  # pixel_m from the extent
    dict(size=300),  # minmax, the paper preset
    dict(size=(300, 200), winner="nearest"),
    dict(size=300, winner="lowest", drop_index0=True),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_projection_kernel_equals_numpy(monkeypatch, threads, case):
    xyz, intensity = aerial_cloud(120_000)
    numpy_path, compiled = both(monkeypatch, ortho.project_ortho, xyz, intensity, **case)
    if case.get("scale") == "metric" and case.get("pixel_m"):
        assert compiled.outside > 0  # the outside slot is exercised
    assert compiled.mask.sum() > 100
    assert_same_projection(numpy_path, compiled)


@pytest.mark.parametrize(
    "xyz",
    [
        np.array([[1.0, 2.0, 3.0]], np.float32),  # one point
        np.c_[np.full(50, 3.0), np.linspace(0, 9, 50), np.linspace(1, 2, 50)].astype(np.float32),  # constant x
        np.zeros((20, 3), np.float32),  # every point in one pixel, all tied
        np.array([[0, 0, np.inf], [1, 1, 1], [2, 2, 2]], np.float32),  # inf: the numpy path's handling
    ],
    ids=["one-point", "constant-x", "all-tied", "inf"],
)
@pytest.mark.parametrize("scale", ["minmax", "metric"])
def test_projection_kernel_degenerate_input(monkeypatch, xyz, scale):
    numpy_path, compiled = both(monkeypatch, ortho.project_ortho, xyz, None, size=16, scale=scale)
    assert_same_projection(numpy_path, compiled)


# ---- the Algorithm-1 crop ---------------------------------------------------------------------------


def scans(n_frames: int, seed: int = 0, materials: bool = True) -> list[Frame]:
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n_frames):
        n = 4000
        xyz = np.c_[rng.uniform(-60, 160, n), rng.uniform(-90, 70, n), rng.normal(20, 5, n)]
        xyz[:5, 0] = 10.0  # points on a cell border and on a box border
        xyz[5:10, 1] = -5.0
        cloud = PointCloud(
            xyz.astype(np.float32),
            intensity=rng.random(n).astype(np.float32),
            labels=rng.integers(0, 3, n).astype(np.uint8),
            materials=rng.integers(0, 9, n).astype(np.uint8) if materials else None,
        )
        pose = np.eye(4)
        pose[:3, 3] = (k * 0.37, -k * 0.21, 40.0)
        frames.append(Frame(cloud, pose, index=k))
    return frames


BOXES = [
    ((20.0, -10.0), (100.0, 100.0)),
    ((0.0, 0.0), (3.0, 3.0)),  # inside one cell: first = last cell column
    ((2.5, 2.5), (5.0, 5.0)),
    ((10.0, -5.0), (20.0, 10.0)),  # borders on the points placed there
    ((160.0, -100.0), (100.0, 60.0)),  # partly outside the map
    ((5000.0, 0.0), (100.0, 100.0)),  # empty
    ((50.0, -10.0), (0.0, 0.0)),  # a zero-size box
]


@pytest.mark.parametrize("compact", [False, True])
@pytest.mark.parametrize("materials", [True, False])
def test_crop_kernel_equals_numpy(monkeypatch, threads, compact, materials):
    pmap = PointMap(cell=5.0)
    for f in scans(9, materials=materials):
        pmap.add(f, motion_compensate=False)
    if compact:
        pmap.compact()
    else:
        assert pmap.n_chunks > 1  # the kernel walks several sorted chunks in order
    rng = np.random.default_rng(3)
    boxes = BOXES + [(tuple(rng.uniform(-80, 120, 2)), tuple(rng.uniform(0.5, 150, 2))) for _ in range(25)]
    taken = 0
    for centre, size in boxes:
        a, b = both(monkeypatch, pmap.crop_box, np.array(centre), size)
        assert len(a) == len(b), (centre, size)
        np.testing.assert_array_equal(bits(a.xyz), bits(b.xyz))
        np.testing.assert_array_equal(a.origin, b.origin)
        for name in ("intensity", "labels", "materials"):
            fa, fb = getattr(a, name), getattr(b, name)
            assert (fa is None) == (fb is None), name
            if fa is not None:
                assert fa.dtype == fb.dtype
                np.testing.assert_array_equal(bits(fa), bits(fb))
        taken += len(b)
    assert taken > 10_000


def test_parts_split_evenly_and_in_order(monkeypatch):
    monkeypatch.setattr(jit, "MIN_PART", 10)
    jit.set_threads(3)
    try:
        assert jit.parts(100) == [(0, 33), (33, 66), (66, 100)]
        assert jit.parts(25) == [(0, 12), (12, 25)]  # two parts of at least 10
        assert jit.parts(5) == [(0, 5)] and jit.parts(0) == [(0, 0)]
        assert jit.run_parts(lambda a, b: a * b, [(1, 2), (3, 4), (5, 6)]) == [2, 12, 30]
    finally:
        jit.set_threads(1)
