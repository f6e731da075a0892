"""ROS1 `.bag` files and ROS2 bag folders (rosbags, no ROS install) -> Frames with interpolated poses.

Point clouds:
- `sensor_msgs/PointCloud2` (MUN-FRL's `/velodyne_points`: x y z intensity ring time), decoded in one
  `np.frombuffer` with a structured dtype built from the message's own `fields` (name, offset,
  datatype, count), `point_step`, `row_step` and `is_bigendian`; rows padded beyond
  `width * point_step` are handled.
- `livox_ros_driver/CustomMsg` and `livox_ros_driver2/CustomMsg` (MARS-LVIG's `/livox/lidar`: per
  point offset_time, x, y, z, reflectivity, tag, line). Its type is registered with rosbags' typesys
  from the `.msg` text below when the bag does not embed it (ROS2 bags before Iron); a ROS1 bag's
  embedded definition wins (some driver versions differ, e.g. without `tag`). The points array is
  decoded straight from the serialized bytes with a structured dtype laid out from the type's field
  definitions (packed for ROS1, CDR-aligned for ROS2), not by building one Python object per point.

Per-point time becomes seconds from the scan start (the earliest point): PointCloud2 `time`
(float seconds, relative to the header stamp), `t` (uint32 nanoseconds) or `timestamp` (absolute
seconds); Livox `timebase + offset_time` (nanoseconds). `Frame.stamp` is that scan start.

Poses come from a `nav_msgs/Odometry`, `geometry_msgs/PoseStamped` or
`geometry_msgs/PoseWithCovarianceStamped` topic (header stamps), interpolated to each scan's start
(linear position, slerp rotation; `Frame.end_pose` at the scan's last point, for motion
compensation). A scan outside the pose time range by more than `pose_tolerance_s` is dropped (no
extrapolation). An `extrinsic` (LiDAR in the odometry body frame) is applied: pose = body @ extrinsic.
With no pose topic at all, poses are identity and `stats["poses"] == "identity"`.

Points at the sensor origin (range <= `min_range`, 0 by default: drivers emit (0, 0, 0) for no
return) are dropped; NaN points too (organised clouds mark no return so) unless `nan="error"`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.types import Frame, PointCloud

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
LIVOX_TYPES = ("livox_ros_driver/msg/CustomMsg", "livox_ros_driver2/msg/CustomMsg")
POSE_TYPES: dict[str, Callable[[Any], Any]] = {
    "nav_msgs/msg/Odometry": lambda m: m.pose.pose,
    "geometry_msgs/msg/PoseStamped": lambda m: m.pose,
    "geometry_msgs/msg/PoseWithCovarianceStamped": lambda m: m.pose.pose,
}
DEFAULT_CLOUD_TOPICS = ("/velodyne_points", "/livox/lidar")

# livox_ros_driver CustomMsg / CustomPoint (docs.ros.org livox_ros_driver), as .msg text
LIVOX_MSG = """std_msgs/Header header
uint64 timebase
uint32 point_num
uint8 lidar_id
uint8[3] rsvd
CustomPoint[] points
"""
LIVOX_POINT_MSG = """uint32 offset_time
float32 x
float32 y
float32 z
uint8 reflectivity
uint8 tag
uint8 line
"""

# sensor_msgs/PointField datatypes
POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_BASE_DTYPES = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "i2",
    "uint16": "u2",
    "int32": "i4",
    "uint32": "u4",
    "int64": "i8",
    "uint64": "u8",
    "float32": "f4",
    "float64": "f8",
}


def livox_types(package: str = "livox_ros_driver") -> dict:
    """rosbags type definitions of `<package>/msg/CustomMsg` and its CustomPoint."""
    from rosbags.typesys import get_types_from_msg

    types = dict(
        get_types_from_msg(LIVOX_MSG.replace("CustomPoint[]", f"{package}/CustomPoint[]"), f"{package}/msg/CustomMsg")
    )
    types.update(get_types_from_msg(LIVOX_POINT_MSG, f"{package}/msg/CustomPoint"))
    return types


@lru_cache(maxsize=2)
def default_typestore(ros2: bool):
    """Noetic or Humble standard types plus the Livox types, for bags that embed no definitions.
    Cached: building a store parses every .msg text, a few tenths of a second; it is only read."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    for pkg in ("livox_ros_driver", "livox_ros_driver2"):
        store.register(livox_types(pkg))
    return store


@contextmanager
def _reader(path: Path) -> Iterator[Any]:
    """An open AnyReader; unreadable bags become DataError naming the path."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    if not path.exists():
        raise DataError(path, "no such bag file or folder")
    try:
        reader = AnyReader([path], default_typestore=default_typestore(path.is_dir()))
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError) as exc:
        raise DataError(path, f"not a readable ROS bag: {exc}") from exc
    try:
        yield reader
    finally:
        reader.close()


def _messages(reader: Any, connections: list, path: Path) -> Iterator[tuple[Any, int, bytes]]:
    """reader.messages(), with the readers' errors on damaged chunks turned into DataError."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error

    it = reader.messages(connections=connections)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except (AnyReaderError, Reader1Error, Reader2Error, OSError, ValueError, EOFError) as exc:
            raise DataError(path, f"damaged bag: {exc}") from exc
        yield item


def _stamp(header: Any) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


# ---- PointCloud2 ---------------------------------------------------------------------------------
def pointcloud2_dtype(
    fields: Sequence[Any], point_step: int, bigendian: bool, source: str | Path | None = None
) -> np.dtype:
    """numpy structured dtype from PointField records (name, offset, datatype, count)."""
    names, formats, offsets = [], [], []
    order = ">" if bigendian else "<"
    for f in fields:
        if f.datatype not in POINTFIELD_DTYPES:
            raise DataError(source, f"field {f.name!r} has unknown PointField datatype {f.datatype}")
        base = np.dtype(order + POINTFIELD_DTYPES[f.datatype])
        count = max(int(f.count), 1)
        if int(f.offset) + base.itemsize * count > point_step:
            raise DataError(
                source,
                f"field {f.name!r} (offset {f.offset}, {count} x {base.itemsize} bytes) "
                f"overruns point_step {point_step}",
            )
        if f.name in names:
            raise DataError(source, f"field {f.name!r} appears twice")
        names.append(f.name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})


def decode_pointcloud2(msg: Any, source: str | Path | None = None) -> np.ndarray:
    """A PointCloud2 message -> (height * width,) structured array, one record per point."""
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    width, height = int(msg.width), int(msg.height)
    dt = pointcloud2_dtype(msg.fields, point_step, bool(msg.is_bigendian), source)
    data = np.asarray(msg.data, dtype=np.uint8)
    if row_step < width * point_step:
        raise DataError(source, f"row_step {row_step} < width {width} x point_step {point_step}")
    if len(data) != row_step * height:
        raise DataError(
            source,
            f"data has {len(data)} bytes, height {height} x row_step {row_step} = "
            f"{row_step * height}: field counts and data do not match",
        )
    if row_step == width * point_step:
        return np.frombuffer(data.tobytes(), dtype=dt, count=width * height)
    rows = data.reshape(height, row_step)[:, : width * point_step]
    return np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=dt, count=width * height)


def _pc2_fields(records: np.ndarray, stamp: float, source: str | Path | None) -> dict[str, np.ndarray]:
    names = records.dtype.names or ()
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise DataError(source, f"PointCloud2 lacks field(s) {', '.join(missing)}; it has {', '.join(names)}")
    out = {"xyz": np.stack([records[c].astype(np.float64) for c in "xyz"], axis=1)}
    for name in ("intensity", "reflectivity"):
        if name in names:
            out["intensity"] = records[name].astype(np.float64)
            break
    for name in ("ring", "line"):
        if name in names:
            out["ring"] = records[name].astype(np.uint16)
            break
    if "time" in names:
        out["abs_time"] = stamp + records["time"].astype(np.float64)
    elif "t" in names:
        out["abs_time"] = stamp + 1e-9 * records["t"].astype(np.float64)
    elif "timestamp" in names:
        out["abs_time"] = records["timestamp"].astype(np.float64)
    return out


# ---- Livox CustomMsg, decoded from the serialized bytes ---------------------------------------------
class _Unsupported(Exception):
    """The message layout is outside what the byte-level decoder handles: use the slow path."""


@dataclass
class _Cursor:
    buf: bytes
    pos: int
    cdr: bool
    order: str = "<"

    def align(self, n: int) -> None:
        if self.cdr and n > 1:
            rel = self.pos - 4  # CDR aligns relative to the end of the 4-byte encapsulation header
            self.pos += (-rel) % n

    def uint32(self) -> int:
        self.align(4)
        v = int(np.frombuffer(self.buf, np.dtype(self.order + "u4"), 1, self.pos)[0])
        self.pos += 4
        return v


def _skip(cur: _Cursor, fields: Sequence, store: Any, stop: str | None = None) -> Any:
    """Advance over `fields`; return the definition of field `stop` when reached (cursor before it)."""
    from rosbags.typesys.base import Nodetype

    for name, (node, arg) in fields:
        if name == stop:
            return (node, arg)
        if node == Nodetype.BASE:
            typ = arg[0]
            if typ == "string":
                n = cur.uint32()
                cur.pos += n
            elif typ in _BASE_DTYPES:
                size = np.dtype(_BASE_DTYPES[typ]).itemsize
                cur.align(size)
                cur.pos += size
            else:
                raise _Unsupported(typ)
        elif node == Nodetype.NAME:
            _skip(cur, store.fielddefs[arg][1], store)
        elif node == Nodetype.ARRAY and arg[0][0] == Nodetype.BASE and arg[0][1][0] in _BASE_DTYPES:
            size = np.dtype(_BASE_DTYPES[arg[0][1][0]]).itemsize
            cur.align(size)
            cur.pos += size * int(arg[1])
        else:
            raise _Unsupported(name)
    if stop is not None:
        raise _Unsupported(stop)
    return None


def decode_livox_raw(
    raw: bytes, msgtype: str, store: Any, cdr: bool, source: str | Path | None = None
) -> tuple[dict[str, int], np.ndarray]:
    """Serialized CustomMsg -> ({"timebase", "point_num", "stamp_ns"}, points structured array)."""
    from rosbags.typesys.base import Nodetype

    raw = bytes(raw)
    order = "<"
    if cdr:
        if len(raw) < 4:
            raise DataError(source, "CDR message shorter than its header")
        order = "<" if raw[1] == 1 else ">"
    cur = _Cursor(raw, 4 if cdr else 0, cdr, order)
    fields = store.fielddefs[msgtype][1]
    names = [f[0] for f in fields]
    if names[:1] != ["header"] or "points" not in names:
        raise _Unsupported("layout")
    start = cur.pos
    # header stamp: ROS1 header = seq, sec, nsec; ROS2 = sec, nanosec
    head = np.frombuffer(raw, np.dtype(order + "u4"), 3 if not cdr else 2, start)
    stamp_ns = int(head[1 if not cdr else 0]) * 1_000_000_000 + int(head[2 if not cdr else 1])
    meta: dict[str, int] = {"stamp_ns": stamp_ns}
    for fname in names[: names.index("points")]:
        if fname in ("timebase", "point_num"):
            typ = dict(fields)[fname][1][0]
            size = np.dtype(_BASE_DTYPES[typ]).itemsize
            _skip(cur, fields, store, stop=fname)
            cur.align(size)
            meta[fname] = int(np.frombuffer(raw, np.dtype(order + _BASE_DTYPES[typ]), 1, cur.pos)[0])
            cur.pos = start
    node, arg = _skip(cur, fields, store, stop="points")
    if node != Nodetype.SEQUENCE or arg[0][0] != Nodetype.NAME:
        raise _Unsupported("points")
    n = cur.uint32()
    names_p, formats, offsets, off, max_align = [], [], [], 0, 1
    for pname, (pnode, parg) in store.fielddefs[arg[0][1]][1]:
        if pnode != Nodetype.BASE or parg[0] not in _BASE_DTYPES:
            raise _Unsupported(pname)
        dt = np.dtype(order + _BASE_DTYPES[parg[0]])
        if cdr:
            off += (-off) % dt.itemsize
            max_align = max(max_align, dt.itemsize)
        names_p.append(pname)
        formats.append(dt)
        offsets.append(off)
        off += dt.itemsize
    size = off
    stride = size + ((-size) % max_align if cdr else 0)
    if cdr and (cur.pos - 4) % max_align:
        raise _Unsupported("alignment")
    need = cur.pos + (stride * (n - 1) + size if n else 0)
    if len(raw) < need:
        raise DataError(source, f"CustomMsg says {n} points, its {len(raw)} bytes hold fewer ({need} needed)")
    dt = np.dtype({"names": names_p, "formats": formats, "offsets": offsets, "itemsize": size})
    pts = np.ndarray((n,), dtype=dt, buffer=raw, offset=cur.pos, strides=(stride,)).copy() if n else np.zeros(0, dt)
    return meta, pts


def _livox_slow(msg: Any) -> tuple[dict[str, int], np.ndarray]:
    """Fallback: the deserialized message's Python point objects (only for unexpected layouts)."""
    names = [
        n
        for n in ("offset_time", "x", "y", "z", "reflectivity", "tag", "line")
        if msg.points and hasattr(msg.points[0], n)
    ]
    dt = np.dtype([(n, "f8") for n in names])
    pts = np.array([tuple(getattr(p, n) for n in names) for p in msg.points], dtype=dt)
    meta = {
        "timebase": int(getattr(msg, "timebase", 0)),
        "point_num": int(getattr(msg, "point_num", len(pts))),
        "stamp_ns": int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec),
    }
    return meta, pts


def _livox_fields(meta: dict[str, int], pts: np.ndarray, source: str | Path | None) -> dict[str, np.ndarray]:
    if "point_num" in meta and meta["point_num"] != len(pts):
        raise DataError(
            source, f"CustomMsg point_num {meta['point_num']} but {len(pts)} points: field counts do not match"
        )
    names = pts.dtype.names or ()
    out = {"xyz": np.stack([pts[c].astype(np.float64) for c in "xyz"], axis=1)}
    if "reflectivity" in names:
        out["intensity"] = pts["reflectivity"].astype(np.float64)
    if "line" in names:
        out["ring"] = pts["line"].astype(np.uint16)
    base_ns = meta.get("timebase") or meta["stamp_ns"]
    if "offset_time" in names:
        out["abs_time"] = 1e-9 * base_ns + 1e-9 * pts["offset_time"].astype(np.float64)
    return out


# ---- poses ---------------------------------------------------------------------------------------
class PoseInterpolator:
    """Poses at sorted times; `at(t)` interpolates (linear position, slerp rotation), no extrapolation."""

    def __init__(self, times: np.ndarray, poses: np.ndarray, source: str | Path | None = None):
        from scipy.spatial.transform import Rotation, Slerp

        times = np.asarray(times, np.float64)
        poses = np.asarray(poses, np.float64)
        if len(times) == 0:
            raise DataError(source, "no poses")
        order = np.argsort(times, kind="stable")
        times, poses = times[order], poses[order]
        keep = np.concatenate([[True], np.diff(times) > 0])  # Slerp needs strictly increasing times
        self.times, self.poses = times[keep], poses[keep]
        self._rot = Rotation.from_matrix(self.poses[:, :3, :3])
        self._slerp = Slerp(self.times, self._rot) if len(self.times) > 1 else None

    def covers(self, t: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
        t = np.asarray(t, np.float64)
        return (t >= self.times[0] - tolerance) & (t <= self.times[-1] + tolerance)

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """(M, 4, 4) poses at times `t` (clamped to the covered range)."""
        t = np.clip(np.atleast_1d(np.asarray(t, np.float64)), self.times[0], self.times[-1])
        out = np.tile(np.eye(4), (len(t), 1, 1))
        if self._slerp is None:
            out[:] = self.poses[0]
            return out
        out[:, :3, :3] = self._slerp(t).as_matrix()
        for axis in range(3):
            out[:, axis, 3] = np.interp(t, self.times, self.poses[:, axis, 3])
        return out


def _pose_matrix(pose: Any) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w], np.float64)
    m = np.eye(4)
    norm = np.linalg.norm(q)
    if not np.isfinite(q).all() or norm < 1e-9:
        raise ValueError(f"invalid quaternion {q.tolist()}")
    m[:3, :3] = Rotation.from_quat(q / norm).as_matrix()
    m[:3, 3] = (pose.position.x, pose.position.y, pose.position.z)
    return m


# ---- the reader --------------------------------------------------------------------------------------
@dataclass
class BagScans:
    """Scans of one bag: `frames()` yields Frames; `stats` fills in as they are read."""

    path: Path
    cloud_topic: str | None = None
    pose_topic: str | None = None  # None: auto (the only pose-typed topic, if exactly one); "none": no poses
    every: int = 1
    max_frames: int | None = None
    intensity_max: float = 255.0
    clip_intensity: bool = True  # False: intensity / intensity_max unclipped (the importer maps it itself)
    min_range: float = 0.0
    nan: str = "drop"
    pose_tolerance_s: float = 0.05
    extrinsic: np.ndarray | None = None
    sequence: str = "00"
    topics: dict[str, str] = field(default_factory=dict)
    cloud_type: str = ""
    stats: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.every < 1:
            raise DataError(None, f"every must be >= 1, got {self.every}")
        if self.nan not in ("drop", "error"):
            raise DataError(None, f"nan={self.nan!r}: expected 'drop' or 'error'")
        with _reader(self.path) as reader:
            self.topics = {name: (info.msgtype or "?") for name, info in reader.topics.items()}
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(self.topics.items())) or "(none)"
        clouds = [t for t, m in self.topics.items() if m == POINTCLOUD2 or m in LIVOX_TYPES]
        if self.cloud_topic is None:
            preferred = [t for t in DEFAULT_CLOUD_TOPICS if t in clouds]
            if preferred or len(clouds) == 1:
                self.cloud_topic = (preferred or clouds)[0]
            else:
                raise DataError(
                    self.path,
                    f"{'several' if clouds else 'no'} point-cloud topics; name one "
                    f"with cloud_topic. The bag has: {listing}",
                )
        if self.cloud_topic not in self.topics:
            raise DataError(self.path, f"no topic {self.cloud_topic!r}; the bag has: {listing}")
        self.cloud_type = self.topics[self.cloud_topic]
        if self.cloud_type != POINTCLOUD2 and self.cloud_type not in LIVOX_TYPES:
            raise DataError(
                self.path,
                f"topic {self.cloud_topic!r} is {self.cloud_type}, not a "
                f"PointCloud2 or Livox CustomMsg; the bag has: {listing}",
            )
        poses = [t for t, m in self.topics.items() if m in POSE_TYPES]
        if self.pose_topic is None:
            if len(poses) > 1:
                raise DataError(
                    self.path, f"several pose topics ({', '.join(sorted(poses))}); name one with pose_topic, or 'none'"
                )
            self.pose_topic = poses[0] if poses else "none"
        if self.pose_topic != "none":
            if self.pose_topic not in self.topics:
                raise DataError(self.path, f"no topic {self.pose_topic!r}; the bag has: {listing}")
            if self.topics[self.pose_topic] not in POSE_TYPES:
                raise DataError(
                    self.path,
                    f"topic {self.pose_topic!r} is {self.topics[self.pose_topic]}, "
                    f"not one of {', '.join(POSE_TYPES)}; the bag has: {listing}",
                )
        if self.extrinsic is not None:
            self.extrinsic = np.asarray(self.extrinsic, np.float64).reshape(4, 4)

    def _store(self, reader: Any, msgtype: str) -> Any:
        if msgtype in reader.typestore.fielddefs:
            return reader.typestore
        return default_typestore(reader.is2)

    def _deserialize(self, reader: Any, raw: bytes, msgtype: str) -> Any:
        store = self._store(reader, msgtype)
        try:
            return store.deserialize_cdr(raw, msgtype) if reader.is2 else store.deserialize_ros1(raw, msgtype)
        except Exception as exc:  # rosbags raises assorted errors on malformed bytes
            raise DataError(self.path, f"cannot decode a {msgtype} message: {exc}") from exc

    def read_poses(self, reader: Any = None) -> PoseInterpolator | None:
        """The pose topic's poses (None when there is none), from an open reader or a new one."""
        if self.pose_topic == "none":
            return None
        if reader is None:
            with _reader(self.path) as own:
                return self.read_poses(own)
        assert self.pose_topic is not None  # __post_init__ resolved the automatic choice
        conns = [c for c in reader.connections if c.topic == self.pose_topic]
        get = POSE_TYPES[self.topics[self.pose_topic]]
        times, mats = [], []
        for conn, _, raw in _messages(reader, conns, self.path):
            msg = self._deserialize(reader, raw, conn.msgtype)
            try:
                mats.append(_pose_matrix(get(msg)))
            except ValueError as exc:
                raise DataError(self.path, f"{self.pose_topic}: {exc}") from exc
            times.append(_stamp(msg.header))
        if not times:
            raise DataError(self.path, f"pose topic {self.pose_topic!r} has no messages")
        return PoseInterpolator(np.array(times), np.array(mats), self.path)

    def _decode(self, reader: Any, conn: Any, raw: bytes, index: int) -> dict[str, np.ndarray]:
        where = f"{self.path} [{self.cloud_topic} message {index}]"
        if conn.msgtype == POINTCLOUD2:
            msg = self._deserialize(reader, raw, conn.msgtype)
            return _pc2_fields(decode_pointcloud2(msg, where), _stamp(msg.header), where)
        store = self._store(reader, conn.msgtype)
        try:
            meta, pts = decode_livox_raw(raw, conn.msgtype, store, reader.is2, where)
        except (_Unsupported, KeyError):
            meta, pts = _livox_slow(self._deserialize(reader, raw, conn.msgtype))
        return _livox_fields(meta, pts, where)

    def frames(self) -> Iterator[Frame]:
        with _reader(self.path) as reader:
            yield from self._frames(reader)

    def _frames(self, reader: Any) -> Iterator[Frame]:
        poses = self.read_poses(reader)
        self.stats = {
            "messages": 0,
            "frames": 0,
            "points": 0,
            "dropped_nan": 0,
            "dropped_origin": 0,
            "dropped_no_pose": 0,
            "empty": 0,
            "cloud_topic": self.cloud_topic,
            "cloud_type": self.cloud_type,
            "pose_topic": self.pose_topic,
            "poses": "identity" if poses is None else "interpolated",
        }
        ext = np.eye(4) if self.extrinsic is None else self.extrinsic
        conns = [c for c in reader.connections if c.topic == self.cloud_topic]
        for index, (conn, bag_ns, raw) in enumerate(_messages(reader, conns, self.path)):
            self.stats["messages"] += 1
            if index % self.every:
                continue
            if self.max_frames is not None and self.stats["frames"] >= self.max_frames:
                break
            where = f"{self.path} [{self.cloud_topic} message {index}]"
            f = self._decode(reader, conn, raw, index)
            xyz = f["xyz"]
            finite = np.isfinite(xyz).all(axis=1)
            if not finite.all() and self.nan == "error":
                raise DataError(where, f"{int((~finite).sum())} points have NaN/inf coordinates")
            xyz0 = np.where(finite[:, None], xyz, 0.0)
            keep = finite & (np.einsum("ij,ij->i", xyz0, xyz0) > self.min_range**2)
            self.stats["dropped_nan"] += int((~finite).sum())
            self.stats["dropped_origin"] += int((finite & ~keep).sum())
            if not keep.any():
                self.stats["empty"] += 1
                continue
            f = {k: v[keep] for k, v in f.items()}
            abs_t = f.get("abs_time")
            start = float(abs_t.min()) if abs_t is not None else 1e-9 * bag_ns
            end = float(abs_t.max()) if abs_t is not None else start
            if poses is not None:
                if not poses.covers(np.array([start]), self.pose_tolerance_s)[0]:
                    self.stats["dropped_no_pose"] += 1
                    continue
                pose, end_pose = poses.at(np.array([start, end])) @ ext
            else:
                pose, end_pose = np.eye(4), None
            inten = f.get("intensity")
            if inten is not None:
                inten = inten / self.intensity_max
                inten = (np.clip(inten, 0, 1) if self.clip_intensity else inten).astype(np.float32)
            cloud = PointCloud(
                xyz=f["xyz"].astype(np.float32),
                intensity=inten,
                time=None if abs_t is None else (abs_t - start),
                ring=f.get("ring"),
            )
            frame = Frame(
                cloud=cloud,
                pose=pose,
                stamp=start,
                index=self.stats["frames"],
                sequence=self.sequence,
                end_pose=end_pose,
            )
            self.stats["frames"] += 1
            self.stats["points"] += len(cloud)
            yield frame
        if self.stats["frames"] == 0:
            st = self.stats
            raise DataError(
                self.path,
                f"no usable scans on {self.cloud_topic!r}: {st['messages']} messages, "
                f"{st['empty']} empty, {st['dropped_no_pose']} outside the pose "
                "time range",
            )


def bag_topics(path: str | Path) -> dict[str, str]:
    """Topic name -> message type of a ROS1 .bag or ROS2 bag folder."""
    with _reader(Path(path)) as reader:
        return {name: (info.msgtype or "?") for name, info in reader.topics.items()}


def read_bag(path: str | Path, **options: Any) -> list[Frame]:
    """All (selected) scans of a bag as Frames; options as `BagScans`."""
    return list(BagScans(Path(path), **options).frames())
