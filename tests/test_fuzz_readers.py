"""Property-based tests of the readers on truncated and corrupted files (issue 13, items 6 and 9).

Every reader of a file from elsewhere (.bin scans, .label files, poses.txt, PLY, PCD, LAS/LAZ) is
given the bytes of a valid file cut at a random length, or with random bytes overwritten. Each
either loads exactly what the file holds (the original, for a cut that removed nothing that
matters) or raises DataError naming the file: never another exception, never invented points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from lzbench.errors import DataError  # noqa: E402
from lzbench.io import semantickitti as sk  # noqa: E402
from lzbench.labels import LabelSchema  # noqa: E402
from lzbench.types import PointCloud  # noqa: E402

FUZZ = settings(
    max_examples=50,
    deadline=None,
    derandomize=True,  # the same examples on every run: CI stays reproducible
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
N = 23  # points of the originals: small, so 50 examples of every reader stay well under a second each


def _cloud(n: int = N, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    return PointCloud(
        xyz=rng.uniform(-40, 40, (n, 3)).astype(np.float32),
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        labels=rng.integers(0, 3, n).astype(np.uint8),
    )


def _truncations(size: int):
    return st.integers(min_value=0, max_value=size - 1)


def _corruptions(size: int, start: int = 0):
    """A list of (offset, byte) overwrites: one to four bytes anywhere from `start`."""
    return st.lists(
        st.tuples(st.integers(min_value=start, max_value=size - 1), st.integers(0, 255)), min_size=1, max_size=4
    )


def _corrupt(data: bytes, edits: list[tuple[int, int]]) -> bytes:
    out = bytearray(data)
    for offset, value in edits:
        out[offset] = value
    return bytes(out)


def _data_error_names(path: Path, call):
    """Run `call`; return its result, or None after checking a DataError names `path`."""
    try:
        return call()
    except DataError as exc:
        assert str(path) in str(exc), f"DataError does not name the file: {exc}"
        return None


# ---- .bin scans --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scan_bytes(tmp_path_factory) -> tuple[bytes, np.ndarray]:
    path = tmp_path_factory.mktemp("bin") / "000000.bin"
    cloud = _cloud()
    sk.write_bin(path, cloud.xyz, cloud.intensity)
    return path.read_bytes(), np.fromfile(path, np.float32).reshape(-1, 4)


@FUZZ
@given(data=st.data())
def test_bin_truncated_loads_a_whole_point_prefix_or_raises(tmp_path, scan_bytes, data):
    raw, original = scan_bytes
    cut = data.draw(_truncations(len(raw)))
    path = tmp_path / "000000.bin"
    path.write_bytes(raw[:cut])
    got = _data_error_names(path, lambda: np.array(sk.read_bin(path, mmap=False)))
    if cut % 16:
        assert got is None, "a cut inside a point must be refused"
    else:  # a cut between points is a valid shorter scan: exactly the points before it
        assert got is not None
        np.testing.assert_array_equal(got, original[: cut // 16])


@FUZZ
@given(data=st.data())
def test_bin_corrupted_loads_exactly_the_bytes_or_raises(tmp_path, scan_bytes, data):
    raw, _ = scan_bytes
    bad = _corrupt(raw, data.draw(_corruptions(len(raw))))
    path = tmp_path / "000000.bin"
    path.write_bytes(bad)
    got = _data_error_names(path, lambda: np.array(sk.read_bin(path)))
    values = np.frombuffer(bad, np.float32).reshape(-1, 4)
    if np.isfinite(values).all():
        assert got is not None
        np.testing.assert_array_equal(got, values)
    else:  # NaN/inf in a coordinate or in the intensity
        assert got is None


def test_sequence_scan_cut_between_points_is_caught_by_its_labels(tmp_path):
    """read_bin alone cannot tell a scan cut at a point boundary from a shorter one; the sequence
    reader can, by the labels' count."""
    cloud = _cloud()
    sk.write_frame(tmp_path / "00", 0, cloud)
    scan = tmp_path / "00" / "velodyne" / "000000.bin"
    scan.write_bytes(scan.read_bytes()[: 16 * 5])
    with pytest.raises(DataError, match="labels for a scan of 5 points") as err:
        sk.SequenceDir(tmp_path / "00").cloud(0)
    assert "000000.label" in str(err.value)


# ---- .label files ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def label_bytes(tmp_path_factory) -> tuple[bytes, np.ndarray]:
    path = tmp_path_factory.mktemp("label") / "000000.label"
    cloud = _cloud()
    sk.write_label(path, cloud.labels)
    return path.read_bytes(), cloud.labels


@FUZZ
@given(data=st.data())
def test_label_truncated_raises(tmp_path, label_bytes, data):
    raw, _ = label_bytes
    path = tmp_path / "000000.label"
    path.write_bytes(raw[: data.draw(_truncations(len(raw)))])
    assert _data_error_names(path, lambda: sk.read_label(path, N)) is None


@FUZZ
@given(data=st.data())
def test_label_corrupted_loads_exactly_or_raises(tmp_path, label_bytes, data):
    raw, labels = label_bytes
    bad = _corrupt(raw, data.draw(_corruptions(len(raw))))
    path = tmp_path / "000000.label"
    path.write_bytes(bad)
    got = _data_error_names(path, lambda: sk.read_label(path, N))
    semantic = np.frombuffer(bad, np.uint32) & 0xFFFF  # the instance id in the high half is not read
    known = np.isin(semantic, [0, 44, 70])
    if known.all():
        assert got is not None
        expected = LabelSchema.default().to_internal(np.frombuffer(bad, np.uint32))
        np.testing.assert_array_equal(got, expected)
        same = semantic == (np.frombuffer(raw, np.uint32) & 0xFFFF)
        np.testing.assert_array_equal(got[same], labels[same])
    else:
        assert got is None


# ---- poses.txt ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def poses_text(tmp_path_factory) -> tuple[bytes, np.ndarray]:
    path = tmp_path_factory.mktemp("poses") / "poses.txt"
    rng = np.random.default_rng(1)
    poses = np.tile(np.eye(4), (6, 1, 1))
    poses[:, :3, 3] = rng.uniform(-500, 500, (6, 3))
    sk.write_poses(path, poses)
    return path.read_bytes(), sk.read_poses(path)


@FUZZ
@given(data=st.data())
def test_poses_truncated_loads_whole_lines_or_raises(tmp_path, poses_text, data):
    raw, poses = poses_text
    cut = data.draw(_truncations(len(raw)))
    path = tmp_path / "poses.txt"
    path.write_bytes(raw[:cut])
    got = _data_error_names(path, lambda: sk.read_poses(path))
    if cut == 0 or raw[cut - 1 : cut] == b"\n":
        assert got is not None  # a cut after a line: the poses before it, exactly
        np.testing.assert_array_equal(got, poses[: raw[:cut].count(b"\n")])
    else:  # inside a line, even inside its last number (which would still parse, as another value)
        assert got is None


@FUZZ
@given(data=st.data())
def test_poses_corrupted_never_crash_or_grow(tmp_path, poses_text, data):
    raw, poses = poses_text
    path = tmp_path / "poses.txt"
    path.write_bytes(_corrupt(raw, data.draw(_corruptions(len(raw)))))
    got = _data_error_names(path, lambda: sk.read_poses(path))
    if got is not None:
        assert np.isfinite(got).all()
        assert len(got) <= len(poses) + 4  # at most one new line per overwritten byte


# ---- PLY and PCD -------------------------------------------------------------------------------------
POINT_FILES = {
    "ply-binary": (".ply", False),
    "ply-ascii": (".ply", True),
    "pcd-binary": (".pcd", False),
    "pcd-ascii": (".pcd", True),
    "pcd-compressed": (".pcd", "compressed"),
}


@pytest.fixture(scope="module", params=list(POINT_FILES.values()), ids=list(POINT_FILES))
def point_file(request, tmp_path_factory):
    o3d = pytest.importorskip("open3d")  # writes the originals (reading needs it for compressed PCD only)
    from lzbench.io.pointfiles import read_point_file, write_point_file

    suffix, mode = request.param
    path = tmp_path_factory.mktemp("pf") / f"orig{suffix}"
    cloud = _cloud()
    if mode == "compressed":  # lzbench does not write binary_compressed; open3d (as PCL does) can
        pcd = o3d.t.geometry.PointCloud()
        pcd.point.positions = o3d.core.Tensor(cloud.xyz)
        pcd.point.intensity = o3d.core.Tensor(cloud.intensity.reshape(-1, 1))
        pcd.point.label = o3d.core.Tensor(cloud.labels.astype(np.int32).reshape(-1, 1))
        assert o3d.t.io.write_point_cloud(str(path), pcd, compressed=True)
        assert b"DATA binary_compressed" in path.read_bytes()
    else:
        write_point_file(path, cloud, ascii=mode)
    original = read_point_file(path)
    assert len(original) == N
    np.testing.assert_allclose(original.xyz, cloud.xyz, atol=1e-4)
    return suffix, path.read_bytes(), original


def _same_cloud(a: PointCloud, b: PointCloud) -> None:
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.intensity, b.intensity)
    np.testing.assert_array_equal(a.labels, b.labels)


@FUZZ
@given(data=st.data())
def test_point_file_truncated_loads_exactly_or_raises(tmp_path, point_file, data):
    from lzbench.io.pointfiles import read_point_file

    suffix, raw, original = point_file
    cut = data.draw(_truncations(len(raw)))
    path = tmp_path / f"cut{suffix}"
    path.write_bytes(raw[:cut])
    got = _data_error_names(path, lambda: read_point_file(path))
    if got is not None:  # only a cut of trailing whitespace after the last line's newline may load
        assert raw[cut:].strip() == b"" and b"\n" in raw[:cut][-3:]
        _same_cloud(got, original)


@FUZZ
@given(data=st.data())
def test_point_file_corrupted_never_invents_points(tmp_path, point_file, data):
    from lzbench.io.pointfiles import read_point_file

    suffix, raw, original = point_file
    path = tmp_path / f"bad{suffix}"
    path.write_bytes(_corrupt(raw, data.draw(_corruptions(len(raw)))))
    got = _data_error_names(path, lambda: read_point_file(path))
    if got is not None:
        assert len(got) == len(original)  # values may differ (the bytes did), the point count may not
        assert np.isfinite(got.xyz).all()
        # a corrupted field name leaves the file without intensity, which is allowed; NaN in it is not
        assert got.intensity is None or np.isfinite(got.intensity).all()


@FUZZ
@given(extra=st.binary(min_size=1, max_size=64).filter(lambda b: b.strip(b" \t\r\n")))
def test_point_file_with_more_data_than_declared_raises(tmp_path, point_file, extra):
    from lzbench.io.pointfiles import read_point_file

    suffix, raw, _ = point_file
    path = tmp_path / f"long{suffix}"
    path.write_bytes(raw + extra)
    assert _data_error_names(path, lambda: read_point_file(path)) is None


def test_point_file_header_problems_are_named(tmp_path):
    from lzbench.io.pointfiles import read_point_file

    cases = {
        "noz.ply": (
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nend_header\n1 2\n3 4\n",
            "no z property",
        ),
        "more.ply": (
            b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n1 2 3\n4 5 6\n",
            "declares 5 rows .5 vertices., the body holds 2",
        ),
        "huge.ply": (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 100000000000\nproperty float x\n"
            b"property float y\nproperty float z\nend_header\n" + bytes(24),
            "truncated",
        ),
        "more.pcd": (
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 5\nHEIGHT 1\n"
            b"POINTS 5\nDATA ascii\n1 2 3\n4 5 6\n",
            "2 data lines, the header declares 5 points",
        ),
        "noz.pcd": (
            b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n",
            "no single-valued z field",
        ),
        "wh.pcd": (
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\n"
            b"POINTS 2\nDATA ascii\n1 2 3\n4 5 6\n",
            "WIDTH 3 x HEIGHT 1 is not POINTS 2",
        ),
        "int.pcd": (
            b"VERSION 0.7\nFIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F I\nCOUNT 1 1 1 1\nWIDTH 1\n"
            b"HEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3 0.5\n",
            "data line 1: label = 0.5 is not a whole int32 number",
        ),
        "nanint.ply": (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nproperty float intensity\nend_header\n1 2 3 nan\n",
            "NaN/inf intensity",
        ),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(DataError, match=message) as err:
            read_point_file(path)
        assert str(path) in str(err.value)


# ---- LAS / LAZ ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module", params=[".las", ".laz"])
def las_file(request, tmp_path_factory):
    pytest.importorskip("laspy")
    from lzbench.io.las import read_las, write_las

    rng = np.random.default_rng(2)
    world = np.column_stack(
        [rng.uniform(0, 50, 200) + 650_000, rng.uniform(0, 50, 200) + 6_800_000, rng.uniform(0, 9, 200)]
    )
    path = tmp_path_factory.mktemp("las") / f"orig{request.param}"
    write_las(path, world, classification=rng.integers(1, 7, 200), intensity=rng.integers(0, 65535, 200))
    return request.param, path.read_bytes(), read_las(path)


@FUZZ
@given(data=st.data())
def test_las_truncated_loads_exactly_or_raises(tmp_path, las_file, data):
    from lzbench.io.las import read_las

    suffix, raw, original = las_file
    path = tmp_path / f"cut{suffix}"
    path.write_bytes(raw[: data.draw(_truncations(len(raw)))])
    got = _data_error_names(path, lambda: read_las(path))
    if got is not None:  # only if the cut removed nothing the points need (e.g. LAZ's chunk table)
        np.testing.assert_array_equal(got.xyz, original.xyz)
        np.testing.assert_array_equal(got.materials, original.materials)
        np.testing.assert_array_equal(got.intensity, original.intensity)


@FUZZ
@given(data=st.data())
def test_las_corrupted_never_crashes_or_invents_points(tmp_path, las_file, data):
    from lzbench.io.las import read_las

    suffix, raw, original = las_file
    path = tmp_path / f"bad{suffix}"
    path.write_bytes(_corrupt(raw, data.draw(_corruptions(len(raw)))))
    got = _data_error_names(path, lambda: read_las(path))
    if got is not None:
        assert len(got) <= len(original)
        assert np.isfinite(got.xyz).all()


@pytest.mark.parametrize("count", [1_000, 4_000_000_000])
def test_las_with_an_impossible_vlr_count_is_refused_before_laspy_reads_it(tmp_path, las_file, count):
    # found by this suite: a corrupted VLR count (bytes 100-103) made laspy build records until
    # memory ran out (13 GB and growing); the count cannot exceed what fits before the points
    import struct

    from lzbench.io.las import read_las

    suffix, raw, _ = las_file
    bad = bytearray(raw)
    struct.pack_into("<I", bad, 100, count)
    path = tmp_path / f"vlrs{suffix}"
    path.write_bytes(bytes(bad))
    with pytest.raises(DataError, match="variable-length records cannot fit") as err:
        read_las(path)
    assert err.value.path == str(path)
