"""Training budgets, learning curves and the plateau rule every learned method reports alike.

A budget is counted in a deterministic unit, samples (optimiser steps x batch size), so a run is
reproducible by seed whatever the machine's speed; the seconds it took are recorded beside it. At
quick scale each learned method's budget is sized so that it gets about the same CPU time on the
project's 2-core machine (docs/perf/training-budget.md); paper scale keeps the paper's schedules.

The learning curve is the held-out mIoU (selection split, never the evaluation split) after each
validation, against steps, samples and training seconds (validation excluded): the data of a
time-to-accuracy plot, as MLPerf Training and DAWNBench report training.

Plateau rule (`PLATEAU_RULE`): a run is `converged` when the best held-out mIoU reached in the last
quarter of its samples is less than `MIN_GAIN` (0.01) above the best reached before that quarter,
judged once at least `MIN_POINTS` curve points exist. A training loop may stop early at a plateau
(opt-in `stop_at_plateau`), but only after half its budget (`may_stop_early`), so a slow start is not
mistaken for convergence; by default every run spends its whole budget, since the schedule anneals
over it and a noisy held-out curve can look flat half way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

MIN_GAIN = 0.01
LAST_SHARE = 0.25
MIN_POINTS = 4
PLATEAU_RULE = (
    f"converged when the best held-out mIoU of the last {LAST_SHARE:.0%} of the training samples is less than "
    f"{MIN_GAIN} above the best before them (at least {MIN_POINTS} validations)"
)


def budget_steps(max_samples: int | None, batch_size: int) -> int | None:
    """Optimiser steps a budget of `max_samples` allows (at least one); None: no budget."""
    if max_samples is None:
        return None
    if max_samples < 1:
        raise ValueError(f"max_samples must be at least 1 (or None), got {max_samples}")
    return max(1, math.ceil(int(max_samples) / int(batch_size)))


def budget_epochs(max_samples: int, steps_per_epoch: int, batch_size: int) -> int:
    """Whole epochs a budget covers, rounded down (at least one), so a schedule spans the budget and no
    run trains on more samples than it allows (except a budget below one epoch, which gets one)."""
    steps = budget_steps(max_samples, batch_size) or 1
    return max(1, steps // max(1, int(steps_per_epoch)))


@dataclass
class LearningCurve:
    """Held-out mIoU after each validation; `as_list()` is what results.json stores."""

    points: list[dict[str, Any]] = field(default_factory=list)

    def add(self, step: int, samples: int, seconds: float, holdout_miou: float | None) -> None:
        if holdout_miou is None or not math.isfinite(float(holdout_miou)):
            return
        self.points.append(
            {"step": int(step), "samples": int(samples), "seconds": float(seconds), "holdout_miou": float(holdout_miou)}
        )

    def as_list(self) -> list[dict[str, Any]]:
        return [dict(p) for p in self.points]

    def converged(self) -> bool:
        return plateaued(self.points)

    def may_stop_early(self, samples: int, max_samples: int | None) -> bool:
        """Stop before the budget's end: past half of it, and plateaued."""
        return max_samples is not None and samples >= max_samples / 2 and self.converged()


def plateaued(points: list[dict[str, Any]]) -> bool:
    """The plateau rule (module docstring) on curve points with "samples" and "holdout_miou"."""
    if len(points) < MIN_POINTS:
        return False
    end = float(points[-1]["samples"])
    start_last = end - LAST_SHARE * end
    before = [p["holdout_miou"] for p in points if p["samples"] <= start_last]
    last = [p["holdout_miou"] for p in points if p["samples"] > start_last]
    if not before or not last:
        return False
    return max(last) - max(before) < MIN_GAIN


def budget_record(steps: int, batch_size: int, max_samples: int | None) -> dict[str, Any]:
    """results.json's fit["budget"]."""
    return {
        "unit": "samples",
        "steps": int(steps),
        "batch_size": int(batch_size),
        "samples": int(steps) * int(batch_size),
        "max_samples": None if max_samples is None else int(max_samples),
    }


def fit_summary(curve: LearningCurve, steps: int, batch_size: int, max_samples: int | None) -> dict[str, Any]:
    """The budget fields every learned method's fit report carries (schema in docs/contracts.md)."""
    return {
        "budget": budget_record(steps, batch_size, max_samples),
        "learning_curve": curve.as_list(),
        "converged": curve.converged(),
        "plateau_rule": PLATEAU_RULE,
    }
