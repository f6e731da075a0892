"""lzbench.stats: vectorised metrics identical to ConfusionMatrix, bootstrap intervals over crops,
the paired bootstrap between two methods and the summary over seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lzbench.errors import DataError
from lzbench.metrics import ConfusionMatrix
from lzbench.stats import (
    CI_METRICS,
    bootstrap_ci,
    crop_confusions,
    metrics_from_confusion,
    paired_bootstrap,
    seed_summary,
)
from lzbench.types import LZ, NON_LZ, UNLABELED


def reference(conf: np.ndarray, mode: str) -> dict:
    cm = ConfusionMatrix(mode)
    cm.conf = np.asarray(conf, dtype=np.int64).copy()
    return cm.compute()


def confusions_with_edge_cases(rng: np.random.Generator) -> np.ndarray:
    """Random confusions plus the cases where lzbench.metrics' None rules apply."""
    rand = rng.integers(0, 50, size=(200, 3, 3))
    rand[rng.random((200, 3, 3)) < 0.3] = 0  # many zero cells: classes absent, never predicted, ...
    edge = np.zeros((6, 3, 3), dtype=np.int64)
    edge[1, LZ, LZ] = 7  # only LZ, all right: non-LZ absent from gt and prediction
    edge[2, NON_LZ, LZ] = 5  # only non-LZ gt, all predicted LZ: LZ recall 0, no LZ gt
    edge[3, LZ, UNLABELED] = 4  # only predictions "unlabeled": strict counts them, reference drops them
    edge[4, UNLABELED, :] = 9  # only unlabeled ground truth: nothing evaluated
    edge[5] = [[1, 2, 3], [0, 0, 6], [0, 8, 0]]  # every point wrong
    return np.concatenate([rand, edge])


@pytest.mark.parametrize("mode", ["strict", "reference"])
def test_metrics_identical_to_confusion_matrix(mode):
    conf = confusions_with_edge_cases(np.random.default_rng(3))
    got = metrics_from_confusion(conf, mode)
    undefined = 0
    for b, c in enumerate(conf):
        ref = reference(c, mode)
        for key in (*CI_METRICS, "correct", "points"):
            v = got[key][b]
            if ref[key] is None:
                assert math.isnan(v), (b, key, c.tolist())
                undefined += 1
            else:
                assert v == ref[key], (b, key, c.tolist(), v, ref[key])  # identical, not approximately
    assert undefined > 10  # the edge cases exercised the None rules
    single = metrics_from_confusion(conf[0], mode)  # one 3x3 matrix reads as B = 1
    assert single["miou"].shape == (1,) and single["miou"][0] == got["miou"][0]


def test_metrics_reject_bad_input():
    with pytest.raises(ValueError, match="unknown metric mode"):
        metrics_from_confusion(np.zeros((1, 3, 3)), "loose")
    with pytest.raises(ValueError, match="shape"):
        metrics_from_confusion(np.zeros((2, 2, 2)))


def test_crop_confusions_forms_and_errors():
    flat = [[0, 0, 0, 0, 5, 1, 0, 2, 7], [0, 1, 0, 0, 3, 0, 0, 0, 4]]  # results.json's crop_confusion
    arr = crop_confusions(flat)
    assert arr.shape == (2, 3, 3) and arr.dtype == np.int64 and arr[0, 1, 1] == 5 and arr[0, 2, 1] == 2
    assert (crop_confusions(list(arr)) == arr).all()
    assert crop_confusions([]).shape == (0, 3, 3)
    for bad, words in [
        ([[1, 2, 3]], "shape"),
        ([[0, 0, 0, 0, -1, 0, 0, 0, 0]], "non-negative integers"),
        ([[0, 0, 0, 0, 1.5, 0, 0, 0, 0]], "non-negative integers"),
        ([[0, 0, 0, 0, float("nan"), 0, 0, 0, 0]], "non-negative integers"),
        ([["a"] * 9], "not numeric"),
    ]:
        with pytest.raises(DataError, match=words) as err:
            crop_confusions(bad, where="results.json runs[3]")
        assert err.value.path == "results.json runs[3]"


def crops(rng: np.random.Generator, n: int, skill: float = 0.85, spread: float = 0.1) -> np.ndarray:
    """n crops of a method whose per-crop accuracy varies around `skill` (crops differ in difficulty)."""
    out = np.zeros((n, 3, 3), dtype=np.int64)
    lz = rng.integers(300, 3000, n)
    non = rng.integers(300, 3000, n)
    acc = np.clip(skill + spread * rng.standard_normal(n), 0.05, 0.99)
    out[:, LZ, LZ] = np.round(lz * acc)
    out[:, LZ, NON_LZ] = lz - out[:, LZ, LZ]
    out[:, NON_LZ, NON_LZ] = np.round(non * acc)
    out[:, NON_LZ, LZ] = non - out[:, NON_LZ, NON_LZ]
    out[:, UNLABELED, LZ] = rng.integers(0, 100, n)  # never counts
    return out


def test_bootstrap_matches_a_plain_loop():
    """The vectorised resampling is the textbook one: the same draws, summed crop by crop."""
    conf = crops(np.random.default_rng(0), 15)
    n_boot, seed = 60, 4
    idx = np.random.default_rng(seed).integers(0, len(conf), size=(n_boot, len(conf)))
    loop = {k: [] for k in CI_METRICS}
    for row in idx:
        ref = reference(sum(conf[i] for i in row), "strict")
        for k in CI_METRICS:
            loop[k].append(ref[k])
    ci = bootstrap_ci(conf, n_boot=n_boot, seed=seed)
    for k in CI_METRICS:
        assert ci[k] == pytest.approx(list(np.quantile(loop[k], [0.025, 0.975])), abs=1e-15), k


def test_ci_contains_the_estimate_and_narrows_with_more_crops():
    rng = np.random.default_rng(1)
    few, many = crops(rng, 20), crops(rng, 320)
    widths = {}
    for name, conf in (("few", few), ("many", many)):
        ci = bootstrap_ci(conf, n_boot=1000, seed=0)
        point = reference(conf.sum(axis=0), "strict")
        for k in CI_METRICS:
            lo, hi = ci[k]
            assert lo <= point[k] <= hi and lo < hi, (name, k, ci[k], point[k])
        widths[name] = ci["miou"][1] - ci["miou"][0]
    # 16x the crops: about 4x narrower (1/sqrt(n)); at least 2.5x
    assert widths["many"] < widths["few"] / 2.5, widths


def test_ci_is_seeded():
    conf = crops(np.random.default_rng(2), 30)
    assert bootstrap_ci(conf, seed=5) == bootstrap_ci(conf, seed=5)
    assert bootstrap_ci(conf, seed=5)["miou"] != bootstrap_ci(conf, seed=6)["miou"]
    wide = bootstrap_ci(conf, seed=5, level=0.99)["miou"]
    narrow = bootstrap_ci(conf, seed=5, level=0.8)["miou"]
    assert wide[0] < narrow[0] and narrow[1] < wide[1]


def test_ci_is_none_where_undefined():
    conf = crops(np.random.default_rng(3), 10)
    assert bootstrap_ci(conf[:1]) == dict.fromkeys(CI_METRICS)  # one crop: no spread to resample
    assert bootstrap_ci(conf[:7]) == dict.fromkeys(CI_METRICS)  # too few crops for a bootstrap
    assert bootstrap_ci(conf[:8])["miou"] is not None
    assert bootstrap_ci(conf[:3], min_crops=2)["miou"] is not None  # asked for
    assert bootstrap_ci(conf[:1], min_crops=1)["miou"] is None  # never from one crop
    assert bootstrap_ci([]) == dict.fromkeys(CI_METRICS)
    never_lz = conf.copy()
    never_lz[:, :, NON_LZ] += never_lz[:, :, LZ]
    never_lz[:, :, LZ] = 0  # nothing predicted LZ: no unsafe-LZ rate
    ci = bootstrap_ci(never_lz)
    assert ci["unsafe_lz_rate"] is None and ci["miou"] is not None and ci["iou_lz"] == [0.0, 0.0]
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_ci(conf, n_boot=0)
    with pytest.raises(ValueError, match="level"):
        bootstrap_ci(conf, level=95)


def test_bootstrap_is_fast_for_a_benchmark_cell():
    """1000 replicates x 120 crops: a single integer matrix product, well under a second."""
    import time

    conf = crops(np.random.default_rng(4), 120)
    t = time.perf_counter()
    bootstrap_ci(conf, n_boot=1000)
    assert time.perf_counter() - t < 2.0  # about 0.1 s on a loaded 2-core VM


def worse(rng: np.random.Generator, conf: np.ndarray, share: float) -> np.ndarray:
    """The same crops, with `share` of each crop's correct LZ points now labelled non-LZ."""
    out = conf.copy()
    moved = np.round(out[:, LZ, LZ] * share * rng.uniform(0.5, 1.5, len(out))).astype(np.int64)
    out[:, LZ, LZ] -= moved
    out[:, LZ, NON_LZ] += moved
    return out


def test_paired_bootstrap_finds_a_real_difference():
    rng = np.random.default_rng(5)
    a = crops(rng, 40, spread=0.15)  # crops of very different difficulty
    b = worse(rng, a, 0.02)  # b is slightly worse on every crop
    res = paired_bootstrap(a, b, "miou", n_boot=1000, seed=0)
    point = reference(a.sum(axis=0), "strict")["miou"] - reference(b.sum(axis=0), "strict")["miou"]
    assert res["delta"] == pytest.approx(point, abs=1e-15) and res["delta"] > 0
    assert res["significant"] and res["p_value"] < 0.01 and res["ci95"][0] > 0 and res["n_crops"] == 40
    # unpaired, the two intervals overlap: only pairing the crops shows the difference
    ci_a, ci_b = bootstrap_ci(a)["miou"], bootstrap_ci(b)["miou"]
    assert ci_b[1] > ci_a[0]
    # and the opposite order gives the opposite sign, as significant
    rev = paired_bootstrap(b, a, "miou", n_boot=1000, seed=0)
    assert rev["delta"] == pytest.approx(-res["delta"]) and rev["significant"] and rev["ci95"][1] < 0


def test_paired_bootstrap_identical_or_noisy_is_not_significant():
    rng = np.random.default_rng(6)
    a = crops(rng, 40)
    same = paired_bootstrap(a, a.copy(), "miou")
    assert same == {"delta": 0.0, "ci95": [0.0, 0.0], "p_value": 1.0, "significant": False, "n_crops": 40}
    # b differs from a crop by crop in both directions, with no systematic difference
    b = a.copy()
    shift = np.clip(rng.integers(-20, 21, len(a)), -a[:, LZ, NON_LZ], a[:, LZ, LZ])
    j = int(np.argmax(np.minimum(a[:, LZ, LZ], a[:, LZ, NON_LZ])))
    shift[j] = 1 - (shift.sum() - shift[j])  # they balance but for one point overall
    b[:, LZ, LZ] -= shift
    b[:, LZ, NON_LZ] += shift
    res = paired_bootstrap(a, b, "miou")
    assert res["delta"] != 0 and not res["significant"] and res["p_value"] > 0.05
    assert res["ci95"][0] < 0 < res["ci95"][1]


def test_paired_bootstrap_needs_the_same_crops():
    rng = np.random.default_rng(7)
    a = crops(rng, 10)
    with pytest.raises(ValueError, match="same crops"):
        paired_bootstrap(a, a[:9])
    other = a.copy()
    other[3, LZ, LZ] += 10  # crop 3 has more LZ points: another crop
    with pytest.raises(ValueError, match="crop 3"):
        paired_bootstrap(a, other)
    with pytest.raises(ValueError, match="unknown metric"):
        paired_bootstrap(a, a, "points")
    assert paired_bootstrap(a[:7], worse(rng, a[:7], 0.1))["delta"] is None  # too few crops: no test


def test_seed_summary():
    s = seed_summary([0.8, 0.82, 0.84])
    assert s["mean"] == pytest.approx(0.82) and s["std"] == pytest.approx(0.02) and s["n"] == 3
    assert seed_summary([0.8]) == {"mean": 0.8, "std": None, "n": 1}
    assert seed_summary([0.8, None, 0.9])["n"] == 2
    assert seed_summary([]) == {"mean": None, "std": None, "n": 0}
    with pytest.raises(ValueError, match="finite"):
        seed_summary([0.8, float("nan")])
