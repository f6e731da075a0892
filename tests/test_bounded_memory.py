"""Bounded memory on hostile input (issue 13, item 5): one point 50 km from the rest.

Every top-down grid is sized by `lzbench.pipeline.grids`: where a sparse or split formulation exists,
the other points get exactly the labels (heights, cells, pixels) they get without the outlier; where
the grid must be dense (landing sites), the input is refused with a DataError that says why. Memory
is checked two ways: tracemalloc's peak of the call, and an address-space limit (RLIMIT_AS) a little
above what the process already holds, so that code allocating a huge grid fails fast with
MemoryError instead of taking the machine down.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lzbench.methods.scherer import cell_statistics

from lzbench.errors import DataError
from lzbench.io.asprs import AsprsLabelRule, height_above_ground
from lzbench.io.las import split_tiles, write_las
from lzbench.io.semantickitti import write_bin, write_label
from lzbench.pipeline.grids import GridTooLarge, dense_cell_limit
from lzbench.pipeline.mapping import PointMap
from lzbench.pipeline.ortho import project_ortho
from lzbench.pipeline.prelabel import prelabel
from lzbench.sites import rasterise, select_sites
from lzbench.types import Frame, PointCloud

FAR = 50_000.0  # metres: the outlier
MIB = 1 << 20
ROOT = Path(__file__).resolve().parents[1]


def _vm_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")


def bounded(fn: Callable[..., Any], *args: Any, peak_mib: float = 64, **kwargs: Any) -> Any:
    """fn(*args, **kwargs) under an address-space limit of 1 GiB above the current size; asserts
    that tracemalloc's peak stays under `peak_mib` (a grid over the outlier's box would be GiBs)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = _vm_bytes() + 1024 * MIB
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    tracemalloc.start()
    try:
        out = fn(*args, **kwargs)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    assert peak < peak_mib * MIB, f"{getattr(fn, '__name__', fn)} peaked at {peak / MIB:.0f} MiB"
    return out


def terrain(n: int = 20_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 60 x 60 m classified tile (local metres): open sloped ground with short grass (LZ where the
    patches are flat), a building, a wood with tall trees over a ground gap (so the height lookup needs
    its nearest-cell fill) and some noise."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 60, (n, 2))
    z = 0.03 * xy[:, 0] + rng.normal(0, 0.02, n)
    cls = np.full(n, 2, np.uint8)
    building = (xy[:, 0] > 35) & (xy[:, 0] < 50) & (xy[:, 1] > 35) & (xy[:, 1] < 50)
    z[building] += 8.0
    cls[building] = 6
    wood = (xy[:, 0] < 25) & (rng.random(n) < 0.4)
    cls[wood] = 5
    z[wood] += rng.uniform(2, 12, int(wood.sum()))
    gap = (xy[:, 0] > 5) & (xy[:, 0] < 15) & (xy[:, 1] > 5) & (xy[:, 1] < 15)
    cls[gap & (cls == 2)] = 5  # no ground returns under the densest canopy
    grass = (xy[:, 0] > 25) & (xy[:, 0] < 35) & (rng.random(n) < 0.3)
    cls[grass] = 3
    z[grass] += rng.uniform(0, 0.25, int(grass.sum()))
    cls[rng.random(n) < 0.01] = 7
    return np.column_stack([xy, z]), cls


def with_outlier(xyz: np.ndarray, cls: np.ndarray, dx: float, dy: float, cls_out: int = 1):
    point = np.array([[xyz[:, 0].max() + dx if dx >= 0 else xyz[:, 0].min() + dx, xyz[:, 1].max() + dy, 1.0]])
    return np.vstack([xyz, point]), np.append(cls, np.uint8(cls_out))


# ---- the grid rule --------------------------------------------------------------------------------
def test_dense_cell_limit_is_linear_plus_a_fixed_cap():
    assert dense_cell_limit(0) == dense_cell_limit(10) == 1 << 21
    assert dense_cell_limit(3_000_000) == 12_000_000


# ---- LAS: height above ground and the ASPRS rule --------------------------------------------------
@pytest.mark.parametrize("dx, dy", [(FAR, FAR), (-FAR, FAR), (FAR, 0.0)])
def test_height_above_ground_ignores_a_far_outlier(dx, dy):
    xyz, cls = terrain()
    ground = cls == 2
    ref = height_above_ground(xyz, ground)
    for cls_out in (2, 5):  # the outlier as ground (a piece of its own) and as vegetation (no ground)
        big, big_cls = with_outlier(xyz, cls, dx, dy, cls_out)
        h = bounded(height_above_ground, big, big_cls == 2)
        np.testing.assert_array_equal(h[:-1], ref)  # bit for bit: the rest is computed as the cloud alone
        assert h[-1] == (0.0 if cls_out == 2 else np.inf)


def _height_above_ground_before(xyz: np.ndarray, ground: np.ndarray, cell: float = 1.0) -> np.ndarray:
    """The function as it was before the limit (one dense grid over the bounding box), for comparison."""
    from scipy import ndimage

    lo = xyz[:, :2].min(axis=0)
    ij = np.floor((xyz[:, :2] - lo) / cell).astype(np.int64)
    shape = tuple(int(v) for v in ij.max(axis=0) + 1)
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    ground_z = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(ground_z, flat[ground], xyz[ground, 2])
    grid = ground_z.reshape(shape)
    _, (ni, nj) = ndimage.distance_transform_edt(~np.isfinite(grid), return_indices=True)
    return xyz[:, 2] - grid[ni, nj].ravel()[flat]


@pytest.mark.parametrize("seed, cell", [(0, 1.0), (1, 0.5), (2, 3.0)])
def test_height_above_ground_is_unchanged_under_the_limit(seed, cell):
    xyz, cls = terrain(seed=seed)
    ground = np.isin(cls, (2, 11))
    before = _height_above_ground_before(xyz, ground, cell)
    np.testing.assert_array_equal(height_above_ground(xyz, ground, cell), before)


def test_height_above_ground_splits_only_when_over_the_limit():
    # two tiles 300 m apart fit the dense limit: one grid, the nearest-ground fill may cross the gap
    xyz, cls = terrain(5_000)
    far = xyz + [300.0, 0.0, 0.0]
    both = np.vstack([xyz, far])
    ground = np.concatenate([cls == 2, np.zeros(len(far), bool)])  # the second tile has no ground
    h = height_above_ground(both, ground)
    assert np.isfinite(h).all()  # filled from the first tile's ground: nothing changed below the limit


def test_height_above_ground_without_an_empty_strip_is_refused():
    # a thin diagonal line over 48 km: no empty row or column to cut at, and far too large a grid
    t = np.arange(60_000) * 0.8
    xyz = np.column_stack([t, t, np.zeros_like(t)])
    with pytest.raises(GridTooLarge, match="height-above-ground grid would hold"):
        bounded(height_above_ground, xyz, np.ones(len(t), bool), source="line.laz")


@pytest.mark.parametrize("dx, dy", [(FAR, FAR), (-FAR, -FAR)])
def test_asprs_rule_labels_the_rest_as_without_the_outlier(dx, dy):
    xyz, cls = terrain()
    rule = AsprsLabelRule()
    ref = rule.apply(xyz.astype(np.float32), cls)
    big, big_cls = with_outlier(xyz, cls, dx, dy, cls_out=3)
    labels = bounded(rule.apply, big.astype(np.float32), big_cls, peak_mib=96)
    np.testing.assert_array_equal(labels[:-1], ref)


def test_split_tiles_with_a_far_outlier():
    xyz, cls = terrain()
    cloud = PointCloud(xyz.astype(np.float32), materials=cls)
    ref = split_tiles(cloud, 20.0)
    big, big_cls = with_outlier(xyz, cls, FAR, FAR)
    tiles = bounded(split_tiles, PointCloud(big.astype(np.float32), materials=big_cls), 20.0)
    assert len(tiles) == len(ref) + 1 and len(tiles[-1].cloud) == 1
    for a, b in zip(ref, tiles):
        assert a.ij == b.ij
        np.testing.assert_array_equal(a.cloud.xyz, b.cloud.xyz)


def test_split_tiles_refuses_coordinates_beyond_int64_cells():
    xyz = np.array([[0.0, 0.0, 0.0], [3e38, 0.0, 0.0]], np.float32)
    with pytest.raises(DataError, match="over 2\\^31 cells"):
        split_tiles(PointCloud(xyz), 100.0)


# ---- prelabel and the Scherer statistics (sparse: exact) ------------------------------------------
@pytest.mark.parametrize("origin", [None, (0.0, 0.0)])
def test_prelabel_with_a_far_outlier(origin):
    xyz, _ = terrain()
    ref = prelabel(xyz, origin=origin)
    # north-east: the minimum (prelabel's default patch anchor) stays; with a fixed origin any side
    for dx, dy in [(FAR, FAR)] + ([(-FAR, -FAR)] if origin is not None else []):
        big, _ = with_outlier(xyz, np.zeros(len(xyz), np.uint8), dx, dy)
        labels = bounded(prelabel, big, origin=origin)
        np.testing.assert_array_equal(labels[:-1], ref)
        assert labels[-1] == 0  # one point: an unknown patch


def test_prelabel_refuses_keys_that_would_wrap():
    xyz = np.array([[0.0, 0.0, 0.0], [1e30, 1e30, 0.0]])
    with pytest.raises(DataError, match="over 2\\^31 cells"):
        prelabel(xyz)


def test_scherer_cell_statistics_with_a_far_outlier():
    xyz, _ = terrain()
    ref = cell_statistics(xyz)
    # north-east: Scherer's cells are anchored at the minimum x and y (the paper's floor((x - x_min) / 3))
    big, _ = with_outlier(xyz, np.zeros(len(xyz), np.uint8), FAR, FAR)
    stats = bounded(cell_statistics, big)
    assert len(stats) == len(ref) + 1
    per_point = ref.cell_of_point
    for name in ("n", "std_z", "residual", "slope_deg"):
        # compare per point: the cell numbering may move by the outlier's cell
        np.testing.assert_array_equal(getattr(stats, name)[stats.cell_of_point[:-1]], getattr(ref, name)[per_point])
    with pytest.raises(DataError, match="over 2\\^31 cells"):
        cell_statistics(np.array([[0.0, 0.0, 0.0], [1e30, 0.0, 0.0]]), source="x.bin")


# ---- landing sites (a dense grid: refused) --------------------------------------------------------
def test_select_sites_refuses_a_far_outlier_with_a_data_error():
    rng = np.random.default_rng(1)
    xyz = np.column_stack([rng.uniform(0, 40, (20_000, 2)), rng.normal(0, 0.01, 20_000)])
    labels = np.ones(len(xyz), np.uint8)  # a flat 40 x 40 m field, all LZ
    assert select_sites(xyz, labels, "m600")  # sites without the outlier
    big, _ = with_outlier(xyz, labels, FAR, FAR)
    with pytest.raises(GridTooLarge, match="landing-site grid would hold .* use a larger cell"):
        bounded(select_sites, big, np.append(labels, np.uint8(1)), "m600")
    with pytest.raises(DataError, match="over 2\\^31 cells"):
        rasterise(np.array([[0.0, 0.0, 0.0], [1e300, 0.0, 0.0]]))


# ---- ortho projection and the map index (fixed-size images, sparse index) -------------------------
def test_ortho_projection_is_bounded_by_the_image():
    xyz, _ = terrain()
    xyz = (xyz - [30.0, 30.0, 0.0]).astype(np.float32)
    inten = np.zeros(len(xyz), np.float32)
    ref = project_ortho(xyz, inten, size=128, scale="metric", pixel_m=0.5, centre=(0.0, 0.0))
    big = np.vstack([xyz, [[FAR, FAR, 1.0]]]).astype(np.float32)
    proj = bounded(project_ortho, big, np.append(inten, 0), size=128, scale="metric", pixel_m=0.5, centre=(0.0, 0.0))
    np.testing.assert_array_equal(proj.px[:-1], ref.px)
    np.testing.assert_array_equal(proj.py[:-1], ref.py)
    assert proj.px[-1] == proj.py[-1] == -1 and proj.outside == ref.outside + 1
    mm = bounded(project_ortho, big, None, size=128)  # min-max squeezes the rest, but the image stays 128 x 128
    assert mm.image.shape == (5, 128, 128)


def test_point_map_refuses_points_beyond_its_index():
    pmap = PointMap(cell=5.0)
    ok = Frame(cloud=PointCloud(np.array([[0.0, 0.0, 0.0], [FAR, FAR, 0.0]], np.float32)), pose=np.eye(4))
    pmap.add(ok)
    assert len(pmap.crop_box(np.array([FAR, FAR]), 10.0)) == 1
    far = Frame(cloud=PointCloud(np.array([[0.0, 0.0, 0.0], [1e13, 0.0, 0.0]], np.float32)), pose=np.eye(4), index=1)
    with pytest.raises(DataError, match="beyond the map index"):
        pmap.add(far)


# ---- the commands, in a child process under an address-space limit ---------------------------------
def _cli(*args: str, limit_gib: float = 2.0) -> subprocess.CompletedProcess:
    def cap() -> None:
        n = int(limit_gib * (1 << 30))
        resource.setrlimit(resource.RLIMIT_AS, (n, n))

    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "lzbench", *args], capture_output=True, text=True, env=env, preexec_fn=cap, timeout=300
    )


def _tiles(seq: Path) -> list[tuple[bytes, bytes]]:
    return [
        ((seq / "velodyne" / f"{p.stem}.bin").read_bytes(), p.read_bytes())
        for p in sorted((seq / "labels").glob("*.label"))
    ]


@pytest.mark.slow
@pytest.mark.parametrize(
    "dx, dy, origin",
    # north-east: the LAS header minimum (the default origin) stays; south-west it moves, so a fixed
    # --origin keeps the local frame (and the patches anchored on it) where they were
    [(FAR, FAR, ()), (-FAR, -FAR, ("--origin", "84800", "447400", "0"))],
)
def test_import_las_with_a_far_outlier_keeps_the_other_tiles(tmp_path, dx, dy, origin):
    xyz, cls = terrain()
    world = xyz + [84_800.0, 447_400.0, 0.0]
    write_las(tmp_path / "ref.laz", world, cls, scale=0.001)
    big, big_cls = with_outlier(world, cls, dx, dy)
    write_las(tmp_path / "far.laz", big, big_cls, scale=0.001)
    ref = _cli("import", "las", str(tmp_path / "ref.laz"), "--out", str(tmp_path / "ref"), *origin)
    assert ref.returncode == 0, ref.stderr
    r = _cli("import", "las", str(tmp_path / "far.laz"), "--out", str(tmp_path / "far"), *origin)
    assert r.returncode == 0, r.stderr[-2000:]
    ref_tiles, far_tiles = _tiles(tmp_path / "ref/sequences/00"), _tiles(tmp_path / "far/sequences/00")
    # the same tiles, points and labels byte for byte, plus the outlier's own one-point tile
    assert ref_tiles and len(far_tiles) == len(ref_tiles) + 1
    assert all(t in far_tiles for t in ref_tiles)


@pytest.mark.slow
def test_sites_command_refuses_a_far_outlier(tmp_path):
    xyz, cls = terrain()
    big, _ = with_outlier(xyz - 30.0 * np.array([1, 1, 0]), cls, FAR, FAR)
    labels = np.ones(len(big), np.uint8)
    write_bin(tmp_path / "000000.bin", big.astype(np.float32))
    write_label(tmp_path / "000000.label", labels)
    r = _cli("sites", str(tmp_path / "000000.bin"), "--labels", str(tmp_path / "000000.label"), "--vehicle", "m600")
    assert r.returncode == 2, r.stderr[-2000:]
    assert "landing-site grid would hold" in r.stderr and "Traceback" not in r.stderr
