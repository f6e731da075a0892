"""The orthographic projection's compiled kernels (lzbench.jit): column extrema and pixel winners.

`lzbench.pipeline.ortho` calls these where the compiled kernels are on, and keeps its numpy passes as
the reference they are tested against bit for bit (tests/test_jit.py): the same float32 operations
in the same order, ties to the larger point index. Each kernel may run on several contiguous parts
of the points at once (`lzbench.jit.parts`), the partial results merged in part order.
"""

from __future__ import annotations

import numpy as np

from lzbench.jit import kernel, parts, run_parts


@kernel
def _extrema_kernel(flat, lanes):  # pragma: no cover - compiled (lzbench.jit)
    """Per lane of `lanes` (a multiple of 3) consecutive values of the flattened (N, 3) array: min,
    max and whether a NaN was seen; then folded per column. Lanes keep the loop free of cross-lane
    dependencies, so it vectorises."""
    lo = np.full(lanes, np.inf, np.float32)
    hi = np.full(lanes, -np.inf, np.float32)
    nan = np.zeros(lanes, np.bool_)
    rows = flat.shape[0] // lanes
    for r in range(rows):
        base = r * lanes
        for j in range(lanes):
            v = flat[base + j]
            lo[j] = v if v < lo[j] else lo[j]
            hi[j] = v if v > hi[j] else hi[j]
            nan[j] |= v != v
    col_lo = np.full(3, np.inf, np.float32)
    col_hi = np.full(3, -np.inf, np.float32)
    col_nan = np.zeros(3, np.bool_)
    for j in range(lanes):
        c = j % 3
        col_lo[c] = lo[j] if lo[j] < col_lo[c] else col_lo[c]
        col_hi[c] = hi[j] if hi[j] > col_hi[c] else col_hi[c]
        col_nan[c] |= nan[j]
    for k in range(rows * lanes, flat.shape[0]):
        v, c = flat[k], k % 3
        col_lo[c] = v if v < col_lo[c] else col_lo[c]
        col_hi[c] = v if v > col_hi[c] else col_hi[c]
        col_nan[c] |= v != v
    for c in range(3):
        if col_nan[c]:
            col_lo[c] = np.nan
            col_hi[c] = np.nan
    return col_lo, col_hi


def column_extrema(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`ortho.column_extrema` of a C-contiguous (N >= 1, 3) float32 array, per part in one pass."""
    flat = xyz.reshape(-1)
    found = run_parts(_extrema_kernel, [(flat[3 * a : 3 * b], 48) for a, b in parts(len(xyz))])
    lo, hi = found[0]
    for part_lo, part_hi in found[1:]:  # np.minimum / maximum keep a NaN, as the kernel does
        lo, hi = np.minimum(lo, part_lo), np.maximum(hi, part_hi)
    return lo, hi


@kernel
def _slots_kernel(xyz, bits, start, metric, lo, ext, scale, mid, h, w, mode, slot, best, best_key):  # pragma: no cover
    """`ortho._minmax_slots` / `ortho._metric_slots` as one compiled loop over the points (lzbench.jit).

    Pixels, per axis a (x, then y), with float32 parameters: metric ``t = (v - lo[a]) * scale[a] +
    mid[a]`` (lo the image centre, scale 1 / pixel_m, mid n / 2), outside unless 0 <= t < n, pixel
    int(t) (the numpy path's floor(t): the same integer for t >= 0, and floor(t) < 0 exactly when
    t < 0); minmax ``int(((v - lo[a]) / ext[a]) * scale[a]) + mid[a]`` (truncation; mid the middle
    pixel of a constant axis, else 0). The float32 operations are the numpy path's, in its order, so
    every pixel border is the same, and ``slot = py * W + px`` is exact in integers as the numpy
    path's float sum is. Inputs are finite (the caller checks the extrema).

    Winners, ties to the larger point index as in `ortho._KeyPacker`. mode 0 (highest z) and 1 (lowest z):
    `best` holds packed int64 keys, z's float32 bits (`bits`, xyz read as int32) made int-ordered
    (-0.0 as +0.0, the low 31 bits of negatives flipped) in the high word and the point index
    (reversed for a minimum) in the low word, one branch-free max (min) per point. mode 2 (nearest):
    the squared range (x^2 + y^2) + z^2 in float32 against `best_key`, `<=` keeping the later point,
    the index in `best`. `xyz` may be a part of the cloud: point i is point `start + i` of the whole
    (the index that is packed and stored). Returns the outside count."""
    n_pix = h * w
    fw, fh = np.float32(w), np.float32(h)
    zero = np.float32(0.0)
    lo0, lo1, e0, e1, s0, s1, m0, m1 = lo[0], lo[1], ext[0], ext[1], scale[0], scale[1], mid[0], mid[1]
    i0, i1 = np.int64(mid[0]), np.int64(mid[1])
    outside = 0
    for i in range(xyz.shape[0]):
        x, y = xyz[i, 0], xyz[i, 1]
        if metric:
            tx = (x - lo0) * s0 + m0
            ty = (y - lo1) * s1 + m1
            if tx >= zero and tx < fw and ty >= zero and ty < fh:
                s = np.int64(ty) * w + np.int64(tx)
            else:
                s = n_pix
                outside += 1
        else:
            tx = ((x - lo0) / e0) * s0
            ty = ((y - lo1) / e1) * s1
            s = (np.int64(ty) + i1) * w + np.int64(tx) + i0
        slot[i] = s
        g = start + i
        if mode == 2:
            z = xyz[i, 2]
            key = x * x + y * y + z * z
            if key <= best_key[s]:
                best_key[s] = key
                best[s] = g
            continue
        b = np.int64(bits[i, 2])
        if b == -2147483648:  # -0.0
            b = np.int64(0)
        elif b < 0:
            b ^= 0x7FFFFFFF
        if mode == 0:
            packed = (b << 32) | g
            old = best[s]
            best[s] = packed if packed > old else old
        else:
            packed = (b << 32) | (4294967295 - g)
            old = best[s]
            best[s] = packed if packed < old else old
    return outside


_JIT_MODES = {"highest": 0, "lowest": 1, "nearest": 2}


def slots(
    xyz: np.ndarray, metric: bool, params: np.ndarray, h: int, w: int, winner: str
) -> tuple[np.ndarray, np.ndarray, int]:
    """(slot, winners, outside) from `_slots_kernel`; `params` (4, 2) float32: lo, ext, scale, mid.

    With several threads (lzbench.jit) each contiguous part of the points fills its own pixel
    table, and the tables are merged in part order: the packed keys by max (min), the nearest keys
    by `<=` (a later part wins a tie, as a later point does), so the winners are those of one pass."""
    # int32 slots where they fit: half the bytes the projection writes and the back-projection reads
    slot = np.empty(len(xyz), np.int32 if h * w < 1 << 31 else np.int64)
    lo, ext, scale, mid = (np.ascontiguousarray(p) for p in params)
    info = np.iinfo(np.int64)
    mode = _JIT_MODES[winner]
    bits = xyz.view(np.int32)
    ranges = parts(len(xyz))
    tables = []
    for _ in ranges:
        if mode == 2:
            tables.append((np.full(h * w + 1, -1, np.int64), np.full(h * w + 1, np.inf, np.float32)))
        else:
            tables.append((np.full(h * w + 1, info.min if mode == 0 else info.max, np.int64), np.zeros(1, np.float32)))
    calls = [
        (xyz[a:b], bits[a:b], a, metric, lo, ext, scale, mid, h, w, mode, slot[a:b], best, key)
        for (a, b), (best, key) in zip(ranges, tables)
    ]
    outside = sum(run_parts(_slots_kernel, calls))
    best, best_key = tables[0]
    for other, other_key in tables[1:]:
        if mode == 0:
            np.maximum(best, other, out=best)
        elif mode == 1:
            np.minimum(best, other, out=best)
        else:
            later = other_key <= best_key
            best[later] = other[later]
            best_key[later] = other_key[later]
    best = best[:-1]
    if mode == 0:
        idx = np.where(best == info.min, -1, best & 0xFFFFFFFF)
    elif mode == 1:
        idx = np.where(best == info.max, -1, 0xFFFFFFFF - (best & 0xFFFFFFFF))
    else:
        idx = best
    return slot, idx, int(outside)


def minmax_params(lo: np.ndarray, hi: np.ndarray, h: int, w: int) -> np.ndarray:
    """`ortho._minmax_slots`' per-axis operations as the compiled kernel's (4, 2) float32 parameters."""
    params = np.zeros((4, 2), np.float32)
    for axis, size in ((0, w), (1, h)):
        extent = hi[axis] - lo[axis]
        params[0, axis] = lo[axis]
        if extent > 0:
            params[1:, axis] = extent, size - 1, 0
        else:
            params[1:, axis] = 1, 0, (size - 1) // 2
    return params


def metric_params(frame: tuple[float, float, float], h: int, w: int) -> np.ndarray:
    """`ortho._metric_slots`' per-axis operations as the compiled kernel's (4, 2) float32 parameters."""
    cx, cy, pixel_m = frame
    f32 = np.float32
    inv = f32(1.0 / pixel_m)
    return np.array([[f32(cx), f32(cy)], [1, 1], [inv, inv], [f32(w / 2.0), f32(h / 2.0)]], np.float32)


__all__ = ["column_extrema", "metric_params", "minmax_params", "slots"]
