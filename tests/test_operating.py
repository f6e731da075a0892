"""lzbench.operating: the threshold for a target unsafe-LZ rate, chosen on the held-out part, and the
unsafe-LZ / LZ-recall curve, on constructed scores whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import precision_recall_curve

from lzbench.metrics import ConfusionMatrix
from lzbench.operating import operating_point, pr_curve
from lzbench.types import LZ, NON_LZ, UNLABELED


def points(levels: dict[float, tuple[int, int]], unlabeled: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Scores and gt: at each score, (LZ points, non-LZ points); plus unlabeled points of any score."""
    scores, gt = [], []
    for score, (n_lz, n_non) in levels.items():
        scores += [score] * (n_lz + n_non)
        gt += [LZ] * n_lz + [NON_LZ] * n_non
    rng = np.random.default_rng(0)
    scores += list(rng.uniform(0, 1, unlabeled))
    gt += [UNLABELED] * unlabeled
    order = rng.permutation(len(gt))
    return np.asarray(scores, dtype=np.float32)[order], np.asarray(gt)[order]


# at each score: (LZ, non-LZ). Thresholds: 0.8 -> 100 LZ, 0 non (unsafe 0, recall 1/4);
# 0.6 -> 200, 1 (unsafe 1/201, recall 1/2); 0.4 -> 300, 11 (11/311 = 3.5 %); 0.2 -> 400, 111 (22 %)
HOLDOUT = {0.8: (100, 0), 0.6: (100, 1), 0.4: (100, 10), 0.2: (100, 100)}
# evaluation split: at 0.6 and above, 150 + 60 LZ and 0 + 3 non-LZ; 90 LZ below
EVAL = {0.9: (150, 0), 0.6: (60, 3), 0.45: (50, 20), 0.1: (40, 200)}


def test_threshold_keeps_most_recall_within_the_target():
    hs, hg = points(HOLDOUT, unlabeled=500)  # unlabeled points, many high-scored, never count
    es, eg = points(EVAL, unlabeled=300)
    op = operating_point(hs, hg, es, eg, target=0.01)
    assert op["reached"] is True and op["target_unsafe_lz"] == 0.01
    assert op["threshold"] == pytest.approx(0.6)
    assert op["holdout_unsafe_lz"] == pytest.approx(1 / 201) and op["holdout_lz_recall"] == pytest.approx(0.5)
    assert op["unsafe_lz_rate"] == pytest.approx(3 / 213) and op["lz_recall"] == pytest.approx(210 / 300)
    # a looser target keeps more ground, a zero target less
    assert operating_point(hs, hg, es, eg, target=0.05)["threshold"] == pytest.approx(0.4)
    strict = operating_point(hs, hg, es, eg, target=0.0)
    assert strict["threshold"] == pytest.approx(0.8) and strict["holdout_unsafe_lz"] == 0.0
    assert strict["lz_recall"] == pytest.approx(150 / 300) and strict["unsafe_lz_rate"] == 0.0


def test_target_met_exactly_despite_rounding():
    # 1 non-LZ in 100 predicted LZ is exactly 1 %, though 1 - 0.99 rounds to 0.010000000000000009
    hs, hg = points({0.7: (99, 1), 0.3: (50, 50)})
    op = operating_point(hs, hg, hs, hg, target=0.01)
    assert op["reached"] and op["threshold"] == pytest.approx(0.7)


def test_smallest_qualifying_threshold_not_the_first_crossing():
    # the unsafe rate is not monotone: at 0.1 a mass of LZ points brings it back under 1 %
    hs, hg = points({**HOLDOUT, 0.1: (20000, 0)})
    es, eg = points(EVAL)
    op = operating_point(hs, hg, es, eg)
    assert op["reached"] and op["threshold"] == pytest.approx(0.1)
    assert op["holdout_unsafe_lz"] == pytest.approx(111 / 20511)
    assert op["holdout_lz_recall"] == 1.0 and op["lz_recall"] == 1.0


def test_unreachable_target_takes_the_lowest_unsafe_rate():
    # thresholds 0.8: 1/11 = 9 %; 0.5: 6/116 = 5.2 %; 0.2: 56/176 = 32 %
    hs, hg = points({0.8: (10, 1), 0.5: (100, 5), 0.2: (10, 50)})
    es, eg = points(EVAL)
    op = operating_point(hs, hg, es, eg, target=0.01)
    assert op["reached"] is False and op["threshold"] == pytest.approx(0.5)
    assert op["holdout_unsafe_lz"] == pytest.approx(6 / 116)
    # still measured on the evaluation split at that threshold
    assert op["unsafe_lz_rate"] == pytest.approx(3 / 213) and op["lz_recall"] == pytest.approx(0.7)


def test_evaluation_rates_are_lzbench_metrics():
    """unsafe_lz_rate and lz_recall at the threshold are lzbench.metrics' unsafe / 1 - missed rates."""
    rng = np.random.default_rng(1)
    gt = rng.choice([UNLABELED, LZ, NON_LZ], size=5000, p=[0.1, 0.5, 0.4])
    score = np.clip(np.where(gt == LZ, rng.normal(0.7, 0.2, 5000), rng.normal(0.35, 0.2, 5000)), 0, 1)
    op = operating_point(score[:2500], gt[:2500], score[2500:], gt[2500:], target=0.05)
    cm = ConfusionMatrix()
    cm.update(np.where(score[2500:] >= op["threshold"], LZ, NON_LZ), gt[2500:])
    m = cm.compute()
    assert op["unsafe_lz_rate"] == pytest.approx(m["unsafe_lz_rate"], abs=1e-15)
    assert op["lz_recall"] == pytest.approx(1 - m["missed_lz_rate"], abs=1e-15)


def test_undefined_cases():
    es, eg = points(EVAL)
    no_lz = operating_point(*points({0.5: (0, 10)}), es, eg)
    assert no_lz["threshold"] is None and no_lz["reached"] is False and no_lz["lz_recall"] is None
    # the threshold lies above every evaluation score: nothing predicted LZ, no unsafe rate
    high = operating_point(*points({0.95: (10, 0), 0.5: (10, 10)}), *points({0.9: (5, 5)}))
    assert high["threshold"] == pytest.approx(0.95) and high["unsafe_lz_rate"] is None and high["lz_recall"] == 0.0


def test_bad_input():
    s, g = points(EVAL)
    with pytest.raises(ValueError, match="held-out part: 3 scores for 2"):
        operating_point(s[:3], g[:2], s, g)
    with pytest.raises(ValueError, match="evaluation split: 1 scores are NaN"):
        operating_point(s, g, np.where(np.arange(len(s)) == 0, np.nan, s), g)
    with pytest.raises(ValueError, match="labels other than"):
        operating_point(s, g, s, np.full(len(g), 44))
    with pytest.raises(ValueError, match="target"):
        operating_point(s, g, s, g, target=1.5)
    with pytest.raises(ValueError, match="max_points"):
        pr_curve(s, g, max_points=1)


def test_pr_curve_is_sklearns_and_bounded():
    rng = np.random.default_rng(2)
    gt = rng.choice([UNLABELED, LZ, NON_LZ], size=20000, p=[0.1, 0.5, 0.4])
    score = np.clip(np.where(gt == LZ, rng.normal(0.7, 0.2, 20000), rng.normal(0.35, 0.2, 20000)), 0, 1)
    keep = gt != UNLABELED
    precision, recall, thresholds = precision_recall_curve(gt[keep] == LZ, score[keep])
    small = pr_curve(score[:300], gt[:300], max_points=1000)  # fewer points than the limit: the whole curve
    p_s, r_s, t_s = precision_recall_curve(gt[:300][keep[:300]] == LZ, score[:300][keep[:300]])
    assert small["threshold"] == t_s.tolist() and small["lz_recall"] == r_s[:-1].tolist()
    assert small["unsafe_lz_rate"] == (1 - p_s[:-1]).tolist()

    curve = pr_curve(score, gt)
    n = len(curve["threshold"])
    assert 150 <= n <= 200 and len(curve["lz_recall"]) == len(curve["unsafe_lz_rate"]) == n
    t = np.asarray(curve["threshold"])
    assert (np.diff(t) > 0).all() and (np.diff(curve["lz_recall"]) <= 0).all()
    assert t[0] == thresholds[0] and t[-1] == thresholds[-1]  # both ends kept
    # every point is one of sklearn's, with unsafe = 1 - precision
    idx = np.searchsorted(thresholds, t)
    assert np.allclose(curve["lz_recall"], recall[idx]) and np.allclose(curve["unsafe_lz_rate"], 1 - precision[idx])
    # spread in recall: no gap much wider than an even step
    assert np.abs(np.diff(curve["lz_recall"])).max() < 3 / 200
    assert pr_curve(*points({0.5: (0, 10)})) == {"lz_recall": [], "unsafe_lz_rate": [], "threshold": []}
