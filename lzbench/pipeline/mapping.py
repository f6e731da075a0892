"""Full-resolution point-cloud map accumulation (Section III-B) with a 2-D grid index for fast crops.

`PointMap` keeps every point of every scan (no downsampling unless `voxel` is set), in the float64
world frame, as plain numpy arrays: one array per field per chunk, no Python object per point. It
keeps x, y, z and the per-point fields `intensity`, `labels` and `materials` (the fields a crop
needs; a map point has no meaningful scan time or laser ring, so those are dropped). The fields are
fixed by the first frame; a later frame missing one fills it with 0 (for labels: unlabeled).

Motion compensation: a scan takes about 0.1 s, during which a drone at 12 m/s moves 1.2 m. When a
frame has per-point times and an `end_pose`, each point is placed with the pose interpolated at its
time: translation linearly, rotation by slerp (``R0 exp(s log(R0^T R1))``, Rodrigues' formula
vectorised over points), with ``s = time / scan_period``. `scan_period` is a map setting; when it is
None the frame's last point time is taken as the period (a spinning LiDAR's last point is one
revolution after its first). A frame with a `poses_at(times) -> (N, 4, 4)` attribute is used as is.

Index: points are bucketed in square `cell` x `cell` m cells keyed ``(cy << 32) + cx + 2^31`` and
each chunk is sorted by key, so one row of cells is one contiguous slice and a box query is one
`searchsorted` per chunk plus a slice per cell row. Scans arrive as small sorted chunks which are
merged log-structured (a chunk is merged into the one before it while that one is no more than
`merge_factor` times larger), so adding stays O(N log N) overall and a query touches O(log N)
chunks; `compact()` merges everything into one (done by `build_map`).

Crops (`crop_box`) come out in a local float32 frame whose origin (`PointCloud.origin`) is the box
centre in x-y at the map's minimum z, so every crop z is >= 0 and heights read as height above the
lowest mapped point; x and y run from -size/2 to +size/2. Where the compiled kernels are on
(lzbench.jit) a crop is one counting pass over the cut cells and one pass writing the points and
fields straight into the crop's arrays, each chunk's rows split over the kernels' threads; the numpy
path (slices and masks per cell row) is the reference it equals bit for bit (tests/test_jit.py).
"""

from __future__ import annotations

from collections.abc import Iterable, Sized
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from lzbench.errors import DataError
from lzbench.jit import jit_enabled, kernel, parts, run_parts
from lzbench.types import Frame, PointCloud

MAP_FIELDS = ("intensity", "labels", "materials")
_FIELD_DTYPES = {"intensity": np.float32, "labels": np.uint8, "materials": np.uint8}
_OFFSET = np.int64(1 << 31)
_KEY_MIN, _KEY_MAX = -float(1 << 31), float(1 << 31)  # cell coordinates the packed key holds


def _rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return np.eye(3)
    k = rotvec / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def _matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_rotvec()


def interpolate_poses(pose0: np.ndarray, pose1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(M, 4, 4) poses at fractions `s` between two poses: linear translation, slerp rotation."""
    s = np.asarray(s, np.float64)
    rel = _matrix_to_rotvec(pose0[:3, :3].T @ pose1[:3, :3])
    out = np.tile(np.eye(4), (len(s), 1, 1))
    for i, si in enumerate(s):  # M is small here (used for trajectories, not per point)
        out[i, :3, :3] = pose0[:3, :3] @ _rotvec_to_matrix(si * rel)
    out[:, :3, 3] = pose0[:3, 3] + s[:, None] * (pose1[:3, 3] - pose0[:3, 3])
    return out


def compensate_motion(xyz: np.ndarray, pose0: np.ndarray, pose1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(N, 3) float64 world points: each sensor point placed with the pose interpolated at its fraction
    s in [0, 1] of the way from `pose0` to `pose1` (slerp rotation, linear translation), vectorised."""
    p = np.asarray(xyz, np.float64)
    s = np.asarray(s, np.float64)
    rel = _matrix_to_rotvec(pose0[:3, :3].T @ pose1[:3, :3])
    theta = float(np.linalg.norm(rel))
    if theta > 1e-12:
        k = rel / theta
        phi = s * theta
        cos, sin = np.cos(phi)[:, None], np.sin(phi)[:, None]
        kp = p @ k
        p = p * cos + np.cross(k, p) * sin + np.outer(kp, k) * (1 - cos)
    world = p @ pose0[:3, :3].T
    world += pose0[:3, 3]
    world += s[:, None] * (pose1[:3, 3] - pose0[:3, 3])
    return world


@kernel
def _crop_count_kernel(x, y, cuts, edge, x1, x2, y1, y2):  # pragma: no cover - compiled (lzbench.jit)
    """Points a crop takes from one chunk: per cell row (a, m1, m2, b) of `cuts`, an edge row tests
    x and y on [a, b); another tests x on its first [a, m1) and last [m2, b) cell and takes the
    cells between whole (`crop_box`)."""
    total = 0
    for r in range(cuts.shape[0]):
        a, m1, m2, b = cuts[r, 0], cuts[r, 1], cuts[r, 2], cuts[r, 3]
        if b <= a:
            continue
        if edge[r]:
            for i in range(a, b):
                total += (x[i] >= x1) & (x[i] < x2) & (y[i] >= y1) & (y[i] < y2)
        else:
            for i in range(a, m1):
                total += (x[i] >= x1) & (x[i] < x2)
            total += max(m2 - m1, 0)
            for i in range(max(m2, m1), b):
                total += (x[i] >= x1) & (x[i] < x2)
    return total


@kernel
def _crop_write_kernel(
    x, y, z, cuts, edge, x1, x2, y1, y2, cx, cy, z0, xyz, off, f_int, o_int, f_lab, o_lab, f_mat, o_mat
):  # pragma: no cover - compiled (lzbench.jit)
    """Write the points `_crop_count_kernel` counts, in its order, from index `off` on: float32(x - cx),
    float32(y - cy), float32(z - z0) (a float64 subtract rounded once, as numpy's cast does) and the
    fields whose output arrays are not empty. Returns the next free index. Whole runs (the cells
    between a row's first and last) are copied without a test, so that loop vectorises."""
    has_int, has_lab, has_mat = o_int.shape[0] > 0, o_lab.shape[0] > 0, o_mat.shape[0] > 0
    o = off
    for r in range(cuts.shape[0]):
        a, m1, m2, b = cuts[r, 0], cuts[r, 1], cuts[r, 2], cuts[r, 3]
        if b <= a:
            continue
        # (start, end, test y too) of the tested runs; the whole run [m1, m2) lies between them
        for part in range(3):
            if edge[r]:
                if part:
                    break
                p, q = a, b
            elif part == 1:
                n = max(m2 - m1, 0)
                for j in range(n):
                    i = m1 + j
                    xyz[o + j, 0] = np.float32(x[i] - cx)
                    xyz[o + j, 1] = np.float32(y[i] - cy)
                    xyz[o + j, 2] = np.float32(z[i] - z0)
                if has_int:
                    o_int[o : o + n] = f_int[m1 : m1 + n]
                if has_lab:
                    o_lab[o : o + n] = f_lab[m1 : m1 + n]
                if has_mat:
                    o_mat[o : o + n] = f_mat[m1 : m1 + n]
                o += n
                continue
            else:
                p, q = (a, m1) if part == 0 else (max(m2, m1), b)
            test_y = edge[r]
            for i in range(p, q):
                keep = (x[i] >= x1) & (x[i] < x2)
                if test_y:
                    keep = keep & (y[i] >= y1) & (y[i] < y2)
                if keep:
                    xyz[o, 0] = np.float32(x[i] - cx)
                    xyz[o, 1] = np.float32(y[i] - cy)
                    xyz[o, 2] = np.float32(z[i] - z0)
                    if has_int:
                        o_int[o] = f_int[i]
                    if has_lab:
                        o_lab[o] = f_lab[i]
                    if has_mat:
                        o_mat[o] = f_mat[i]
                    o += 1
    return o


@dataclass
class _Chunk:
    """Points sorted by cell key; `cells` the distinct keys, `starts` (len(cells) + 1) their offsets.
    Columns are separate contiguous float64 arrays so masks and copies run at memory speed."""

    cells: np.ndarray
    starts: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    fields: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.x)

    @classmethod
    def from_sorted(cls, keys: np.ndarray, x, y, z, fields) -> _Chunk:
        first = np.flatnonzero(np.diff(keys)) + 1
        starts = np.concatenate([[0], first, [len(keys)]]).astype(np.int64)
        return cls(cells=keys[starts[:-1]], starts=starts, x=x, y=y, z=z, fields=fields)

    def keys(self) -> np.ndarray:
        return np.repeat(self.cells, np.diff(self.starts))

    def row_cuts(self, bounds: np.ndarray, one_column: bool) -> np.ndarray:
        """(rows, 4) point offsets (a, m1, m2, b) per cell row of a box: its start, the end of its
        first cell, the start of its last cell, its end (`bounds`: the four cell keys per row)."""
        cuts = self.starts[np.searchsorted(self.cells, bounds.ravel())].reshape(-1, 4)
        if one_column:  # one cell column: its first and last cell are the same
            cuts[:, 1] = cuts[:, 2] = cuts[:, 3]
        return cuts


class PointMap:
    """Full-resolution world map, incremental, with a 2-D grid index (module docstring)."""

    def __init__(
        self,
        cell: float = 5.0,
        scan_period: float | None = None,
        voxel: float | None = None,
        merge_factor: float = 2.0,
        sequence: str = "00",
    ):
        if not cell > 0:
            raise ValueError(f"cell must be positive, got {cell}")
        self.cell = float(cell)
        self.scan_period = scan_period
        self.voxel = voxel
        self.merge_factor = float(merge_factor)
        self.sequence = sequence
        self._chunks: list[_Chunk] = []
        self._poses: list[np.ndarray] = []
        self._trajectory: np.ndarray | None = None
        self.fields: tuple[str, ...] | None = None
        self.z_min, self.z_max = np.inf, -np.inf
        self.x_min, self.x_max, self.y_min, self.y_max = np.inf, -np.inf, np.inf, -np.inf

    # ---- building ---------------------------------------------------------------------------------
    def __len__(self) -> int:
        return sum(len(c) for c in self._chunks)

    @property
    def trajectory(self) -> np.ndarray:
        """(K, 4, 4) poses of the frames added so far."""
        if self._trajectory is None or len(self._trajectory) != len(self._poses):
            self._trajectory = np.array(self._poses).reshape(-1, 4, 4)
        return self._trajectory

    @property
    def n_chunks(self) -> int:
        return len(self._chunks)

    def world_points(self, frame: Frame, motion_compensate: bool = True) -> np.ndarray:
        """(N, 3) float64 world coordinates of a frame's points (motion compensated if possible)."""
        cloud = frame.cloud
        xyz = np.asarray(cloud.xyz, np.float64)
        poses_at = getattr(frame, "poses_at", None)
        if motion_compensate and poses_at is not None and cloud.time is not None:
            poses = poses_at(np.asarray(cloud.time, np.float64))
            return np.einsum("nij,nj->ni", poses[:, :3, :3], xyz) + poses[:, :3, 3]
        if motion_compensate and frame.end_pose is not None and cloud.time is not None and len(xyz):
            t = np.asarray(cloud.time, np.float64)
            period = self.scan_period if self.scan_period else float(t.max())
            if period > 0:
                s = np.clip(t / period, 0.0, 1.0)
                return compensate_motion(xyz, frame.pose, np.asarray(frame.end_pose, np.float64), s)
        world = xyz @ frame.pose[:3, :3].T
        world += frame.pose[:3, 3]
        return world

    def _keys(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        fx, fy = np.floor(x / self.cell), np.floor(y / self.cell)
        # A key packs two signed 32-bit cell coordinates: beyond them (a point 10^7 km out at 5 m
        # cells) keys would wrap and put points in wrong cells, silently.
        for name, f in (("x", fx), ("y", fy)):
            if len(f) and not (_KEY_MIN <= f.min() and f.max() < _KEY_MAX):
                raise DataError(
                    None,
                    f"map point {name} = {float(f.min() if f.min() < _KEY_MIN else f.max()) * self.cell:.6g} m "
                    f"is beyond the map index (|{name}| < {_KEY_MAX * self.cell:.3g} m at {self.cell:g} m cells); "
                    "wrong pose or far outlier?",
                )
        return (fy.astype(np.int64) << 32) + (fx.astype(np.int64) + _OFFSET)

    def add(self, frame: Frame, motion_compensate: bool = True) -> None:
        """Append one scan: into the world frame, bucketed, sorted, merged into the index."""
        cloud = frame.cloud
        world = self.world_points(frame, motion_compensate)
        if not np.isfinite(world).all():
            raise DataError(None, f"frame {frame.index} of sequence {frame.sequence}: NaN/inf points or pose")
        if self.fields is None:
            self.fields = tuple(f for f in MAP_FIELDS if getattr(cloud, f) is not None)
        values = {}
        for name in self.fields:
            v = getattr(cloud, name)
            values[name] = (
                np.zeros(len(world), _FIELD_DTYPES[name]) if v is None else np.asarray(v, _FIELD_DTYPES[name])
            )
        if self.voxel and len(world):  # optional: keep the first point of each voxel of this scan
            q = np.floor(world / self.voxel).astype(np.int64)
            _, keep = np.unique(q, axis=0, return_index=True)
            keep.sort()
            world = world[keep]
            values = {k: v[keep] for k, v in values.items()}
        self._poses.append(np.array(frame.pose, np.float64))
        if not len(world):
            return
        keys = self._keys(world[:, 0], world[:, 1])
        order = np.argsort(keys, kind="stable")
        chunk = _Chunk.from_sorted(
            keys[order], world[order, 0], world[order, 1], world[order, 2], {k: v[order] for k, v in values.items()}
        )
        lo, hi = world.min(axis=0), world.max(axis=0)
        self.x_min, self.x_max = min(self.x_min, lo[0]), max(self.x_max, hi[0])
        self.y_min, self.y_max = min(self.y_min, lo[1]), max(self.y_max, hi[1])
        self.z_min, self.z_max = min(self.z_min, lo[2]), max(self.z_max, hi[2])
        self._chunks.append(chunk)
        while len(self._chunks) > 1 and len(self._chunks[-2]) <= self.merge_factor * len(self._chunks[-1]):
            last = self._chunks.pop()
            self._chunks[-1] = self._merge([self._chunks[-1], last])

    @staticmethod
    def _merge(chunks: list[_Chunk]) -> _Chunk:
        keys = np.concatenate([c.keys() for c in chunks])
        order = np.argsort(keys, kind="stable")  # timsort: sorted runs merge in linear time
        cat = lambda arrs: np.concatenate(arrs).take(order)  # noqa: E731
        return _Chunk.from_sorted(
            keys.take(order),
            cat([c.x for c in chunks]),
            cat([c.y for c in chunks]),
            cat([c.z for c in chunks]),
            fields={k: cat([c.fields[k] for c in chunks]) for k in chunks[0].fields},
        )

    def compact(self) -> None:
        """Merge every chunk into one (fastest queries)."""
        if len(self._chunks) > 1:
            self._chunks = [self._merge(self._chunks)]

    # ---- querying ---------------------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[float, float, float, float, float, float]:
        """x_min, x_max, y_min, y_max, z_min, z_max of the map (world frame)."""
        return (
            float(self.x_min),
            float(self.x_max),
            float(self.y_min),
            float(self.y_max),
            float(self.z_min),
            float(self.z_max),
        )

    def crop_box(self, centre_xy: np.ndarray, size=(100.0, 100.0)) -> PointCloud:
        """Points with x in [cx - sx/2, cx + sx/2) and y likewise, over the map's full z range, in the
        local float32 frame whose origin is (cx, cy, map z_min) (module docstring). Every map field
        is kept. An empty box gives an empty cloud with the same fields."""
        cx, cy = float(centre_xy[0]), float(centre_xy[1])
        # np.isscalar's stub narrows to every scalar type (complex too); size is a real number here
        sx, sy = (float(cast(float, size)),) * 2 if np.isscalar(size) else (float(size[0]), float(size[1]))
        x1, x2, y1, y2 = cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2
        z0 = float(self.z_min) if np.isfinite(self.z_min) else 0.0
        origin = np.array([cx, cy, z0])
        names = self.fields or ()
        if not self._chunks:
            return PointCloud(
                np.zeros((0, 3), np.float32), origin=origin, **{k: np.zeros(0, _FIELD_DTYPES[k]) for k in names}
            )
        c = self.cell
        cy1, cy2 = int(np.floor(y1 / c)), int(np.floor(y2 / c))
        cx1, cx2 = np.int64(np.floor(x1 / c)) + _OFFSET, np.int64(np.floor(x2 / c)) + _OFFSET
        rows = np.arange(cy1, cy2 + 1, dtype=np.int64) << 32
        # per cell row: [first cell | cells fully inside in x | last cell]; the first and last rows
        # are cut in y as well. Whole pieces are copied as slices, cut pieces through a mask.
        bounds = np.stack([rows + cx1, rows + cx1 + 1, rows + cx2, rows + cx2 + 1], axis=1)
        edge_row = np.zeros(len(rows), bool)
        edge_row[[0, -1]] = True
        if jit_enabled():
            box = (x1, x2, y1, y2)
            return self._crop_compiled(bounds, edge_row, cx2 == cx1, box, origin, names)
        pieces: list[tuple[_Chunk, int, int, np.ndarray | None]] = []
        sel: np.ndarray | None  # rows of a piece to copy; None: the whole slice
        total = 0
        for chunk in self._chunks:
            cuts = chunk.row_cuts(bounds, cx2 == cx1)
            for (a, m1, m2, b), edge in zip(cuts.tolist(), edge_row.tolist()):
                if b <= a:
                    continue
                for j, (p, q) in enumerate([(a, b)] if edge else [(a, m1), (m1, m2), (m2, b)]):
                    if q <= p:
                        continue
                    if not edge and j == 1:
                        pieces.append((chunk, p, q, None))
                        total += q - p
                        continue
                    xs, ys = chunk.x[p:q], chunk.y[p:q]
                    keep = (xs >= x1) & (xs < x2)
                    if edge:
                        keep &= (ys >= y1) & (ys < y2)
                    sel = np.flatnonzero(keep)
                    if len(sel) == q - p:
                        pieces.append((chunk, p, q, None))
                    elif len(sel):
                        pieces.append((chunk, p, q, sel))
                    total += len(sel)
        xyz = np.empty((total, 3), np.float32)
        kw = {k: np.empty(total, _FIELD_DTYPES[k]) for k in names}
        off = 0
        for chunk, p, q, sel in pieces:
            n = q - p if sel is None else len(sel)
            dst = slice(off, off + n)
            for axis, (col, o) in enumerate(((chunk.x, cx), (chunk.y, cy), (chunk.z, z0))):
                src = col[p:q] if sel is None else col[p:q].take(sel)
                np.subtract(src, o, out=xyz[dst, axis], casting="unsafe")
            for k in names:
                kw[k][dst] = chunk.fields[k][p:q] if sel is None else chunk.fields[k][p:q].take(sel)
            off += n
        return PointCloud(xyz, origin=origin, **kw)

    def _crop_compiled(
        self,
        bounds: np.ndarray,
        edge_row: np.ndarray,
        one_column: bool,
        box: tuple[float, float, float, float],
        origin: np.ndarray,
        names: tuple[str, ...],
    ) -> PointCloud:
        """`crop_box` through the compiled kernels (lzbench.jit): the same pieces in the same order,
        one counting pass over the cut pieces, then one pass writing the local float32 points and
        the fields straight into the crop's arrays. Bit for bit the numpy path's output."""
        # work units in output order: (chunk, its cell rows r0:r1), each chunk's rows split into
        # contiguous parts of about equal point spans when several threads run (lzbench.jit)
        units: list[tuple[_Chunk, np.ndarray, np.ndarray]] = []
        for chunk in self._chunks:
            cuts = chunk.row_cuts(bounds, one_column)
            span = np.cumsum(np.maximum(cuts[:, 3] - cuts[:, 0], 0))
            ranges = parts(int(span[-1]) if len(span) else 0)
            rows = [0, *(int(np.searchsorted(span, b, side="left")) + 1 for _, b in ranges[:-1]), len(cuts)]
            units += [(chunk, cuts[r0:r1], edge_row[r0:r1]) for r0, r1 in zip(rows[:-1], rows[1:]) if r1 > r0]
        counts = run_parts(_crop_count_kernel, [(c.x, c.y, cuts, edge, *box) for c, cuts, edge in units])
        offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])
        total = int(offsets[-1])
        xyz = np.empty((total, 3), np.float32)
        kw = {k: np.empty(total, _FIELD_DTYPES[k]) for k in names}
        # the kernel's fixed field slots: an absent field is a 0-length array it never touches
        none_f, none_u = np.zeros(0, np.float32), np.zeros(0, np.uint8)
        out_f = [kw.get("intensity", none_f), kw.get("labels", none_u), kw.get("materials", none_u)]
        calls = []
        for (chunk, cuts, edge), off in zip(units, offsets[:-1].tolist()):
            src = [chunk.fields.get(k, d) if k in kw else d for k, d in zip(MAP_FIELDS, (none_f, none_u, none_u))]
            calls.append(
                (chunk.x, chunk.y, chunk.z, cuts, edge, *box, origin[0], origin[1], origin[2], xyz, off,
                 src[0], out_f[0], src[1], out_f[1], src[2], out_f[2])
            )  # fmt: skip
        run_parts(_crop_write_kernel, calls)
        return PointCloud(xyz, origin=origin, **kw)

    def points(self) -> PointCloud:
        """The whole map as one float64 world-frame cloud (copies; for export and tests)."""
        names = self.fields or ()
        if not self._chunks:
            return PointCloud(np.zeros((0, 3)), **{k: np.zeros(0, _FIELD_DTYPES[k]) for k in names})
        xyz = np.column_stack([np.concatenate([getattr(c, a) for c in self._chunks]) for a in "xyz"])
        return PointCloud(xyz, **{k: np.concatenate([c.fields[k] for c in self._chunks]) for k in names})


def build_map(
    frames: Iterable[Frame], motion_compensate: bool = True, progress: bool = False, **map_options
) -> PointMap:
    """A compacted `PointMap` of all `frames` (options: cell, scan_period, voxel, sequence)."""
    pmap = PointMap(**map_options)
    from lzbench.progress import progress_bar

    total = len(frames) if isinstance(frames, Sized) else None
    for frame in progress_bar(frames, enabled=progress, total=total, desc=f"map {pmap.sequence}", unit="scan"):
        if pmap.sequence == "00" and "sequence" not in map_options:
            pmap.sequence = frame.sequence
        pmap.add(frame, motion_compensate=motion_compensate)
    pmap.compact()
    return pmap
