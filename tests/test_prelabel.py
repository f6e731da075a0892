"""The Section III-C pre-labeller and the `lzbench prelabel` command, on geometry with known labels."""

from __future__ import annotations

import numpy as np
import pytest

from lzbench.cli import main
from lzbench.errors import DataError
from lzbench.io.semantickitti import SequenceDir, read_bin, read_label, write_bin, write_frame, write_poses
from lzbench.pipeline.prelabel import patch_stats, prelabel
from lzbench.types import LZ, NON_LZ, UNLABELED, PointCloud


def patch_points(ix, iy, n, z_fn, rng, patch=3.0):
    """n points uniformly inside patch (ix, iy) of a grid anchored at (0, 0), z from z_fn(x, y)."""
    x = (ix + rng.uniform(0.01, 0.99, n)) * patch
    y = (iy + rng.uniform(0.01, 0.99, n)) * patch
    return np.column_stack([x, y, z_fn(x, y)])


def known_scene(rng):
    """Six patches in a row, each built to pass or fail exactly one test."""
    parts = {
        "flat": patch_points(0, 0, 40, lambda x, y: 0.05 * rng.standard_normal(len(x)), rng),
        "steep": patch_points(1, 0, 40, lambda x, y: np.tan(np.radians(12)) * x, rng),  # ~0.3 m std
        "rough": patch_points(2, 0, 40, lambda x, y: rng.uniform(-1.5, 1.5, len(x)), rng),
        "sparse": patch_points(3, 0, 15, lambda x, y: np.zeros(len(x)), rng),  # 15 is not "more than 15"
        "gentle": patch_points(4, 0, 40, lambda x, y: np.tan(np.radians(3)) * x, rng),
        "pole": np.vstack(
            [patch_points(5, 0, 39, lambda x, y: np.zeros(len(x)), rng), [[16.5, 1.5, 30.0]]]
        ),  # one 30 m spike: dev > 6 m (std 4.7 m > 0.5 too)
    }
    expected = {"flat": LZ, "steep": NON_LZ, "rough": NON_LZ, "sparse": UNLABELED, "gentle": LZ, "pole": NON_LZ}
    xyz = np.vstack(list(parts.values()))
    labels = np.concatenate([np.full(len(p), expected[k]) for k, p in parts.items()])
    return xyz, labels, parts


def test_known_patches_get_known_labels():
    rng = np.random.default_rng(0)
    xyz, expected, _ = known_scene(rng)
    got = prelabel(xyz, origin=(0, 0))
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, expected)
    # the slope threshold is a parameter: at 2 degrees the gentle 3-degree patch fails
    steep_limit = prelabel(xyz, origin=(0, 0), max_slope_deg=2.0)
    assert np.all(steep_limit[expected == LZ][40:] == NON_LZ) and np.all(steep_limit[:40] == LZ)
    # min_points is a parameter: with 14 the sparse patch is judged (and flat, so LZ)
    np.testing.assert_array_equal(np.unique(prelabel(xyz, origin=(0, 0), min_points=14)[120:135]), [LZ])


def test_patch_stats_values():
    rng = np.random.default_rng(1)
    _, _, parts = known_scene(rng)
    xyz = np.vstack([parts["steep"], parts["pole"]])
    st = patch_stats(xyz, origin=(0, 0))
    assert st["n"].tolist() == [40, 40]
    np.testing.assert_array_equal(st["grid"], [[1, 0], [5, 0]])
    assert st["slope_deg"][0] == pytest.approx(12.0, abs=1e-6)
    assert st["slope_deg"][1] < 30  # the spike tilts the fit but it is still a plane
    assert st["max_z"][1] == pytest.approx(30.0) and st["min_z"][1] == pytest.approx(0.0)
    assert st["max_dev"][1] == pytest.approx(30.0 - 30.0 / 40) and st["z_range"][1] == pytest.approx(30.0)
    z = parts["pole"][:, 2]
    assert st["std_z"][1] == pytest.approx(z.std()) and st["mean_z"][1] == pytest.approx(z.mean())
    np.testing.assert_array_equal(st["cell"], np.repeat([0, 1], 40))


def test_world_coordinates_and_high_altitude_are_stable():
    rng = np.random.default_rng(2)
    xyz, expected, _ = known_scene(rng)
    world = xyz + [612_345.0, 5_123_456.0, 2500.0]
    np.testing.assert_array_equal(prelabel(world, origin=(612_345.0, 5_123_456.0)), expected)


def test_colinear_points_fail_the_plane_fit():
    x = np.linspace(0.1, 2.9, 30)
    xyz = np.column_stack([x, np.full(30, 1.0), np.zeros(30)])
    st = patch_stats(xyz, origin=(0, 0))
    assert not st["fit_ok"][0] and np.isnan(st["slope_deg"][0])
    assert np.all(prelabel(xyz, origin=(0, 0)) == NON_LZ)


def test_empty_and_bad_input():
    assert len(prelabel(np.zeros((0, 3)))) == 0
    with pytest.raises(DataError):
        prelabel(np.zeros((5, 2)))
    with pytest.raises(ValueError):
        prelabel(np.zeros((5, 3)), patch=0)


def test_default_origin_is_the_cloud_minimum():
    rng = np.random.default_rng(3)
    xyz, _, _ = known_scene(rng)
    xyz += [0.7, 1.3, 0.0]
    corner = (xyz[:, 0].min(), xyz[:, 1].min())
    np.testing.assert_array_equal(prelabel(xyz), prelabel(xyz, origin=corner))
    assert (prelabel(xyz) != prelabel(xyz, origin=(0, 0))).any()  # the grid really moved


# ---- the command ----------------------------------------------------------------------------------


def test_prelabel_command_on_a_bin(tmp_path):
    rng = np.random.default_rng(4)
    xyz, expected, _ = known_scene(rng)
    src = tmp_path / "scan.bin"
    write_bin(src, xyz.astype(np.float32), np.full(len(xyz), 0.5, np.float32))
    out = tmp_path / "out"
    assert main(["prelabel", str(src), "--out", str(out), "--origin", "0", "0"]) == 0
    seq = SequenceDir(out)
    assert len(seq) == 1 and (out / "poses.txt").exists() and (out / "calib.txt").exists()
    labels = read_label(out / "labels" / "000000.label", len(xyz))
    np.testing.assert_array_equal(labels, expected)
    raw = np.fromfile(out / "labels" / "000000.label", np.uint32)
    assert set(np.unique(raw)) <= {0, 44, 70}
    np.testing.assert_array_equal(read_bin(out / "velodyne" / "000000.bin")[:, :3], xyz.astype(np.float32))
    # refuses to overwrite, then overwrites with --force
    assert main(["prelabel", str(src), "--out", str(out)]) == 2
    assert main(["prelabel", str(src), "--out", str(out), "--force"]) == 0


def test_prelabel_command_on_a_sequence_labels_the_map(tmp_path):
    rng = np.random.default_rng(5)
    xyz, expected, _ = known_scene(rng)
    seq_dir = tmp_path / "sequences" / "00"
    half = len(xyz) // 2
    order = rng.permutation(len(xyz))
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, 3] = [5.0, -2.0, 40.0]  # the second scan is taken from elsewhere
    for i, sel in enumerate([order[:half], order[half:]]):
        local = xyz[sel] - poses[i, :3, 3]
        write_frame(seq_dir, i, PointCloud(local.astype(np.float32), np.zeros(len(sel), np.float32)))
    write_poses(seq_dir / "poses.txt", poses)
    out = tmp_path / "labelled"
    assert main(["prelabel", str(seq_dir), "--out", str(out), "--origin", "0", "0"]) == 0
    got = np.concatenate([read_label(out / "labels" / f"{i:06d}.label") for i in range(2)])
    # labelled as one map: each patch sees the points of both scans
    np.testing.assert_array_equal(got, expected[np.concatenate([order[:half], order[half:]])])
    np.testing.assert_allclose(np.loadtxt(out / "poses.txt").reshape(-1, 3, 4), poses[:, :3, :], atol=1e-6)
    per_scan = tmp_path / "per-scan"
    assert main(["prelabel", str(seq_dir), "--out", str(per_scan), "--per-scan"]) == 0
    assert len(SequenceDir(per_scan)) == 2


def test_prelabel_command_bad_input(tmp_path, capsys):
    bad = tmp_path / "broken.bin"
    bad.write_bytes(b"\x00" * 10)
    assert main(["prelabel", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "broken.bin" in capsys.readouterr().err
    assert main(["prelabel", str(tmp_path / "missing"), "--out", str(tmp_path / "o2")]) == 2
