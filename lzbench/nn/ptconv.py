"""Point-convolution building blocks of ConvPoint (Boulch 2020), our own code (docs/reference.md §4.1).

`PtConv` is the continuous convolution: a kernel of 16 centres in the unit ball, their weights
produced by an MLP from each neighbour's offset; `knn` finds neighbours (exact torch distances in
bounded chunks, or scipy's cKDTree on the CPU); the three reduction samplers pick the next layer's
points. `lzbench.methods.convpoint` builds its SegBig network from these.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from lzbench.jit import jit_enabled
from lzbench.nn.ptconv_fused import PtConvFunction, chunked_forward, offsets

SAMPLERS = ("least-used", "fps", "random")
# PtConv's forward: "layer" (whole-layer tensors through autograd, the code every earlier run used) or
# "chunked" (lzbench.nn.ptconv_fused: chunks of neighbour rows, a hand-written backward; the same
# function within float32 rounding, faster at one thread, docs/perf/convpoint.md)
PTCONV_IMPLS = ("layer", "chunked")
KNN_BACKENDS = ("auto", "torch", "kdtree", "grid")


# ---- neighbours ------------------------------------------------------------------------------------
def knn(
    query: torch.Tensor, ref: torch.Tensor, k: int, max_elements: int = 1 << 23, backend: str = "auto"
) -> torch.Tensor:
    """Indices (B, M, k) of the k nearest `ref` points (B, N, 3) of every `query` point (B, M, 3).

    Nearest first. ``backend="torch"`` computes exact squared distances in query chunks of at most
    `max_elements` distances (so memory stays bounded for large N), ``"kdtree"`` uses scipy's
    cKDTree, one tree and one multi-threaded query per batch (`kdtree_knn`); ``"grid"`` a compiled
    x-y grid search, ties to the lower index (`lzbench.nn.ptconv_kernels.grid_knn`; its numpy
    reference `brute_knn` where the compiled kernels are off); ``"auto"`` picks kdtree for CPU
    tensors, torch on CUDA.
    Raises ValueError if k exceeds the number of reference points.
    """
    if query.ndim != 3 or ref.ndim != 3 or query.shape[0] != ref.shape[0] or query.shape[2] != ref.shape[2]:
        raise ValueError(f"knn needs (B, M, D) and (B, N, D), got {tuple(query.shape)}, {tuple(ref.shape)}")
    b, m, _ = query.shape
    n = ref.shape[1]
    if not 1 <= k <= n:
        raise ValueError(f"k = {k} neighbours requested among {n} points")
    if backend == "auto":
        backend = "torch" if query.is_cuda else "kdtree"
    if backend == "kdtree":
        return torch.from_numpy(kdtree_knn(query.detach().cpu().numpy(), ref.detach().cpu().numpy(), k)).to(
            query.device
        )
    if backend == "grid":
        from lzbench.nn import ptconv_kernels

        find = ptconv_kernels.grid_knn if jit_enabled() else ptconv_kernels.brute_knn
        return torch.from_numpy(find(query.detach().cpu().numpy(), ref.detach().cpu().numpy(), k)).to(query.device)
    if backend != "torch":
        raise ValueError(f"knn backend must be one of {KNN_BACKENDS}, got {backend!r}")
    with torch.no_grad():
        q, r = query.detach().float(), ref.detach().float()
        # Centre on the reference cloud: the |q|^2 - 2 q.r + |r|^2 expansion loses precision far
        # from the origin, not near it.
        centre = r.mean(dim=1, keepdim=True)
        q, r = q - centre, r - centre
        r2 = (r * r).sum(-1)[:, None, :]
        chunk = max(1, max_elements // max(1, b * n))
        parts = []
        for s in range(0, m, chunk):
            qc = q[:, s : s + chunk]
            d = (qc * qc).sum(-1)[..., None] - 2 * qc @ r.transpose(1, 2) + r2
            parts.append(d.topk(k, dim=2, largest=False, sorted=True).indices)
        return torch.cat(parts, dim=1)


def kdtree_knn(query: np.ndarray, ref: np.ndarray, k: int, workers: int = -1) -> np.ndarray:
    """`knn` with scipy's cKDTree: (B, M, 3) and (B, N, 3) arrays -> (B, M, k) int64, nearest first.

    One tree for the whole batch: each cloud is moved to its own slot along x, sqrt(D) + 1.5 times
    the largest extent apart, so every point's k nearest lie in its own cloud (any point of its
    cloud is nearer than sqrt(D) extents, any other cloud's point farther than sqrt(D) + 0.5), and
    one query on all cores answers every cloud at once instead of a tree and a query per cloud.
    """
    b, m, d = query.shape
    n = ref.shape[1]
    q, r = np.asarray(query, np.float64), np.asarray(ref, np.float64)
    lo = np.minimum(q.min(axis=1, initial=np.inf), r.min(axis=1))[:, None, :]  # (B, 1, D)
    q, r = q - lo, r - lo
    extent = max(float(q.max(initial=0.0)), float(r.max(initial=0.0)), 1.0)
    shift = np.zeros((b, 1, d))
    shift[:, 0, 0] = np.arange(b) * (np.sqrt(d) + 1.5) * extent
    _, idx = cKDTree((r + shift).reshape(-1, d)).query((q + shift).reshape(-1, d), k=k, workers=workers)
    idx = np.asarray(idx, np.int64).reshape(b, m, k) - (np.arange(b, dtype=np.int64) * n)[:, None, None]
    return idx


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C) gathered at idx (B, ...) -> (B, ..., C).

    Through index_select on the flattened batch: its backward is an index_add, several times
    faster on CPU than the accumulating index_put of advanced indexing.
    """
    b, n, c = x.shape
    offset = (torch.arange(b, device=x.device) * n).view(-1, *([1] * (idx.ndim - 1)))
    flat = (idx + offset).reshape(-1)
    return x.reshape(b * n, c).index_select(0, flat).view(*idx.shape, c)


# ---- reduction samplers ----------------------------------------------------------------------------
def least_used_sample(neighbours: torch.Tensor, m: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """The reference's spatially spread picker (module docstring), batched: (B, N, K) -> (B, m).

    The same picks, in the same order, as the one-pick-per-step `least_used_sample_loop` (its
    specification), computed in phases and rounds instead of m sequential steps. Use counts only
    grow, so the loop works through phases: while some unpicked point has count c (the lowest), it
    picks those with count c in the order of their tie-break key (the float32 sum c + tie, then the
    index, as its argmin does), skipping any that an earlier pick of the phase has as a neighbour
    (that pick raised its count to c + 1). One phase is therefore a greedy independent set in key
    order of the graph "q lists p as a neighbour", which the rounds below resolve in parallel: a
    point is picked once every earlier candidate that lists it is decided and none was picked, and
    dropped as soon as one was picked. The last phase is cut to the picks still missing, in key
    order. Exact while no unpicked point is listed by 100 picks (the loop could then pick a point
    twice, this version never does); the tests include a block of 5 distinct positions sampled to
    3,000 points, where they still agree. Where the compiled kernels are on (lzbench.jit), the
    loop's picks come from `lzbench.nn.ptconv_kernels.least_used_picks` instead (the loop itself,
    with a heap for its argmin: exact in every case, 2-3x faster than the phases).
    """
    b, n, k = neighbours.shape
    if m > n:
        raise ValueError(f"cannot pick {m} points among {n}")
    tie = torch.rand((b, n), generator=generator).numpy()  # the loop's draw: < 1, never beats a count
    if jit_enabled():
        from lzbench.nn.ptconv_kernels import least_used_picks

        return torch.from_numpy(least_used_picks(neighbours.cpu().numpy(), tie, m)).to(neighbours.device)
    tie = tie.reshape(-1)
    # numpy: its boolean compaction and bincount are several times faster on CPU than torch's
    # (B * N, K): flat index of every point each point lists
    dst = (neighbours.cpu().numpy().astype(np.int64) + (np.arange(b, dtype=np.int64) * n)[:, None, None]).reshape(-1, k)
    size = b * n
    used = np.zeros(size, np.int64)
    picked = np.zeros(size, bool)
    order = np.full(size, -1, np.int64)  # pick position of each point
    count = np.zeros(b, np.int64)
    cols = np.broadcast_to(np.arange(n), (b, n))
    while (count < m).any():
        free = ~picked & np.repeat(count < m, n)
        low = np.where(free, used, np.iinfo(np.int64).max).reshape(b, n).min(axis=1)  # the phase's count
        cand = free & (used == np.repeat(low, n))
        # the loop's argmin order: float32 (count + tie), then the index
        key = np.where(cand, used.astype(np.float32) + tie, np.float32(np.inf)).reshape(b, n)
        ranks = np.empty((b, n), np.int64)
        np.put_along_axis(ranks, np.argsort(key, axis=1, kind="stable"), cols, axis=1)
        rank = ranks.reshape(-1)
        # entries (lister q, listed p) among candidates where q comes first and would block p
        lister = np.flatnonzero(cand)
        listed = dst[lister]  # (candidates, K)
        edge = cand[listed] & (rank[lister][:, None] < rank[listed])
        e_src, e_dst = np.broadcast_to(lister[:, None], listed.shape)[edge], listed[edge]
        undecided, chosen = cand.copy(), np.zeros(size, bool)
        while undecided.any():
            # per candidate: undecided earlier listers and chosen ones
            waiting = np.bincount(e_dst, weights=undecided[e_src], minlength=size)
            blocked = undecided & (np.bincount(e_dst, weights=chosen[e_src], minlength=size) > 0)
            now = undecided & (waiting == 0) & ~blocked
            chosen |= now
            undecided &= ~(blocked | now)
            keep = undecided[e_dst]  # edges into decided points are done with
            e_src, e_dst = e_src[keep], e_dst[keep]
        # the phase's picks in key order, cut to what each cloud still misses
        pos = np.where(chosen, rank, n).reshape(b, n)
        place = np.empty((b, n), np.int64)
        np.put_along_axis(place, np.argsort(pos, axis=1, kind="stable"), cols, axis=1)
        within = place.reshape(-1)
        take = chosen & (within < np.repeat(m - count, n))
        order = np.where(take, np.repeat(count, n) + within, order)
        picked |= take
        used += np.bincount(dst[np.flatnonzero(take)].reshape(-1), minlength=size)
        count += take.reshape(b, n).sum(axis=1)
    picks = np.empty((b, m), np.int64)
    got = order.reshape(b, n)
    rows, where = np.nonzero(got >= 0)
    picks[rows, got[rows, where]] = where
    return torch.from_numpy(picks).to(neighbours.device)


def least_used_sample_loop(neighbours: torch.Tensor, m: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """The reference's spatially spread picker (module docstring), one pick per step: (B, N, K) -> (B, m).

    Each pick is a point with the lowest use count (ties broken by a fixed random order per cloud);
    its K neighbours' counts grow by 1 and its own by 100, so the next picks avoid its neighbourhood.
    The loop runs over picks, each step vectorised over the batch. `least_used_sample` gives the
    same picks in the same order in a few dozen vectorised rounds; this is its specification.
    """
    b, n, k = neighbours.shape
    if m > n:
        raise ValueError(f"cannot pick {m} points among {n}")
    tie = torch.rand((b, n), generator=generator).to(neighbours.device)  # < 1: never beats a count
    used = torch.zeros((b, n), device=neighbours.device)
    picks = torch.empty((b, m), dtype=torch.long, device=neighbours.device)
    rows = torch.arange(b, device=neighbours.device)
    ones = torch.ones((b, k), device=neighbours.device)
    for i in range(m):
        p = torch.argmin(used + tie, dim=1)
        picks[:, i] = p
        used.scatter_add_(1, neighbours[rows, p], ones)
        used[rows, p] += 100.0
    return picks


def farthest_point_sample(pts: torch.Tensor, m: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Farthest point sampling (B, N, 3) -> (B, m) indices, from a random first point per cloud."""
    b, n, _ = pts.shape
    if m > n:
        raise ValueError(f"cannot pick {m} points among {n}")
    picks = torch.empty((b, m), dtype=torch.long, device=pts.device)
    rows = torch.arange(b, device=pts.device)
    current = torch.randint(0, n, (b,), generator=generator).to(pts.device)
    dist = torch.full((b, n), float("inf"), device=pts.device)
    for i in range(m):
        picks[:, i] = current
        d = ((pts - pts[rows, current][:, None]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        current = dist.argmax(dim=1)
    return picks


def random_sample(b: int, n: int, m: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """m distinct indices per cloud, uniformly at random: (B, m)."""
    if m > n:
        raise ValueError(f"cannot pick {m} points among {n}")
    return torch.rand((b, n), generator=generator).argsort(dim=1)[:, :m]


# ---- the layer and the network ---------------------------------------------------------------------
def _unit_ball(n: int) -> torch.Tensor:
    """n points uniform inside the unit ball (rejection sampling from the global torch RNG)."""
    kept = torch.empty((0, 3))
    while len(kept) < n:
        cand = torch.rand((4 * n, 3)) * 2 - 1
        kept = torch.cat([kept, cand[(cand * cand).sum(1) <= 1]])
    return kept[:n]


class PtConv(nn.Module):
    """ConvPoint's continuous convolution (module docstring): 16 centres, MLP 48-32-16-16, no bias."""

    def __init__(self, in_channels: int, out_channels: int, n_centers: int = 16, dim: int = 3, impl: str = "layer"):
        super().__init__()
        if impl not in PTCONV_IMPLS:
            raise ValueError(f"PtConv impl must be one of {PTCONV_IMPLS}, got {impl!r}")
        self.impl = impl
        self.in_channels, self.out_channels, self.n_centers = in_channels, out_channels, n_centers
        bound = float(np.sqrt(3.0) * np.sqrt(2.0 / (in_channels + out_channels)))
        self.weight = nn.Parameter(torch.empty(in_channels, n_centers, out_channels).uniform_(-bound, bound))
        self.centers = nn.Parameter(_unit_ball(n_centers).T.contiguous())  # (dim, n_centers)
        self.mlp = nn.Sequential(
            nn.Linear(dim * n_centers, 2 * n_centers),
            nn.ReLU(inplace=True),
            nn.Linear(2 * n_centers, n_centers),
            nn.ReLU(inplace=True),
            nn.Linear(n_centers, n_centers),
            nn.ReLU(inplace=True),
        )

    def forward(
        self, x: torch.Tensor, pts: torch.Tensor, neighbours: torch.Tensor, next_pts: torch.Tensor
    ) -> torch.Tensor:
        """x (B, N, Cin) features at pts (B, N, 3); neighbours (B, M, K) indices into pts of each of
        the M output points next_pts (B, M, 3). Returns (B, M, Cout).

        ``impl="layer"``: `reference_forward`. ``impl="chunked"``: in chunks of output points
        (`lzbench.nn.ptconv_fused`), the function of `reference_forward` within float32 rounding, with
        the same gradients (hand-written backward) for x and the parameters; the points carry none."""
        if self.impl == "layer":
            return self.reference_forward(x, pts, neighbours, next_pts)
        b, m, k = neighbours.shape
        flat, rel = offsets(pts, neighbours, next_pts)
        params = self.kernel_params(k)
        xf = x.reshape(-1, x.shape[-1]).contiguous()
        if torch.is_grad_enabled() and (xf.requires_grad or any(p.requires_grad for p in params)):
            out = PtConvFunction.apply(xf, flat, rel, *params)
        else:
            with torch.no_grad():
                out = chunked_forward(xf, flat, rel, params[:6], params[6])
        return out.view(b, m, self.out_channels)

    def kernel_params(self, k: int) -> tuple[torch.Tensor, ...]:
        """(A (32, 3), a (32), W2, b2, W3, b3, Wf (Cin * 16, Cout)): the MLP with its first layer folded
        (`_first_layer`) and the weight flattened and divided by the K neighbours."""
        a, bias = self._folded_first_layer()
        second: nn.Linear = self.mlp[2]  # type: ignore[assignment]
        third: nn.Linear = self.mlp[4]  # type: ignore[assignment]
        wf = self.weight.reshape(-1, self.out_channels) / k  # (Cin * 16, Cout)
        return a, bias, second.weight, second.bias, third.weight, third.bias, wf

    def reference_forward(
        self, x: torch.Tensor, pts: torch.Tensor, neighbours: torch.Tensor, next_pts: torch.Tensor
    ) -> torch.Tensor:
        """`forward` as whole-layer tensor operations through autograd (the specification that tests
        compare the chunked forward and its hand-written backward with)."""
        b, m, k = neighbours.shape
        rel = gather_points(pts, neighbours) - next_pts[:, :, None, :]  # (B, M, K, 3)
        scale = rel.detach().norm(dim=-1).amax(dim=2, keepdim=True)  # (B, M, 1)
        rel = rel / torch.where(scale > 0, scale, torch.ones_like(scale))[..., None]
        w = self.mlp[1:](self._first_layer(rel.reshape(-1, rel.shape[-1])))  # (B*M*K, 16)
        # features (Cin x K) @ w (K x 16) per output point, computed as w^T @ features (16 x Cin): the
        # gathered features need no transposed copy, and the weight is read in the matching order
        g = torch.bmm(w.view(b * m, k, self.n_centers).transpose(1, 2), gather_points(x, neighbours).view(b * m, k, -1))
        weight = self.weight.transpose(0, 1).reshape(-1, self.out_channels)  # (16 * Cin, Cout), j-major
        return (g.view(b * m, -1) @ weight).view(b, m, self.out_channels) / k

    def _first_layer(self, rel: torch.Tensor) -> torch.Tensor:
        """The MLP's first Linear on the 48 differences rel - c_j, without materialising them.

        The layer is linear: W1 . flatten_j(rel - c_j) + b1 = (sum_j W1_j) . rel + (b1 - sum_j W1_j . c_j),
        so it is one (3 -> 32) product per neighbour, the same function with the same gradients
        for W1, b1 and the centres, at a sixteenth of the cost and memory. rel (..., 3).
        """
        a, bias = self._folded_first_layer()
        flat = rel.reshape(-1, rel.shape[-1])
        return torch.addmm(bias, flat, a.T).view(*rel.shape[:-1], a.shape[0])

    def _folded_first_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(sum_j W1_j (32, 3), b1 - sum_j W1_j . c_j (32)): the first Linear as one 3 -> 32 layer."""
        lin: nn.Linear = self.mlp[0]  # type: ignore[assignment]
        w1 = lin.weight.view(lin.out_features, self.n_centers, -1)  # (32, 16, 3), flatten order j, a
        return w1.sum(dim=1), lin.bias - torch.einsum("oja,aj->o", w1, self.centers)

    def reference_first_layer(self, rel: torch.Tensor) -> torch.Tensor:
        """The first Linear applied to the explicit 48 differences (for tests of `_first_layer`)."""
        d = rel[..., None, :] - self.centers.T  # (..., 16, 3)
        return self.mlp[0](d.flatten(-2))
