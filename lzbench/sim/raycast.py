"""Vectorised ray casting against a bilinear heightfield, with multi-radius bounds for empty-space skipping.

The surface between four vertices is the bilinear patch through them. Along a ray the patch height
is a quadratic in the ray parameter, so the hit inside one cell is the smallest root of a quadratic:
exact, with no step-size error. To avoid testing every cell a ray crosses, conservative bounds skip
empty space: for every cell and every radius r_k (1, 3, 9, 27, 81 cells) a table holds the highest
surface within r_k cells of that cell (Chebyshev distance: the (2 r_k + 1)^2 window centred on it).
A ray above that bound may advance r_k cells horizontally, or down to the bound, whichever comes
first, without touching anything. Each iteration reads the cell's bounds for all radii and takes the
longest of the safe steps: a nadir ray drops onto the ground in one step, an oblique one crosses open
space in a few. This is the maximum-mipmap idea (Tevs et al. 2008) with centred windows and the
level chosen anew at every step; climbing and descending one level per iteration, as the classic
traversal does, cost more than half of the iterations (7.7 against 3.3 steps per ray on the
paradise scene).

All rays of a batch advance together; finished rays are dropped from the working arrays once a fifth
of them are. Large batches (1e5 rays and more) amortise numpy's per-call overhead.

Where numba is available (lzbench.jit) `cast` runs `_cast_kernel` instead: the same walk one ray at
a time, each to its own end, with the clip, the float32 steps and the float64 cell test written out
as scalar operations in the numpy code's order (no fast-math), so its hits are the numpy path's bit
for bit, and so is every generated dataset (tests/test_raycast_jit.py). One pass over the rays
replaces a few dozen numpy calls per iteration: about 3x less CPU time on the benchmark's VLP-16
batch. The numpy code stays as the reference and the fallback (LZBENCH_JIT=0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from lzbench.jit import jit_enabled, kernel


@dataclass
class Hits:
    """Result of a cast: `t` (N,) distance to the hit along each unit direction, inf on a miss."""

    t: np.ndarray
    iterations: int = 0
    ray_steps: int = 0  # sum over iterations of the rays still walking (work done)

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.t)


# rows of the packed float32 march state (one array, so dropping finished rays is one gather)
_T, _TMAX, _OX, _OY, _OZ, _DX, _DY, _DZ, _SH, _INV = range(10)


class Heightfield:
    """A vertex grid `height` (ny, nx) with spacing `res`, x along columns and y along rows.

    `radii`: the skip radii in cells (ascending, the first 1). All of a cell's bounds sit in one
    row, read by one gather per ray and step; each radius costs 4 bytes per cell; a ratio of 3
    between radii walked about as fast as ratios 2 and 4 (measured on the paradise and hkairport
    scenes), with fewer levels than 2."""

    def __init__(self, height: np.ndarray, res: float, radii: tuple[int, ...] = (1, 3, 9, 27, 81)):
        self.h = np.ascontiguousarray(height, dtype=np.float64)
        self.res = float(res)
        ny, nx = self.h.shape
        if ny < 2 or nx < 2:
            raise ValueError("a heightfield needs at least 2 x 2 vertices")
        self.nx, self.ny = nx, ny
        self.hflat = self.h.ravel()
        self.size_x, self.size_y = (nx - 1) * self.res, (ny - 1) * self.res
        self.zmax, self.zmin = float(self.h.max()), float(self.h.min())
        h = self.h
        # the highest point of a bilinear patch is its highest corner
        cellmax = np.maximum(np.maximum(h[:-1, :-1], h[:-1, 1:]), np.maximum(h[1:, :-1], h[1:, 1:]))
        self.ncx, self.ncy = nx - 1, ny - 1
        self.radii = np.asarray(radii, np.float32)
        if self.radii[0] != 1 or np.any(np.diff(self.radii) <= 0):
            raise ValueError("radii must ascend from 1")
        self.levels = len(self.radii)
        # (L, cells) float32, in cell units as the march measures heights. scipy's maximum filter is
        # separable and O(1) per cell whatever the window; 'nearest' at the edges gives the max over
        # the window clipped to the grid (rays leave the grid there anyway).
        table = np.empty((self.ncy, self.ncx, self.levels), np.float32)
        for k in range(self.levels):
            b = ndimage.maximum_filter(cellmax, size=2 * int(self.radii[k]) + 1, mode="nearest") / self.res
            b32 = b.astype(np.float32)
            # round up to float32 so the float32 march stays conservative
            table[:, :, k] = np.where(b32 < b, np.nextafter(b32, np.float32(np.inf)), b32)
        # (cells, L): a cell's bounds for every radius side by side (20 bytes, one cache line), so a
        # ray step costs one random gather of a row instead of L gathers from L separate tables
        self.bounds = np.ascontiguousarray(table.reshape(-1, self.levels))

    # ------------------------------------------------------------------------------------------
    def cast(
        self,
        origin: np.ndarray,
        direction: np.ndarray,
        t_max: float | np.ndarray,
        max_iterations: int = 4000,
    ) -> Hits:
        """First intersection of rays `origin + t * direction` (both (N, 3), scene-local, unit
        directions) with the surface, for 0 <= t <= t_max. Rays leaving the grid miss.

        The empty-space walk runs in float32 and in cell units (x, y, z and t divided by `res`); the
        exact cell test runs in float64 from the original rays, so hits are exact to float64 rounding."""
        o = np.asarray(origin, np.float64)
        d = np.asarray(direction, np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
            raise ValueError(f"cast needs origins and directions of one shape (N, 3), got {o.shape} and {d.shape}")
        n = len(o)
        t_hit = np.full(n, np.inf)
        tmax_all = np.broadcast_to(np.asarray(t_max, np.float64), (n,))
        if jit_enabled():
            return self._cast_jit(o, d, tmax_all, t_hit, max_iterations)
        # Rays above the highest surface that do not descend never hit (half of a spinning VLP-16's);
        # drop them before anything else. The rest go to contiguous (3, M) coordinate rows, since
        # numpy is slow on the strided columns of an (N, 3) array.
        ids = np.flatnonzero((d[:, 2] < 0) | (o[:, 2] <= self.zmax))
        oc = np.ascontiguousarray(o[ids].T)
        dc = np.ascontiguousarray(d[ids].T)
        tmax = tmax_all[ids]
        with np.errstate(divide="ignore", invalid="ignore"):
            # clip each ray to the grid's box [0, size_x] x [0, size_y] x [-inf, zmax]
            t0 = np.zeros(len(ids))
            for axis, hi in ((0, self.size_x), (1, self.size_y)):
                inv = 1.0 / dc[axis]
                ta, tb = (0.0 - oc[axis]) * inv, (hi - oc[axis]) * inv
                lo_t, hi_t = np.minimum(ta, tb), np.maximum(ta, tb)
                flat = dc[axis] == 0
                inside = (oc[axis] >= 0) & (oc[axis] <= hi)
                lo_t = np.where(flat, np.where(inside, -np.inf, np.inf), lo_t)
                hi_t = np.where(flat, np.where(inside, np.inf, -np.inf), hi_t)
                np.maximum(t0, lo_t, out=t0)
                np.minimum(tmax, hi_t, out=tmax)
            above = oc[2] > self.zmax
            t_top = (oc[2] - self.zmax) / -dc[2]  # descending wherever `above` (see the cull)
            t0 = np.where(above, np.maximum(t0, t_top), t0)
        keep = np.flatnonzero(t0 <= tmax)
        ids, t0, tmax = ids[keep], t0[keep], tmax[keep]
        oc, dc = oc.take(keep, axis=1), dc.take(keep, axis=1)  # take keeps C order (a[:, idx] may not)
        inv_res = 1.0 / self.res
        # float64 rays for the exact cell test, in cell units: (u0, v0, z0, du, dv, dz, 1/|du|, 1/|dv|)
        with np.errstate(divide="ignore"):
            ray64 = np.ascontiguousarray(
                np.concatenate([oc[:2] * inv_res, oc[2:], dc[:2] * inv_res, dc[2:], self.res / np.abs(dc[:2])])
            )  # C order: take(axis=1) on an F-ordered array is 100x slower
        dxy = np.maximum(np.abs(dc[0]), np.abs(dc[1]))
        with np.errstate(divide="ignore"):
            # t per cell of horizontal (Chebyshev) travel, shortened a little so float32 rounding of
            # the position cannot carry a ray past the window its bound covers
            sh = np.where(dxy > 0, (1.0 - 1e-5) / dxy, 1e30)
            # 1 / descent rate; 1e30 for level or rising rays keeps (clearance * inv) free of inf * 0
            inv_down = np.where(dc[2] < 0, 1.0 / -dc[2], 1e30)
        state = np.stack([t0 * inv_res, tmax * inv_res, *(oc * inv_res), *dc, sh, inv_down]).astype(np.float32)
        rows = np.arange(len(ids))  # each working ray's column in ray64
        L = self.levels
        radius = self.radii
        bounds = self.bounds
        width = self.ncx
        cx_hi, cy_hi = self.ncx - 1, self.ncy - 1
        # clearance margin in cells: well above float32 rounding of z (1.5e-5 m at 200 m). Rays step
        # down to `tol` above a bound and take the exact test within 2 tol of the nearest one, so a
        # ray never creeps towards a bound in ever smaller steps.
        tol = np.float32(1e-4 * inv_res)
        f32 = np.float32
        it = 0
        ray_steps = 0
        alive = np.ones(len(rows), bool)
        n_alive = len(rows)
        work = np.empty((2, L, len(rows)), np.float32)
        while n_alive and it < max_iterations:
            it += 1
            m = len(rows)
            ray_steps += m
            t = state[_T]
            ix = (state[_OX] + t * state[_DX]).astype(np.int32)
            iy = (state[_OY] + t * state[_DY]).astype(np.int32)
            for a, hi in ((ix, cx_hi), (iy, cy_hi)):  # clip, as two ufuncs: np.clip is ~3x slower on int32
                np.maximum(a, 0, out=a)
                np.minimum(a, hi, out=a)
            iy *= width
            iy += ix
            z = state[_OZ] + t * state[_DZ]
            z -= tol
            c, win = work[0, :, :m], work[1, :, :m]  # (L, m) scratch, reused by every iteration
            np.copyto(c, bounds.take(iy, axis=0).T)  # the cell's bound for every radius: one gather
            np.subtract(z, c, out=c)  # clearance above each bound, less tol
            fine = c[0] <= tol  # within 2 tol of the surface's local maximum: exact test in this cell
            fine &= alive
            c *= state[_INV]  # t to descend to tol above each bound ...
            np.multiply(radius[:, None], state[_SH], out=win)
            np.minimum(c, win, out=c)  # ... or to leave its window
            best = c.max(axis=0)  # the longest safe step
            f = np.flatnonzero(fine)
            tf = t.take(f).astype(np.float64) * self.res
            t += best  # fine rays' t is replaced below, by the hit or by the cell's exit
            if len(f):
                g = rows.take(f)
                tau, tau_out = self._cell_root(ray64.take(g, axis=1), tf, tmax.take(g) - tf)
                got = np.isfinite(tau)
                t_hit[ids[g[got]]] = tf[got] + tau[got]
                miss = ~got
                # step just past the cell's exit (relative nudge: float32 t must actually move)
                t[f[miss]] = (((tf[miss] + tau_out[miss]) * (1 + 1e-6) + 1e-5) * inv_res).astype(f32)
            done = t > state[_TMAX]
            done &= alive
            if len(f):
                done[f[got]] = True
            n_done = int(np.count_nonzero(done))
            if n_done:
                alive &= ~done
                n_alive -= n_done
                # compacting costs a gather of the whole state: only once a fifth of the rays are done
                if n_alive < 0.8 * m:
                    keep = np.flatnonzero(alive)
                    rows, state = rows.take(keep), state.take(keep, axis=1)
                    alive = np.ones(len(rows), bool)
        return Hits(t=t_hit, iterations=it, ray_steps=ray_steps)

    def _cast_jit(
        self, o: np.ndarray, d: np.ndarray, tmax_all: np.ndarray, t_hit: np.ndarray, max_iterations: int
    ) -> Hits:
        """`cast` as one compiled loop over the rays (`_cast_kernel`), bit for bit the same: the
        hits (into `t_hit`, all inf), and the iteration and step counts the batched walk would have
        taken (`_batch_counts`)."""
        n = len(o)
        limit = max(int(max_iterations), 0)
        done_at = np.empty(n, np.int32)
        if n:
            _cast_kernel(
                np.ascontiguousarray(o),
                np.ascontiguousarray(d),
                tmax_all,
                self.hflat,
                self.nx,
                self.ny,
                self.res,
                self.zmax,
                self.bounds,
                self.radii,
                limit,
                t_hit,
                done_at,
            )
        it, ray_steps = _batch_counts(done_at[done_at >= 0], limit)
        return Hits(t=t_hit, iterations=it, ray_steps=ray_steps)

    def _cell_root(self, od: np.ndarray, t: np.ndarray, t_left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """od: (8, M) float64 rays in cell units (see `cast`); t, t_left: (M,) float64 metres.

        Smallest tau (metres) in [0, tau_out] where the ray at o + t d meets the bilinear patch of
        the cell it is in, else inf; and tau_out, where the ray leaves that cell."""
        nx = self.nx
        a, b, dz = od[3], od[4], od[5]  # cells (or metres, for z) per metre along the ray
        u = od[0] + t * a
        v = od[1] + t * b
        j = np.clip(u.astype(np.int64), 0, self.nx - 2)
        i = np.clip(v.astype(np.int64), 0, self.ny - 2)
        fu, fv = u - j, v - i
        base = i * nx
        base += j
        hf = self.hflat
        h00, h10 = hf.take(base), hf.take(base + 1)
        base += nx
        h01, h11 = hf.take(base), hf.take(base + 1)
        e, g = h10 - h00, h01 - h00
        q = h11 - h10 - g
        # height above the patch along the ray: A tau^2 + B tau + C, with the patch's slopes
        # su = e + q fv along u and sv = g + q fu along v at the ray's position
        su = q * fv
        su += e
        sv = q * fu
        sv += g
        C = od[2] + t * dz
        C -= h00 + fu * su + g * fv
        B = dz - (su * a + sv * b)
        A = q * a
        A *= -b
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # cell exit: (1 - fu) / a going +u, fu / |a| going -u; 0 / 0 (a = 0 on an edge) is nan,
            # which fmin ignores
            tu = np.where(a > 0, 1 - fu, fu) * od[6]
            tv = np.where(b > 0, 1 - fv, fv) * od[7]
            tau_out = np.fmin(np.fmin(tu, tv), t_left)
            np.maximum(tau_out, 0.0, out=tau_out)
            disc = B * B - 4 * A * C
            # stable roots: qq / A and C / qq. C / qq is also the linear root -C / B when A = 0 (and
            # negative when B > 0), and qq / A is then +-inf or nan, so no special case is needed
            qq = np.sqrt(np.maximum(disc, 0.0))
            np.copysign(qq, B, out=qq)
            qq += B
            qq *= -0.5
            r1 = qq / A
            r2 = C / qq
            r1[~(r1 >= 0)] = np.inf  # negative or nan: no crossing ahead
            r2[~(r2 >= 0)] = np.inf
            root = np.minimum(r1, r2)
        root[disc < 0] = np.inf
        root[C <= 0] = 0.0  # already at or below the surface: hit here
        root[root > tau_out] = np.inf
        return root, tau_out

    # ------------------------------------------------------------------------------------------
    def normal_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N, 3) unit surface normals of the bilinear patches at scene-local (x, y)."""
        u = np.clip(np.asarray(x) / self.res, 0, self.nx - 1.000001)
        v = np.clip(np.asarray(y) / self.res, 0, self.ny - 1.000001)
        j, i = u.astype(np.int64), v.astype(np.int64)
        fu, fv = u - j, v - i
        h = self.h
        h00, h10, h01, h11 = h[i, j], h[i, j + 1], h[i + 1, j], h[i + 1, j + 1]
        q = h00 - h10 - h01 + h11
        gx = (h10 - h00 + q * fv) / self.res
        gy = (h01 - h00 + q * fu) / self.res
        nrm = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
        return nrm / np.linalg.norm(nrm, axis=1, keepdims=True)

    def cell_relief(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height range of the four corners of the cell containing (x, y): large on walls."""
        j = np.clip((np.asarray(x) / self.res).astype(np.int64), 0, self.nx - 2)
        i = np.clip((np.asarray(y) / self.res).astype(np.int64), 0, self.ny - 2)
        h = self.h
        c = np.stack([h[i, j], h[i, j + 1], h[i + 1, j], h[i + 1, j + 1]])
        return c.max(axis=0) - c.min(axis=0)


def _batch_counts(done_at: np.ndarray, max_iterations: int) -> tuple[int, int]:
    """(iterations, ray_steps) of the batched walk in `Heightfield.cast` from the iteration at
    which each walking ray finished (1-based; 0 for one still walking at `max_iterations`). The
    batch runs until every ray is done, and each iteration counts the rays in its working arrays:
    finished ones too, until a compaction drops them (once the live rays fall below 0.8 of them)."""
    m = len(done_at)
    if m == 0:
        return 0, 0
    iterations = max_iterations if np.any(done_at == 0) else int(done_at.max())
    finished = np.bincount(done_at, minlength=iterations + 1)
    rows = n_alive = m
    ray_steps = 0
    for it in range(1, iterations + 1):
        ray_steps += rows
        n_done = int(finished[it])
        if n_done:
            n_alive -= n_done
            if n_alive < 0.8 * rows:
                rows = n_alive
    return iterations, ray_steps


@kernel
def _cast_kernel(  # pragma: no cover
    o, d, tmax_all, hflat, nx, ny, res, zmax, bounds, radius, max_iterations, t_hit, done_at
):
    """`Heightfield.cast` one ray at a time, each to its end (lzbench.jit): the same float64 clip,
    float32 walk and float64 cell test in the same order of operations, so every hit is the same
    bit for bit. numpy's semantics are written out where a plain comparison differs: np.minimum /
    np.maximum give NaN when either side is NaN, np.fmin ignores a NaN side, and a float cast to an
    int out of range (NaN too) gives the most negative int, which the clip takes to 0.

    Writes t_hit (metres; left as it is, inf, on a miss) and done_at: the 1-based iteration at
    which a walking ray finished, 0 if it was still walking after max_iterations, -1 for a ray
    culled before the walk."""
    levels = radius.shape[0]
    width = nx - 1
    cx_hi, cy_hi = nx - 2, ny - 2
    size_x, size_y = (nx - 1) * res, (ny - 1) * res
    inv_res = 1.0 / res
    tol = np.float32(1e-4 * inv_res)
    big = np.float32(1e30)
    for r in range(o.shape[0]):
        done_at[r] = -1
        ox64, oy64, oz64 = o[r, 0], o[r, 1], o[r, 2]
        dx64, dy64, dz = d[r, 0], d[r, 1], d[r, 2]
        if not (dz < 0 or oz64 <= zmax):
            continue  # above the highest surface and not descending
        t_lim = tmax_all[r]
        # clip to the grid's box [0, size_x] x [0, size_y] x [-inf, zmax]
        t0 = 0.0
        for axis in range(2):
            oa = ox64 if axis == 0 else oy64
            da = dx64 if axis == 0 else dy64
            hi = size_x if axis == 0 else size_y
            if da == 0:
                inside = oa >= 0 and oa <= hi
                lo_t = -np.inf if inside else np.inf
                hi_t = np.inf if inside else -np.inf
            else:
                inv = 1.0 / da
                ta = (0.0 - oa) * inv
                tb = (hi - oa) * inv
                lo_t = ta if (ta <= tb or ta != ta) else tb
                hi_t = ta if (ta >= tb or ta != ta) else tb
            t0 = t0 if (t0 >= lo_t or t0 != t0) else lo_t
            t_lim = t_lim if (t_lim <= hi_t or t_lim != t_lim) else hi_t
        if oz64 > zmax:
            t_top = (oz64 - zmax) / -dz
            t0 = t0 if (t0 >= t_top or t0 != t0) else t_top
        if not t0 <= t_lim:
            continue
        done_at[r] = 0
        # the float64 ray in cell units for the exact test, and the float32 walk's state
        u0, v0, a, b = ox64 * inv_res, oy64 * inv_res, dx64 * inv_res, dy64 * inv_res
        inv_a, inv_b = res / abs(dx64), res / abs(dy64)
        dxy = max(abs(dx64), abs(dy64))  # NaN-free: NaN x / y directions were clipped away
        sh = np.float32((1.0 - 1e-5) / dxy) if dxy > 0 else big
        inv_down = np.float32(1.0 / -dz) if dz < 0 else big
        t = np.float32(t0 * inv_res)
        t_end = np.float32(t_lim * inv_res)
        ox, oy, oz = np.float32(ox64 * inv_res), np.float32(oy64 * inv_res), np.float32(oz64 * inv_res)
        dx, dy, dz32 = np.float32(dx64), np.float32(dy64), np.float32(dz)
        k = 0
        while k < max_iterations:
            k += 1
            # the cell under the ray: float32 -> int32, clipped to the grid
            px = ox + t * dx
            py = oy + t * dy
            ix = min(int(px), cx_hi) if (px > -1.0 and px < 2147483648.0) else 0
            iy = min(int(py), cy_hi) if (py > -1.0 and py < 2147483648.0) else 0
            cell = iy * width + ix
            z = oz + t * dz32
            z = z - tol
            c = z - bounds[cell, 0]  # clearance above each bound, less tol
            fine = c <= tol
            c = c * inv_down
            w = radius[0] * sh
            best = c if (c <= w or c != c) else w
            for lv in range(1, levels):
                c = (z - bounds[cell, lv]) * inv_down
                w = radius[lv] * sh
                step = c if (c <= w or c != c) else w
                best = best if (best >= step or best != best) else step
            if not fine:
                t = t + best
            else:
                # the exact test in this cell (Heightfield._cell_root), float64 and in metres
                tf = np.float64(t) * res
                u = u0 + tf * a
                v = v0 + tf * b
                j = min(int(u), nx - 2) if (u > -1.0 and u < 9223372036854775808.0) else 0
                i = min(int(v), ny - 2) if (v > -1.0 and v < 9223372036854775808.0) else 0
                fu = u - j
                fv = v - i
                base = i * nx + j
                h00, h10 = hflat[base], hflat[base + 1]
                h01, h11 = hflat[base + nx], hflat[base + nx + 1]
                e = h10 - h00
                g = h01 - h00
                q = h11 - h10 - g
                su = q * fv + e
                sv = q * fu + g
                cc = oz64 + tf * dz
                cc = cc - (h00 + fu * su + g * fv)
                bb = dz - (su * a + sv * b)
                aa = q * a
                aa = aa * -b
                tu = ((1 - fu) if a > 0 else fu) * inv_a
                tv = ((1 - fv) if b > 0 else fv) * inv_b
                # np.fmin twice (a NaN side is ignored), then np.maximum with 0 (NaN stays)
                tau_out = tv if tu != tu else (tu if (tv != tv or tu <= tv) else tv)
                t_left = t_lim - tf
                if tau_out != tau_out or t_left < tau_out:
                    tau_out = t_left
                tau_out = tau_out if (tau_out >= 0.0 or tau_out != tau_out) else 0.0
                disc = bb * bb - 4 * aa * cc
                qq = np.sqrt(disc if (disc >= 0.0 or disc != disc) else 0.0)
                qq = np.copysign(qq, bb)
                qq = qq + bb
                qq = qq * -0.5
                r1 = qq / aa
                r2 = cc / qq
                if not r1 >= 0:
                    r1 = np.inf
                if not r2 >= 0:
                    r2 = np.inf
                root = r1 if r1 <= r2 else r2
                if disc < 0:
                    root = np.inf
                if cc <= 0:
                    root = 0.0
                if root > tau_out:
                    root = np.inf
                if root < np.inf:
                    t_hit[r] = tf + root
                    done_at[r] = k
                    break
                # step just past the cell's exit (relative nudge: float32 t must actually move)
                t = np.float32(((tf + tau_out) * (1 + 1e-6) + 1e-5) * inv_res)
            if t > t_end:
                done_at[r] = k
                break


def brute_force_cast(
    hf: Heightfield, origin: np.ndarray, direction: np.ndarray, t_max: float, step: float = 0.01
) -> np.ndarray:
    """Reference intersection by dense sampling plus bisection (slow; for tests only)."""
    from lzbench.sim.scene import bilinear

    ts = np.arange(0.0, t_max + step, step)
    out = np.full(len(origin), np.inf)
    for r in range(len(origin)):  # tests only: a handful of rays
        p = origin[r][None, :] + ts[:, None] * direction[r][None, :]
        inside = (p[:, 0] >= 0) & (p[:, 1] >= 0) & (p[:, 0] <= hf.size_x) & (p[:, 1] <= hf.size_y)
        f = p[:, 2] - bilinear(hf.h, hf.res, p[:, 0], p[:, 1])
        below = np.flatnonzero((f <= 0) & inside)
        if not len(below):
            continue
        b = below[0]
        if b == 0:
            out[r] = 0.0
            continue
        lo, hi = ts[b - 1], ts[b]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            pm = origin[r] + mid * direction[r]
            if pm[2] - bilinear(hf.h, hf.res, pm[0:1], pm[1:2])[0] <= 0:
                hi = mid
            else:
                lo = mid
        out[r] = hi
    return out
