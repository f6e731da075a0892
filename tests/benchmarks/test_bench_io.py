"""Speed of the real-data readers (pytest-benchmark; disabled by default, each runs once then).

Run with:  .venv/bin/python -m pytest tests/benchmarks/test_bench_io.py --benchmark-enable
(on a shared, busy machine add --benchmark-timer=time.process_time: CPU time, not queueing).
Covers the LAZ read rate on the real IGN LiDAR HD tile (84,524 points, LAZ decompression by lazrs
dominates), the ASPRS label rule on it (height above ground + the Section III-C patches), tiling,
and the vectorised PointCloud2 / Livox CustomMsg decoders on one 30,000-point VLP-16-sized scan.
Points per second are in each benchmark's extra_info.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lzbench.io.asprs import AsprsLabelRule
from lzbench.io.las import read_las, split_tiles

LAZ = Path(__file__).parent.parent / "data" / "ign_lidarhd_77050_627755_suburban.laz"
N_TILE = 84_524


def _rate(benchmark, n: int) -> None:
    stats = getattr(benchmark, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        benchmark.extra_info["points_per_s"] = n / stats.stats.mean


def test_bench_laz_read(benchmark):
    cloud = benchmark(read_las, LAZ)
    assert len(cloud) == N_TILE
    _rate(benchmark, N_TILE)


def test_bench_laz_read_small_chunks(benchmark):
    cloud = benchmark(read_las, LAZ, chunk_size=10_000)
    assert len(cloud) == N_TILE
    _rate(benchmark, N_TILE)


def test_bench_asprs_rule(benchmark):
    pytest.importorskip("lzbench.pipeline.prelabel")
    cloud = read_las(LAZ)
    labels = benchmark(AsprsLabelRule().apply, cloud.xyz, cloud.materials)
    assert len(labels) == N_TILE
    _rate(benchmark, N_TILE)


def test_bench_split_tiles(benchmark):
    cloud = read_las(LAZ)
    tiles = benchmark(split_tiles, cloud, 10.0)
    assert sum(len(t.cloud) for t in tiles) == N_TILE


def _vlp16_like(n: int = 30_000):
    rng = np.random.default_rng(0)
    return rng.uniform(-50, 50, (n, 3))


def test_bench_pointcloud2_decode(benchmark):
    from lzbench.io.rosbag import _pc2_fields, decode_pointcloud2, default_typestore

    s = default_typestore(False)
    xyz = _vlp16_like()
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
            "offsets": [0, 4, 8, 16, 20, 24],
            "itemsize": 32,
        }
    )
    rec = np.zeros(len(xyz), dt)
    rec["x"], rec["y"], rec["z"] = xyz.T
    pf = s.types["sensor_msgs/msg/PointField"]
    layout = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("ring", 20, 4), ("time", 24, 7)]
    stamp = s.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    msg = s.types["sensor_msgs/msg/PointCloud2"](
        header=s.types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="velodyne"),
        height=1,
        width=len(xyz),
        fields=[pf(name=a, offset=o, datatype=d, count=1) for a, o, d in layout],
        is_bigendian=False,
        point_step=32,
        row_step=32 * len(xyz),
        data=np.frombuffer(rec.tobytes(), np.uint8),
        is_dense=True,
    )
    out = benchmark(lambda: _pc2_fields(decode_pointcloud2(msg), 1.0, None))
    assert out["xyz"].shape == (len(xyz), 3)
    _rate(benchmark, len(xyz))


def test_bench_livox_decode(benchmark):
    from lzbench.io.rosbag import decode_livox_raw, default_typestore

    s = default_typestore(True)
    xyz = _vlp16_like(24_000)  # one 10 Hz Avia frame
    cp = s.types["livox_ros_driver/msg/CustomPoint"]
    pts = [
        cp(offset_time=i, x=float(a), y=float(b), z=float(c), reflectivity=1, tag=0, line=i % 6)
        for i, (a, b, c) in enumerate(xyz)
    ]
    stamp = s.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    msg = s.types["livox_ros_driver/msg/CustomMsg"](
        header=s.types["std_msgs/msg/Header"](stamp=stamp, frame_id="livox"),
        timebase=1_000_000_000,
        point_num=len(pts),
        lidar_id=0,
        rsvd=np.zeros(3, np.uint8),
        points=pts,
    )
    typ = "livox_ros_driver/msg/CustomMsg"
    raw = s.serialize_cdr(msg, typ)
    meta, decoded = benchmark(decode_livox_raw, raw, typ, s, True)
    assert len(decoded) == len(xyz)
    _rate(benchmark, len(xyz))
