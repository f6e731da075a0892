"""Real-data importers: LAS/LAZ (+ the ASPRS label rule), PLY/PCD, ROS1/ROS2 bags, `lzbench import`,
and the real-data dataset adapters. Every bad input must raise DataError naming the file."""

from __future__ import annotations

import json
import re
import sqlite3
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from lzbench.errors import DataError
from lzbench.io.asprs import AsprsLabelRule, height_above_ground
from lzbench.io.las import read_las, split_tiles, write_las
from lzbench.types import LZ, NON_LZ, UNLABELED, PointCloud

DATA = Path(__file__).parent / "data"
LAZ = DATA / "ign_lidarhd_77050_627755_suburban.laz"
# README.md in tests/data: class counts of the IGN LiDAR HD tile
TILE_CLASSES = {0: 13, 1: 2047, 2: 21172, 3: 226, 4: 1227, 5: 30392, 6: 29447}

try:
    import open3d  # noqa: F401

    HAVE_O3D = True
except ImportError:  # open3d's wheel needs the system library libusb-1.0
    HAVE_O3D = False
needs_o3d = pytest.mark.skipif(not HAVE_O3D, reason="open3d cannot be imported (apt-get install libusb-1.0-0)")


@pytest.fixture(scope="module")
def tile() -> PointCloud:
    return read_las(LAZ)


# ---- LAS/LAZ reading ---------------------------------------------------------------------------------
def test_real_laz_tile_counts_extent_and_origin(tile):
    import laspy

    assert len(tile) == 84_524
    classes, counts = np.unique(tile.materials, return_counts=True)
    assert dict(zip(classes.tolist(), counts.tolist())) == TILE_CLASSES
    np.testing.assert_array_equal(tile.origin, [770_500.0, 6_277_500.0, 0.0])
    assert tile.xyz.dtype == np.float32
    np.testing.assert_allclose(tile.xyz.min(axis=0), [0.0, 0.0, 20.25], atol=1e-4)
    np.testing.assert_allclose(tile.xyz.max(axis=0), [50.0, 50.0, 43.49], atol=1e-4)
    las = laspy.read(LAZ)
    world = tile.xyz.astype(np.float64) + tile.origin
    # float32 local coordinates reproduce the centimetre-quantised world coordinates
    assert np.abs(world - np.column_stack([las.x, las.y, las.z])).max() < 1e-4
    np.testing.assert_allclose(tile.intensity, np.asarray(las.intensity) / 65535.0, rtol=1e-6)


def test_chunked_read_equals_single_read(tile):
    small = read_las(LAZ, chunk_size=7_000)  # 13 chunks
    np.testing.assert_array_equal(small.xyz, tile.xyz)
    np.testing.assert_array_equal(small.materials, tile.materials)
    np.testing.assert_array_equal(small.intensity, tile.intensity)


def test_explicit_origin_and_two_files_share_one_frame(tmp_path, tile):
    other = tmp_path / "east.laz"
    world = tile.xyz[:100].astype(np.float64) + tile.origin + [100.0, 0.0, 0.0]
    write_las(other, world, classification=np.full(100, 2))
    both = read_las([LAZ, other])
    assert len(both) == 84_624
    np.testing.assert_array_equal(both.origin, tile.origin)
    np.testing.assert_allclose(both.xyz[-100:], tile.xyz[:100] + np.float32([100, 0, 0]), atol=1e-3)
    shifted = read_las(LAZ, origin=[770_000.0, 6_277_000.0, 10.0])
    np.testing.assert_allclose(shifted.xyz.min(axis=0), [500.0, 500.0, 10.25], atol=1e-3)


def test_withheld_points_are_dropped(tmp_path):
    import laspy

    path = tmp_path / "w.las"
    write_las(path, np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), classification=[2, 2, 2])
    las = laspy.read(path)
    las.withheld = np.array([False, True, False])
    las.write(path)
    assert len(read_las(path)) == 2
    assert len(read_las(path, drop_withheld=False)) == 3


@pytest.mark.parametrize("damage", ["truncated", "garbage", "header-only", "zeroed"])
def test_corrupt_laz_raises_data_error_naming_the_file(tmp_path, damage):
    data = LAZ.read_bytes()
    bad = {
        "truncated": data[: len(data) // 2],
        "garbage": b"not a las file " * 40,
        "header-only": data[:200],
        "zeroed": data[:5000] + bytes(1000) + data[6000:],
    }[damage]
    path = tmp_path / f"{damage}.laz"
    path.write_bytes(bad)
    with pytest.raises(DataError) as err:
        read_las(path)
    assert str(path) in str(err.value)


def test_missing_and_empty_las(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        read_las(tmp_path / "absent.laz")
    empty = tmp_path / "empty.las"
    write_las(empty, np.zeros((0, 3)))
    with pytest.raises(DataError, match="no points"):
        read_las(empty)


# ---- the ASPRS rule ----------------------------------------------------------------------------------
def _fake_prelabel(geometric: np.ndarray, monkeypatch) -> list:
    """Replace prelabel by a stub returning fixed geometric labels (all LZ when the number of points
    differs from the fixture's), to test the class logic alone."""
    calls: list = []

    def prelabel(xyz, **kw):
        calls.append((len(xyz), kw))
        return geometric.copy() if len(xyz) == len(geometric) else np.full(len(xyz), LZ, np.uint8)

    monkeypatch.setitem(sys.modules, "lzbench.pipeline.prelabel", types.SimpleNamespace(prelabel=prelabel))
    return calls


# the earlier default, kept as a named option: prelabel's 3 m patches, with road surface landable
PATCH_RULE = {"geometry": "prelabel", "landable_classes": (2, 11)}


def test_prelabel_geometry_combines_class_and_geometry(monkeypatch):
    # ground, road, ground(geom unsafe), ground(geom unknown), building(flat), water, low veg 0.1 m,
    # veg 1 m, high veg, unassigned, never classified, bridge, wire, tower, rail, user 64, noise, noise
    classes = np.array([2, 11, 2, 2, 6, 9, 3, 3, 5, 1, 0, 17, 13, 15, 10, 64, 7, 18])
    z = np.zeros(len(classes))
    z[6], z[7], z[8] = 0.1, 1.0, 8.0  # vegetation heights: grass, a shrub, a tree
    xyz = np.column_stack([np.zeros(len(classes)), np.zeros(len(classes)), z])  # one ground cell for all
    kept = 16  # the two noise points do not reach prelabel
    geometric = np.array([LZ, LZ, NON_LZ, UNLABELED] + [LZ] * (kept - 4), np.uint8)
    calls = _fake_prelabel(geometric, monkeypatch)
    labels = AsprsLabelRule(**PATCH_RULE).apply(xyz, classes)
    expected = [LZ, LZ, NON_LZ, NON_LZ, NON_LZ, NON_LZ, LZ, NON_LZ] + [NON_LZ] * 8 + [UNLABELED] * 2
    np.testing.assert_array_equal(labels, expected)
    assert calls[0][0] == kept and calls[0][1]["origin"] == (0.0, 0.0)
    # unknown="ignore": a landable point in a sparse patch becomes 0 instead of non-LZ
    labels = AsprsLabelRule(**PATCH_RULE, unknown="ignore").apply(xyz, classes)
    assert labels[3] == UNLABELED and labels[2] == NON_LZ
    # no vegetation allowance: the 0.1 m vegetation point is non-LZ too
    assert AsprsLabelRule(**PATCH_RULE, low_vegetation_m=0.0).apply(xyz, classes)[6] == NON_LZ
    # configurable classes: treat 9 as ignored and 6 as landable
    labels = AsprsLabelRule(geometry="prelabel", landable_classes=(2, 11, 6), ignore_classes=(7, 18, 9)).apply(
        xyz, classes
    )
    assert labels[4] == LZ and labels[5] == UNLABELED


# (class, height above the ground, own label, keeps its clearance) for one point on flat ground
WINDOW_CASES = [
    (2, 0.0, LZ, False),  # ground
    (11, 0.0, NON_LZ, True),  # road surface: not landable by default, an obstacle at ground level
    (6, 0.0, NON_LZ, True),  # building
    (9, 0.0, NON_LZ, True),  # water
    (17, 0.0, NON_LZ, True),  # bridge deck
    (3, 0.1, LZ, False),  # vegetation under 0.3 m counts as ground
    (3, 1.0, NON_LZ, True),  # a shrub
    (5, 0.3, NON_LZ, True),  # vegetation at the limit is not low
    (1, 0.0, NON_LZ, False),  # a stray unassigned point lying on the ground
    (1, 1.5, NON_LZ, True),  # a car-high unassigned point
    (0, 0.0, NON_LZ, False),  # never classified, on the ground
    (64, 2.0, NON_LZ, True),  # a user-defined structure (pole)
    (7, 30.0, UNLABELED, False),  # noise: ignored, no effect on the geometry
]


def test_window_geometry_combines_class_and_geometry():
    """The default rule on flat ground with one point of each class 8 m apart: its own label, and
    whether the ground around it keeps the 1.5 m clearance. Distances are between 0.5 m cells, so a
    ground point within 1.5 - 0.71 m of an obstacle is surely non-LZ, one beyond 1.5 + 0.71 m surely LZ."""
    ys, xs = np.mgrid[0:48:0.25, 0:40:0.25]
    xyz = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    classes = np.full(len(xyz), 2, np.uint8)
    spots = [(x, y) for y in (8.0, 16.0, 24.0, 32.0) for x in (8.0, 16.0, 24.0, 32.0)][: len(WINDOW_CASES)]
    dist = np.stack([np.hypot(xyz[:, 0] - x, xyz[:, 1] - y) for x, y in spots])
    at = dist.argmin(axis=1)
    for k, (c, h, _, _) in enumerate(WINDOW_CASES):
        classes[at[k]] = c
        xyz[at[k], 2] = h
    rule = AsprsLabelRule()
    labels = rule.apply(xyz, classes)
    others = np.ones(len(xyz), bool)
    others[at] = False
    for k, (c, h, own, obstacle) in enumerate(WINDOW_CASES):
        assert labels[at[k]] == own, (c, h)
        ring = others & (dist[k] < 1.5 - 0.5 * np.sqrt(2) * 0.5)
        assert ring.any() and np.all(labels[ring] == (NON_LZ if obstacle else LZ)), (c, h)
    clear = others & np.all(dist > 1.5 + np.sqrt(0.5), axis=0)
    assert np.all(labels[clear] == LZ)
    # road surface landable again: no obstacle, LZ itself
    road = int(at[1])
    assert AsprsLabelRule(landable_classes=(2, 11)).apply(xyz, classes)[road] == LZ
    # clearance 0: the ground next to the water (outside its 0.5 m cell, which holds it) is LZ
    near_water = others & (dist[3] > 0.75) & (dist[3] < 1.0)
    assert near_water.any() and np.all(labels[near_water] == NON_LZ)
    assert np.all(AsprsLabelRule(clearance_m=0.0).apply(xyz, classes)[near_water] == LZ)
    # a slope limit below the ground's tilt: everything non-LZ
    tilted = xyz.copy()
    tilted[:, 2] += np.tan(np.radians(4.0)) * tilted[:, 0]
    assert (AsprsLabelRule().apply(tilted, classes) == LZ).sum() > 0.5 * len(xyz)
    assert not (AsprsLabelRule(max_slope_deg=3.0).apply(tilted, classes) == LZ).any()
    # a sparse cloud: every window holds 15 points or fewer, unknown
    sparse = np.column_stack([np.arange(0, 40, 2.0), np.zeros(20), np.zeros(20)])
    got = AsprsLabelRule().apply(sparse, np.full(20, 2))
    assert np.all(got == NON_LZ)
    assert np.all(AsprsLabelRule(unknown="ignore").apply(sparse, np.full(20, 2)) == UNLABELED)
    assert np.all(AsprsLabelRule(min_points=0).apply(sparse, np.full(20, 2)) == LZ)


def test_rule_defaults_are_the_synthetic_rules():
    """One owner of the numbers: lzbench.pipeline.lzrule's constants are the defaults of both rules."""
    from lzbench.pipeline import lzrule
    from lzbench.sim.groundtruth import LabelRule

    rule = AsprsLabelRule()
    assert rule.geometry == "window" and rule.landable_classes == (2,)
    assert rule.label_rule() == LabelRule()
    assert (rule.max_slope_deg, rule.max_roughness_m, rule.window_m, rule.clearance_m) == (
        lzrule.MAX_SLOPE_DEG,
        lzrule.MAX_ROUGHNESS_M,
        lzrule.WINDOW_M,
        lzrule.CLEARANCE_M,
    )
    assert (rule.cell_m, rule.min_points) == (lzrule.CELL_M, lzrule.MIN_POINTS)


def test_rule_rejects_bad_configuration():
    with pytest.raises(DataError, match="unknown"):
        AsprsLabelRule(unknown="maybe")
    with pytest.raises(DataError, match="both landable and ignored"):
        AsprsLabelRule(landable_classes=(2, 7))
    with pytest.raises(DataError, match="geometry='patches'"):
        AsprsLabelRule(geometry="patches")
    for bad in (
        {"cell_m": 0.0},
        {"window_m": -3.0},
        {"max_roughness_m": float("nan")},
        {"ground_cell_m": 0},
        {"clearance_m": -1.0},
        {"max_slope_deg": 90.0},
        {"min_points": -1},
        {"min_points": 2.5},
        {"window_m": 0.5},  # under two cells of 0.5 m
    ):
        with pytest.raises(DataError, match=next(iter(bad)).split("_")[0]):
            AsprsLabelRule(**bad)
    with pytest.raises(DataError, match="need geometry='prelabel'"):
        AsprsLabelRule(prelabel={"max_std": 0.2})
    rule = AsprsLabelRule(low_vegetation_m=0.5, ignore_classes=(7, 18, 65, 66), max_slope_deg=8.0, clearance_m=1.0)
    assert AsprsLabelRule.from_dict(rule.to_dict()) == rule
    patches = AsprsLabelRule(**PATCH_RULE, prelabel={"max_std": 0.2})
    assert AsprsLabelRule.from_dict(patches.to_dict()) == patches
    assert "prelabel()" in patches.to_dict()["description"] and "clearance_m" in rule.to_dict()["description"]
    # a record written before the window geometry existed was labelled by prelabel's patches
    legacy = {k: v for k, v in patches.to_dict().items() if k in ("landable_classes", "prelabel", "unknown")}
    assert AsprsLabelRule.from_dict(legacy).geometry == "prelabel"


def test_height_above_ground_fills_cells_without_ground():
    # ground at z=10 in the cell x in [0, 1); vegetation at x=3.5 (no ground there) at z=10.2 and 12
    xyz = np.array([[0.5, 0.5, 10.0], [0.2, 0.2, 10.4], [3.5, 0.5, 10.2], [3.5, 0.5, 12.0]])
    ground = np.array([True, False, False, False])
    np.testing.assert_allclose(height_above_ground(xyz, ground, cell=1.0), [0.0, 0.4, 0.2, 2.0])
    assert np.isinf(height_above_ground(xyz, np.zeros(4, bool))).all()


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """A 0.25 m grid: flat ground x in [0, 12), a flat roof (class 6) x in [15, 24) at 6 m, flat water
    x in [27, 36), a 30-degree ground bank x in [39, 48); y in [0, 12); 10 noise points at 100 m."""
    g = np.arange(0, 12, 0.25) + 0.125
    gx, gy = np.meshgrid(g, g, indexing="ij")
    gx, gy = gx.ravel(), gy.ravel()
    parts = [(np.column_stack([gx, gy, np.zeros_like(gx)]), 2)]
    rx, ry = np.meshgrid(np.arange(15, 24, 0.25) + 0.125, g, indexing="ij")
    parts.append((np.column_stack([rx.ravel(), ry.ravel(), np.full(rx.size, 6.0)]), 6))
    parts.append((np.column_stack([gx + 27, gy, np.zeros_like(gx)]), 9))
    parts.append((np.column_stack([gx + 39, gy, np.tan(np.radians(30)) * gx]), 2))
    parts.append((np.column_stack([np.full(10, 5.0), np.full(10, 5.0), np.full(10, 100.0)]), 7))
    xyz = np.concatenate([p for p, _ in parts])
    cls = np.concatenate([np.full(len(p), c) for p, c in parts])
    return xyz, cls


def test_rule_with_the_real_prelabel_on_a_known_scene():
    pytest.importorskip("lzbench.pipeline.prelabel")
    xyz, cls = _scene()
    labels = AsprsLabelRule(**PATCH_RULE).apply(xyz, cls)
    n = 48 * 48  # points per 12 x 12 m region
    assert np.bincount(labels, minlength=3).tolist() == [10, n, 3 * n + 36 * 48 - n]
    np.testing.assert_array_equal(labels[:n], LZ)  # flat ground: LZ
    np.testing.assert_array_equal(labels[n : n + 36 * 48], NON_LZ)  # flat roof: non-LZ even when flat
    np.testing.assert_array_equal(labels[n + 36 * 48 : 2 * n + 36 * 48], NON_LZ)  # water
    np.testing.assert_array_equal(labels[2 * n + 36 * 48 : -10], NON_LZ)  # steep bank
    np.testing.assert_array_equal(labels[-10:], UNLABELED)  # noise


def test_window_rule_on_a_known_scene():
    """The default rule on the same scene. The 3 m gap between the ground (x < 12) and the roof
    (x >= 15) has no points: its cells take the nearest cell's height, so the surface steps up 6 m
    half way across (x = 13.5). The windows (half width 1.5 m) of the cells centred from 12.25 on
    reach the step and fail, and 1.5 m of clearance from them leaves the ground at x < 10.5 LZ."""
    xyz, cls = _scene()
    labels = AsprsLabelRule().apply(xyz, cls)
    n = 48 * 48
    ground = labels[:n]
    np.testing.assert_array_equal(ground[xyz[:n, 0] < 10.5], LZ)
    np.testing.assert_array_equal(ground[xyz[:n, 0] > 10.5], NON_LZ)
    np.testing.assert_array_equal(labels[n:-10], NON_LZ)  # roof, water and the steep bank
    np.testing.assert_array_equal(labels[-10:], UNLABELED)  # noise
    # the gap is what makes the ground's edge non-LZ: the ground alone is LZ to its edges
    alone = AsprsLabelRule().apply(xyz[:n], cls[:n])
    np.testing.assert_array_equal(alone, LZ)


def test_rule_on_the_real_tile(tile):
    pytest.importorskip("lzbench.pipeline.prelabel")
    labels = AsprsLabelRule().apply(tile.xyz, tile.materials)
    cls = tile.materials
    assert (labels[np.isin(cls, (0, 1, 4, 5, 6))] == NON_LZ).all()  # unclassified, veg, buildings
    assert set(np.unique(cls[labels == LZ]).tolist()) <= {2, 3}
    lz = int((labels == LZ).sum())
    assert 0 < lz < TILE_CLASSES[2] + TILE_CLASSES[3]
    assert (labels == UNLABELED).sum() == 0  # no noise classes in this tile, and no sparse ground patch
    # geometry matters: fewer LZ points than ground points (walls, trees and banks spoil patches)
    assert lz < 0.5 * TILE_CLASSES[2]


# ---- tiling ------------------------------------------------------------------------------------------
def test_split_tiles_partitions_and_orders_boustrophedon(tile):
    tiles = split_tiles(tile, tile_size=20.0)
    assert sum(len(t.cloud) for t in tiles) == len(tile)
    ij = np.floor(tile.xyz[:, :2].astype(np.float64) / 20.0).astype(int)
    assert len(tiles) == len(np.unique(ij, axis=0)) == 9
    assert [t.ij for t in tiles] == [(0, 0), (1, 0), (2, 0), (2, 1), (1, 1), (0, 1), (0, 2), (1, 2), (2, 2)]
    for t in tiles:
        centre = (np.array(t.ij) + 0.5) * 20.0
        np.testing.assert_array_equal(t.pose[:2, 3], centre)
        assert (np.abs(t.cloud.xyz[:, :2]) <= 10.0).all()
        np.testing.assert_array_equal(t.cloud.origin, tile.origin + [*centre, 0.0])
        assert len(t.cloud) == int((ij == t.ij).all(axis=1).sum())
    whole = split_tiles(tile, tile_size=0)
    assert len(whole) == 1 and len(whole[0].cloud) == len(tile)
    np.testing.assert_array_equal(whole[0].pose[:3, 3], [25.0, 25.0, 0.0])
    assert len(split_tiles(tile, 20.0, min_points=10_000)) < 9


# ---- PLY / PCD ---------------------------------------------------------------------------------------
def _cloud(n: int = 40, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    return PointCloud(
        xyz=rng.uniform(-20, 20, (n, 3)).astype(np.float32),
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        labels=rng.integers(0, 3, n).astype(np.uint8),
    )


@needs_o3d
@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
@pytest.mark.parametrize("ascii", [False, True])
def test_point_file_round_trip_keeps_intensity_and_labels(tmp_path, suffix, ascii):
    from lzbench.io.pointfiles import read_point_file, write_point_file

    cloud = _cloud()
    path = tmp_path / f"c{suffix}"
    write_point_file(path, cloud, ascii=ascii)
    back = read_point_file(path)
    np.testing.assert_allclose(back.xyz, cloud.xyz, atol=1e-4)
    np.testing.assert_allclose(back.intensity, cloud.intensity, atol=1e-6)
    np.testing.assert_array_equal(back.labels, cloud.labels)
    np.testing.assert_array_equal(back.origin, 0.0)
    write_point_file(path, cloud, label_ids="semantickitti")  # 0/44/70 on disk, detected as such
    np.testing.assert_array_equal(read_point_file(path).labels, cloud.labels)


@needs_o3d
def test_point_file_far_coordinates_get_a_local_origin(tmp_path):
    from lzbench.io.pointfiles import read_point_file, write_point_file

    cloud = _cloud()
    cloud.origin = np.array([650_000.25, 5_250_000.75, 0.0])
    path = tmp_path / "utm.pcd"
    write_point_file(path, cloud, world=True)
    back = read_point_file(path)
    world = cloud.xyz.astype(np.float64) + cloud.origin
    np.testing.assert_array_equal(back.origin, np.floor([world[:, 0].min(), world[:, 1].min(), 0.0]))
    np.testing.assert_allclose(back.xyz.astype(np.float64) + back.origin, world, atol=1e-3)


def test_label_id_conventions():
    from lzbench.io.pointfiles import convert_label_ids

    np.testing.assert_array_equal(convert_label_ids(np.array([0, 44, 70, 44])), [0, LZ, NON_LZ, LZ])
    np.testing.assert_array_equal(convert_label_ids(np.array([0, 1, 2])), [0, LZ, NON_LZ])
    np.testing.assert_array_equal(convert_label_ids(np.array([0, 1, 1]), "binary"), [NON_LZ, LZ, LZ])
    with pytest.raises(DataError, match="neither internal"):
        convert_label_ids(np.array([0, 3, 5]), source="x.pcd")
    with pytest.raises(DataError, match="not binary"):
        convert_label_ids(np.array([0, 2]), "binary")
    with pytest.raises(DataError, match="whole numbers"):
        convert_label_ids(np.array([0.5, 1.0]))


@needs_o3d
def test_point_file_labels_from_text_file(tmp_path):
    from lzbench.io.pointfiles import read_point_file, write_point_file

    cloud = _cloud(n=6)
    cloud.labels = None
    path = tmp_path / "holyrood.pcd"
    write_point_file(path, cloud)
    txt = tmp_path / "holyrood_labels.txt"
    txt.write_text("1\n0\n1\n1\n0\n0\n")
    back = read_point_file(path, labels_txt=txt, label_ids="binary")
    np.testing.assert_array_equal(back.labels, [LZ, NON_LZ, LZ, LZ, NON_LZ, NON_LZ])
    txt.write_text("1\n0\n")
    with pytest.raises(DataError, match="2 labels for a cloud of 6 points"):
        read_point_file(path, labels_txt=txt, label_ids="binary")


@needs_o3d
@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_point_file_nan_points(tmp_path, suffix):
    from lzbench.io.pointfiles import read_point_file, write_point_file

    cloud = _cloud(n=10)
    cloud.xyz[[2, 7], 1] = np.nan
    path = tmp_path / f"nan{suffix}"
    write_point_file(path, cloud)
    with pytest.raises(DataError, match="2 points have NaN/inf coordinates .first at index 2"):
        read_point_file(path)
    back = read_point_file(path, nan="drop")
    assert len(back) == 8
    np.testing.assert_array_equal(back.labels, np.delete(cloud.labels, [2, 7]))


@needs_o3d
@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_point_file_bad_inputs(tmp_path, suffix):
    from lzbench.io.pointfiles import read_point_file, write_point_file

    path = tmp_path / f"c{suffix}"
    write_point_file(path, _cloud(n=200))
    data = path.read_bytes()
    trunc = tmp_path / f"trunc{suffix}"
    trunc.write_bytes(data[:-100])
    with pytest.raises(DataError, match="truncated") as err:
        read_point_file(trunc)
    assert str(trunc) in str(err.value)
    garbage = tmp_path / f"garbage{suffix}"
    garbage.write_bytes(b"\x00garbage\n" * 20)
    with pytest.raises(DataError):
        read_point_file(garbage)
    with pytest.raises(DataError, match="no such file"):
        read_point_file(tmp_path / f"absent{suffix}")
    with pytest.raises(DataError, match="no label field 'semantic_id'"):
        read_point_file(path, label_field="semantic_id")
    with pytest.raises(DataError, match="unknown point-file suffix"):
        read_point_file(tmp_path / "c.xyz")


# ---- ROS bags ----------------------------------------------------------------------------------------
PC2_LAYOUT = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("ring", 20, 4), ("time", 24, 7)]


def _store(ros2: bool):
    from lzbench.io.rosbag import default_typestore

    return default_typestore(ros2)


def _header(s, t: float, ros2: bool, frame: str = "sensor"):
    stamp = s.types["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
    h = s.types["std_msgs/msg/Header"]
    return h(stamp=stamp, frame_id=frame) if ros2 else h(seq=0, stamp=stamp, frame_id=frame)


def _pc2(s, t, ros2, xyz, intensity, ring, time, layout=PC2_LAYOUT, point_step=32, data_trim=0):
    pf, pc2 = s.types["sensor_msgs/msg/PointField"], s.types["sensor_msgs/msg/PointCloud2"]
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
            "offsets": [0, 4, 8, 16, 20, 24],
            "itemsize": 32,
        }
    )
    rec = np.zeros(len(xyz), dt)
    rec["x"], rec["y"], rec["z"] = np.asarray(xyz).T
    rec["intensity"], rec["ring"], rec["time"] = intensity, ring, time
    data = np.frombuffer(rec.tobytes(), np.uint8)
    data = data[: len(data) - data_trim]
    return pc2(
        header=_header(s, t, ros2),
        height=1,
        width=len(xyz),
        fields=[pf(name=n, offset=o, datatype=d, count=1) for n, o, d in layout],
        is_bigendian=False,
        point_step=point_step,
        row_step=point_step * len(xyz),
        data=data,
        is_dense=False,
    )


def _odom(s, t, ros2, pos, quat=(0.0, 0.0, 0.0, 1.0)):
    T = s.types
    vec = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=pos[0], y=pos[1], z=pos[2]),
        orientation=T["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
    )
    return T["nav_msgs/msg/Odometry"](
        header=_header(s, t, ros2, "odom"),
        child_frame_id="base",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec, angular=vec), covariance=np.zeros(36)
        ),
    )


def _livox(s, t, ros2, xyz, refl, line, offset_ns, point_num=None):
    T = s.types
    cp = T["livox_ros_driver/msg/CustomPoint"]
    pts = [
        cp(offset_time=int(o), x=float(a), y=float(b), z=float(c), reflectivity=int(r), tag=0, line=int(ln))
        for (a, b, c), r, ln, o in zip(xyz, refl, line, offset_ns)
    ]
    return T["livox_ros_driver/msg/CustomMsg"](
        header=_header(s, t, ros2, "livox"),
        timebase=int(round(t * 1e9)),
        point_num=len(pts) if point_num is None else point_num,
        lidar_id=0,
        rsvd=np.zeros(3, np.uint8),
        points=pts,
    )


def _write_bag(path: Path, ros2: bool, msgs: list) -> Path:
    s = _store(ros2)
    if ros2:
        from rosbags.rosbag2 import Writer

        writer = Writer(path, version=9)
    else:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    conns: dict = {}
    with writer:
        for topic, typ, t, msg in sorted(msgs, key=lambda m: m[2]):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=s)
            raw = s.serialize_cdr(msg, typ) if ros2 else s.serialize_ros1(msg, typ)
            writer.write(conns[topic], int(round(t * 1e9)), raw)
    return path


SCAN_T = (100.0, 100.1, 100.2)


def _scene_bag(tmp_path: Path, ros2: bool, nan_rows=(), extra_msgs=()) -> tuple[Path, list[np.ndarray]]:
    """Three 50-point scans on both a PointCloud2 and a Livox topic, odometry at 99.9..100.7 s moving
    at 10 m/s along x at 50 m height."""
    s = _store(ros2)
    rng = np.random.default_rng(1)
    msgs, clouds = [], []
    for t in SCAN_T:
        xyz = rng.uniform(-5, 5, (50, 3))
        xyz[list(nan_rows)] = np.nan
        clouds.append(xyz)
        msgs.append(
            (
                "/velodyne_points",
                "sensor_msgs/msg/PointCloud2",
                t,
                _pc2(s, t, ros2, xyz, np.arange(50) * 5.0, np.arange(50) % 16, np.linspace(0.0, 0.09, 50)),
            )
        )
        msgs.append(
            (
                "/livox/lidar",
                "livox_ros_driver/msg/CustomMsg",
                t,
                _livox(
                    s, t, ros2, np.nan_to_num(xyz, nan=0.0), np.arange(50) * 5, np.arange(50) % 6, np.arange(50) * 1000
                ),
            )
        )
    for k in range(5):
        t = 99.9 + 0.2 * k
        msgs.append(("/odom", "nav_msgs/msg/Odometry", t, _odom(s, t, ros2, (10.0 * (t - 100.0), 0.0, 50.0))))
    msgs.extend(extra_msgs)
    return _write_bag(tmp_path / ("ros2" if ros2 else "ros1.bag"), ros2, msgs), clouds


@pytest.mark.parametrize("ros2", [False, True], ids=["ros1", "ros2"])
def test_bag_pointcloud2_frames_fields_and_interpolated_poses(tmp_path, ros2):
    from lzbench.io.rosbag import BagScans

    path, clouds = _scene_bag(tmp_path, ros2)
    scans = BagScans(path)  # defaults: /velodyne_points, the only pose topic /odom
    frames = list(scans.frames())
    assert scans.cloud_topic == "/velodyne_points" and scans.pose_topic == "/odom"
    assert [f.index for f in frames] == [0, 1, 2]
    for f, xyz, t in zip(frames, clouds, SCAN_T):
        np.testing.assert_allclose(f.cloud.xyz, xyz, atol=1e-6)
        np.testing.assert_allclose(f.cloud.intensity, np.arange(50) * 5.0 / 255.0, rtol=1e-6)
        np.testing.assert_array_equal(f.cloud.ring, np.arange(50) % 16)
        np.testing.assert_allclose(f.cloud.time, np.linspace(0.0, 0.09, 50), atol=1e-6)
        assert f.stamp == pytest.approx(t)
        np.testing.assert_allclose(f.pose[:3, 3], [10.0 * (t - 100.0), 0.0, 50.0], atol=1e-6)
        np.testing.assert_allclose(f.end_pose[:3, 3], [10.0 * (t + 0.09 - 100.0), 0.0, 50.0], atol=1e-5)
    assert scans.stats["frames"] == 3 and scans.stats["points"] == 150


@pytest.mark.parametrize("ros2", [False, True], ids=["ros1", "ros2"])
def test_bag_livox_custom_msg_decoded_from_bytes(tmp_path, ros2):
    from lzbench.io.rosbag import BagScans, _livox_slow, decode_livox_raw

    path, clouds = _scene_bag(tmp_path, ros2)
    frames = list(BagScans(path, cloud_topic="/livox/lidar").frames())
    assert len(frames) == 3
    for f, xyz, t in zip(frames, clouds, SCAN_T):
        np.testing.assert_allclose(f.cloud.xyz, xyz, atol=1e-6)
        np.testing.assert_array_equal(f.cloud.ring, np.arange(50) % 6)
        np.testing.assert_allclose(f.cloud.intensity, np.arange(50) * 5 / 255.0, rtol=1e-6)
        np.testing.assert_allclose(f.cloud.time, np.arange(50) * 1e-6, atol=1e-9)
        np.testing.assert_allclose(f.pose[:3, 3], [10.0 * (t - 100.0), 0.0, 50.0], atol=1e-6)
    # the byte-level decoder agrees with rosbags' own (per-object) deserialisation
    s = _store(ros2)
    msg = _livox(s, 5.5, ros2, clouds[0], np.arange(50), np.arange(50) % 6, np.arange(50) * 7)
    typ = "livox_ros_driver/msg/CustomMsg"
    raw = s.serialize_cdr(msg, typ) if ros2 else s.serialize_ros1(msg, typ)
    meta, pts = decode_livox_raw(raw, typ, s, cdr=ros2)
    meta_slow, slow = _livox_slow(s.deserialize_cdr(raw, typ) if ros2 else s.deserialize_ros1(raw, typ))
    assert meta == meta_slow == {"timebase": 5_500_000_000, "point_num": 50, "stamp_ns": 5_500_000_000}
    for name in ("offset_time", "x", "y", "z", "reflectivity", "line"):
        np.testing.assert_array_equal(pts[name].astype(np.float64), slow[name])


def test_ros2_bag_without_embedded_definitions_uses_registered_livox_type(tmp_path):
    """Pre-Iron ROS2 bags embed no message definitions: the Livox type comes from our .msg text."""
    from lzbench.io.rosbag import BagScans

    path, clouds = _scene_bag(tmp_path, True)
    db = next(path.glob("*.db3"))
    with sqlite3.connect(db) as con:
        con.execute("delete from message_definitions")
    meta = (path / "metadata.yaml").read_text()
    meta = re.sub(r"\n\s*type_description_hash:\s*\n?\s*RIHS01_\w+", "", meta)
    meta = meta.replace("version: 9", "version: 5")
    (path / "metadata.yaml").write_text(meta)
    frames = list(BagScans(path, cloud_topic="/livox/lidar").frames())
    np.testing.assert_allclose(frames[2].cloud.xyz, clouds[2], atol=1e-6)


def test_bag_missing_or_wrong_topic_lists_the_topics(tmp_path):
    from lzbench.io.rosbag import BagScans

    path, _ = _scene_bag(tmp_path, False)
    with pytest.raises(DataError) as err:
        BagScans(path, cloud_topic="/points_raw")
    msg = str(err.value)
    assert str(path) in msg and "no topic '/points_raw'" in msg
    for topic in ("/velodyne_points", "/livox/lidar", "/odom", "nav_msgs/msg/Odometry"):
        assert topic in msg
    with pytest.raises(DataError, match="is nav_msgs/msg/Odometry, not a PointCloud2"):
        BagScans(path, cloud_topic="/odom")
    with pytest.raises(DataError, match="no topic '/gps/odom'.*/velodyne_points"):
        BagScans(path, pose_topic="/gps/odom")
    with pytest.raises(DataError, match="is sensor_msgs/msg/PointCloud2, not one of"):
        BagScans(path, pose_topic="/velodyne_points")


def test_bag_mismatched_field_counts(tmp_path):
    from lzbench.io.rosbag import BagScans

    s = _store(False)
    xyz = np.zeros((10, 3)) + 1.0
    short = _pc2(s, 1.0, False, xyz, np.ones(10), np.zeros(10), np.zeros(10), data_trim=32)
    overrun = _pc2(
        s, 1.0, False, xyz, np.ones(10), np.zeros(10), np.zeros(10), layout=[*PC2_LAYOUT[:5], ("time", 30, 7)]
    )
    livox = _livox(s, 1.0, False, xyz, np.ones(10), np.zeros(10), np.zeros(10), point_num=12)
    pc2 = ("/velodyne_points", "sensor_msgs/msg/PointCloud2")
    cases = {
        "short": (*pc2, short, "data has 288 bytes"),
        "overrun": (*pc2, overrun, "overruns point_step 32"),
        "livox": ("/livox/lidar", "livox_ros_driver/msg/CustomMsg", livox, "point_num 12 but 10 points"),
    }
    for name, (topic, typ, msg, problem) in cases.items():
        path = _write_bag(tmp_path / f"{name}.bag", False, [(topic, typ, 1.0, msg)])
        with pytest.raises(DataError, match=problem) as err:
            list(BagScans(path, pose_topic="none").frames())
        assert f"{path} [{topic} message 0]" in str(err.value)


def test_bag_nan_points_dropped_or_refused(tmp_path):
    from lzbench.io.rosbag import BagScans

    path, clouds = _scene_bag(tmp_path, False, nan_rows=(3, 4, 5))
    scans = BagScans(path)
    frames = list(scans.frames())
    assert [len(f.cloud) for f in frames] == [47, 47, 47]
    assert scans.stats["dropped_nan"] == 9
    np.testing.assert_allclose(frames[0].cloud.xyz, np.delete(clouds[0], [3, 4, 5], axis=0), atol=1e-6)
    with pytest.raises(DataError, match="3 points have NaN/inf"):
        list(BagScans(path, nan="error").frames())
    # the Livox topic carries those points as (0, 0, 0): no return, dropped as at the sensor origin
    livox = BagScans(path, cloud_topic="/livox/lidar")
    assert [len(f.cloud) for f in livox.frames()] == [47, 47, 47]
    assert livox.stats["dropped_origin"] == 9


def test_bag_scans_outside_the_pose_range_are_dropped_and_empty_result_is_an_error(tmp_path):
    from lzbench.io.rosbag import BagScans

    s = _store(False)
    xyz = np.ones((5, 3))
    msgs = [
        (
            "/velodyne_points",
            "sensor_msgs/msg/PointCloud2",
            t,
            _pc2(s, t, False, xyz, np.ones(5), np.zeros(5), np.zeros(5)),
        )
        for t in (1.0, 2.0, 3.0)
    ]
    msgs += [("/odom", "nav_msgs/msg/Odometry", t, _odom(s, t, False, (t, 0.0, 0.0))) for t in (1.5, 2.5)]
    path = _write_bag(tmp_path / "gap.bag", False, msgs)
    scans = BagScans(path)
    frames = list(scans.frames())
    assert len(frames) == 1 and frames[0].stamp == pytest.approx(2.0)
    np.testing.assert_allclose(frames[0].pose[:3, 3], [2.0, 0.0, 0.0])
    assert scans.stats["dropped_no_pose"] == 2
    late = [m for m in msgs if m[1] != "nav_msgs/msg/Odometry"] + [
        ("/odom", "nav_msgs/msg/Odometry", 9.0, _odom(s, 9.0, False, (0.0, 0.0, 0.0)))
    ]
    path = _write_bag(tmp_path / "late.bag", False, late)
    with pytest.raises(DataError, match="no usable scans.*3 outside the pose time range"):
        list(BagScans(path).frames())
    assert len(list(BagScans(path, pose_topic="none").frames())) == 3


def test_pose_interpolation_slerps_rotation():
    from scipy.spatial.transform import Rotation

    from lzbench.io.rosbag import PoseInterpolator

    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    poses[1, :3, 3] = [4.0, 2.0, 0.0]
    interp = PoseInterpolator(np.array([0.0, 2.0]), poses)
    mid = interp.at(1.0)[0]
    np.testing.assert_allclose(Rotation.from_matrix(mid[:3, :3]).as_euler("zyx", degrees=True), [45, 0, 0], atol=1e-9)
    np.testing.assert_allclose(mid[:3, 3], [2.0, 1.0, 0.0])
    np.testing.assert_array_equal(
        interp.covers(np.array([-0.1, 0.0, 2.0, 2.04, 2.1]), 0.05), [False, True, True, True, False]
    )


def test_corrupt_bag_is_a_data_error(tmp_path):
    from lzbench.io.rosbag import BagScans

    path, _ = _scene_bag(tmp_path, False)
    bad = tmp_path / "trunc.bag"
    bad.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(DataError, match="not a readable ROS bag") as err:
        BagScans(bad)
    assert str(bad) in str(err.value)
    with pytest.raises(DataError, match="no such bag"):
        BagScans(tmp_path / "absent.bag")


# ---- lzbench import ----------------------------------------------------------------------------------
def _cli(*argv: str) -> int:
    from lzbench.cli import main

    return main(list(argv))


def test_import_las_writes_a_semantickitti_tree_readable_as_a_dataset(tmp_path, tile, capsys):
    pytest.importorskip("lzbench.pipeline.prelabel")
    from lzbench.io.semantickitti import read_label
    from lzbench.registry import create_dataset

    out = tmp_path / "suburb"
    assert (
        _cli(
            "import",
            "laz",
            str(LAZ),
            "--out",
            str(out),
            "--tile-size",
            "25",
            "--splits",
            "train=00",
            "--splits",
            "val=00",
        )
        == 0
    )
    # 2 x 2 tiles of 25 m, plus thin tiles for the points on the x = 50 m and y = 50 m edges
    assert "imported 84,524 points as 8 scans" in capsys.readouterr().out
    seq = out / "sequences" / "00"
    assert len(list((seq / "velodyne").glob("*.bin"))) == 8
    assert len(list((seq / "labels").glob("*.label"))) == 8
    assert len(list((seq / "materials").glob("*.bin"))) == 8
    info = json.loads((out / "dataset.json").read_text())
    assert info["kind"] == "real" and info["format"] == "las"
    assert info["origin"] == [770500.0, 6277500.0, 0.0]
    assert info["source"] == [str(LAZ.resolve())]
    assert info["label_rule"]["rule"] == "asprs" and info["label_rule"]["landable_classes"] == [2]
    assert info["label_rule"]["geometry"] == "window"  # the synthetic ground truth's definition (lzrule)
    assert info["materials"]["6"] == {"name": "building", "landable": False}
    assert info["sequences"]["00"]["classes"] == {str(k): v for k, v in TILE_CLASSES.items()}
    assert info["splits"] == {"train": ["00"], "val": ["00"]}
    assert (out / "labels.yaml").read_text().startswith("name:")
    raw = np.fromfile(next((seq / "labels").glob("*.label")), np.uint32)
    assert set(np.unique(raw).tolist()) <= {0, 44, 70}
    ds = create_dataset(f"semantickitti:{out}")
    assert ds.kind == "real"
    frames = list(ds.frames("train"))
    assert sum(len(f.cloud) for f in frames) == len(tile)
    world = np.concatenate([f.cloud.xyz.astype(np.float64) + f.pose[:3, 3] for f in frames])
    np.testing.assert_allclose(np.sort(world[:, 0]), np.sort(tile.xyz[:, 0].astype(np.float64)), atol=1e-4)
    labels = np.concatenate([f.cloud.labels for f in frames])
    expected = AsprsLabelRule().apply(tile.xyz, tile.materials)
    assert np.bincount(labels, minlength=3).tolist() == np.bincount(expected, minlength=3).tolist()
    lz = info["sequences"]["00"]["labels"]["lz"]
    assert info["sequences"]["00"]["lz_share"] == pytest.approx(lz / len(tile))
    assert read_label(seq / "labels" / "000000.label").dtype == np.uint8


def test_import_refuses_to_overwrite_and_force_replaces(tmp_path, capsys):
    out = tmp_path / "d"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert _cli("import", "las", str(LAZ), "--out", str(out), "--no-labels", "--tile-size", "0") == 2
    assert "exists; use --force" in capsys.readouterr().err
    assert (out / "keep.txt").exists()
    assert _cli("import", "las", str(LAZ), "--out", str(out), "--no-labels", "--tile-size", "0", "--force") == 0
    assert not (out / "keep.txt").exists()
    assert len(list((out / "sequences" / "00" / "velodyne").glob("*.bin"))) == 1
    assert not (out / "sequences" / "00" / "labels").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # no temporary or old folders left


def test_failed_import_leaves_no_partial_output(tmp_path, capsys):
    bad = tmp_path / "bad.laz"
    bad.write_bytes(LAZ.read_bytes()[:100_000])
    out = tmp_path / "out"
    assert _cli("import", "las", str(bad), "--out", str(out), "--no-labels") == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "corrupt or truncated" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.laz"]
    # an existing dataset survives a failed --force import untouched
    out.mkdir()
    (out / "dataset.json").write_text("{}")
    assert _cli("import", "las", str(bad), "--out", str(out), "--force", "--no-labels") == 2
    assert (out / "dataset.json").read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.laz", "out"]


def test_import_bag_and_append_a_second_sequence(tmp_path):
    from lzbench.io.semantickitti import read_poses
    from lzbench.registry import create_dataset

    bag, clouds = _scene_bag(tmp_path, False)
    out = tmp_path / "mun"
    assert _cli("import", "bag", str(bag), "--out", str(out), "--every", "2") == 0
    assert (
        _cli(
            "import",
            "bag",
            str(bag),
            "--out",
            str(out),
            "--append",
            "--sequence",
            "01",
            "--cloud-topic",
            "/livox/lidar",
            "--max-frames",
            "2",
        )
        == 0
    )
    assert _cli("import", "bag", str(bag), "--out", str(out), "--append", "--sequence", "01") == 2
    info = json.loads((out / "dataset.json").read_text())
    assert sorted(info["sequences"]) == ["00", "01"]
    assert info["sequences"]["00"]["frames"] == 2 and info["sequences"]["01"]["frames"] == 2
    assert info["sequences"]["01"]["stats"]["cloud_type"] == "livox_ros_driver/msg/CustomMsg"
    poses = read_poses(out / "sequences" / "00" / "poses.txt")
    np.testing.assert_allclose(poses[:, 0, 3], [0.0, 2.0], atol=1e-6)  # scans at 100.0 s and 100.2 s
    ds = create_dataset(f"mun-frl:{out}")
    train, val = list(ds.frames("train")), list(ds.frames("val"))
    assert len(train) == 2 and len(val) == 2
    np.testing.assert_allclose(train[1].cloud.xyz, clouds[2], atol=1e-6)
    assert val[0].cloud.ring is not None and val[0].cloud.time is not None
    assert sorted(p.name for p in (out / "sequences").iterdir()) == ["00", "01"]  # no temporary folders


@needs_o3d
def test_import_pcd_with_labels(tmp_path):
    from lzbench.io.pointfiles import write_point_file
    from lzbench.registry import create_dataset

    cloud = _cloud(n=300)
    pcd = tmp_path / "map.pcd"
    write_point_file(pcd, cloud, label_ids="semantickitti")
    out = tmp_path / "hp"
    assert _cli("import", "pcd", str(pcd), "--out", str(out), "--tile-size", "20") == 0
    frames = list(create_dataset(f"holyrood-paradise:{out}", splits={"train": ["00"], "val": ["00"]}).frames("val"))
    assert len(frames) == 4 and sum(len(f.cloud) for f in frames) == 300
    got = np.concatenate([f.cloud.labels for f in frames])
    assert np.bincount(got, minlength=3).tolist() == np.bincount(cloud.labels, minlength=3).tolist()
    info = json.loads((out / "dataset.json").read_text())
    assert info["label_rule"]["rule"] == "file-labels" and info["origin"] == [0.0, 0.0, 0.0]


# ---- dataset adapters --------------------------------------------------------------------------------
def test_real_datasets_are_registered_with_cards(tmp_path):
    from lzbench.registry import _DATASETS, create_dataset, list_datasets

    names = list_datasets()
    for name in ("semantickitti", "mun-frl", "mars-lvig", "holyrood-paradise"):
        assert name in names and _DATASETS[name].kind == "real"
    for name in ("mun-frl", "mars-lvig", "holyrood-paradise"):
        text = _DATASETS[name].card_text()
        assert "lzbench import" in text and "480" in text and f"{name}:" in text
    with pytest.raises(DataError, match="needs a root: use 'semantickitti:PATH'"):
        create_dataset("semantickitti").ensure_ready()
    with pytest.raises(DataError, match="no such folder"):
        create_dataset(f"mars-lvig:{tmp_path / 'absent'}").ensure_ready()


def test_real_dataset_splits_option_then_dataset_json_then_default(tmp_path):
    from lzbench.registry import create_dataset

    root = tmp_path / "kitti"
    (root / "sequences" / "00" / "velodyne").mkdir(parents=True)
    ds = create_dataset(f"semantickitti:{root}")
    assert ds.split_sequences("train") == ["00"] and ds.split_sequences("val") == ["01"]
    (root / "dataset.json").write_text(json.dumps({"splits": {"train": ["0", "2"], "val": ["3"]}}))
    assert create_dataset(f"semantickitti:{root}").split_sequences("train") == ["00", "02"]
    ds = create_dataset(f"semantickitti:{root}", splits={"train": ["05"], "val": ["06"]})
    assert ds.split_sequences("val") == ["06"]
    with pytest.raises(DataError, match="sequence 03 of split 'val' is missing"):
        list(create_dataset(f"semantickitti:{root}").frames("val"))


def test_cleanup_helpers_leave_nothing(tmp_path):
    # write_las and write_point_file go through atomic temp files: only the target remains
    write_las(tmp_path / "a.laz", np.array([[0.0, 0, 0], [1, 1, 1]]), classification=[2, 6])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.laz"]
    cloud = read_las(tmp_path / "a.laz")
    np.testing.assert_array_equal(cloud.materials, [2, 6])


def test_pointcloud2_decoder_handles_padding_endianness_and_counts():
    from lzbench.io.rosbag import decode_pointcloud2

    # 2 rows x 3 points, big-endian, point_step 20 with a 2-vector field, rows padded by 4 bytes
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "v"],
            "formats": [">f4", ">f4", ">f4", (">u2", (2,))],
            "offsets": [0, 4, 8, 12],
            "itemsize": 20,
        }
    )
    rec = np.zeros(6, dt)
    rec["x"] = np.arange(6)
    rec["y"] = -np.arange(6)
    rec["z"] = 0.5
    rec["v"] = np.arange(12).reshape(6, 2)
    rows = rec.tobytes()
    data = rows[:60] + b"\xff" * 4 + rows[60:] + b"\xff" * 4
    fields = [
        types.SimpleNamespace(name=n, offset=o, datatype=d, count=c)
        for n, o, d, c in [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("v", 12, 4, 2)]
    ]
    msg = types.SimpleNamespace(
        fields=fields,
        point_step=20,
        row_step=64,
        width=3,
        height=2,
        is_bigendian=True,
        data=np.frombuffer(data, np.uint8),
    )
    out = decode_pointcloud2(msg)
    np.testing.assert_array_equal(out["x"], np.arange(6))
    np.testing.assert_array_equal(out["y"], -np.arange(6))
    np.testing.assert_array_equal(out["v"], np.arange(12).reshape(6, 2))
    msg.fields = [*fields, types.SimpleNamespace(name="x", offset=16, datatype=7, count=1)]
    with pytest.raises(DataError, match="'x' appears twice"):
        decode_pointcloud2(msg)
    msg.fields = [types.SimpleNamespace(name="x", offset=0, datatype=9, count=1)]
    with pytest.raises(DataError, match="unknown PointField datatype 9"):
        decode_pointcloud2(msg)
    msg.fields, msg.row_step = fields, 50
    with pytest.raises(DataError, match="row_step 50 < width 3 x point_step 20"):
        decode_pointcloud2(msg)


def test_bag_extrinsic_and_every(tmp_path):
    from lzbench.commands.importer import extrinsic_matrix
    from lzbench.io.rosbag import BagScans

    path, _ = _scene_bag(tmp_path, False)
    ext = extrinsic_matrix([0.1, 0.0, -0.2, 0.0, 0.0, 90.0])
    frames = list(BagScans(path, extrinsic=ext, every=2).frames())
    assert len(frames) == 2 and frames[1].stamp == pytest.approx(100.2)
    body = np.eye(4)
    body[:3, 3] = [2.0, 0.0, 50.0]
    np.testing.assert_allclose(frames[1].pose, body @ ext, atol=1e-6)
    np.testing.assert_allclose(frames[1].pose[:3, 0], [0.0, 1.0, 0.0], atol=1e-9)  # yaw 90 degrees


def test_import_refuses_an_empty_result(tmp_path, capsys):
    out = tmp_path / "out"
    assert _cli("import", "las", str(LAZ), "--out", str(out), "--no-labels", "--min-tile-points", "100000") == 2
    assert "no tile has 100000 points or more" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@needs_o3d
def test_import_ply_with_asprs_classes_applies_the_las_rule(tmp_path):
    pytest.importorskip("lzbench.pipeline.prelabel")
    from lzbench.io.pointfiles import write_point_file

    xyz, cls = _scene()
    ply = tmp_path / "classified.ply"
    write_point_file(ply, PointCloud(xyz=xyz.astype(np.float32), labels=cls.astype(np.uint8)))
    out = tmp_path / "ds"
    assert _cli("import", "ply", str(ply), "--out", str(out), "--label-ids", "asprs", "--tile-size", "0") == 0
    info = json.loads((out / "dataset.json").read_text())
    # the default rule's labels of this scene (test_window_rule_on_a_known_scene): ground at x < 10.5
    expected = np.bincount(AsprsLabelRule().apply(xyz, cls), minlength=3).tolist()
    assert expected[LZ] == 42 * 48
    assert info["sequences"]["00"]["labels"] == dict(zip(("unlabeled", "lz", "non_lz"), expected))
    assert info["label_rule"]["rule"] == "asprs" and info["materials"]["9"]["name"] == "water"
    mats = np.fromfile(out / "sequences" / "00" / "materials" / "000000.bin", np.uint8)
    np.testing.assert_array_equal(np.bincount(mats), np.bincount(cls))


# ---- the common intensity scale (issue 14, item 3) ---------------------------------------------------
def _bins(seq: Path) -> np.ndarray:
    """Every scan's intensity column, scan after scan."""
    return np.concatenate([np.fromfile(p, np.float32).reshape(-1, 4)[:, 3] for p in sorted(seq.glob("velodyne/*.bin"))])


def test_import_las_maps_intensity_to_the_common_scale_and_records_it(tmp_path):
    import laspy

    from lzbench.pipeline.intensity import COMMON_SCALE, TARGET_P99

    raw = np.asarray(laspy.read(LAZ).intensity, np.float64)
    p1, p99 = np.percentile(raw, (1, 99))
    out = tmp_path / "common"
    assert _cli("import", "las", str(LAZ), "--out", str(out), "--no-labels", "--tile-size", "0") == 0
    info = json.loads((out / "dataset.json").read_text())
    rec = info["intensity"]
    assert rec == info["sequences"]["00"]["intensity"]
    assert rec["scale"] == COMMON_SCALE and rec["mode"] == "percentile" and rec["source"] == "las-16bit"
    assert rec["source_range"] == [pytest.approx(p1, rel=1e-5), pytest.approx(p99, rel=1e-5)]
    assert rec["divisor"] == pytest.approx(p99 / TARGET_P99, rel=1e-5)
    assert rec["per"] == "file"  # the tile's two flight lines have the same level (p99 1,167 and 1,454)
    got = _bins(out / "sequences" / "00")
    np.testing.assert_allclose(got, np.clip(raw * TARGET_P99 / p99, 0, 1), rtol=1e-5)
    assert rec["mapped"]["mean"] == pytest.approx(float(got.mean()), abs=1e-4)
    assert 0.15 < got.mean() < 0.4  # raw / 65535 averages 0.012 here

    old = tmp_path / "raw"
    assert (
        _cli("import", "las", str(LAZ), "--out", str(old), "--no-labels", "--tile-size", "0", "--intensity", "raw") == 0
    )
    np.testing.assert_allclose(_bins(old / "sequences" / "00"), raw / 65535.0, rtol=1e-6)
    rec = json.loads((old / "dataset.json").read_text())["intensity"]
    assert rec["scale"] == "raw" and rec["divisor"] == 65535.0


def test_flight_lines_by_gps_time_and_point_source():
    from lzbench.io.las import flight_lines

    t = np.array([5.0, 1000.0, 5.1, 1000.2, 5.05, 2e6])
    np.testing.assert_array_equal(flight_lines(t), [0, 1, 0, 1, 0, 2])
    np.testing.assert_array_equal(flight_lines(np.array([7.0, 3.0, 7.0]), by_time=False), [1, 0, 1])
    assert flight_lines(np.zeros(0)).shape == (0,)


def test_las_flight_lines_on_another_gain_are_scaled_one_by_one(tmp_path):
    """Two passes over the same ground, one 40x brighter (a tile of ../shared/data mixes two so)."""
    from lzbench.io.las import write_las
    from lzbench.pipeline.intensity import TARGET_P99

    rng = np.random.default_rng(4)
    n = 3000
    xyz = np.column_stack([rng.uniform(0, 40, 2 * n), rng.uniform(0, 40, 2 * n), rng.normal(10, 0.02, 2 * n)])
    level = rng.uniform(50, 1500, 2 * n)
    level[n:] *= 40
    times = np.concatenate([np.linspace(1e5, 1e5 + 20, n), np.linspace(4e6, 4e6 + 20, n)])
    path = tmp_path / "two.las"
    write_las(path, xyz, np.full(2 * n, 2), level, gps_time=times)
    lines: list[np.ndarray] = []
    read_las(path, lines_out=lines)
    np.testing.assert_array_equal(lines[0], np.repeat([0, 1], n))
    out = tmp_path / "d"
    assert _cli("import", "las", str(path), "--out", str(out), "--no-labels", "--tile-size", "0") == 0
    rec = json.loads((out / "dataset.json").read_text())["intensity"]
    assert rec["per"] == "line" and sorted(rec["line_divisors"]) == ["0", "1"]
    got = _bins(out / "sequences" / "00")
    raw = level.astype(np.uint16).astype(np.float64)  # as write_las stores it
    for part in (slice(0, n), slice(n, None)):
        assert np.percentile(got[part], 99) == pytest.approx(TARGET_P99, rel=1e-3)
        np.testing.assert_allclose(got[part], raw[part] * TARGET_P99 / np.percentile(raw[part], 99), rtol=1e-4)


def test_import_bag_keeps_8bit_reflectivity_and_records_it(tmp_path):
    from lzbench.pipeline.intensity import TARGET_P99

    bag, _ = _scene_bag(tmp_path, False)
    out = tmp_path / "refl"
    assert _cli("import", "bag", str(bag), "--out", str(out)) == 0
    np.testing.assert_allclose(_bins(out / "sequences" / "00"), np.tile(np.arange(50) * 5.0 / 255.0, 3), rtol=1e-6)
    rec = json.loads((out / "dataset.json").read_text())["sequences"]["00"]["intensity"]
    assert rec["mode"] == "reflectivity" and rec["source"] == "pointcloud2-8bit" and rec["divisor"] == 255.0
    seen = np.tile(np.arange(50) * 5.0, 3)
    assert rec["source_range"] == [pytest.approx(v) for v in np.percentile(seen, (1, 99))]
    pct = tmp_path / "pct"
    assert _cli("import", "bag", str(bag), "--out", str(pct), "--intensity", "percentile") == 0
    got = _bins(pct / "sequences" / "00")
    assert np.percentile(got, 99) == pytest.approx(TARGET_P99, rel=1e-4)
    assert json.loads((pct / "dataset.json").read_text())["intensity"]["mode"] == "percentile"


def test_appending_a_sequence_on_another_scale_is_warned_about(tmp_path, capsys):
    bag, _ = _scene_bag(tmp_path, False)
    out = tmp_path / "mixed"
    assert _cli("import", "bag", str(bag), "--out", str(out)) == 0
    assert _cli("import", "bag", str(bag), "--out", str(out), "--append", "--sequence", "01", "--intensity", "raw") == 0
    assert "intensity on different scales" in capsys.readouterr().err
    info = json.loads((out / "dataset.json").read_text())
    assert info["intensity"]["scale"] == "mixed"
    assert info["sequences"]["01"]["intensity"]["mode"] == "raw"


@needs_o3d
def test_import_ply_with_16bit_intensity_uses_the_percentile_scale(tmp_path):
    from lzbench.io.pointfiles import write_point_file
    from lzbench.pipeline.intensity import TARGET_P99

    cloud = _cloud(n=2000)
    cloud.intensity = (cloud.intensity * 3000 + 300).astype(np.float32)  # 16-bit counts, not [0, 1]
    ply = tmp_path / "map.ply"
    write_point_file(ply, cloud)
    out = tmp_path / "p"
    assert _cli("import", "ply", str(ply), "--out", str(out), "--tile-size", "0") == 0
    rec = json.loads((out / "dataset.json").read_text())["intensity"]
    assert rec["mode"] == "percentile" and rec["source"] == "ply-16bit" and rec["field"] == "intensity"
    assert np.percentile(_bins(out / "sequences" / "00"), 99) == pytest.approx(TARGET_P99, rel=1e-3)
