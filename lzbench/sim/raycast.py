"""Vectorised ray casting against a bilinear heightfield, with a max-pyramid for empty-space skipping.

The surface between four vertices is the bilinear patch through them. Along a ray the patch height
is a quadratic in the ray parameter, so the hit inside one cell is the smallest root of a quadratic:
exact, with no step-size error. To avoid testing every cell a ray crosses, a pyramid of conservative
bounds skips empty space: at level k (cells 2^k times the vertex spacing) each cell stores the
highest surface within it *and its eight neighbours*, so a ray that is above that bound may advance
by one level-k cell horizontally (Chebyshev distance) or down to the bound, whichever comes first,
without touching anything. Rays climb a level after a free horizontal step and descend when the
bound is reached (the maximum-mipmap traversal of Tevs et al. 2008, here for many rays at once).

All rays of a batch advance together; finished rays are dropped from the working arrays each
iteration. Large batches (1e5 rays and more) amortise numpy's per-call overhead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass
class Hits:
    """Result of a cast: `t` (N,) distance to the hit along each unit direction, inf on a miss."""

    t: np.ndarray
    iterations: int = 0
    ray_steps: int = 0  # sum over iterations of the rays still walking (work done)

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.t)


class Heightfield:
    """A vertex grid `height` (ny, nx) with spacing `res`, x along columns and y along rows."""

    def __init__(self, height: np.ndarray, res: float, top_cell_m: float = 64.0):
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
        cellmax = np.maximum(np.maximum(h[:-1, :-1], h[:-1, 1:]), np.maximum(h[1:, :-1], h[1:, 1:]))
        bounds, sizes, shapes = [], [], []
        level = cellmax
        cell = self.res
        while True:
            bounds.append(ndimage.maximum_filter(level, size=3, mode="nearest").ravel())
            sizes.append(cell)
            shapes.append(level.shape)
            if cell * 2 > top_cell_m or min(level.shape) <= 2:
                break
            py, px = (-level.shape[0]) % 2, (-level.shape[1]) % 2
            if py or px:
                level = np.pad(level, ((0, py), (0, px)), constant_values=-np.inf)
            level = level.reshape(level.shape[0] // 2, 2, level.shape[1] // 2, 2).max(axis=(1, 3))
            cell *= 2
        self.levels = len(bounds)
        # All levels share the row width of level 0, so a level-k cell index is the level-0 index
        # shifted right by k: one gather per step, no per-level widths.
        self.ncx0, self.ncy0 = shapes[0][1], shapes[0][0]
        self.width = self.ncx0
        rows = [s[0] for s in shapes]
        self.row_offset = (np.cumsum([0] + rows[:-1]) * self.width).astype(np.int64)
        self.bound = np.full(sum(rows) * self.width, np.inf, np.float32)
        for off, bnd, shp in zip(self.row_offset, bounds, shapes):
            block = self.bound[off : off + shp[0] * self.width].reshape(shp[0], self.width)
            # round bounds up to float32 so the float32 march stays conservative
            b32 = bnd.reshape(shp).astype(np.float32)
            b32 = np.where(b32 < bnd.reshape(shp), np.nextafter(b32, np.float32(np.inf)), b32)
            block[:, : shp[1]] = b32
        self.cell = np.asarray(sizes, np.float32)
        self.zmax = float(self.bound.max(where=np.isfinite(self.bound), initial=-np.inf))

    # ------------------------------------------------------------------------------------------
    def cast(
        self,
        origin: np.ndarray,
        direction: np.ndarray,
        t_max: float | np.ndarray,
        max_iterations: int = 4000,
        start_level: int = 5,
    ) -> Hits:
        """First intersection of rays `origin + t * direction` (both (N, 3), scene-local, unit
        directions) with the surface, for 0 <= t <= t_max. Rays leaving the grid miss.

        The empty-space walk runs in float32 (half the memory traffic); the exact cell test runs
        in float64 from the original rays, so hits are exact to float64 rounding."""
        o = np.asarray(origin, np.float64)
        d = np.asarray(direction, np.float64)
        n = len(o)
        t_hit = np.full(n, np.inf)
        tmax = np.array(np.broadcast_to(np.asarray(t_max, np.float64), (n,)))
        with np.errstate(divide="ignore", invalid="ignore"):
            # clip each ray to the grid's box [0, size_x] x [0, size_y] x [-inf, zmax]
            t0 = np.zeros(n)
            for axis, hi in ((0, self.size_x), (1, self.size_y)):
                inv = 1.0 / d[:, axis]
                ta, tb = (0.0 - o[:, axis]) * inv, (hi - o[:, axis]) * inv
                lo_t, hi_t = np.minimum(ta, tb), np.maximum(ta, tb)
                flat = d[:, axis] == 0
                inside = (o[:, axis] >= 0) & (o[:, axis] <= hi)
                lo_t = np.where(flat, np.where(inside, -np.inf, np.inf), lo_t)
                hi_t = np.where(flat, np.where(inside, np.inf, -np.inf), hi_t)
                t0 = np.maximum(t0, lo_t)
                tmax = np.minimum(tmax, hi_t)
            above = o[:, 2] > self.zmax
            t_top = np.where(d[:, 2] < 0, (o[:, 2] - self.zmax) / -d[:, 2], np.inf)
            t0 = np.where(above, np.maximum(t0, t_top), t0)
        ids = np.flatnonzero(t0 <= tmax)
        f32 = np.float32
        # float64 copies per axis, contiguous, for the exact cell test of the rays that need it
        o64 = [np.ascontiguousarray(o[:, a]) for a in range(3)]
        d64 = [np.ascontiguousarray(d[:, a]) for a in range(3)]
        t = t0[ids].astype(f32)
        tmax32 = tmax[ids].astype(f32)
        ox, oy, oz = (o64[a][ids].astype(f32) for a in range(3))
        dx, dy, dz = (d64[a][ids].astype(f32) for a in range(3))
        with np.errstate(divide="ignore"):
            # horizontal step per unit cell size, and 1 / descent rate (inf for rays going up)
            step_h = self.res / np.maximum(np.maximum(np.abs(d64[0][ids]), np.abs(d64[1][ids])), 1e-12)
            step_h = step_h.astype(f32)
            inv_down = np.where(d64[2][ids] < 0, -1.0 / np.minimum(d64[2][ids], -1e-300), np.inf).astype(f32)
        k = np.full(len(ids), min(self.levels - 1, start_level), np.int32)
        top = self.levels - 1
        inv_res = f32(1.0 / self.res)
        ncx0, ncy0, width = f32(self.ncx0 - 1), f32(self.ncy0 - 1), self.width
        bound, row_offset = self.bound, self.row_offset.astype(np.int32)
        tol = f32(1e-4)  # well above float32 rounding of z (1.5e-5 m at 200 m)
        it = 0
        ray_steps = 0
        # Finished rays are frozen (alive False) and dropped from the arrays only once a fifth of
        # them are: compacting ~14 arrays on every iteration costs more than carrying a few.
        alive = np.ones(len(ids), bool)
        n_alive = len(ids)
        while n_alive and it < max_iterations:
            it += 1
            ray_steps += len(ids)
            ix = np.minimum((ox + t * dx) * inv_res, ncx0).astype(np.int32)
            iy = np.minimum((oy + t * dy) * inv_res, ncy0).astype(np.int32)
            np.maximum(ix, 0, out=ix)
            np.maximum(iy, 0, out=iy)
            idx = (iy >> k).astype(np.int64)
            idx *= width
            idx += row_offset[k]
            idx += ix >> k
            c = oz + t * dz
            c -= bound.take(idx)
            clear = c > tol  # a ray that just stepped down onto a bound must not creep towards it
            clear &= alive
            dt_h = np.ldexp(step_h, k)
            with np.errstate(invalid="ignore"):
                dt_v = c * inv_down
            horiz = dt_h <= dt_v
            t += np.where(clear, np.minimum(dt_h, dt_v), f32(0))
            fine = ~clear
            fine &= k == 0
            fine &= alive
            k += np.where(clear & horiz, np.int32(1), np.int32(-1))
            np.clip(k, 0, top, out=k)
            done = t > tmax32
            done &= alive
            f = np.flatnonzero(fine)
            if len(f):
                g = ids.take(f)
                tf = t.take(f).astype(np.float64)
                tau, tau_out = self._cell_root(
                    [a.take(g) for a in o64], [a.take(g) for a in d64], tf, tmax.take(g) - tf
                )
                got = np.isfinite(tau)
                t_hit[g[got]] = tf[got] + tau[got]
                done[f[got]] = True
                miss = f[~got]
                # step just past the cell's exit (relative nudge: float32 t must actually move)
                t[miss] = ((tf[~got] + tau_out[~got]) * (1 + 1e-6) + 1e-5).astype(f32)
            n_done = int(np.count_nonzero(done))
            if n_done:
                alive &= ~done
                n_alive -= n_done
                if n_alive < 0.8 * len(ids):
                    keep = np.flatnonzero(alive)
                    ids, t, k, tmax32 = ids.take(keep), t.take(keep), k.take(keep), tmax32.take(keep)
                    ox, oy, oz = ox.take(keep), oy.take(keep), oz.take(keep)
                    dx, dy, dz = dx.take(keep), dy.take(keep), dz.take(keep)
                    step_h, inv_down = step_h.take(keep), inv_down.take(keep)
                    alive = np.ones(len(ids), bool)
        return Hits(t=t_hit, iterations=it, ray_steps=ray_steps)

    def _cell_root(self, o, d, t, t_left):
        """o, d: lists of the three float64 coordinate arrays.

        Smallest tau in [0, tau_out] where the ray at o + t d meets the bilinear patch of the
        cell it is in, else inf; and tau_out, where the ray leaves that cell (float64)."""
        inv_res, nx = 1.0 / self.res, self.nx
        px, py, pz = o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]
        dx, dy, dz = d
        u, v = px * inv_res, py * inv_res
        j = np.clip(u.astype(np.int64), 0, self.nx - 2)
        i = np.clip(v.astype(np.int64), 0, self.ny - 2)
        fu, fv = u - j, v - i
        base = i * nx + j
        hf = self.hflat
        h00, h10, h01, h11 = hf[base], hf[base + 1], hf[base + nx], hf[base + nx + 1]
        a, b = dx * inv_res, dy * inv_res
        e, g = h10 - h00, h01 - h00
        q = h00 - h10 - h01 + h11
        C = pz - (h00 + e * fu + g * fv + q * fu * fv)
        B = dz - (e * a + g * b + q * (fu * b + fv * a))
        A = -q * a * b
        with np.errstate(divide="ignore", invalid="ignore"):
            tu = np.where(a > 0, (1 - fu) / a, np.where(a < 0, -fu / a, np.inf))
            tv = np.where(b > 0, (1 - fv) / b, np.where(b < 0, -fv / b, np.inf))
            tau_out = np.minimum(np.minimum(tu, tv), t_left)
            tau_out = np.maximum(tau_out, 0.0)
            disc = B * B - 4 * A * C
            sq = np.sqrt(np.maximum(disc, 0.0))
            qq = -0.5 * (B + np.copysign(sq, B))
            r1 = qq / A
            r2 = C / qq
            lin = np.where(B < 0, -C / B, np.inf)
            quad = np.abs(A) > 1e-12
            r1 = np.where(quad & (disc >= 0) & (r1 >= 0), r1, np.inf)
            r2 = np.where(quad & (disc >= 0) & (r2 >= 0), r2, np.inf)
            root = np.where(quad, np.minimum(r1, r2), np.where(lin >= 0, lin, np.inf))
        root = np.where(C <= 0, 0.0, root)  # already at or below the surface: hit here
        root = np.where(root <= tau_out, root, np.inf)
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
