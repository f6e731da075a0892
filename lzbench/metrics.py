"""Streaming confusion matrix with the paper's metrics and two safety figures it lacks.

conf[gt, pred] over internal classes {0 unlabeled, 1 LZ, 2 non-LZ}. Points with gt = 0 never count.

Modes:
  strict     (default) a point predicted 0 (unlabeled) whose gt is LZ or non-LZ is an error: it
             counts as a false negative of its gt class.
  reference  reproduces the paper code's `ioueval` (docs/reference.md §1.8): such points are dropped from
             every count, which flatters a network that predicts "unlabeled".

Undefined figures are None (null in results.json, "—" in the report), never a made-up 0:
  - a class in neither the ground truth nor the prediction has no IoU, precision, recall or F1
    (iou_lz / iou_non_lz None), and miou, precision, recall and f1 are the means over the classes
    that are present (None when none is). A class that is present keeps the usual convention for
    a zero denominator inside it: never predicted, its precision is 0; absent from the ground truth
    but predicted, its recall is 0 (the paper's ioueval and scikit-learn's zero_division=0). That
    failure is the method's, so it is scored, not hidden;
  - accuracy is None when no labelled point was evaluated;
  - unsafe_lz_rate is None when no point is predicted LZ (the method never said "land here"), and
    missed_lz_rate when the ground truth has no LZ point (e.g. a sparse forest tile).
The ground truth of the synthetic presets always holds both classes, so their figures are the
same, bit for bit, as before this rule (except an unsafe_lz_rate of a method predicting no LZ at all).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lzbench.types import LZ, NON_LZ

MODES = ("strict", "reference")
N_CLASSES = 3
EVAL_CLASSES = (LZ, NON_LZ)


class ConfusionMatrix:
    def __init__(self, mode: str = "strict", n_materials: int = 256):
        if mode not in MODES:
            raise ValueError(f"unknown metric mode {mode!r}; known: {', '.join(MODES)}")
        self.mode = mode
        self.conf = np.zeros((N_CLASSES, N_CLASSES), dtype=np.int64)
        # per material: [points with gt != 0, correct points]
        self.material_counts = np.zeros((n_materials, 2), dtype=np.int64)
        self.frames = 0

    def update(self, pred: np.ndarray, gt: np.ndarray, materials: np.ndarray | None = None) -> None:
        pred = np.asarray(pred, dtype=np.int64).ravel()
        gt = np.asarray(gt, dtype=np.int64).ravel()
        if pred.shape != gt.shape:
            raise ValueError(f"{len(pred)} predictions for {len(gt)} ground-truth labels")
        self.conf += np.bincount(gt * N_CLASSES + pred, minlength=N_CLASSES**2).reshape(N_CLASSES, N_CLASSES)
        if materials is not None:
            m = np.asarray(materials, dtype=np.int64).ravel()
            keep = gt != 0
            if self.mode == "reference":
                keep &= pred != 0
            n = len(self.material_counts)
            self.material_counts[:, 0] += np.bincount(m[keep], minlength=n)[:n]
            self.material_counts[:, 1] += np.bincount(m[keep & (pred == gt)], minlength=n)[:n]
        self.frames += 1

    def merge(self, other: ConfusionMatrix) -> ConfusionMatrix:
        self.conf += other.conf
        self.material_counts += other.material_counts
        self.frames += other.frames
        return self

    def _effective(self) -> np.ndarray:
        c = self.conf.copy()
        c[0, :] = 0  # gt unlabeled never counts
        if self.mode == "reference":
            c[:, 0] = 0  # ioueval also drops predictions of class 0
        return c

    def compute(self, material_names: dict[int, str] | None = None) -> dict[str, Any]:
        c = self._effective()
        tp = np.diag(c).astype(np.float64)
        fn = c.sum(axis=1) - tp  # gt row sum minus tp (includes predicted-0 in strict mode)
        fp = c.sum(axis=0) - tp
        cls = list(EVAL_CLASSES)
        tp, fp, fn = tp[cls], fp[cls], fn[cls]
        # The eps guards give the convention's 0 for a zero denominator inside a present class;
        # `present` masks out the classes with nothing to score (see the module docstring).
        iou = tp / np.maximum(tp + fp + fn, 1e-15)
        precision = tp / np.maximum(tp + fp, 1e-15)
        recall = tp / np.maximum(tp + fn, 1e-15)
        f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-15)
        present = tp + fp + fn > 0
        total = int(c[1:, :].sum())
        correct = int(tp.sum())
        predicted_lz = int(c[:, LZ].sum())
        gt_lz = int(c[LZ, :].sum())
        out: dict[str, Any] = {
            "mode": self.mode,
            "miou": _mean(iou, present),
            "accuracy": correct / total if total else None,
            "iou_lz": _at(iou, present, 0),
            "iou_non_lz": _at(iou, present, 1),
            "precision": _mean(precision, present),
            "recall": _mean(recall, present),
            "f1": _mean(f1, present),
            "correct": correct,
            "points": total,
            # non-LZ points predicted LZ / points predicted LZ: how often "land here" is wrong
            "unsafe_lz_rate": int(c[NON_LZ, LZ]) / predicted_lz if predicted_lz else None,
            # LZ points not predicted LZ / LZ points: safe ground the method throws away
            "missed_lz_rate": (gt_lz - int(c[LZ, LZ])) / gt_lz if gt_lz else None,
            "predicted_unlabeled": int(self.conf[1:, 0].sum()),
            "confusion": self.conf.tolist(),
        }
        seen = np.flatnonzero(self.material_counts[:, 0])
        if len(seen):
            names = material_names or {}
            out["per_material"] = {
                names.get(int(m), str(int(m))): {
                    "points": int(self.material_counts[m, 0]),
                    "accuracy": float(self.material_counts[m, 1] / self.material_counts[m, 0]),
                }
                for m in seen
            }
        return out


def _mean(values: np.ndarray, present: np.ndarray) -> float | None:
    """Mean over the present classes; None when no class is present."""
    # values[present] is the whole array when both are present, so .mean() adds as it always did
    return float(values[present].mean()) if present.any() else None


def _at(values: np.ndarray, present: np.ndarray, i: int) -> float | None:
    return float(values[i]) if present[i] else None
