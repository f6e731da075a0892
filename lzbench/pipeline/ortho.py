"""Orthographic (top-down) projection of a cloud onto the x-y plane: the paper's Algorithm 2.

Every input point gets a pixel (`px` column from x, `py` row from y, as in the released code);
one point per pixel wins and fills the five channels. Where the paper and its released code
(CENet-LZ `common/laserscan.py`, see docs/reference.md §1.2) differ, both are options:

* ``winner`` (which point fills a pixel when several fall in it):
  ``"highest"`` (default): the highest z. This is the paper's stated intent (Section III-E: "the
  points closest to the sensor, typically the highest points such as treetops, buildings").
  ``"nearest"``: the smallest Euclidean range from the coordinate origin, which is what the code does
  (sort by descending range, last write wins). ``"lowest"``: the lowest z (the paper's literal words).
  Exact ties go to the point with the larger index (the code's unstable argsort breaks them arbitrarily).
* ``scale``: ``"minmax"`` (the code and eqs. 2-3): x and y min-max normalised independently to
  0..size-1 with int truncation, so the cloud fills the square and the aspect ratio is not kept.
  ``"metric"``: one pixel size ``pixel_m`` (metres) on both axes, the image centred on ``centre``
  (default: the middle of the cloud's x-y bounding box); ``pixel_m=None`` picks the size that fits the
  larger extent. Points falling outside a metric image get ``px = py = -1`` and back-project to 0.
* ``channels``: any order of ``range, x, y, z, intensity``; the code's order is the default (the paper
  writes x, y, z, d, r).
* ``drop_index0``: the code's ``proj_mask = proj_idx > 0`` treats the pixel won by point 0 as empty;
  that off-by-one is a bug and is off by default.

Degenerate input never gives NaN: with one point, or constant x or y, the constant axis maps to the
middle pixel. Empty pixels hold -1 in every channel (before normalisation), as in the code.

Speed: float32 input takes one compiled pass (`lzbench.pipeline.orthojit`, where lzbench.jit is on),
else one fused, blocked numpy pass per scale (`_minmax_slots`, `_metric_slots`):
pixels, flat slots and the per-pixel winner in cache-sized blocks, with the same float32
operations in the same order as the general path, so the image, the pixel maps and the labels are
bit-identical to it (tests/test_ortho.py checks both on simulated crops). Quick scale's metric
128 x 128 image took the general path before and ran at about 40 % of the fused speed.

Normalisation (`normalise`) follows the code: ``(image - mean) / std``, then multiplied by the mask.
`KITTI_MEAN` / `KITTI_STD` are the statistics the released model uses (CENet's SemanticKITTI values);
`channel_stats` computes them from a training split instead.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.jit import jit_enabled, take
from lzbench.pipeline import orthojit

CHANNEL_NAMES = ("range", "x", "y", "z", "intensity")
WINNERS = ("highest", "nearest", "lowest")
SCALES = ("minmax", "metric")

# CENet's SemanticKITTI statistics, used unchanged by the released CENet-LZ model (docs/reference.md §1.1),
# in the order range, x, y, z, intensity.
KITTI_MEAN = np.array([11.71279, -0.1023471, 0.4952, -1.0545, 0.2877], dtype=np.float32)
KITTI_STD = np.array([10.24, 12.295865, 9.4287, 0.8643, 0.1450], dtype=np.float32)
# The alternative set left commented out in the released config (probably aerial statistics).
AERIAL_MEAN = np.array([28.503746, -0.1384304, -0.38691378, 1.6081798, 0.3190076], dtype=np.float32)
AERIAL_STD = np.array([14.835834, 24.094091, 18.331665, 6.144547, 0.18441187], dtype=np.float32)


class OrthoProjection:
    """The projected image and the point-to-pixel maps needed to bring pixel labels back to points.

    image: (C, H, W) float32 in `channels` order, -1 where empty (not normalised).
    mask: (H, W) bool, True where a point landed.  idx: (H, W) int64 winning point, -1 where empty.
    px, py: (N,) int64 column and row of every input point (-1 outside a metric image).
    xyz: the input points (a reference, not a copy), so `range` can be computed when a KNN
    back-projection asks for it.  pixel_m: metres per pixel (x, y).  bounds: x_min, x_max, y_min, y_max
    of the image's footprint in the input frame.

    `px` and `py` may be left out when `slot` is given: they are then derived from it on first use
    (``slot % W``, ``slot // W``, -1 for the outside slot H * W) and kept. The projection plus
    back-projection only needs `slot`, and writing two more (N,) int64 arrays would cost a third of
    the projection's time.
    """

    def __init__(
        self,
        image: np.ndarray,
        mask: np.ndarray,
        idx: np.ndarray,
        px: np.ndarray | None = None,
        py: np.ndarray | None = None,
        channels: tuple[str, ...] = CHANNEL_NAMES,
        xyz: np.ndarray | None = None,
        pixel_m: tuple[float, float] = (0.0, 0.0),
        bounds: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        slot: np.ndarray | None = None,
        outside: int = 0,
    ):
        if (px is None or py is None) and slot is None:
            raise ValueError("an OrthoProjection needs px and py, or slot")
        self.image, self.mask, self.idx = image, mask, idx
        self._px, self._py = px, py
        self.channels = tuple(channels)
        self.xyz = xyz
        self.pixel_m, self.bounds = pixel_m, bounds
        self.slot = slot  # (N,) int64 (int32 from the compiled kernel) flat pixel py * W + px, H * W outside
        self.outside = outside  # how many points fell outside a metric image

    def __repr__(self) -> str:
        pts = self.slot if self._px is None else self._px
        assert pts is not None  # the constructor requires px and py, or slot
        n = len(pts)
        return (
            f"OrthoProjection(shape={self.shape}, points={n}, "
            f"channels={self.channels}, pixel_m={self.pixel_m}, outside={self.outside})"
        )

    def _pixels_from_slot(self) -> None:
        assert self.slot is not None  # only called when px / py were left out, so slot was given
        w = self.mask.shape[1]
        py, px = np.divmod(self.slot.astype(np.int64, copy=False), w)
        if self.outside:
            out = self.slot >= self.mask.size
            px[out] = -1
            py[out] = -1
        self._px, self._py = px, py

    @property
    def px(self) -> np.ndarray:
        if self._px is None:
            self._pixels_from_slot()
        assert self._px is not None  # set by _pixels_from_slot
        return self._px

    @px.setter
    def px(self, value: np.ndarray) -> None:
        self._px = value

    @property
    def py(self) -> np.ndarray:
        if self._py is None:
            self._pixels_from_slot()
        assert self._py is not None  # set by _pixels_from_slot
        return self._py

    @py.setter
    def py(self, value: np.ndarray) -> None:
        self._py = value

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    @property
    def range(self) -> np.ndarray:
        """(N,) float32 Euclidean range of every input point from the coordinate origin."""
        if self.xyz is None:
            raise ValueError("this projection does not keep its points; range is unknown")
        # same arithmetic as the image's range channel, so a winner's range equals its pixel's
        return point_range(np.asarray(self.xyz)).astype(np.float32, copy=False)

    @property
    def range_image(self) -> np.ndarray:
        """(H, W) float32 range of each pixel's winner, -1 where empty (what KNN searches)."""
        if "range" in self.channels:
            return self.image[self.channels.index("range")]
        out = np.full(self.mask.shape, -1.0, np.float32)
        won = self.idx[self.mask]
        out[self.mask] = self.range[won]
        return out


def _image_shape(size: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(size, int | np.integer):
        h = w = int(size)
    else:
        h, w = (int(s) for s in size)
    if h < 1 or w < 1:
        raise ValueError(f"image size must be positive, got {size}")
    return h, w


def squared_range(xyz: np.ndarray) -> np.ndarray:
    """(N,) x^2 + y^2 + z^2 in xyz's dtype, summed in that order (as np.linalg.norm does); column-wise
    because that is 3x faster than einsum on (N, 3) arrays."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    out = np.square(x)
    out += np.square(y)
    out += np.square(z)
    return out


def point_range(xyz: np.ndarray) -> np.ndarray:
    out = squared_range(xyz)
    return np.sqrt(out, out=out)


def _minmax_axis(values: np.ndarray, n_pixels: int):
    """The code's eq. 2-3 on one axis: ((v - min) / (max - min)) * (n - 1), truncated to int.

    Returns (pixels, min, max). A constant axis (one point, or all equal) would be 0 / 0 in the code;
    it maps to the middle pixel here.
    """
    t = np.array(values, copy=True)  # one strided read; min, max and the arithmetic then run contiguous
    if not len(t):
        zero = values.dtype.type(0)
        return np.zeros(0, np.int64), zero, zero
    lo, hi = t.min(), t.max()
    extent = hi - lo
    if not extent > 0:
        return np.full(len(values), (n_pixels - 1) // 2, np.int64), lo, hi
    # Same operations in the same order as the reference, so pixel borders agree bit for bit;
    # in place, because fresh temporaries of N floats cost more than the arithmetic.
    t -= lo
    t /= extent
    t *= values.dtype.type(n_pixels - 1)
    return t.astype(np.int64), lo, hi


def _metric_axis(values: np.ndarray, centre: float, pixel: float, n_pixels: int) -> np.ndarray:
    """floor((v - centre) / pixel + n/2); -1 outside the image."""
    t = np.subtract(values, values.dtype.type(centre))
    t *= values.dtype.type(1.0 / pixel)
    t += values.dtype.type(n_pixels / 2.0)
    np.floor(t, out=t)
    out = t.astype(np.int64)
    out[(t < 0) | (t >= n_pixels)] = -1
    return out


# Points per block of the blocked passes: a block's temporaries (a few float32 / int64 arrays of this
# length) stay in L2 cache, so only the input and the per-point outputs travel through memory, and
# the Python overhead (about 15 numpy calls a block) stays near 1 ms for 2 M points.
_BLOCK = 1 << 16
# Points per row of the (R, 3 * _LANES) view of an (N, 3) array that the extrema run on: reductions
# over axis 0 of rows that long are contiguous SIMD loops, where a strided column costs ~6x as much.
_LANES = 256
_LOW32 = np.uint32(0xFFFFFFFF)
# The packed keys are written as two 32-bit words (see `_KeyPacker`), which needs little-endian int64.
_LITTLE_ENDIAN = sys.byteorder == "little"


def column_extrema(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) min and (3,) max of an (N >= 1, 3) C-contiguous array per column, in one memory pass.

    The same values as ``xyz[:, k].min()`` (min and max are exact; of a -0.0 and a +0.0 either may
    come back); NaN propagates likewise. float32 input takes `orthojit.column_extrema` where lzbench.jit is
    on (half the time of the blocked numpy pass)."""
    if xyz.dtype == np.float32 and jit_enabled():
        return orthojit.column_extrema(xyz)
    n0 = len(xyz) - len(xyz) % _LANES
    lo, hi = xyz[n0:].min(axis=0, initial=np.inf), xyz[n0:].max(axis=0, initial=-np.inf)
    if n0:
        rows = xyz[:n0].reshape(-1, 3 * _LANES)
        step = max(_BLOCK // _LANES, 1)
        row_lo, row_hi = rows[:step].min(axis=0), rows[:step].max(axis=0)
        for r in range(step, len(rows), step):  # min and max of a block while it is in cache
            blk = rows[r : r + step]
            np.minimum(row_lo, blk.min(axis=0), out=row_lo)
            np.maximum(row_hi, blk.max(axis=0), out=row_hi)
        lo = np.minimum(lo, row_lo.reshape(_LANES, 3).min(axis=0))
        hi = np.maximum(hi, row_hi.reshape(_LANES, 3).max(axis=0))
    return lo.astype(xyz.dtype), hi.astype(xyz.dtype)


class _KeyPacker:
    """Per-pixel winners of float32 keys by one int64 max (or min) reduction per block of points.

    Each point's key is the int64 whose high 32-bit word holds the float's bits and whose low word
    holds the point index (reversed, ``2^32 - 1 - i``, for a minimum), so the reduction finds the best
    value and, among exact ties, the largest index, as the three-pass rule does. The float's bits as
    int32 order like the float once -0.0 is +0.0 (adding +0.0 does that, and makes equal floats equal
    bits) and, where negatives occur (`signed`), the 31 low bits of negative values are flipped. NaN
    keys must not reach the packer: their bits would be ordered, where the three-pass rule leaves
    their pixel empty. Both words are written in place through int32 / uint32 views.
    """

    def __init__(self, n_pixels: int, largest: bool, signed: bool, block: int):
        self.largest, self.signed = largest, signed
        self.ufunc = np.maximum if largest else np.minimum
        info = np.iinfo(np.int64)
        # the sentinels are the keys of NaNs, which never reach the packer
        self.empty = info.min if largest else info.max
        self.best = np.full(n_pixels + 1, self.empty, np.int64)
        self.keys = np.empty(block, np.int64)
        words = self.keys.view(np.uint32).reshape(-1, 2)
        self.low, self.high = words[:, 0], words[:, 1].view(np.float32)
        ids = np.arange(block, dtype=np.uint32)
        self.ids = ids if largest else np.subtract(_LOW32, ids, out=ids)

    def add(self, slot: np.ndarray, values: np.ndarray, start: int, canonical: bool = False) -> None:
        """Reduce the points start .. start + len(slot) with these float32 key values (any layout)."""
        self.pack(values, start, canonical)
        self.reduce(slot)

    def pack(self, values: np.ndarray, start: int, canonical: bool = False) -> None:
        """Write the keys of points start .. start + len(values); `canonical`: no -0.0 among them."""
        k = len(values)
        high = self.high[:k]
        if not canonical:
            np.add(values, np.float32(0), out=high)  # -0.0 becomes +0.0
        elif values.ctypes.data != high.ctypes.data:  # not already written in place by the caller
            np.copyto(high, values)
        if self.signed:
            bits = high.view(np.int32)
            flip = bits >> 31
            flip &= 0x7FFFFFFF
            bits ^= flip
        (np.add if self.largest else np.subtract)(self.ids[:k], np.uint32(start), out=self.low[:k])
        self._k = k

    def reduce(self, slot: np.ndarray) -> None:
        """Fold the keys written by the last `pack` into the per-pixel best."""
        self.ufunc.at(self.best, slot, self.keys[: self._k])

    def winners(self) -> np.ndarray:
        """(n_pixels,) int64 winning point per pixel, -1 where none (the outside slot dropped)."""
        best = self.best[:-1]
        idx = (best & 0xFFFFFFFF) if self.largest else (0xFFFFFFFF - (best & 0xFFFFFFFF))
        idx[best == self.empty] = -1
        return idx


def _pixel_winners_exact(slot: np.ndarray, key: np.ndarray, n_pixels: int, largest: bool) -> np.ndarray:
    """The general rule for any key dtype (float64, or keys with NaN), in three passes: a ufunc.at
    reduction for the best key, a comparison, and a fancy assignment (numpy keeps the last of repeated
    indices, i.e. the largest point index). A pixel whose best key is NaN has no winner."""
    best = np.full(n_pixels + 1, -np.inf if largest else np.inf, dtype=key.dtype)
    (np.maximum if largest else np.minimum).at(best, slot, key)
    hits = np.flatnonzero(key == best.take(slot))
    idx = np.full(n_pixels + 1, -1, dtype=np.int64)
    idx[slot.take(hits)] = hits
    return idx[:n_pixels]


def pixel_winners(slot: np.ndarray, key: np.ndarray, n_pixels: int, largest: bool) -> np.ndarray:
    """(n_pixels,) int64: per flat pixel, the index of the point with the largest (or smallest) key.

    `slot` is each point's flat pixel in [0, n_pixels]; slot n_pixels collects points outside the
    image and is dropped. Ties go to the larger point index; pixels nobody hit hold -1. Float32 keys
    without NaN take one packed (key, index) reduction per cache-sized block (`_KeyPacker`); other
    keys take `_pixel_winners_exact`, which gives the same result.
    """
    key = np.asarray(key)
    n = len(key)
    if key.dtype != np.float32 or not n or n >= 1 << 32 or not _LITTLE_ENDIAN or np.isnan(lo := key.min()):
        return _pixel_winners_exact(slot, key, n_pixels, largest)
    packer = _KeyPacker(n_pixels, largest, signed=bool(lo < 0), block=min(n, _BLOCK))
    for s in range(0, n, _BLOCK):
        packer.add(slot[s : s + _BLOCK], key[s : s + _BLOCK], s)
    return packer.winners()


def _minmax_slots(
    xyz: np.ndarray, lo: np.ndarray, hi: np.ndarray, h: int, w: int, winner: str
) -> tuple[np.ndarray, np.ndarray]:
    """The minmax pixels of every float32 point and the pixel winners, fused in one blocked pass.

    Per block of points: each axis is ``((v - min) / (max - min)) * (n - 1)`` in float32 (the
    reference's operations in its order, so pixel borders agree bit for bit) truncated toward zero;
    ``slot = py * W + px``; and the winner's key reduced into the pixel table (`_KeyPacker`). A
    constant axis (one point, or all equal) maps to the middle pixel. `lo`, `hi` are the per-column
    extrema and hold no NaN. Returns (slot, winners).
    """
    n = len(xyz)
    # per axis: subtract, divide, multiply (then truncate); a constant axis is 0 plus the middle pixel
    # (min, extent, pixels - 1, middle pixel or None) per axis
    ops: list[tuple[Any, Any, np.float32, np.float32 | None]] = []
    for axis, size in ((0, w), (1, h)):
        extent = hi[axis] - lo[axis]
        if extent > 0:
            ops.append((lo[axis], extent, np.float32(size - 1), None))
        else:
            ops.append((lo[axis], np.float32(1), np.float32(0), np.float32((size - 1) // 2)))
    # the slot sum is exact in float32 while H * W <= 2^24; beyond that it is done in float64
    wide = h * w > 1 << 24
    m = min(n, _BLOCK)
    tx, ty = np.empty(m, np.float32), np.empty(m, np.float32)
    squares = np.empty(3 * m if winner == "nearest" else 0, np.float32)
    sx, sy = (np.empty(m, np.float64) for _ in range(2)) if wide else (tx, ty)
    packer = _KeyPacker(h * w, largest=winner == "highest", signed=winner != "nearest" and lo[2] < 0, block=m)
    slot = np.empty(n, np.int64)
    for s in range(0, n, _BLOCK):
        blk = xyz[s : s + _BLOCK]
        k = len(blk)
        for col, t, (lo_a, ext, scale, mid) in ((blk[:, 0], tx[:k], ops[0]), (blk[:, 1], ty[:k], ops[1])):
            np.subtract(col, lo_a, out=t)
            t /= ext
            t *= scale
            np.trunc(t, out=t)  # the reference's int cast truncates toward zero
            if mid is not None:
                t += mid
        fx, fy = sx[:k], sy[:k]
        if wide:
            np.copyto(fx, tx[:k])
            np.copyto(fy, ty[:k])
        fy *= w
        fy += fx
        np.copyto(slot[s : s + k], fy, casting="unsafe")
        _reduce_winners(packer, blk, slot[s : s + k], s, winner, squares)
    return slot, packer.winners()


def _reduce_winners(
    packer: _KeyPacker, blk: np.ndarray, slot: np.ndarray, start: int, winner: str, squares: np.ndarray
) -> None:
    """Fold one block's winner keys into the pixel table: z, or the squared range for "nearest"."""
    k = len(blk)
    if winner == "nearest":  # squared range, summed as `squared_range` does: (x^2 + y^2) + z^2
        sq = np.square(blk.reshape(-1), out=squares[: 3 * k]).reshape(k, 3)  # one contiguous pass
        v = np.add(sq[:, 0], sq[:, 1], out=packer.high[:k])
        v += sq[:, 2]
        packer.add(slot, v, start, canonical=True)
    else:
        packer.add(slot, blk[:, 2], start)


def _metric_slots(
    xyz: np.ndarray, lo: np.ndarray, frame: tuple[float, float, float], h: int, w: int, winner: str
) -> tuple[np.ndarray, np.ndarray, int]:
    """The metric pixels of every float32 point and the pixel winners, fused in one blocked pass.

    Per block: each axis is ``floor((v - centre) * (1 / pixel_m) + n / 2)`` in float32, the
    operations of `_metric_axis` in its order, so every pixel border agrees bit for bit; a point
    outside the image on either axis gets the outside slot H * W; ``slot = py * W + px``; and the
    winner's key reduced into the pixel table. `frame` is (cx, cy, pixel_m) from `_metric_frame`,
    `lo` the per-column minima (no NaN). Returns (slot, winners, outside count).
    """
    n = len(xyz)
    cx, cy, pixel_m = frame
    f32 = np.float32
    axes = ((0, f32(cx), w), (1, f32(cy), h))
    inv, slot_out = f32(1.0 / pixel_m), f32(h * w)
    # the slot sum is exact in float32 while H * W <= 2^24; beyond that it is done in float64
    wide = h * w > 1 << 24
    m = min(n, _BLOCK)
    tx, ty = np.empty(m, f32), np.empty(m, f32)
    bad, cmp = np.empty(m, bool), np.empty(m, bool)
    squares = np.empty(3 * m if winner == "nearest" else 0, f32)
    sx, sy = (np.empty(m, np.float64) for _ in range(2)) if wide else (tx, ty)
    packer = _KeyPacker(h * w, largest=winner == "highest", signed=winner != "nearest" and lo[2] < 0, block=m)
    slot = np.empty(n, np.int64)
    outside = 0
    for s in range(0, n, _BLOCK):
        blk = xyz[s : s + _BLOCK]
        k = len(blk)
        bk, ck = bad[:k], cmp[:k]
        for i, ((axis, c, size), t) in enumerate(zip(axes, (tx[:k], ty[:k]))):
            np.subtract(blk[:, axis], c, out=t)
            t *= inv
            t += f32(size / 2.0)
            np.floor(t, out=t)
            np.less(t, 0, out=ck if i else bk)
            if i:
                bk |= ck
            np.greater_equal(t, size, out=ck)
            bk |= ck
        fx, fy = sx[:k], sy[:k]
        if wide:
            np.copyto(fx, tx[:k])
            np.copyto(fy, ty[:k])
        fy *= w
        fy += fx
        n_bad = int(np.count_nonzero(bk))
        if n_bad:
            outside += n_bad
            np.copyto(fy, slot_out, where=bk)
        np.copyto(slot[s : s + k], fy, casting="unsafe")
        _reduce_winners(packer, blk, slot[s : s + k], s, winner, squares)
    return slot, packer.winners(), outside


def _metric_frame(
    x_lo: Any, x_hi: Any, y_lo: Any, y_hi: Any, h: int, w: int, pixel_m: float | None, centre: Sequence[float] | None
) -> tuple[float, float, float, tuple[float, float, float, float]]:
    """(cx, cy, pixel_m, bounds) of a metric image from the x-y extrema (numpy scalars of the input dtype)."""
    cx, cy = (
        ((float(x_lo) + float(x_hi)) / 2, (float(y_lo) + float(y_hi)) / 2)
        if centre is None
        else (float(centre[0]), float(centre[1]))
    )
    if pixel_m is None:
        extent = max(float(x_hi - x_lo) / max(w - 1, 1), float(y_hi - y_lo) / max(h - 1, 1))
        pixel_m = extent if extent > 0 else 1.0
    if not pixel_m > 0:
        raise ValueError(f"pixel_m must be positive, got {pixel_m}")
    bounds = (cx - w * pixel_m / 2, cx + w * pixel_m / 2, cy - h * pixel_m / 2, cy + h * pixel_m / 2)
    return cx, cy, pixel_m, bounds


def _metric_pixels(x: np.ndarray, y: np.ndarray, h: int, w: int, pixel_m: float | None, centre: Sequence[float] | None):
    """Metric-scale pixels: (px, py, outside count, pixel_m, bounds); outside points get -1 on both."""
    if len(x):
        x_lo, x_hi, y_lo, y_hi = x.min(), x.max(), y.min(), y.max()
    else:
        x_lo = x_hi = y_lo = y_hi = x.dtype.type(0)
    cx, cy, pixel_m, bounds = _metric_frame(x_lo, x_hi, y_lo, y_hi, h, w, pixel_m, centre)
    px, py = _metric_axis(x, cx, pixel_m, w), _metric_axis(y, cy, pixel_m, h)
    out_mask = (px < 0) | (py < 0)
    outside = int(out_mask.sum())
    if outside:  # outside on either axis is outside: both become -1
        px[out_mask] = -1
        py[out_mask] = -1
    return px, py, outside, pixel_m, bounds


def project_ortho(
    xyz: np.ndarray,
    intensity: np.ndarray | None,
    size: int | Sequence[int] = 300,
    winner: str = "highest",
    scale: str = "minmax",
    pixel_m: float | None = None,
    channels: Sequence[str] = CHANNEL_NAMES,
    centre: Sequence[float] | None = None,
    drop_index0: bool = False,
) -> OrthoProjection:
    """Project (N, 3) points top-down into a (len(channels), H, W) image (module docstring for options).

    `intensity` may be None (zeros). Raises DataError for malformed arrays, ValueError for bad options.
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise DataError(None, f"xyz must have shape (N, 3), got {xyz.shape}")
    if xyz.dtype not in (np.float32, np.float64):
        xyz = xyz.astype(np.float32)
    n = len(xyz)
    if intensity is not None and len(intensity) != n:
        raise DataError(None, f"intensity has {len(intensity)} entries for {n} points")
    if winner not in WINNERS:
        raise ValueError(f"winner must be one of {WINNERS}, got {winner!r}")
    if scale not in SCALES:
        raise ValueError(f"scale must be one of {SCALES}, got {scale!r}")
    channels = tuple(channels)
    unknown = [c for c in channels if c not in CHANNEL_NAMES]
    if unknown:
        raise ValueError(f"unknown channels {unknown}; known: {CHANNEL_NAMES}")
    h, w = _image_shape(size)

    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    outside = 0
    px = py = flat_idx = None
    if n and xyz.dtype == np.float32 and n < 1 << 32:
        # The hot path (float32 crops): pixels, slots and winners in one blocked pass over the points;
        # px and py are derived from the slots only if asked for. NaN / inf input takes the general path.
        xyz_c = np.ascontiguousarray(xyz)
        lo, hi = column_extrema(xyz_c)
        # the compiled kernels take finite input only: inf keeps the numpy path's handling
        jit = jit_enabled() and bool(np.isfinite(lo).all() and np.isfinite(hi).all())
        if scale == "minmax" and not (np.isnan(lo).any() or np.isnan(hi).any()):
            if jit:
                slot, flat_idx, _ = orthojit.slots(xyz_c, False, orthojit.minmax_params(lo, hi, h, w), h, w, winner)
            else:
                slot, flat_idx = _minmax_slots(xyz_c, lo, hi, h, w, winner)
            x_lo, x_hi, y_lo, y_hi = lo[0], hi[0], lo[1], hi[1]
        elif scale == "metric" and np.isfinite(lo).all() and np.isfinite(hi).all():
            cx, cy, pixel_m, bounds = _metric_frame(lo[0], hi[0], lo[1], hi[1], h, w, pixel_m, centre)
            if jit:
                params = orthojit.metric_params((cx, cy, pixel_m), h, w)
                slot, flat_idx, outside = orthojit.slots(xyz_c, True, params, h, w, winner)
            else:
                slot, flat_idx, outside = _metric_slots(xyz_c, lo, (cx, cy, pixel_m), h, w, winner)
    if flat_idx is None:
        if scale == "minmax":
            (px, x_lo, x_hi), (py, y_lo, y_hi) = _minmax_axis(x, w), _minmax_axis(y, h)
        else:
            px, py, outside, pixel_m, bounds = _metric_pixels(x, y, h, w, pixel_m, centre)
        slot = py * w
        slot += px
        if outside:
            slot[px < 0] = h * w
        if winner == "nearest":
            # squared range: the same order as the range without a square root per point
            flat_idx = pixel_winners(slot, squared_range(xyz), h * w, largest=False)
        else:
            flat_idx = pixel_winners(slot, z, h * w, largest=winner == "highest")
    if scale == "minmax":
        pixel = (float(x_hi - x_lo) / max(w - 1, 1), float(y_hi - y_lo) / max(h - 1, 1))
        bounds = (float(x_lo), float(x_hi), float(y_lo), float(y_hi))
    else:
        assert pixel_m is not None  # _metric_pixels resolved it
        pixel = (pixel_m, pixel_m)
    if drop_index0:
        flat_idx[flat_idx == 0] = -1
    idx = flat_idx.reshape(h, w)
    mask = idx >= 0

    image = np.full((len(channels), h, w), -1.0, np.float32)
    won = idx[mask]
    if len(won):
        pts = xyz.take(won, axis=0)  # take: 2-D fancy indexing is ~9x slower for rows
        values = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
        if "range" in channels:
            values["range"] = point_range(pts)
        if "intensity" in channels:
            values["intensity"] = (
                np.zeros(len(won), np.float32) if intensity is None else np.asarray(intensity).take(won)
            )
        for c, name in enumerate(channels):
            image[c][mask] = values[name]
    return OrthoProjection(
        image=image,
        mask=mask,
        idx=idx,
        px=px,
        py=py,
        channels=channels,
        xyz=xyz,
        pixel_m=pixel,
        bounds=bounds,
        slot=slot,
        outside=outside,
    )


def backproject_ortho(pixel_labels: np.ndarray, proj: OrthoProjection) -> np.ndarray:
    """(N,) labels: every point takes its pixel's label (the code without KNN); outside points 0.

    `pixel_labels` is (H, W) integer (internal 0/1/2). The result has its dtype (uint8 for uint8 input).
    """
    pixel_labels = np.asarray(pixel_labels)
    if pixel_labels.shape != proj.mask.shape:
        raise ValueError(f"pixel labels have shape {pixel_labels.shape}, the projection {proj.mask.shape}")
    h, w = proj.mask.shape
    slot = proj.slot
    if slot is None:  # a projection built by hand: recompute the flat pixels
        slot = np.where(proj.px < 0, h * w, proj.py.astype(np.int64) * w + proj.px)
    flat = pixel_labels.reshape(-1)
    if proj.outside or (slot is not proj.slot and proj.px.size and proj.px.min() < 0):
        flat = np.append(flat, np.zeros(1, flat.dtype))  # the outside slot back-projects to 0
    return take(flat, slot)


def normalise(image: np.ndarray, mask: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """The code's input normalisation: ``(image - mean) / std`` per channel, then ``* mask``.

    Works on (C, H, W) or batched (B, C, H, W) images with (H, W) or (B, H, W) masks.
    """
    mean = np.asarray(mean, np.float32).reshape(-1, 1, 1)
    std = np.asarray(std, np.float32).reshape(-1, 1, 1)
    m = np.asarray(mask, np.float32)
    # the same three float32 operations in the same order, in place in one output array
    out = np.subtract(np.asarray(image, np.float32), mean)
    out /= std
    factor = m[:, None] if m.ndim == 3 else m[None]
    if np.broadcast_shapes(out.shape, factor.shape) != out.shape:  # e.g. one image, a batch of masks
        return out * factor
    out *= factor
    return out


def kitti_stats(channels: Sequence[str] = CHANNEL_NAMES) -> tuple[np.ndarray, np.ndarray]:
    """The code's KITTI mean and std, reordered for `channels`."""
    order = [CHANNEL_NAMES.index(c) for c in channels]
    return KITTI_MEAN[order].copy(), KITTI_STD[order].copy()


def channel_stats(
    projections: Iterable[OrthoProjection] | Iterable[tuple[np.ndarray, np.ndarray]], min_std: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std over the filled pixels of a training split's projections.

    Accepts projections (anything with `.image` and `.mask`) or (image, mask) pairs. Accumulates in
    float64; a std below `min_std` (a constant channel) is raised to it so normalising cannot divide
    by zero. Raises ValueError if no pixel is filled.
    """
    total = sq = None
    count = 0
    for p in projections:
        q: Any = p  # duck typed: anything with .image and .mask, or an (image, mask) pair
        image, mask = (q.image, q.mask) if hasattr(q, "image") else q
        vals = np.asarray(image)[:, np.asarray(mask, bool)].astype(np.float64)
        if total is None:
            total, sq = np.zeros(len(vals)), np.zeros(len(vals))
        total += vals.sum(axis=1)
        sq += np.square(vals).sum(axis=1)
        count += vals.shape[1]
    if not count:
        raise ValueError("no filled pixels to compute channel statistics from")
    assert total is not None and sq is not None  # count > 0, so the loop ran
    mean = total / count
    var = np.maximum(sq / count - mean**2, 0.0)
    return mean.astype(np.float32), np.maximum(np.sqrt(var), min_std).astype(np.float32)
