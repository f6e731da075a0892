"""Uncertainty of the benchmark's figures: bootstrap intervals over evaluation crops, paired
bootstrap tests between two methods, and the spread over seeds.

The unit of resampling is the evaluation crop (or raw scan): its points are strongly correlated,
so resampling points would give intervals far too narrow. Each crop is summarised by its 3x3
confusion matrix (conf[gt, pred] over {0 unlabeled, 1 LZ, 2 non-LZ}, lzbench.metrics); a
bootstrap replicate draws n crop indices with replacement, sums their confusions and computes the
metrics of the sum, exactly as lzbench.metrics.ConfusionMatrix would for those crops. All
replicates at once: a (replicates x crops) count matrix times the (crops x 9) confusions.

Undefined figures follow lzbench.metrics (None there, NaN in the arrays here). An interval is
None when the point estimate is undefined, when fewer than MIN_CROPS (8) crops were evaluated, or
when no replicate defines the metric; replicates in
which a metric is undefined (e.g. no point predicted LZ in the drawn crops, so no unsafe-LZ rate)
are left out of that metric's percentiles.

Why 8 crops: a percentile bootstrap over a handful of crops has only a few distinct resamples
(10 for 3 crops) and is both coarse and unreliable. On the smoke benchmark (3 map crops, 6 raw
scans) it gave mIoU "intervals" 0.12-0.28 wide, with the point estimate at their edge, which
`lzbench compare` would have turned into tolerances far wider than its fixed 0.01. The quick
scale evaluates 12 map crops and 24 raw scans per dataset, so every quick cell has its interval.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.metrics import MODES, N_CLASSES
from lzbench.types import LZ, NON_LZ

# The metrics that carry an interval (results.json's "ci95"), in the schema's order.
CI_METRICS = (
    "miou",
    "accuracy",
    "iou_lz",
    "iou_non_lz",
    "precision",
    "recall",
    "f1",
    "unsafe_lz_rate",
    "missed_lz_rate",
)
DEFAULT_BOOT = 1000
MIN_CROPS = 8  # fewer crops: no interval (module docstring)


def crop_confusions(confs: Sequence[Any] | np.ndarray, where: str | Path | None = None) -> np.ndarray:
    """Per-crop confusion matrices as one (n, 3, 3) int64 array.

    Accepts 3x3 matrices or their row-major flattening (9 numbers, results.json's
    "crop_confusion"), as a list or an array. `where` (a file, or a description of the source)
    names the source in the error raised on a malformed entry: not 3x3 / 9 values, not integral,
    negative, or not finite.
    """
    try:
        arr = np.asarray(confs, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(where, f"crop confusions are not numeric 3x3 matrices: {e}") from None
    if arr.size == 0:
        return np.zeros((0, N_CLASSES, N_CLASSES), dtype=np.int64)
    if arr.ndim == 2 and arr.shape[1] == N_CLASSES**2:
        arr = arr.reshape(-1, N_CLASSES, N_CLASSES)
    if arr.ndim != 3 or arr.shape[1:] != (N_CLASSES, N_CLASSES):
        raise DataError(where, f"crop confusions have shape {arr.shape}; expected (crops, 3, 3) or (crops, 9)")
    bad = ~np.isfinite(arr) | (arr < 0) | (arr != np.round(arr))
    if bad.any():
        i = int(np.flatnonzero(bad.reshape(len(arr), -1).any(axis=1))[0])
        raise DataError(
            where, f"crop confusion {i} holds {arr[i].ravel().tolist()}: counts must be non-negative integers"
        )
    return arr.astype(np.int64)


def metrics_from_confusion(conf: np.ndarray, mode: str = "strict") -> dict[str, np.ndarray]:
    """The metrics of lzbench.metrics.ConfusionMatrix.compute for each of B confusions at once.

    conf: (B, 3, 3) (or one (3, 3), read as B = 1). Returns {metric: float64 array of B} for
    CI_METRICS plus "correct" and "points"; NaN where ConfusionMatrix gives None. The same
    floating-point operations as ConfusionMatrix, so the numbers are identical, not just close.
    """
    if mode not in MODES:
        raise ValueError(f"unknown metric mode {mode!r}; known: {', '.join(MODES)}")
    c = np.array(conf, dtype=np.int64)
    if c.ndim == 2:
        c = c[None]
    if c.ndim != 3 or c.shape[1:] != (N_CLASSES, N_CLASSES):
        raise ValueError(f"confusions have shape {c.shape}; expected (B, 3, 3)")
    c = c.copy()
    c[:, 0, :] = 0  # gt unlabeled never counts
    if mode == "reference":
        c[:, :, 0] = 0  # ioueval also drops predictions of class 0
    diag = np.diagonal(c, axis1=1, axis2=2)
    tp_all = diag.astype(np.float64)
    fn_all = c.sum(axis=2) - tp_all
    fp_all = c.sum(axis=1) - tp_all
    cls = list((LZ, NON_LZ))
    tp, fp, fn = tp_all[:, cls], fp_all[:, cls], fn_all[:, cls]
    iou = tp / np.maximum(tp + fp + fn, 1e-15)
    precision = tp / np.maximum(tp + fp, 1e-15)
    recall = tp / np.maximum(tp + fn, 1e-15)
    f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-15)
    present = tp + fp + fn > 0  # (B, 2)
    total = c[:, 1:, :].sum(axis=(1, 2))
    correct = diag[:, cls].sum(axis=1)
    predicted_lz = c[:, :, LZ].sum(axis=1)
    gt_lz = c[:, LZ, :].sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = {
            "miou": _mean_present(iou, present),
            "accuracy": np.where(total > 0, correct / np.maximum(total, 1), np.nan),
            "iou_lz": np.where(present[:, 0], iou[:, 0], np.nan),
            "iou_non_lz": np.where(present[:, 1], iou[:, 1], np.nan),
            "precision": _mean_present(precision, present),
            "recall": _mean_present(recall, present),
            "f1": _mean_present(f1, present),
            "unsafe_lz_rate": np.where(predicted_lz > 0, c[:, NON_LZ, LZ] / np.maximum(predicted_lz, 1), np.nan),
            "missed_lz_rate": np.where(gt_lz > 0, (gt_lz - c[:, LZ, LZ]) / np.maximum(gt_lz, 1), np.nan),
            "correct": correct.astype(np.float64),
            "points": total.astype(np.float64),
        }
    return out


def _mean_present(values: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Mean over the present classes per row (ConfusionMatrix's _mean); NaN where none is."""
    both = (values[:, 0] + values[:, 1]) / 2  # what ndarray.mean of two values computes
    return np.where(
        present[:, 0] & present[:, 1],
        both,
        np.where(present[:, 0], values[:, 0], np.where(present[:, 1], values[:, 1], np.nan)),
    )


def as_optional(x: float) -> float | None:
    """A metric value as results.json holds it: NaN (undefined) -> None."""
    return None if math.isnan(x) else float(x)


def _resample_sums(conf: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    """(n_boot, *conf.shape[1:]) sums of n crops (conf's first axis) drawn with replacement.

    The draws depend only on (n, n_boot, seed), so two methods' crops resample alike."""
    n = len(conf)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_boot, n))
    counts = np.bincount((idx + n * np.arange(n_boot)[:, None]).ravel(), minlength=n_boot * n).reshape(n_boot, n)
    return (counts @ conf.reshape(n, -1)).reshape(n_boot, *conf.shape[1:])


def _check_args(n_boot: int, level: float) -> None:
    if int(n_boot) != n_boot or n_boot < 1:
        raise ValueError(f"n_boot must be a positive integer, got {n_boot!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")


def _interval(values: np.ndarray, level: float) -> list[float] | None:
    v = values[~np.isnan(values)]
    if not len(v):
        return None
    lo, hi = np.quantile(v, [(1 - level) / 2, (1 + level) / 2])
    return [float(lo), float(hi)]


def bootstrap_ci(
    crop_conf: Sequence[Any] | np.ndarray,
    mode: str = "strict",
    n_boot: int = DEFAULT_BOOT,
    seed: int = 0,
    level: float = 0.95,
    min_crops: int = MIN_CROPS,
) -> dict[str, list[float] | None]:
    """Percentile bootstrap interval over crops for each metric of CI_METRICS: {metric: [lo, hi] | None}.

    crop_conf: per-crop confusions (see crop_confusions). The same (crops, n_boot, seed) draw the
    same replicates, so the intervals are reproducible. None: see the module docstring; with
    fewer than `min_crops` crops (at least 2) every interval is None.
    """
    _check_args(n_boot, level)
    conf = crop_confusions(crop_conf)
    if len(conf) < max(min_crops, 2):
        return dict.fromkeys(CI_METRICS)
    point = metrics_from_confusion(conf.sum(axis=0), mode)
    boot = metrics_from_confusion(_resample_sums(conf, n_boot, seed), mode)
    return {k: None if np.isnan(point[k][0]) else _interval(boot[k], level) for k in CI_METRICS}


def paired_bootstrap(
    crop_conf_a: Sequence[Any] | np.ndarray,
    crop_conf_b: Sequence[Any] | np.ndarray,
    metric: str = "miou",
    mode: str = "strict",
    n_boot: int = DEFAULT_BOOT,
    seed: int = 0,
    level: float = 0.95,
    min_crops: int = MIN_CROPS,
) -> dict[str, Any]:
    """Paired bootstrap of metric(a) - metric(b) over the same crops, resampled together.

    Both lists must hold the same crops in the same order (results.json's "crop_confusion" of two
    methods with the same input kind, dataset and seed); each replicate draws one set of crop
    indices and sums both methods' confusions over it, so what the crops share cancels out.

    Returns {"delta": a - b on all crops, "ci95": [lo, hi] of the replicates' deltas (at `level`),
    "p_value": two-sided, min(1, 2 min(#(d <= 0) + 1, #(d >= 0) + 1) / (n_boot + 1)) over the
    replicates' deltas d, "significant": p_value < 1 - level, "n_crops": n}. Identical inputs give
    delta 0, p_value 1. delta, ci95 and p_value are None (and significant False) where the metric
    is undefined for either method, or with fewer than `min_crops` crops.
    """
    _check_args(n_boot, level)
    if metric not in CI_METRICS:
        raise ValueError(f"unknown metric {metric!r}; known: {', '.join(CI_METRICS)}")
    a, b = crop_confusions(crop_conf_a), crop_confusions(crop_conf_b)
    if len(a) != len(b):
        raise ValueError(f"a paired bootstrap needs the same crops for both methods: {len(a)} vs {len(b)}")
    differ = (a.sum(axis=2) != b.sum(axis=2)).any(axis=1)  # per crop, the points of each gt class
    if differ.any():
        i = int(np.flatnonzero(differ)[0])
        raise ValueError(
            f"crop {i} holds different ground truth for the two methods ({a[i].sum(axis=1).tolist()} vs "
            f"{b[i].sum(axis=1).tolist()} points per class): not the same crops"
        )
    none: dict[str, Any] = {"delta": None, "ci95": None, "p_value": None, "significant": False, "n_crops": len(a)}
    if len(a) < max(min_crops, 2):
        return none
    delta = (
        metrics_from_confusion(a.sum(axis=0), mode)[metric][0] - metrics_from_confusion(b.sum(axis=0), mode)[metric][0]
    )
    if np.isnan(delta):
        return none
    # one draw of indices for both: stack the two methods' confusions per crop and resample together
    both = _resample_sums(np.stack([a, b], axis=1), n_boot, seed)  # (n_boot, 2, 3, 3)
    d = metrics_from_confusion(both[:, 0], mode)[metric] - metrics_from_confusion(both[:, 1], mode)[metric]
    d = d[~np.isnan(d)]
    if not len(d):
        return none
    k = len(d)
    p = min(1.0, 2 * min(int((d <= 0).sum()) + 1, int((d >= 0).sum()) + 1) / (k + 1))
    return {
        "delta": float(delta),
        "ci95": _interval(d, level),
        "p_value": p,
        "significant": p < 1 - level,
        "n_crops": len(a),
    }


def seed_summary(values: Iterable[float | None]) -> dict[str, Any]:
    """Mean and sample standard deviation (ddof=1) over seeds: {"mean", "std", "n"}.

    None values (a metric undefined for that seed) are left out, and n counts the rest; std is
    None for fewer than 2 values, mean None for none. A NaN or infinite value is an error.
    """
    v = np.array([float(x) for x in values if x is not None], dtype=np.float64)
    if not np.isfinite(v).all():
        raise ValueError(f"seed values must be finite, got {v.tolist()}")
    return {
        "mean": float(v.mean()) if len(v) else None,
        "std": float(v.std(ddof=1)) if len(v) > 1 else None,
        "n": len(v),
    }
