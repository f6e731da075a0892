"""ConvPoint (Boulch 2020) as Balasooriya et al. used it for landing zones (docs/reference.md §4), our own code.

The continuous point convolution `PtConv`: for each output point q and its K input neighbours p_k,
the relative positions (p_k - q) are normalised by the neighbourhood's largest distance (so a
neighbourhood always fits the unit ball; the normaliser carries no gradient), compared with 16
learned kernel centres c_j (initialised uniformly inside the unit ball), and the 48 differences
(p_k - q) - c_j go through a small MLP (48 -> 32 -> 16 -> 16, ReLU after each) that gives a weight
w_kj per neighbour and centre. The output is ``sum_k sum_j sum_c f_kc w_kj W_cjo / K`` with the
learned weight W (Cin, 16, Cout), initialised U(+-sqrt(3) sqrt(2 / (Cin + Cout))).

`SegBig` is the reference's segmentation network (docs/reference.md §4.2): 7 encoder convs with fixed
output point counts 2048/1024/256/64/16/8 and 6 decoder convs back to the input points, each conv
followed by BatchNorm and ReLU, skip concatenations, dropout 0.5 and a per-point linear layer. With
one constant input feature and 2 outputs it has exactly 2,328,754 parameters (``width=1``).

Neighbourhoods and sampling: torch (chunked ``torch.cdist`` + ``topk``; ``knn_backend="auto"`` on
CUDA), scipy's cKDTree (``"kdtree"``, "auto" on CPU: one tree, one multi-threaded query per batch) or a
compiled grid search (``"grid"``, lzbench.jit: exact, ties to the lower index, so exactly tied
neighbours may differ from kdtree's); the input points' 16-neighbourhoods are computed once per
forward. PtConv runs as whole-layer tensors (``ptconv="layer"``, default: the code the committed
baselines were measured with) or in chunks (``"chunked"``, lzbench.nn.ptconv_fused: the same function
within rounding; docs/perf/convpoint.md). The reference's reduction sampler
(nanoflann ``knn_batch_distance_pick``) repeatedly picks a random point among those used least, adds 1
to its K neighbours' counts and 100 to its own; ``sampler="least-used"`` (default) is that procedure,
batched and resolved in vectorised phases (`lzbench.nn.ptconv.least_used_sample`: the same picks in the
same order as one pick per step) with fixed random per-point tie breaks (the reference draws afresh
each pick, time-seeded); ``"fps"`` (farthest point sampling) and ``"random"`` are faster approximations.
Training (docs/reference.md §4.3): a random cloud, a random point, the points within a 16 m x 16 m box
around it (z unbounded), ``npoints`` of them drawn with replacement, a random rotation about z,
one constant feature (geometry only, ``--nocolor``), plain unweighted cross-entropy, Adam. The
paper (Section IV-A) states sampling size 3,000 and batch 24: those are the defaults; the LZ code
used 8,192 / 16 (``npoints=8192, batch_size=16``). The LZ code fine-tuned a Semantic3D-pretrained
SegBig with Adam lr 1e-4; no pretrained weights are available offline, so we train from scratch
with ConvPoint's own lr 1e-3 (``lr`` option).
Inference by sliding blocks: centres on a grid of ``test_step`` (``grid="reference"``: ``trunc(xy / step)
* step`` of every point, as the code; ``"centred"``: the cells' centres; ``"fit"``: per axis the fewest
blocks at most a step apart spanning the crop, the quick default, ~20 % fewer: docs/perf/convpoint.md), each
block's points sampled with replacement to ``npoints``, raw logits summed per point over every sample
(``accumulate="logits"``, the reference; ``"softmax"`` sums probabilities). Unlike the reference's
``scores[idx] += logits`` (numpy drops repeated indices in one assignment) every sample counts. Points
never sampled take their nearest sampled point's. Step: 8 m as the LZ test script; 0.8 m in ConvPoint.
BatchNorm warm start (``bn_warm_start``, default on): the first training batch sets the running statistics
instead of PyTorch's initial 0 / 1, which short runs would carry into eval mode (`ConvPoint.fit`).
Budget and learning curve (lzbench.nn.budget, as the shared trainer): ``max_samples`` sets the epochs;
each validation adds a learning-curve point; ``stop_at_plateau`` stops past half the budget on a plateau.
Output classes: network class 0 is LZ (internal 1), class 1 non-LZ (internal 2); label 0 is ignored.
Export: the reduction sampler is a data-dependent loop, so SegBig has no fixed ONNX graph; `network()`
returns None and the method runs on the torch backend only.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree
from torch import nn

from lzbench.errors import DataError, OptionError
from lzbench.fsutil import atomic_path
from lzbench.lazyseq import LazySequence
from lzbench.method import LearnedOptions, Method, MethodOptions, check_training_clouds, evenly_spaced, option
from lzbench.metrics import ConfusionMatrix
from lzbench.nn.ptconv import (
    KNN_BACKENDS,
    SAMPLERS,
    PtConv,
    farthest_point_sample,
    gather_points,
    knn,
    least_used_sample,
    random_sample,
)
from lzbench.registry import register_method
from lzbench.types import LZ, NON_LZ, UNLABELED, PointCloud

N_CLASSES = 2
REFERENCE_SCHEDULE = (2048, 1024, 256, 64, 16, 8)  # output points of cv1..cv6, whatever the block size


@dataclass(frozen=True)
class ConvPointOptions(LearnedOptions):
    """ConvPoint's options (module docstring); the defaults are the paper's configuration."""

    block_size: float = 16.0
    test_batch: int = 8
    bn_warm_start: bool = True
    accumulate: Literal["logits", "softmax"] = "logits"
    dropout: float = 0.5
    lr: float = 1e-3
    knn_backend: Literal["auto", "torch", "kdtree", "grid"] = "auto"  # module docstring
    ptconv: Literal["layer", "chunked"] | None = option(None, omit_none=True)  # module docstring; None: layer
    # reference width, the paper's 3,000 points / batch 24, 100 epochs of 100 iterations (LZ code)
    width: float = 1.0
    npoints: int = 3000
    batch_size: int = 24
    epochs: int = 100
    iters_per_epoch: int = 100
    schedule: tuple[int, ...] = option(REFERENCE_SCHEDULE, normalise=tuple)
    sampler: Literal["least-used", "fps", "random"] = "least-used"
    val_every: int = 1
    stop_at_plateau: bool = False  # opt-in: stop once past half the budget on a plateau (lzbench.nn.trainer)
    max_val_crops: int | None = None
    val_step: float = 8.0
    test_step: float = 8.0
    grid: Literal["reference", "centred", "fit"] = "reference"

    def complete(self, method: str) -> ConvPointOptions:
        super().complete(method)
        if self.micro_batch is not None:  # its own training loop, not lzbench.nn.trainer's
            raise OptionError(method, "micro_batch", "is not supported: convpoint trains each batch at once")
        problem = schedule_problem(self.schedule)
        if problem:
            raise OptionError(method, "schedule", problem)
        if self.npoints < self.schedule[0]:
            raise OptionError(
                method,
                "npoints",
                f"is {self.npoints}, below the first reduction {self.schedule[0]} of the point schedule",
            )
        return self


def schedule_problem(schedule: Sequence[int]) -> str | None:
    """Why `schedule` cannot be SegBig's point schedule, or None if it can."""
    if len(schedule) != 6 or any(a < b for a, b in zip(schedule, schedule[1:])) or schedule[-1] < 4:
        return f"must be 6 non-increasing point counts >= 4, got {tuple(schedule)}"
    return None


class SegBig(nn.Module):
    """ConvPoint's SegBig encoder-decoder (docs/reference.md §4.2); forward returns logits (B, N, nc).

    ``schedule`` holds the output point counts of cv1..cv6 (the reference's fixed 2048 ... 8); the
    input must have at least schedule[0] points. ``width`` scales the 64/128 channel counts.
    """

    # (name, input multiple of pl, output multiple of pl, K, output level): levels 0..6 of the encoder.
    ENCODER = (
        ("cv0", None, 1, 16, 0),
        ("cv1", 1, 1, 16, 1),
        ("cv2", 1, 1, 16, 2),
        ("cv3", 1, 1, 16, 3),
        ("cv4", 1, 2, 8, 4),
        ("cv5", 2, 2, 8, 5),
        ("cv6", 2, 2, 4, 6),
    )
    DECODER = (
        ("cv5d", 2, 2, 4, 5),
        ("cv4d", 4, 2, 4, 4),
        ("cv3d", 4, 1, 4, 3),
        ("cv2d", 2, 1, 8, 2),
        ("cv1d", 2, 1, 8, 1),
        ("cv0d", 2, 1, 8, 0),
    )

    def __init__(
        self,
        in_channels: int = 1,
        n_classes: int = N_CLASSES,
        width: float = 1.0,
        dropout: float = 0.5,
        schedule: Sequence[int] = REFERENCE_SCHEDULE,
        sampler: str = "least-used",
        knn_backend: str = "auto",
        ptconv: str = "layer",
    ):
        super().__init__()
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        if knn_backend not in KNN_BACKENDS:
            raise ValueError(f"knn_backend must be one of {KNN_BACKENDS}, got {knn_backend!r}")
        schedule = tuple(int(s) for s in schedule)
        problem = schedule_problem(schedule)
        if problem:
            raise ValueError(f"schedule {problem}")
        self.schedule, self.sampler, self.knn_backend = schedule, sampler, knn_backend
        pl = max(4, int(round(64 * width)))
        self.convs = nn.ModuleDict()
        self.norms = nn.ModuleDict()
        for name, cin, cout, _, _ in self.ENCODER + self.DECODER:
            c_in = in_channels if cin is None else cin * pl
            self.convs[name] = PtConv(c_in, cout * pl, impl=ptconv)
            self.norms[name] = nn.BatchNorm1d(cout * pl)
        self.drop = nn.Dropout(dropout)
        self.fcout = nn.Linear(2 * pl, n_classes)

    def _block(self, name: str, x, pts, neighbours, next_pts) -> torch.Tensor:
        y = self.convs[name](x, pts, neighbours, next_pts)
        return F.relu(self.norms[name](y.transpose(1, 2)).transpose(1, 2))

    def _reduce(
        self,
        pts: torch.Tensor,
        k: int,
        m: int | None,
        generator: torch.Generator | None,
        tables: dict[tuple[int, int], torch.Tensor],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(next points, their K neighbours among pts) for a reduction to m points (None: none).

        `tables` keeps the self-neighbourhoods computed in this forward pass by (id of the points,
        K): cv0 and cv1's sampler both need the input points' 16 nearest, computed once."""
        b, n, _ = pts.shape

        def self_table() -> torch.Tensor:
            key = (id(pts), k)
            if key not in tables:
                tables[key] = knn(pts, pts, k, backend=self.knn_backend)
            return tables[key]

        if m is None:
            return pts, self_table()
        if self.sampler == "least-used":
            table = self_table()
            pick = least_used_sample(table, m, generator)
            return gather_points(pts, pick), gather_points(table, pick)
        pick = (
            farthest_point_sample(pts, m, generator)
            if self.sampler == "fps"
            else random_sample(b, n, m, generator).to(pts.device)
        )
        nxt = gather_points(pts, pick)
        return nxt, knn(nxt, pts, k, backend=self.knn_backend)

    def forward(self, x: torch.Tensor, pts: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """x (B, N, Cin) features, pts (B, N, 3) -> logits (B, N, nc)."""
        if pts.shape[1] < self.schedule[0]:
            raise ValueError(f"SegBig needs at least {self.schedule[0]} points per block, got {pts.shape[1]}")
        levels, feats = [pts], []
        tables: dict[tuple[int, int], torch.Tensor] = {}  # the points stay alive in `levels` meanwhile
        for name, _, _, k, level in self.ENCODER:
            source = levels[-1]
            target = None if level == 0 else self.schedule[level - 1]
            nxt, nbr = self._reduce(source, k, target, generator, tables)
            x = self._block(name, x, source, nbr, nxt)
            if level > 0:
                levels.append(nxt)
            feats.append(x)
        for name, _, _, k, level in self.DECODER:
            source, target = levels[level + 1], levels[level]
            x = self._block(name, x, source, knn(target, source, k, backend=self.knn_backend), target)
            x = torch.cat([x, feats[level]], dim=2)
        return self.fcout(self.drop(x))


# ---- blocks: training draws and the sliding window ------------------------------------------------
class BlockIndex:
    """Points sorted by x, so the points of an axis-aligned x-y box come from one slice and a mask."""

    def __init__(self, xy: np.ndarray):
        self.order = np.argsort(xy[:, 0], kind="stable")
        self.x = xy[self.order, 0]
        self.y = xy[self.order, 1]

    def box(self, cx: float, cy: float, half: float) -> np.ndarray:
        """Indices of the points with |x - cx| < half and |y - cy| < half (the reference's strict box)."""
        lo, hi = np.searchsorted(self.x, [cx - half, cx + half], side="right")
        sl = slice(lo, hi)
        keep = (np.abs(self.x[sl] - cx) < half) & (np.abs(self.y[sl] - cy) < half)
        return self.order[sl][keep]


def box_members(xy: np.ndarray, cx: float, cy: float, half: float) -> np.ndarray:
    """``BlockIndex(xy).box(cx, cy, half)`` without building the index: the same indices in the same
    order (by x, ties by index). One O(N) mask per query instead of an O(N log N) sort kept per
    crop: what a streamed crop gets, as it is drawn once and dropped (`ConvPoint.fit`). The strict
    box lies inside the index's x slice, so the mask selects the same points."""
    x, y = xy[:, 0], xy[:, 1]
    members = np.flatnonzero((np.abs(x - cx) < half) & (np.abs(y - cy) < half))
    return members[np.argsort(x[members], kind="stable")]


def block_centres(xy: np.ndarray, step: float, grid: str = "reference", block: float | None = None) -> np.ndarray:
    """(B, 2) sliding-block centres.

    ``grid="reference"``: the code's ``unique(int(xy / step)) * step`` (truncation toward zero, grid
    corners); ``"centred"``: the occupied cells' centres; ``"fit"``: a grid fitted to the cloud's x-y
    extent, per axis the fewest blocks of size `block` (default: step) whose centres are at most
    `step` apart and that span the extent from edge to edge, so no block sticks out past the cloud
    (docs/perf/convpoint.md: ~20 % fewer blocks than "centred" on the quick crops, none of them a
    sliver of a few points). The caller drops blocks that hold no point.
    """
    if step <= 0:
        raise ValueError(f"test step must be positive, got {step}")
    if grid == "reference":
        cells = np.unique(np.trunc(xy / step).astype(np.int64), axis=0)
        return cells.astype(np.float64) * step
    if grid == "centred":
        cells = np.unique(np.floor(xy / step).astype(np.int64), axis=0)
        return (cells.astype(np.float64) + 0.5) * step
    if grid == "fit":
        size = float(step if block is None else block)
        if len(xy) == 0:
            return np.zeros((0, 2))
        pad = 1e-3 * size  # the box is strict: keep the extreme points inside the edge blocks
        lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
        axes = []
        for a in range(2):
            span = float(hi[a] - lo[a])
            n = 1 if span <= size else int(np.ceil((span - size) / step - 1e-9)) + 1
            axes.append(
                np.array([(lo[a] + hi[a]) / 2]) if n == 1 else np.linspace(lo[a] + size / 2, hi[a] - size / 2, n)
            )
        gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
        return np.column_stack([gx.ravel(), gy.ravel()])
    raise ValueError(f"grid must be 'reference', 'centred' or 'fit', got {grid!r}")


def accumulate_block_scores(
    n_points: int, sample_idx: np.ndarray, logits: np.ndarray, mode: str = "logits"
) -> tuple[np.ndarray, np.ndarray]:
    """Per-point score sums (N, C) float64 and sample counts (N,) over every block sample.

    sample_idx (B, S) point indices (repeats allowed: each sample counts, which numpy's
    ``scores[idx] += logits`` in the reference does not do), logits (B, S, C). ``mode="softmax"``
    sums probabilities instead of the reference's raw logits.
    """
    idx = np.asarray(sample_idx, np.int64).reshape(-1)
    vals = np.asarray(logits, np.float64).reshape(len(idx), -1)
    if mode == "softmax":
        vals = np.exp(vals - vals.max(axis=1, keepdims=True))
        vals /= vals.sum(axis=1, keepdims=True)
    elif mode != "logits":
        raise ValueError(f"accumulate must be 'logits' or 'softmax', got {mode!r}")
    if len(idx) and (idx.min() < 0 or idx.max() >= n_points):
        raise ValueError("sample index outside the cloud")
    scores = np.stack([np.bincount(idx, weights=vals[:, c], minlength=n_points) for c in range(vals.shape[1])], axis=1)
    return scores, np.bincount(idx, minlength=n_points)


def fill_unsampled(xyz: np.ndarray, scores: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Scores with every never-sampled point given its nearest sampled point's scores (3-D 1-NN)."""
    sampled = counts > 0
    if sampled.all():
        return scores
    if not sampled.any():
        raise ValueError("no point was sampled")
    out = scores.copy()
    pts = np.asarray(xyz, np.float64)
    _, j = cKDTree(pts[sampled]).query(pts[~sampled], k=1, workers=-1)
    out[~sampled] = scores[sampled][j]
    return out


@register_method("convpoint")
class ConvPoint(Method):
    """ConvPoint SegBig on map crops: 16 m blocks, sliding-window inference (module docstring)."""

    input: ClassVar[str] = "map-crop"
    reference_params: ClassVar[int] = 2_328_754
    learned: ClassVar[bool] = True
    description: ClassVar[str] = (
        "ConvPoint SegBig (continuous point convolutions) on 16 m blocks of map "
        "crops, sliding-block inference with nearest-neighbour fill"
    )

    Options: ClassVar[type[MethodOptions]] = ConvPointOptions
    # `quick` quarters the width and uses batch 8 so training takes minutes on 2 CPU cores, and slides its
    # blocks by 16 m (tiling) rather than the LZ script's 8 m; `smoke` is for tests (a reduced point schedule,
    # so tiny blocks work). With a step as large as the block, the reference grid (truncation toward zero)
    # leaves the ring around 0 uncovered (a double-width cell there), so those scales use the cells' centres.
    SCALES: ClassVar[dict[str, dict[str, Any]]] = {
        # smoke: 80 steps of batch 4: both class IoUs above 0.2 on holyrood-paradise-sim (8 steps predicted
        # one class), ~30 CPU-seconds of fitting (docs/perf/convpoint.md)
        "smoke": {"width": 0.25, "npoints": 512, "batch_size": 4, "epochs": 8, "iters_per_epoch": 10}
        | {"schedule": (256, 128, 64, 32, 16, 8), "sampler": "random", "val_every": 2, "max_val_crops": 2}
        | {"val_step": 16.0, "test_step": 16.0, "grid": "centred"},
        # quick: the training budget of about 75 CPU-seconds per preset, as every learned method (docs/perf/
        # training-budget.md), validated after every epoch on 2 held-out crops; grid "fit": ~20 % fewer blocks
        "quick": {"width": 0.25, "npoints": 3000, "batch_size": 8, "epochs": 4, "iters_per_epoch": 8}
        | {"schedule": REFERENCE_SCHEDULE, "sampler": "least-used", "val_every": 1, "max_val_crops": 2}
        | {"val_step": 16.0, "test_step": 16.0, "grid": "fit", "max_samples": 256},
        "paper": {},  # the defaults
    }
    settings: ConvPointOptions

    def __init__(self, scale: str = "quick", seed: int = 0, device: str = "cpu", **config: Any):
        super().__init__(scale=scale, seed=seed, device=device, **config)
        # Checkpoints have always recorded every resolved option here (init.options), not only those given.
        self.options = self.settings.as_dict()
        o = self.settings
        torch.manual_seed(self.seed)  # deterministic kernel centres and weights
        impl = o.ptconv or "layer"
        self.model = SegBig(1, N_CLASSES, float(o.width), float(o.dropout), o.schedule, o.sampler, o.knn_backend, impl)
        self.model = self.model.to(device)
        self.model.eval()

    # ---- description -------------------------------------------------------------------------
    def network(self) -> None:
        """None: the reduction sampler cannot live in a fixed exported graph (module docstring)."""
        return None

    def num_params(self) -> int:
        return sum(p.numel() for p in self.model.parameters())

    # ---- blocks --------------------------------------------------------------------------------
    def _run_blocks(self, model: nn.Module, pts: np.ndarray, generator: torch.Generator) -> np.ndarray:
        """logits (B, S, 2) of blocks pts (B, S, 3), in batches of test_batch."""
        out = []
        tb = int(self.settings.test_batch)
        with torch.inference_mode():
            for s in range(0, len(pts), tb):
                p = torch.from_numpy(pts[s : s + tb]).to(self.device)
                ones = torch.ones((*p.shape[:2], 1), device=self.device)  # the constant feature
                out.append(model(ones, p, generator).float().cpu())
        return torch.cat(out).numpy() if out else np.zeros((0, pts.shape[1], N_CLASSES), np.float32)

    def _sliding_blocks(self, cloud: PointCloud, step: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """(sample indices (B, S), block-centred coordinates (B, S, 3) float32) of the sliding window."""
        xyz = np.asarray(cloud.xyz, np.float64)
        centres = block_centres(xyz[:, :2], step, self.settings.grid, float(self.settings.block_size))
        index = BlockIndex(xyz[:, :2])
        half = float(self.settings.block_size) / 2
        s = int(self.settings.npoints)
        rng = np.random.default_rng([self.seed, seed])
        samples, kept = [], []
        for cx, cy in centres:  # a loop over blocks; the points of each are handled as arrays
            members = index.box(cx, cy, half)
            if len(members) == 0:  # only possible with grid="centred" and step > block size
                continue
            samples.append(members[rng.integers(0, len(members), s)])
            kept.append((cx, cy))
        idx = np.stack(samples)
        pts = xyz[idx]
        pts[..., :2] -= np.asarray(kept)[:, None, :]  # translation-invariant net: centring is for float32
        return idx, pts.astype(np.float32)

    def _point_scores(self, cloud: PointCloud, idx: np.ndarray, logits: np.ndarray) -> np.ndarray:
        """(N, 2) per-point score sums over every block sample, divided by the point's sample count
        (the same argmax as the reference's sums), never-sampled points given their nearest sampled
        point's (`fill_unsampled`)."""
        scores, counts = accumulate_block_scores(len(cloud), idx, logits, self.settings.accumulate)
        mean = scores / np.maximum(counts, 1)[:, None]
        return fill_unsampled(cloud.xyz, mean, counts)

    def _labels_from_logits(self, cloud: PointCloud, idx: np.ndarray, logits: np.ndarray) -> np.ndarray:
        scores = self._point_scores(cloud, idx, logits)
        return np.where(scores[:, 0] >= scores[:, 1], LZ, NON_LZ).astype(np.uint8)

    # ---- prediction --------------------------------------------------------------------------
    def prepare(self, cloud: PointCloud) -> dict[str, Any]:
        idx, pts = self._sliding_blocks(cloud, float(self.settings.test_step), seed=1)
        return {"sample_idx": idx, "pts": pts}

    def forward(self, inputs: dict[str, Any]) -> np.ndarray:
        self.model.eval()
        gen = torch.Generator().manual_seed(self.seed)
        return self._run_blocks(self.model, inputs["pts"], gen)

    def finish(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        return self._labels_from_logits(cloud, inputs["sample_idx"], np.asarray(outputs))

    def scores(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        """P(LZ) per point: the softmax of its mean block logits (``accumulate="softmax"``: its mean
        probability), so a point's score does not depend on how many samples it got."""
        from lzbench.methods.lz_scores import agree

        mean = self._point_scores(cloud, inputs["sample_idx"], np.asarray(outputs))
        if self.settings.accumulate == "softmax":
            prob = mean[:, 0] / np.maximum(mean.sum(axis=1), 1e-12)
        else:
            prob = 1.0 / (1.0 + np.exp(np.clip(mean[:, 1] - mean[:, 0], -80.0, 80.0)))
        return agree(prob, np.where(mean[:, 0] >= mean[:, 1], LZ, NON_LZ))  # finish's labels

    # ---- training ----------------------------------------------------------------------------
    def _training_batch(
        self, clouds: Sequence[PointCloud], indexes: list[BlockIndex] | None, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """(pts (B, S, 3) float32, targets (B, S) int64 with -100 = ignore) of random rotated blocks.

        `indexes` None (streamed clouds): each block's box is one mask over its crop (`box_members`,
        the same members), so only the crop being drawn from is touched."""
        b, s = int(self.settings.batch_size), int(self.settings.npoints)
        half = float(self.settings.block_size) / 2
        pts = np.empty((b, s, 3), np.float32)
        tgt = np.empty((b, s), np.int64)
        for i in range(b):
            c = int(rng.integers(len(clouds)))
            cloud = clouds[c]
            centre = cloud.xyz[int(rng.integers(len(cloud))), :2].astype(np.float64)
            # never empty: holds the centre point
            if indexes is None:
                members = box_members(np.asarray(cloud.xyz)[:, :2], centre[0], centre[1], half)
            else:
                members = indexes[c].box(centre[0], centre[1], half)
            pick = members[rng.integers(0, len(members), s)]
            p = cloud.xyz[pick].astype(np.float64)
            p[:, :2] -= centre
            a = rng.uniform(0, 2 * np.pi)
            rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            p[:, :2] = p[:, :2] @ rot.T
            pts[i] = p
            lab = cloud.labels[pick].astype(np.int64)
            tgt[i] = np.where(lab == UNLABELED, -100, lab - 1)
        return pts, tgt

    def _validate(self, model: nn.Module, val: Sequence[PointCloud]) -> dict[str, float]:
        cm = ConfusionMatrix()
        gen = torch.Generator().manual_seed(self.seed)
        for i, cloud in enumerate(val):
            idx, pts = self._sliding_blocks(cloud, float(self.settings.val_step), seed=1000 + i)
            cm.update(self._labels_from_logits(cloud, idx, self._run_blocks(model, pts, gen)), cloud.labels)
        r = cm.compute()
        return {"miou": r["miou"], "accuracy": r["accuracy"]}

    def fit(
        self,
        train: Sequence[PointCloud],
        val: Sequence[PointCloud],
        *,
        progress: bool = True,
        workdir: Path | None = None,
    ) -> dict[str, Any]:
        """Adam + unweighted cross-entropy on random blocks; best state by point-level val mIoU.

        A list of clouds is checked and indexed up front (a block index per crop), as always. Any
        other sequence (a streamed split: `lzbench.pipeline.cropcache.LazyClouds` at ``--scale
        paper``, 480 crops of ~2.5 M points) is only indexed: each crop is checked when first drawn
        and its blocks are cut by a mask (`box_members`, the same points in the same order, so the
        same training), so one crop is resident at a time instead of every crop and its index
        (~18 GB + 24 B/point, docs/perf/paper-scale.md)."""
        start = time.perf_counter()
        indexes: list[BlockIndex] | None
        if isinstance(train, list):
            train = _labelled(train, "training")
            val = _limit(_labelled(val, "validation"), self.settings.max_val_crops)
            indexes = [BlockIndex(np.asarray(c.xyz)[:, :2]) for c in train]
        else:
            train = _Checked(train, "training crop")
            val = _Checked(val, "validation crop", self.settings.max_val_crops)
            indexes = None
        torch.manual_seed(self.seed)
        model = self.model
        opt = torch.optim.Adam(model.parameters(), lr=float(self.settings.lr))
        gen = torch.Generator().manual_seed(self.seed)
        from lzbench.nn.budget import LearningCurve, budget_epochs, fit_summary

        iters, max_samples = int(self.settings.iters_per_epoch), self.settings.max_samples
        batch = int(self.settings.batch_size)
        epochs, every = int(self.settings.epochs), max(1, int(self.settings.val_every))
        if max_samples is not None:  # the budget sets the epochs (lzbench.nn.budget), as the shared trainer
            epochs = budget_epochs(int(max_samples), iters, batch)
        curve, train_seconds, stopped_at_plateau = LearningCurve(), 0.0, False
        best, best_state, history = -1.0, None, []
        bar = _progress(epochs, progress)
        norms = [mod for mod in model.modules() if isinstance(mod, nn.modules.batchnorm._BatchNorm)]
        if self.settings.bn_warm_start:
            # The first training batch sets the BatchNorm running statistics (momentum 1 once). The pre-BN
            # activations of SegBig are tiny (variance ~1e-4 at cv0) while running_var starts at 1, so with
            # momentum 0.1 eval mode is wrong for the first ~90 iterations; the reference (5,000 iterations)
            # never notices, a minutes-long run does. Training itself is unchanged: train mode uses batch stats.
            for mod in norms:
                mod.momentum = 1.0
        from lzbench.nn.trainer import ESTIMATE_AFTER, estimate_line, log_line

        max_steps = self.settings.max_steps
        step, cut_short, step_seconds = 0, False, None
        step_times: list[float] = []
        for epoch in range(epochs):
            if max_steps is not None and step >= max_steps:
                cut_short = True
                break
            rng = np.random.default_rng([self.seed, epoch])
            model.train()
            losses = []
            for _ in range(iters):
                if max_steps is not None and step >= max_steps:
                    cut_short = True
                    break
                t_step = time.perf_counter()
                pts, tgt = self._training_batch(train, indexes, rng)
                p = torch.from_numpy(pts).to(self.device)
                logits = model(torch.ones((*p.shape[:2], 1), device=self.device), p, gen)
                loss = F.cross_entropy(
                    logits.reshape(-1, N_CLASSES), torch.from_numpy(tgt).reshape(-1).to(self.device), ignore_index=-100
                )
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                losses.append(float(loss.detach()))
                for mod in norms:
                    mod.momentum = 0.1  # PyTorch's default, as the reference
                step += 1
                step_times.append(time.perf_counter() - t_step)
                train_seconds += step_times[-1]
                if step_seconds is None and (len(step_times) >= ESTIMATE_AFTER or step == max_steps):
                    step_seconds = float(np.mean(step_times[1:] or step_times))  # the first one warms up
                    log_line(estimate_line(epochs * iters, step_seconds, torch.device(self.device), epochs))
            entry: dict[str, float] = {"epoch": epoch, "loss": float(np.mean(losses))}
            if cut_short:  # a partial epoch is not validated: the state is the last step's
                history.append(entry)
                break
            if (epoch + 1) % every == 0 or epoch == epochs - 1:
                model.eval()
                entry.update(self._validate(model, val))
                entry.update(steps=step, samples=step * batch, train_seconds=train_seconds)
                curve.add(step, step * batch, train_seconds, entry["miou"])
                if entry["miou"] > best:
                    best, best_state = entry["miou"], copy.deepcopy(model.state_dict())
            history.append(entry)
            if self.settings.stop_at_plateau and curve.may_stop_early(step * batch, max_samples):
                stopped_at_plateau = True  # past half the budget on a plateau (lzbench.nn.budget)
                break
            if bar is not None:
                bar.set_postfix(loss=f"{entry['loss']:.3f}", miou=f"{best:.3f}")
                bar.update(1)
        if bar is not None:
            bar.close()
        keep = self.settings.keep or "best"
        if best_state is not None and keep == "best":
            model.load_state_dict(best_state)
        model.eval()
        self.history = history
        if workdir is not None:
            with atomic_path(Path(workdir) / "convpoint.pt") as tmp:
                torch.save(self.state_dict(), tmp)
        return {
            **fit_summary(curve, step, batch, max_samples),
            "stopped_at_plateau": stopped_at_plateau,
            "epochs": epochs,
            "seconds": float(time.perf_counter() - start),
            "best_val_miou": float(best),
            "keep": keep,  # the weights kept: the best held-out epoch's, or the final ones ("last")
            "kept_val_miou": float(best) if keep == "best" else history[-1].get("miou"),
            "train_samples": len(train),
            "val_samples": len(val),
            "width": float(self.settings.width),
            "params": self.num_params(),
            "first_loss": history[0]["loss"],
            "last_loss": history[-1]["loss"],
            "iterations": epochs * iters,
            "npoints": int(self.settings.npoints),
            "batch_size": int(self.settings.batch_size),
            "steps": step,
            "cut_short": cut_short,
            "max_steps": max_steps,
            "step_seconds": step_seconds,
            "estimated_seconds": None if step_seconds is None else step_seconds * epochs * iters,
        }

    # ---- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {"config": self.config(), "model": self.model.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.model.eval()


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from lzbench.progress import progress_bar

    return progress_bar(total=total, enabled=enabled, desc="convpoint", unit="epoch", leave=False)


def _labelled(clouds: Sequence[PointCloud], what: str) -> list[PointCloud]:
    return check_training_clouds(clouds, f"{what} crop")


class _Checked(LazySequence[PointCloud]):
    """A streamed split's clouds (at most `limit`, evenly spaced), each checked as
    `check_training_clouds` does when first used, never copied into a list (`ConvPoint.fit`)."""

    def __init__(self, clouds: Sequence[PointCloud], what: str, limit: int | None = None):
        if not len(clouds):
            raise DataError(None, f"no {what}s")
        self.clouds, self.what = clouds, what
        self.picks: list[int] = _limit(list(range(len(clouds))), limit)
        self.checked: set[int] = set()

    def __len__(self) -> int:
        return len(self.picks)

    def item(self, i: int) -> PointCloud:
        j = self.picks[i]
        cloud = self.clouds[j]
        if j not in self.checked:
            name = f"{self.what} {j}"
            if cloud.labels is None:
                raise DataError(None, f"{name} has no labels")
            if len(cloud) == 0:
                raise DataError(None, f"{name} is empty")
            cloud.validate(name)
            if cloud.labels.max(initial=0) > NON_LZ:
                raise DataError(None, f"{name} has labels outside 0/1/2")
            self.checked.add(j)
        return cloud


_limit = evenly_spaced
