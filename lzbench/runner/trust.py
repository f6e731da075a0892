"""The figures that make a cell's result comparable: intervals, the safety operating point, input drift.

Per cell, beside its metrics (schema in docs/contracts.md):
- `crop_confusion` and `ci95`: each evaluation crop's (or scan's) 3 x 3 confusion matrix, and the 95 %
  percentile-bootstrap interval of every metric over those crops, seeded by the cell's seed
  (`lzbench.stats`). The crops are the same, in the same order, for every method of one input kind
  on one dataset and seed, so the report can pair them;
- `operating_point` and `pr_curve` (reference backend only): the per-point LZ score threshold that keeps
  the held-out part's unsafe-LZ rate at the target (1 %), chosen on the held-out part of the training
  split, and what it gives on the evaluation split; the unsafe-LZ / LZ-recall curve on the evaluation
  split (`lzbench.operating`). Under selection "val" the threshold is chosen on the evaluation split
  itself, which the record says (`chosen_on`);
- `input_drift`: the evaluation clouds' input statistics against the fit part's
  (`lzbench.pipeline.drift`); a far one is logged as a warning.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from lzbench.method import Method
from lzbench.runner.evaluate import EvalResult
from lzbench.runner.sources import EvalItem
from lzbench.types import PointCloud


def crop_confusion(predictions: Sequence[np.ndarray], items: Sequence[EvalItem]) -> list[list[int]]:
    """Per item, conf[gt, pred] over {0, 1, 2} flattened row-major (9 ints)."""
    out = []
    for pred, item in zip(predictions, items):
        gt = np.asarray(item.cloud.labels, np.int64)
        conf = np.bincount(gt * 3 + np.asarray(pred, np.int64), minlength=9)[:9]
        out.append([int(v) for v in conf])
    return out


def _flat(scores: Sequence[np.ndarray], clouds: Sequence[PointCloud]) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame scores and the frames' labels, each as one array (float64 scores, int64 labels)."""
    if not clouds:
        return np.zeros(0), np.zeros(0, np.int64)
    gts = [np.asarray(c.labels, np.int64) for c in clouds]
    return np.concatenate([np.asarray(s, np.float64) for s in scores]), np.concatenate(gts)


class TrustFigures:
    """What one fit needs to give its cells their intervals, operating point and drift check."""

    def __init__(self, method: Method, train: Sequence[EvalItem], holdout: Sequence[EvalItem] | None):
        self.method = method
        self.train = train
        self.holdout = holdout  # None under selection "val"
        self._train_stats: dict[str, Any] | None = None
        self._holdout_scores: tuple[np.ndarray, np.ndarray] | None = None

    # ---- intervals ------------------------------------------------------------------------------
    def uncertainty(self, result: EvalResult, items: Sequence[EvalItem], mode: str, seed: int) -> dict[str, Any]:
        from lzbench.stats import bootstrap_ci

        confs = crop_confusion(result.predictions, items)
        return {"crop_confusion": confs, "ci95": bootstrap_ci(confs, mode, seed=seed)}

    # ---- operating point ------------------------------------------------------------------------
    def _scores(self, clouds: Sequence[PointCloud]) -> tuple[np.ndarray, np.ndarray]:
        return _flat([self.method.predict_scores(cloud)[1] for cloud in clouds], clouds)

    def operating(self, items: Sequence[EvalItem], scores: Sequence[np.ndarray] | None = None) -> dict[str, Any]:
        """`scores`: the evaluation frames' P(LZ) from the timed pass (EvalRunner with_scores); without
        them the frames are predicted again."""
        from lzbench.operating import operating_point, pr_curve

        clouds = [i.cloud for i in items]
        if scores is not None and len(scores) != len(clouds):
            raise ValueError(f"{len(scores)} score arrays for {len(clouds)} evaluation frames")
        ev_scores, ev_gt = self._scores(clouds) if scores is None else _flat(scores, clouds)
        if self.holdout is not None:
            if self._holdout_scores is None:
                self._holdout_scores = self._scores([i.cloud for i in self.holdout])
            ho_scores, ho_gt = self._holdout_scores
            chosen_on = "holdout"
        else:
            ho_scores, ho_gt, chosen_on = ev_scores, ev_gt, "val"
        point = operating_point(ho_scores, ho_gt, ev_scores, ev_gt)
        return {"operating_point": {**point, "chosen_on": chosen_on}, "pr_curve": pr_curve(ev_scores, ev_gt)}

    # ---- drift ----------------------------------------------------------------------------------
    def drift(self, items: Sequence[EvalItem], log: Callable[[str], None], label: str) -> dict[str, Any] | None:
        from lzbench.pipeline.drift import compare_statistics, input_statistics

        if self._train_stats is None:
            self._train_stats = input_statistics(i.cloud for i in self.train)
        found = compare_statistics(self._train_stats, input_statistics(i.cloud for i in items))
        if found.get("far"):
            log(f"WARNING {label}: {found.get('message')}")
        return found
