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

SAMPLERS = ("least-used", "fps", "random")
KNN_BACKENDS = ("auto", "torch", "kdtree")


# ---- neighbours ------------------------------------------------------------------------------------
def knn(
    query: torch.Tensor, ref: torch.Tensor, k: int, max_elements: int = 1 << 23, backend: str = "auto"
) -> torch.Tensor:
    """Indices (B, M, k) of the k nearest `ref` points (B, N, 3) of every `query` point (B, M, 3).

    Nearest first. ``backend="torch"`` computes exact squared distances in query chunks of at most
    `max_elements` distances (so memory stays bounded for large N), ``"kdtree"`` uses scipy's
    cKDTree per cloud; ``"auto"`` picks kdtree for CPU tensors, torch on CUDA.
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
        qn, rn = query.detach().cpu().double().numpy(), ref.detach().cpu().double().numpy()
        out = np.empty((b, m, k), np.int64)
        for i in range(b):  # one tree per cloud of the batch
            _, idx = cKDTree(rn[i]).query(qn[i], k=k)
            out[i] = idx.reshape(m, k)
        return torch.from_numpy(out).to(query.device)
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

    Each pick is a point with the lowest use count (ties broken by a fixed random order per cloud);
    its K neighbours' counts grow by 1 and its own by 100, so the next picks avoid its neighbourhood.
    The loop runs over picks (it is sequential by nature), each step vectorised over the batch.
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

    def __init__(self, in_channels: int, out_channels: int, n_centers: int = 16, dim: int = 3):
        super().__init__()
        self.in_channels, self.out_channels, self.n_centers = in_channels, out_channels, n_centers
        bound = float(np.sqrt(3.0) * np.sqrt(2.0 / (in_channels + out_channels)))
        self.weight = nn.Parameter(torch.empty(in_channels, n_centers, out_channels).uniform_(-bound, bound))
        self.centers = nn.Parameter(_unit_ball(n_centers).T.contiguous())  # (dim, n_centers)
        self.mlp = nn.Sequential(
            nn.Linear(dim * n_centers, 2 * n_centers),
            nn.ReLU(),
            nn.Linear(2 * n_centers, n_centers),
            nn.ReLU(),
            nn.Linear(n_centers, n_centers),
            nn.ReLU(),
        )

    def forward(
        self, x: torch.Tensor, pts: torch.Tensor, neighbours: torch.Tensor, next_pts: torch.Tensor
    ) -> torch.Tensor:
        """x (B, N, Cin) features at pts (B, N, 3); neighbours (B, M, K) indices into pts of each of
        the M output points next_pts (B, M, 3). Returns (B, M, Cout)."""
        k = neighbours.shape[2]
        rel = gather_points(pts, neighbours) - next_pts[:, :, None, :]  # (B, M, K, 3)
        scale = rel.detach().norm(dim=-1).amax(dim=2, keepdim=True)  # (B, M, 1)
        rel = rel / torch.where(scale > 0, scale, torch.ones_like(scale))[..., None]
        w = self.mlp[1:](self._first_layer(rel))  # (B, M, K, 16)
        f = torch.matmul(gather_points(x, neighbours).transpose(-1, -2), w).flatten(2)  # (B, M, Cin*16)
        return f @ self.weight.view(-1, self.out_channels) / k

    def _first_layer(self, rel: torch.Tensor) -> torch.Tensor:
        """The MLP's first Linear on the 48 differences rel - c_j, without materialising them.

        The layer is linear: W1 . flatten_j(rel - c_j) + b1 = (sum_j W1_j) . rel + (b1 - sum_j W1_j . c_j),
        so it is one (3 -> 32) product per neighbour, the same function with the same gradients
        for W1, b1 and the centres, at a sixteenth of the cost and memory.
        """
        lin: nn.Linear = self.mlp[0]  # type: ignore[assignment]
        w1 = lin.weight.view(lin.out_features, self.n_centers, -1)  # (32, 16, 3), flatten order j, a
        a = w1.sum(dim=1)  # (32, 3)
        bias = lin.bias - torch.einsum("oja,aj->o", w1, self.centers)
        return rel @ a.T + bias

    def reference_first_layer(self, rel: torch.Tensor) -> torch.Tensor:
        """The first Linear applied to the explicit 48 differences (for tests of `_first_layer`)."""
        d = rel[..., None, :] - self.centers.T  # (..., 16, 3)
        return self.mlp[0](d.flatten(-2))
