"""The safety operating point: how much landable ground a method keeps at a bounded unsafe-LZ rate.

A method's per-point LZ score (lzbench.method.Method.predict_scores: a probability-like value in
[0, 1], LZ where it is above 0.5) becomes a label by a threshold: LZ where score >= threshold.
Raising the threshold trades LZ recall for fewer unsafe calls. The unsafe-LZ rate is
lzbench.metrics' unsafe_lz_rate (non-LZ points predicted LZ / points predicted LZ) = 1 - precision
of the LZ class; LZ recall = 1 - missed_lz_rate. Points whose ground truth is 0 (unlabeled) never
count; gt uses the internal classes {0 unlabeled, 1 LZ, 2 non-LZ}.

The curves come from scikit-learn's precision_recall_curve (LZ = the positive class), imported
only when called.

The threshold is chosen on the held-out part of the training split, never on the evaluation split,
and then applied unchanged to the evaluation split: the question a flight-safety engineer asks is
"if I may land on an unsafe point at most once in a hundred, how much landable ground do I keep?".
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lzbench.types import LZ, NON_LZ

DEFAULT_TARGET = 0.01
MAX_CURVE_POINTS = 200
# 1 - precision is rounded: 1 fp in 100 predicted LZ gives 1 - 0.99 = 0.010000000000000009
TARGET_SLACK = 1e-12


def _labelled(scores: Any, gt: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(scores, is_lz) of the labelled points; ValueError naming `what` on bad input."""
    s = np.asarray(scores, dtype=np.float64).ravel()
    g = np.asarray(gt).ravel()
    if s.shape != g.shape:
        raise ValueError(f"{what}: {len(s)} scores for {len(g)} ground-truth labels")
    if not np.isfinite(s).all():
        raise ValueError(f"{what}: {int((~np.isfinite(s)).sum())} scores are NaN or infinite")
    if not np.isin(g, (0, LZ, NON_LZ)).all():
        raise ValueError(f"{what}: ground truth holds labels other than 0, {LZ} (LZ), {NON_LZ} (non-LZ)")
    keep = g != 0
    return s[keep], g[keep] == LZ


def _curve(scores: np.ndarray, is_lz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unsafe, recall, threshold), one entry per distinct score, by increasing threshold.

    Empty when there is no labelled point or no LZ point (recall is then undefined)."""
    if not len(scores) or not is_lz.any():
        empty = np.zeros(0, dtype=np.float64)
        return empty, empty, empty
    from sklearn.metrics import precision_recall_curve

    precision, recall, thresholds = precision_recall_curve(is_lz, scores)
    # the last entry (precision 1, recall 0) has no threshold: nothing is predicted LZ there
    return 1.0 - precision[:-1], recall[:-1], np.asarray(thresholds, dtype=np.float64)


def _at_threshold(scores: np.ndarray, is_lz: np.ndarray, threshold: float) -> tuple[float | None, float | None]:
    """(unsafe_lz_rate, lz_recall) of labelling LZ where score >= threshold; None where undefined."""
    pred = scores >= threshold
    n_pred, n_lz = int(pred.sum()), int(is_lz.sum())
    unsafe = int((pred & ~is_lz).sum()) / n_pred if n_pred else None
    recall = int((pred & is_lz).sum()) / n_lz if n_lz else None
    return unsafe, recall


def operating_point(
    holdout_scores: Any,
    holdout_gt: Any,
    eval_scores: Any,
    eval_gt: Any,
    target: float = DEFAULT_TARGET,
) -> dict[str, Any]:
    """The threshold chosen on the held-out part that reaches `target` unsafe-LZ rate, and what it
    gives on the evaluation split.

    Rule: among the held-out curve's thresholds (every distinct held-out score; LZ where
    score >= threshold), take the smallest whose held-out unsafe-LZ rate is <= target (up to
    1e-12 of rounding): the one that keeps the most LZ recall within the target. The unsafe rate
    is not monotone in the threshold, so this is the lowest qualifying threshold, not the first
    crossing from below. When no threshold reaches the target, "reached" is False and the
    threshold is the one with the lowest held-out unsafe-LZ rate (the smallest of those, on a
    tie). When the held-out part has no labelled LZ point there is no curve to choose on:
    threshold and every rate are None, reached False.

    Returns results.json's "operating_point": {"target_unsafe_lz", "threshold",
    "holdout_unsafe_lz", "holdout_lz_recall", "unsafe_lz_rate", "lz_recall", "reached"}, where
    unsafe_lz_rate / lz_recall are measured on the evaluation split at that threshold (None where
    undefined there: no point predicted LZ, or no LZ point).
    """
    if not 0.0 <= target <= 1.0:
        raise ValueError(f"target unsafe-LZ rate must lie in [0, 1], got {target!r}")
    h_scores, h_lz = _labelled(holdout_scores, holdout_gt, "held-out part")
    e_scores, e_lz = _labelled(eval_scores, eval_gt, "evaluation split")
    out: dict[str, Any] = {
        "target_unsafe_lz": float(target),
        "threshold": None,
        "holdout_unsafe_lz": None,
        "holdout_lz_recall": None,
        "unsafe_lz_rate": None,
        "lz_recall": None,
        "reached": False,
    }
    unsafe, recall, thresholds = _curve(h_scores, h_lz)
    if not len(thresholds):
        return out
    ok = np.flatnonzero(unsafe <= target + TARGET_SLACK)
    reached = len(ok) > 0
    i = int(ok[0]) if reached else int(np.argmin(unsafe))  # argmin: the first (smallest threshold) on a tie
    threshold = float(thresholds[i])
    out.update(
        threshold=threshold,
        holdout_unsafe_lz=float(unsafe[i]),
        holdout_lz_recall=float(recall[i]),
        reached=bool(reached),
    )
    out["unsafe_lz_rate"], out["lz_recall"] = _at_threshold(e_scores, e_lz, threshold)
    return out


def pr_curve(scores: Any, gt: Any, max_points: int = MAX_CURVE_POINTS) -> dict[str, list[float]]:
    """Unsafe-LZ rate against LZ recall over thresholds, as results.json's "pr_curve":
    {"lz_recall": [..], "unsafe_lz_rate": [..], "threshold": [..]}, by increasing threshold.

    At most `max_points` points, spread evenly in recall (the plot's axis): for each of
    `max_points` recalls evenly spaced between the curve's lowest and highest the nearest point
    of the full curve, each taken once; the highest- and lowest-threshold points are always kept.
    Empty lists when there is no labelled LZ point.
    """
    if max_points < 2:
        raise ValueError(f"max_points must be >= 2, got {max_points!r}")
    s, is_lz = _labelled(scores, gt, "pr_curve")
    unsafe, recall, thresholds = _curve(s, is_lz)
    if len(thresholds) > max_points:
        # recall falls (weakly) as the index rises; search on its negation, which rises
        neg = -recall
        grid = np.linspace(neg[0], neg[-1], max_points)
        right = np.clip(np.searchsorted(neg, grid), 1, len(neg) - 1)
        left = right - 1
        nearest = np.where(grid - neg[left] <= neg[right] - grid, left, right)
        nearest[0], nearest[-1] = 0, len(neg) - 1  # the ends, even where recall ties near them
        keep = np.unique(nearest)
        unsafe, recall, thresholds = unsafe[keep], recall[keep], thresholds[keep]
    return {
        "lz_recall": recall.tolist(),
        "unsafe_lz_rate": unsafe.tolist(),
        "threshold": thresholds.tolist(),
    }
