"""lzbench.pipeline.drift: input statistics and the drift rule."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lzbench.pipeline.drift import Z_FAR, compare_statistics, input_statistics
from lzbench.types import PointCloud


# ---- input statistics ------------------------------------------------------------------------------
def _grid_cloud(intensity: float | np.ndarray = 0.2, per_m2: int = 4, z0: float = 0.0, extent: int = 10) -> PointCloud:
    """per_m2 points in each of extent x extent one-metre cells; z = 0 or 2 m in a checkerboard."""
    step = 1.0 / math.isqrt(per_m2)
    g = np.arange(0, extent, step) + step / 2
    x, y = np.meshgrid(g, g)
    x, y = x.ravel(), y.ravel()
    z = z0 + 2.0 * ((np.floor(x) + np.floor(y)) % 2)
    inten = np.broadcast_to(np.asarray(intensity, np.float32), x.shape).copy()
    return PointCloud(np.column_stack([x, y, z]).astype(np.float32), intensity=inten)


def test_input_statistics_of_known_clouds():
    clouds = [_grid_cloud(0.2), _grid_cloud(0.4, z0=50.0)]
    st = input_statistics(clouds)
    assert st["clouds"] == 2 and st["points"] == 800
    assert st["intensity_mean"] == pytest.approx(0.3, abs=1e-6)
    assert st["intensity_std"] == pytest.approx(0.1, abs=1e-6)
    assert st["intensity_p5"] == pytest.approx(0.2, abs=1e-6) and st["intensity_p95"] == pytest.approx(0.4, abs=1e-6)
    # heights above each cloud's own minimum: half 0 m, half 2 m (the 50 m datum is removed)
    assert st["height_p50"] == pytest.approx(1.0) and st["height_p95"] == pytest.approx(2.0)
    assert st["height_std"] == pytest.approx(1.0)
    assert st["density_per_m2"] == pytest.approx(4.0)
    json.dumps(st)


def test_input_statistics_without_intensity_or_points():
    bare = PointCloud(np.zeros((5, 3), np.float32))
    st = input_statistics([bare, PointCloud(np.zeros((0, 3), np.float32))])
    assert st["clouds"] == 2 and st["points"] == 5 and st["intensity_mean"] is None
    assert st["density_per_m2"] == pytest.approx(5.0)
    assert input_statistics([])["height_p50"] is None


def test_percentiles_come_from_a_stride_but_moments_are_exact(monkeypatch):
    import lzbench.pipeline.drift as drift

    monkeypatch.setattr(drift, "SAMPLE_PER_CLOUD", 50)
    rng = np.random.default_rng(2)
    inten = rng.uniform(0, 1, 10_000).astype(np.float32)
    cloud = PointCloud(rng.uniform(0, 50, (10_000, 3)).astype(np.float32), intensity=inten)
    st = input_statistics([cloud])
    assert st["intensity_mean"] == pytest.approx(float(inten.astype(np.float64).mean()), rel=1e-9)
    assert st["intensity_p95"] == pytest.approx(0.95, abs=0.1)


# ---- drift ------------------------------------------------------------------------------------------
def _scenes(gain: float = 1.0, seed: int = 3) -> list[PointCloud]:
    rng = np.random.default_rng(seed)
    return [_grid_cloud(np.clip(rng.gamma(3.0, 0.05, 400) * gain, 0, 1)) for _ in range(3)]


def test_identical_sets_are_not_far():
    st = input_statistics(_scenes())
    got = compare_statistics(st, st)
    assert got["far"] is False
    assert all(f["z"] == 0.0 for f in got["features"].values())
    assert set(got["features"]) >= {"intensity_mean", "height_p50", "density_per_m2"}
    assert "within" in got["message"]
    json.dumps(got)


def test_a_tenfold_intensity_gain_is_far_and_named():
    train, ev = input_statistics(_scenes()), input_statistics(_scenes(gain=10.0, seed=4))
    got = compare_statistics(train, ev)
    assert got["far"] is True
    f = got["features"]["intensity_mean"]
    assert f["train"] == pytest.approx(train["intensity_mean"]) and f["eval"] == pytest.approx(ev["intensity_mean"])
    want = (ev["intensity_mean"] - train["intensity_mean"]) / train["intensity_std"]
    assert f["z"] == pytest.approx(want, abs=1e-4)
    assert f["z"] > Z_FAR
    assert "intensity_mean" in got["message"] and "far" in got["message"]
    # the same scenes drawn again (another seed) are not far
    assert compare_statistics(train, input_statistics(_scenes(seed=5)))["far"] is False


def test_density_uses_the_ratio_rule():
    train = input_statistics([_grid_cloud(per_m2=36)])
    for per_m2, far in ((16, False), (9, True), (4, True)):  # ratios 0.44, 0.25, 0.11
        got = compare_statistics(train, input_statistics([_grid_cloud(per_m2=per_m2)]))
        z = got["features"]["density_per_m2"]["z"]
        assert z == pytest.approx(Z_FAR * math.log(per_m2 / 36) / math.log(3), abs=1e-3)
        assert got["far"] is far


def test_a_feature_missing_on_one_side_is_left_out():
    with_i = input_statistics(_scenes())
    without = input_statistics([PointCloud(c.xyz) for c in _scenes()])
    got = compare_statistics(with_i, without)
    assert "intensity_mean" not in got["features"] and "height_p50" in got["features"]
