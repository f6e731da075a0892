"""Training budgets, learning curves and the plateau rule (lzbench.nn.budget), and the trainer using them."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from lzbench.nn.budget import LearningCurve, budget_epochs, budget_steps, fit_summary, plateaued
from lzbench.nn.trainer import TrainConfig, Trainer


def curve(values, per=10):
    return [{"step": i, "samples": (i + 1) * per, "seconds": float(i), "holdout_miou": v} for i, v in enumerate(values)]


def test_plateau_rule_on_known_curves():
    assert not plateaued(curve([0.2, 0.4, 0.6]))  # too few validations to judge
    assert not plateaued(curve([0.2, 0.4, 0.6, 0.8]))  # still climbing in the last quarter
    assert plateaued(curve([0.2, 0.7, 0.8, 0.8, 0.805, 0.79, 0.8, 0.8]))  # last quarter gains < 0.01
    assert not plateaued(curve([0.2, 0.7, 0.8, 0.8, 0.8, 0.8, 0.8, 0.85]))  # a late gain of 0.05


def test_budgets_round_down_to_whole_epochs_and_never_to_zero():
    assert budget_steps(None, 4) is None
    assert budget_steps(10, 4) == 3
    assert budget_epochs(576, 12, 4) == 12  # 144 steps of 12 per epoch
    assert budget_epochs(580, 12, 4) == 12  # not a 13th partial epoch
    assert budget_epochs(8, 12, 4) == 1  # below one epoch: one
    with pytest.raises(ValueError):
        budget_steps(0, 4)


def test_learning_curve_skips_undefined_points_and_reports_the_budget():
    lc = LearningCurve()
    lc.add(3, 12, 1.0, None)
    lc.add(6, 24, 2.0, 0.5)
    summary = fit_summary(lc, 6, 4, 24)
    assert summary["budget"] == {"unit": "samples", "steps": 6, "batch_size": 4, "samples": 24, "max_samples": 24}
    assert summary["learning_curve"] == [{"step": 6, "samples": 24, "seconds": 2.0, "holdout_miou": 0.5}]
    assert summary["converged"] is False and "held-out mIoU" in summary["plateau_rule"]


def test_the_trainer_spends_exactly_its_budget_and_reports_the_curve():
    torch.manual_seed(0)
    model = nn.Conv2d(1, 3, 1)
    x = torch.randn(8, 1, 4, 4)
    y = torch.randint(1, 3, (8, 4, 4))

    def batches(epoch):
        return [(x[i : i + 2], y[i : i + 2]) for i in range(0, 8, 2)]  # 4 steps of 2 samples

    calls = []

    def validate(m):
        calls.append(1)
        return {"miou": 0.1 * len(calls), "pixel_miou": 0.0}

    cfg = TrainConfig(epochs=50, batch_size=2, lr=0.01, max_samples=24, lovasz_weight=0.0, boundary_weight=0.0)
    report = Trainer(model, cfg, torch.ones(3), log=lambda m: None).fit(batches, validate, progress=False)
    assert report["epochs"] == 3 and report["steps"] == 12  # 24 samples = 3 whole epochs of 4 steps x 2
    assert report["budget"]["samples"] == 24 and report["budget"]["max_samples"] == 24
    assert [p["step"] for p in report["learning_curve"]] == [4, 8, 12]
    assert report["stopped_at_plateau"] is False and len(calls) == 3
