"""Losses of the projection networks (docs/reference.md §1.5, §3a), device-agnostic, our own code.

CENet's training loss per head o (main and the three auxiliary heads) is

    NLL(log softmax o; class weights) + lovasz_weight * Lovasz-softmax(softmax o)

summed with weight 1 for the main head and aux_weights[i] for auxiliary head i, plus
boundary_weight * (BD(main) + sum_i aux_weights[i] * BD(aux_i)). The reference uses
lovasz_weight = 1.5 with auxiliary heads (1.0 without) and lambda = 1 for every auxiliary head.

The networks in lzbench return logits; the reference networks end in a softmax and the loss takes
log(p.clamp(min=1e-8)). `prob_clamp=1e-8` reproduces that; the default uses log_softmax, which is the
same function without the clamp's flat spot and is stable in half precision.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn


# ---- class weights ---------------------------------------------------------------------------------
def class_frequencies(labels: Iterable[np.ndarray], num_classes: int = 3) -> np.ndarray:
    """Fraction of points per class over all arrays (the label YAML's `content`), class 0 included."""
    counts = np.zeros(num_classes, dtype=np.int64)
    for lab in labels:
        lab = np.asarray(lab).ravel().astype(np.int64)
        if lab.size and (lab.min() < 0 or lab.max() >= num_classes):
            raise ValueError(f"labels outside 0..{num_classes - 1}")
        counts += np.bincount(lab, minlength=num_classes)[:num_classes]
    total = counts.sum()
    return counts / total if total else np.zeros(num_classes)


def class_weights(frequencies, eps: float = 0.001, ignore: Sequence[int] = (0,)) -> Tensor:
    """The reference's weights 1 / (frequency + eps); ignored classes get weight 0 (docs/reference.md §1.5)."""
    freq = torch.as_tensor(np.asarray(frequencies, dtype=np.float64))
    if freq.ndim != 1 or (freq < 0).any():
        raise ValueError(f"frequencies must be a 1-D array of non-negative values, got {frequencies!r}")
    w = 1.0 / (freq + eps)
    for c in ignore:
        w[c] = 0.0
    return w.float()


# ---- cross-entropy ---------------------------------------------------------------------------------
def log_probabilities(logits: Tensor, prob_clamp: float | None = None) -> Tensor:
    """log softmax over dim 1; with `prob_clamp` the reference's log(softmax.clamp(min=prob_clamp))."""
    logits = logits.float()
    if prob_clamp is None:
        return F.log_softmax(logits, dim=1)
    return torch.log(F.softmax(logits, dim=1).clamp(min=prob_clamp))


def weighted_nll(log_probs: Tensor, labels: Tensor, weights: Tensor) -> Tensor:
    """nn.NLLLoss(weight=w) with mean reduction: sum_i w[y_i] * -log p_i[y_i] / sum_i w[y_i].

    Unlike nn.NLLLoss it returns 0 (not NaN) for a batch in which every label has weight 0.
    """
    labels = labels.long()
    w = weights.to(log_probs.device, log_probs.dtype)[labels]
    picked = log_probs.gather(1, labels.unsqueeze(1)).squeeze(1)
    return -(w * picked).sum() / w.sum().clamp_min(1e-12)


def topk_weighted_cross_entropy(
    logits: Tensor, labels: Tensor, weights: Tensor, pixel_weights: Tensor | None = None, top_fraction: float = 0.15
) -> Tensor:
    """FiDNet's loss term (docs/reference.md §3a): per-pixel weighted CE times `pixel_weights`
    (FiD: proj_mask * range / 100), then the mean of the largest `top_fraction` of all pixel losses
    (zeros included, as in the reference)."""
    labels = labels.long()
    per_pixel = -log_probabilities(logits).gather(1, labels.unsqueeze(1)).squeeze(1)
    per_pixel = per_pixel * weights.to(per_pixel.device)[labels]
    if pixel_weights is not None:
        per_pixel = per_pixel * pixel_weights.to(per_pixel.device, per_pixel.dtype)
    flat = per_pixel.reshape(-1)
    k = max(1, int(flat.numel() * top_fraction))
    return flat.topk(k).values.mean()


# ---- Lovasz-softmax ----------------------------------------------------------------------------------
def lovasz_grad(gt_sorted: Tensor) -> Tensor:
    """Gradient of the Lovasz extension of the Jaccard loss w.r.t. errors sorted in decreasing order."""
    gts = gt_sorted.sum()
    intersection = gts - gt_sorted.cumsum(0)
    union = gts + (1.0 - gt_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    if len(gt_sorted) > 1:
        jaccard = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]])
    return jaccard


def _flatten(probs: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
    """(B, C, *S) probabilities and (B, *S) labels -> (P, C) and (P,)."""
    c = probs.shape[1]
    return probs.movedim(1, -1).reshape(-1, c), labels.reshape(-1)


def lovasz_softmax(
    probs: Tensor, labels: Tensor, ignore: int | None = 0, classes: str = "present", per_image: bool = False
) -> Tensor:
    """Berman et al.'s Lovasz-softmax loss on probabilities (B, C, *S) and labels (B, *S).

    classes="present" averages over the classes present in the (non-ignored) labels, "all" over
    every class; per_image averages the loss of each image. The reference uses the defaults.
    """
    if per_image:
        return torch.stack(
            [lovasz_softmax(p[None], lab[None], ignore, classes) for p, lab in zip(probs, labels)]
        ).mean()
    p, lab = _flatten(probs.float(), labels)
    if ignore is not None:
        keep = lab != ignore
        p, lab = p[keep], lab[keep]
    if lab.numel() == 0:
        return probs.sum() * 0.0
    losses = []
    for c in range(p.shape[1]):
        fg = (lab == c).float()
        if classes == "present" and fg.sum() == 0:
            continue
        errors = (fg - p[:, c]).abs()
        errors_sorted, perm = torch.sort(errors, descending=True)
        losses.append(torch.dot(errors_sorted, lovasz_grad(fg[perm])))
    if not losses:
        return probs.sum() * 0.0
    return torch.stack(losses).mean()


# ---- boundary loss ----------------------------------------------------------------------------------
class BoundaryLoss(nn.Module):
    """CENet's boundary loss (docs/reference.md §1.5) on probabilities (B, C, H, W) and labels (B, H, W).

    Boundaries of the one-hot labels and of the probabilities: b(m) = maxpool_theta0(1 - m) - (1 - m)
    (stride 1, same padding). Per image and class, precision P = sum(b_pred b_gt) / sum(b_pred),
    recall R = sum(b_pred b_gt) / sum(b_gt), BF1 = 2PR / (P + R); the loss is the mean of 1 - BF1
    over images and classes, every class included (class 0 too: in image space it is the empty-pixel
    class, and this is the only term that trains its output). `theta` is kept for the reference's
    signature; CENet's version does not use it. The one-hot lives on the labels' device (the
    reference hard-codes CUDA).
    """

    def __init__(self, theta0: int = 3, theta: int = 5, eps: float = 1e-7):
        super().__init__()
        self.theta0, self.theta, self.eps = theta0, theta, eps

    def _boundary(self, m: Tensor) -> Tensor:
        inv = 1.0 - m
        return F.max_pool2d(inv, self.theta0, stride=1, padding=(self.theta0 - 1) // 2) - inv

    def forward(self, probs: Tensor, labels: Tensor) -> Tensor:
        probs = probs.float()
        n, c = probs.shape[:2]
        one_hot = F.one_hot(labels.long(), c).permute(0, 3, 1, 2).to(probs.dtype)
        gt_b = self._boundary(one_hot).reshape(n, c, -1)
        pred_b = self._boundary(probs).reshape(n, c, -1)
        overlap = (pred_b * gt_b).sum(dim=2)
        precision = overlap / (pred_b.sum(dim=2) + self.eps)
        recall = overlap / (gt_b.sum(dim=2) + self.eps)
        bf1 = 2 * precision * recall / (precision + recall + self.eps)
        return (1.0 - bf1).mean()


# ---- the full training loss -------------------------------------------------------------------------
class SegmentationLoss(nn.Module):
    """Weighted NLL + Lovasz on every head, plus the boundary loss (CENet's recipe, docs/reference.md §1.5).

    forward(outputs, labels) takes logits (B, C, H, W) or a tuple (main, aux1, aux2, aux3) of logits
    at full resolution and returns (total loss, {"nll", "lovasz", "boundary"} as floats).
    boundary_weight = 0 turns the boundary term off (FiDNet's recipe has none).
    """

    class_weights: Tensor  # a registered buffer; declared so the checker does not see Tensor | Module

    def __init__(
        self,
        class_weights: Tensor,
        ignore_index: int = 0,
        lovasz_weight: float = 1.0,
        boundary_weight: float = 1.0,
        aux_weights: Sequence[float] = (1.0, 1.0, 1.0),
        prob_clamp: float | None = None,
    ):
        super().__init__()
        self.register_buffer("class_weights", torch.as_tensor(class_weights, dtype=torch.float32))
        self.ignore_index = ignore_index
        self.lovasz_weight = float(lovasz_weight)
        self.boundary_weight = float(boundary_weight)
        self.aux_weights = tuple(float(a) for a in aux_weights)
        self.prob_clamp = prob_clamp
        self.boundary = BoundaryLoss()

    def forward(self, outputs: Tensor | Sequence[Tensor], labels: Tensor) -> tuple[Tensor, dict[str, float]]:
        heads = [outputs] if isinstance(outputs, Tensor) else list(outputs)
        if len(heads) - 1 > len(self.aux_weights):
            raise ValueError(f"{len(heads) - 1} auxiliary heads but {len(self.aux_weights)} aux_weights")
        head_weights = (1.0, *self.aux_weights[: len(heads) - 1])
        labels = labels.long()
        total = heads[0].new_zeros((), dtype=torch.float32)
        parts = {"nll": 0.0, "lovasz": 0.0, "boundary": 0.0}
        for logits, w in zip(heads, head_weights):
            if w == 0.0:
                continue
            logp = log_probabilities(logits, self.prob_clamp)
            probs = F.softmax(logits.float(), dim=1)
            nll = weighted_nll(logp, labels, self.class_weights)
            lov = lovasz_softmax(probs, labels, ignore=self.ignore_index) if self.lovasz_weight else nll * 0
            bd = self.boundary(probs, labels) if self.boundary_weight and probs.ndim == 4 else nll * 0
            total = total + w * (nll + self.lovasz_weight * lov + self.boundary_weight * bd)
            parts["nll"] += w * float(nll.detach())
            parts["lovasz"] += w * float(lov.detach())
            parts["boundary"] += w * float(bd.detach())
        return total, parts
