"""ConvPoint's compiled neighbour search and reduction sampler (lzbench.jit), with numpy references.

`grid_knn`: the k nearest reference points of every query point, per cloud of a batch, from a uniform
x-y grid of the reference points (cells holding about k / 2 points each, the fastest on SegBig's
blocks): a query visits rings of cells
around its own until no unvisited cell can hold a nearer point. Exact k nearest by float64 squared
distance, nearest first, **ties to the lower index** (`brute_knn` is the reference, a stable sort of
all distances). scipy's cKDTree (`lzbench.nn.ptconv.kdtree_knn`) breaks exact ties in its own tree
order, so the two differ where a neighbourhood's k-th and (k+1)-th distances are equal, as they are
between the exact duplicates that sampling a block with replacement makes: ``knn_backend="grid"``
is therefore a named option, not the kdtree backend made faster.

`least_used_picks`: `lzbench.nn.ptconv.least_used_sample_loop` (the reference's picker, one pick per
step: the lowest float32 ``used + tie``, the first index among equal keys; +1 to the pick's
neighbours, +100 to itself) with a binary heap of (key, index) entries instead of a scan of every
point per pick: each count change pushes the point's new key, stale entries are skipped when popped.
The same float32 keys compared in the same order, so the same picks as the loop (tests).

Each kernel handles whole clouds, the batch's clouds split over `lzbench.jit.threads()` threads.
"""

from __future__ import annotations

import numpy as np

from lzbench.jit import kernel, run_parts, threads


# ---- neighbours --------------------------------------------------------------------------------
@kernel
def _grid_knn_kernel(query, ref, k, out, first, last):  # pragma: no cover - compiled (lzbench.jit)
    """k nearest of query[b] (M, 3) among ref[b] (N, 3) into out[b] (M, k), for clouds first..last-1."""
    n, m = ref.shape[1], query.shape[1]
    inf = np.inf
    for b in range(first, last):
        r = ref[b]
        x0, y0 = np.float64(r[0, 0]), np.float64(r[0, 1])
        x1, y1 = x0, y0
        for j in range(n):
            x, y = np.float64(r[j, 0]), np.float64(r[j, 1])
            x0, x1 = min(x0, x), max(x1, x)
            y0, y1 = min(y0, y), max(y1, y)
        ex, ey = max(x1 - x0, 1e-9), max(y1 - y0, 1e-9)
        side = max(np.sqrt(ex * ey * k / (2 * n)), max(ex, ey) / 1024.0, 1e-9)  # ~k/2 points per cell
        gx, gy = int(ex / side) + 1, int(ey / side) + 1
        cell = np.empty(n, np.int64)
        start = np.zeros(gx * gy + 1, np.int64)
        for j in range(n):
            cx = min(max(int((np.float64(r[j, 0]) - x0) / side), 0), gx - 1)
            cy = min(max(int((np.float64(r[j, 1]) - y0) / side), 0), gy - 1)
            cell[j] = cx * gy + cy
            start[cell[j] + 1] += 1
        for c in range(gx * gy):
            start[c + 1] += start[c]
        fill = start[:-1].copy()
        members = np.empty(n, np.int64)
        for j in range(n):  # in index order within each cell
            members[fill[cell[j]]] = j
            fill[cell[j]] += 1
        best_d = np.empty(k, np.float64)
        best_i = np.empty(k, np.int64)
        margin = 1e-6 * side  # cell borders are computed with rounding: never trust the last micron
        for i in range(m):
            qx, qy, qz = np.float64(query[b, i, 0]), np.float64(query[b, i, 1]), np.float64(query[b, i, 2])
            cx = min(max(int(np.floor((qx - x0) / side)), 0), gx - 1)
            cy = min(max(int(np.floor((qy - y0) / side)), 0), gy - 1)
            count = 0
            ring = 0
            while True:
                for ix in range(max(cx - ring, 0), min(cx + ring, gx - 1) + 1):
                    edge_x = ix == cx - ring or ix == cx + ring
                    iy = max(cy - ring, 0)
                    while iy <= min(cy + ring, gy - 1):
                        if not edge_x and iy != cy - ring and iy != cy + ring:
                            iy = cy + ring  # inside the ring: only its top row is new
                            continue
                        c = ix * gy + iy
                        for s in range(start[c], start[c + 1]):
                            j = members[s]
                            dx = np.float64(r[j, 0]) - qx
                            dy = np.float64(r[j, 1]) - qy
                            dz = np.float64(r[j, 2]) - qz
                            d = dx * dx + dy * dy + dz * dz
                            if count == k and (d > best_d[k - 1] or (d == best_d[k - 1] and j > best_i[k - 1])):
                                continue
                            p = count - 1 if count == k else count
                            if count < k:
                                count += 1
                            while p > 0 and (best_d[p - 1] > d or (best_d[p - 1] == d and best_i[p - 1] > j)):
                                best_d[p] = best_d[p - 1]
                                best_i[p] = best_i[p - 1]
                                p -= 1
                            best_d[p] = d
                            best_i[p] = j
                        iy += 1
                if cx - ring <= 0 and cx + ring >= gx - 1 and cy - ring <= 0 and cy + ring >= gy - 1:
                    break  # every cell visited
                gap = inf  # x-y distance from the query to the nearest unvisited cell
                if cx - ring > 0:
                    gap = min(gap, qx - (x0 + (cx - ring) * side))
                if cx + ring < gx - 1:
                    gap = min(gap, x0 + (cx + ring + 1) * side - qx)
                if cy - ring > 0:
                    gap = min(gap, qy - (y0 + (cy - ring) * side))
                if cy + ring < gy - 1:
                    gap = min(gap, y0 + (cy + ring + 1) * side - qy)
                gap -= margin
                if count == k and gap > 0 and best_d[k - 1] < gap * gap:
                    break
                ring += 1
            for p in range(k):
                out[b, i, p] = best_i[p]


def grid_knn(query: np.ndarray, ref: np.ndarray, k: int) -> np.ndarray:
    """(B, M, k) int64 indices of the k nearest `ref` (B, N, 3) points of every `query` (B, M, 3)
    point, nearest first, ties to the lower index (module docstring). Needs 1 <= k <= N."""
    q = np.ascontiguousarray(query, np.float32)
    r = np.ascontiguousarray(ref, np.float32)
    b = q.shape[0]
    out = np.empty((b, q.shape[1], k), np.int64)
    edges = [b * i // max(1, min(threads(), b)) for i in range(max(1, min(threads(), b)) + 1)]
    run_parts(_grid_knn_kernel, [(q, r, k, out, lo, hi) for lo, hi in zip(edges[:-1], edges[1:]) if hi > lo])
    return out


def brute_knn(query: np.ndarray, ref: np.ndarray, k: int, chunk: int = 256) -> np.ndarray:
    """`grid_knn` by a stable sort of all float64 squared distances (its reference and fallback)."""
    q, r = np.asarray(query, np.float64), np.asarray(ref, np.float64)
    out = np.empty((q.shape[0], q.shape[1], k), np.int64)
    for b in range(q.shape[0]):
        for s in range(0, q.shape[1], chunk):
            diff = q[b, s : s + chunk, None, :] - r[b, None, :, :]
            d = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1] + diff[..., 2] * diff[..., 2]
            out[b, s : s + chunk] = np.argsort(d, axis=1, kind="stable")[:, :k]
    return out


# ---- the least-used sampler ----------------------------------------------------------------------
@kernel
def _least_used_kernel(neighbours, tie, m, out, first, last):  # pragma: no cover - compiled (lzbench.jit)
    """`least_used_sample_loop`'s picks of clouds first..last-1 into out (B, m), by a lazy heap."""
    n, k = neighbours.shape[1], neighbours.shape[2]
    cap = n + m * (k + 1) + 1
    key = np.empty(cap, np.float32)
    idx = np.empty(cap, np.int64)
    ver = np.empty(cap, np.int64)
    for b in range(first, last):
        used = np.zeros(n, np.float32)
        version = np.zeros(n, np.int64)
        size = 0
        for j in range(n):  # insertion keeps the heap property (key, index) with sift-up
            key[size], idx[size], ver[size] = used[j] + tie[b, j], j, 0
            c = size
            size += 1
            while c > 0:
                p = (c - 1) // 2
                if key[p] < key[c] or (key[p] == key[c] and idx[p] < idx[c]):
                    break
                key[p], key[c] = key[c], key[p]
                idx[p], idx[c] = idx[c], idx[p]
                ver[p], ver[c] = ver[c], ver[p]
                c = p
        for i in range(m):
            while True:  # pop the smallest (key, index); skip entries older than their point's count
                top_i, top_v = idx[0], ver[0]
                size -= 1
                key[0], idx[0], ver[0] = key[size], idx[size], ver[size]
                c = 0
                while True:
                    lo = c
                    for ch in (2 * c + 1, 2 * c + 2):
                        if ch < size and (key[ch] < key[lo] or (key[ch] == key[lo] and idx[ch] < idx[lo])):
                            lo = ch
                    if lo == c:
                        break
                    key[lo], key[c] = key[c], key[lo]
                    idx[lo], idx[c] = idx[c], idx[lo]
                    ver[lo], ver[c] = ver[c], ver[lo]
                    c = lo
                if top_v == version[top_i]:
                    break
            p = top_i
            out[b, i] = p
            for t in range(k + 1):
                q = neighbours[b, p, t] if t < k else p
                used[q] += np.float32(1.0) if t < k else np.float32(100.0)
            for t in range(k + 1):  # push each changed point's new key once
                q = neighbours[b, p, t] if t < k else p
                if t == k:
                    seen = False
                    for u in range(k):
                        seen = seen or neighbours[b, p, u] == p
                    if seen:
                        continue
                version[q] += 1
                key[size], idx[size], ver[size] = used[q] + tie[b, q], q, version[q]
                c = size
                size += 1
                while c > 0:
                    pa = (c - 1) // 2
                    if key[pa] < key[c] or (key[pa] == key[c] and idx[pa] < idx[c]):
                        break
                    key[pa], key[c] = key[c], key[pa]
                    idx[pa], idx[c] = idx[c], idx[pa]
                    ver[pa], ver[c] = ver[c], ver[pa]
                    c = pa


def least_used_picks(neighbours: np.ndarray, tie: np.ndarray, m: int) -> np.ndarray:
    """(B, m) int64 picks of `least_used_sample_loop` for neighbour tables (B, N, K) and its float32
    tie draw (B, N) (module docstring)."""
    nbr = np.ascontiguousarray(neighbours, np.int64)
    tie32 = np.ascontiguousarray(tie, np.float32)
    b = nbr.shape[0]
    out = np.empty((b, m), np.int64)
    parts_n = max(1, min(threads(), b))
    edges = [b * i // parts_n for i in range(parts_n + 1)]
    run_parts(_least_used_kernel, [(nbr, tie32, m, out, lo, hi) for lo, hi in zip(edges[:-1], edges[1:]) if hi > lo])
    return out
