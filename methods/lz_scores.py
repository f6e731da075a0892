"""Per-point LZ scores of the image networks (cenet-ortho, cenet-spherical, fidnet): `Method.scores`.

A pixel's score is the softmax over the two point classes, P(LZ) / (P(LZ) + P(non-LZ)) =
sigmoid(logit_LZ - logit_nonLZ): the networks' class 0 is "empty pixel", never a point's class, and
the labels take the argmax over LZ / non-LZ, so the pixel's score is above 0.5 where its label is LZ.

Points get scores by the back-projection their labels use (docs/predict.md):

- pixel (ortho, spherical "pixel"): the point's own pixel, through the same `backproject_ortho` /
  (py, px) look-up as its label;
- nla (fidnet): the pixel that FiDNet's nearest label assignment picked for the label, found by
  running `nla_backproject` itself on images of the pixel index (its choice depends on the ranges
  only, so it picks the same pixel for any image);
- knn: the vote depends on many pixels. The vote is repeated on the score image thresholded at
  0.1, 0.2, ..., 0.9 (0.5 is the label itself); LZ wins up to some level t_c and loses above, so the
  voters' median score lies in [t_c, t_c+1). The point's own pixel score, clipped into that band, is
  its score: the pixel's own score wherever the vote agrees with it, near the vote where not.

Finally `agree` nudges exact ties so that score > 0.5 exactly where the label is LZ.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lzbench.types import LZ, NON_LZ

KNN_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)  # 0.5 must be one: it is the label itself
_HALF = np.float32(0.5)
_ABOVE_HALF = np.nextafter(_HALF, np.float32(1))


def lz_probability(logits: np.ndarray) -> np.ndarray:
    """(H, W) float32 P(LZ | LZ or non-LZ) from (C, H, W) logits (C >= 3: 0 empty, 1 LZ, 2 non-LZ)."""
    diff = np.asarray(logits[2], np.float64) - np.asarray(logits[1], np.float64)
    return (1.0 / (1.0 + np.exp(np.clip(diff, -80.0, 80.0)))).astype(np.float32)


def own_pixel(prob: np.ndarray, proj) -> np.ndarray:
    """(N,) float32: each point's own pixel's score; 0 for points outside the image (px < 0)."""
    px, py = np.asarray(proj.px), np.asarray(proj.py)
    inside = px >= 0
    out = np.zeros(len(px), np.float32)
    out[inside] = prob[py[inside], px[inside]]
    return out


def nla_scores(prob: np.ndarray, proj, size: int = 5) -> np.ndarray:
    """(N,) float32: the score of the pixel `nla_backproject` takes each point's label from (0: padding)."""
    from lzbench.pipeline.spherical import nla_backproject

    h, w = prob.shape
    code = np.arange(1, h * w + 1, dtype=np.int64).reshape(h, w)  # 0 stays the padding's value
    source = np.zeros(len(np.asarray(proj.px)), np.int64)
    shift = 0
    while (h * w) >> shift:  # one uint8 digit of the index per pass: nla_backproject returns uint8
        digit = ((code >> shift) & 255).astype(np.uint8)
        source |= nla_backproject(digit, proj, size=size).astype(np.int64) << shift
        shift += 8
    flat = np.append(np.zeros(1, np.float32), prob.reshape(-1))
    return flat[source]


def knn_scores(
    prob: np.ndarray,
    pixel_labels: np.ndarray,
    labels: np.ndarray,
    proj,
    vote: Callable[[np.ndarray], np.ndarray],
) -> np.ndarray:
    """(N,) float32 scores of KNN-voted `labels` (module docstring); `vote` is the labels' back-projection.

    `pixel_labels` are the pixel labels the vote ran on (0 pixels keep 0: they never vote).
    """
    count = np.zeros(len(labels), np.int64)
    for t in KNN_LEVELS:
        if t == 0.5:
            count += labels == LZ
            continue
        image = np.where(pixel_labels == 0, 0, np.where(prob >= t, LZ, NON_LZ)).astype(np.uint8)
        count += vote(image) == LZ
    edges = np.array((0.0, *KNN_LEVELS, 1.0), np.float32)
    lo, hi = edges[count], edges[count + 1]
    return np.clip(own_pixel(prob, proj), lo, hi)


def agree(scores: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """`scores` as float32 in [0, 1], with exact ties moved so that score > 0.5 exactly where label is LZ."""
    out = np.clip(np.asarray(scores, np.float32), 0, 1)
    lz = labels == LZ
    out[lz & (out <= _HALF)] = _ABOVE_HALF
    out[~lz & (out > _HALF)] = _HALF
    return out


__all__ = ["KNN_LEVELS", "agree", "knn_scores", "lz_probability", "nla_scores", "own_pixel"]
