"""lzbench.pipeline.intensity: the common intensity scale and the modes that reach it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lzbench.errors import DataError
from lzbench.pipeline.intensity import (
    COMMON_SCALE,
    INTENSITY_MODES,
    LINE_SPREAD,
    TARGET_P99,
    fit_intensity_scale,
    resolve_intensity_mode,
)


def test_percentile_mode_puts_the_99th_percentile_at_the_target():
    raw = np.arange(1, 1001, dtype=np.float64) * 20.0  # 20 .. 20,000: p99 = 19,800.2
    p1, p99 = np.percentile(raw, (1, 99))
    scale = fit_intensity_scale(raw, mode="percentile", source="las-16bit", source_max=65535)
    assert scale.mode == "percentile" and scale.per == "file" and not scale.divisors
    assert scale.divisor == pytest.approx(p99 / TARGET_P99)
    out = scale.apply(raw)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, np.clip(raw * TARGET_P99 / p99, 0, 1), rtol=1e-6)
    assert np.percentile(out, 99) == pytest.approx(TARGET_P99, rel=1e-6)
    d = scale.to_dict(out)
    assert d["scale"] == COMMON_SCALE and d["source"] == "las-16bit" and d["target_p99"] == TARGET_P99
    assert d["source_range"] == [pytest.approx(p1), pytest.approx(p99)]
    assert d["clipped_share"] == 0.0  # 2.2 x p99 is never reached here
    assert d["mapped"]["mean"] == pytest.approx(float(out.mean()), abs=1e-4)
    json.dumps(d)


def test_the_same_scene_at_two_gains_lands_on_the_same_values():
    rng = np.random.default_rng(0)
    scene = rng.gamma(2.0, 1.0, 5000)
    a = fit_intensity_scale(scene * 30, mode="percentile")
    b = fit_intensity_scale(scene * 3000, mode="percentile")
    np.testing.assert_allclose(a.apply(scene * 30), b.apply(scene * 3000), rtol=1e-5)


@pytest.mark.parametrize(
    "mode, divisor", [("reflectivity", 255.0), ("unit", 1.0), ("raw", 65535.0)], ids=["refl", "unit", "raw"]
)
def test_fixed_modes_divide_by_their_constant(mode, divisor):
    raw = np.array([0.0, 0.5, 51.0, 255.0, 300.0])
    scale = fit_intensity_scale(raw, mode=mode, source_max=65535)
    assert scale.divisor == divisor
    np.testing.assert_allclose(scale.apply(raw), np.clip(raw / divisor, 0, 1), rtol=1e-6)
    assert scale.clipped == pytest.approx(float(np.mean(raw > divisor)))
    assert scale.to_dict()["scale"] == ("raw" if mode == "raw" else COMMON_SCALE)


def test_auto_picks_by_the_source_range_and_bad_modes_are_refused():
    assert resolve_intensity_mode("auto", 1.0) == "unit"
    assert resolve_intensity_mode("auto", 255.0) == "reflectivity"
    assert resolve_intensity_mode("auto", 65535.0) == "percentile"
    assert resolve_intensity_mode("raw", 65535.0) == "raw"
    assert "auto" in INTENSITY_MODES
    with pytest.raises(DataError, match="intensity mode 'loud'"):
        resolve_intensity_mode("loud", 1.0)


def test_flight_lines_are_scaled_one_by_one_only_when_their_levels_differ():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(10, 1500, 4000), rng.uniform(10, 1500, 3000) * 40  # a second sensor / gain
    raw, lines = np.concatenate([a, b]), np.repeat([7, 9], [4000, 3000])
    scale = fit_intensity_scale(raw, mode="percentile", groups=lines)
    assert scale.per == "line" and set(scale.divisors) == {7, 9}
    out = scale.apply(raw, lines)
    for g in (7, 9):
        assert np.percentile(out[lines == g], 99) == pytest.approx(TARGET_P99, rel=1e-6)
    # levels within LINE_SPREAD: one divisor for the file
    near = np.concatenate([a, a[:3000] * (LINE_SPREAD * 0.8)])
    same = fit_intensity_scale(near, mode="percentile", groups=lines)
    assert same.per == "file" and not same.divisors
    assert same.divisor == pytest.approx(np.percentile(near, 99) / TARGET_P99)


def test_several_files_get_a_divisor_each():
    raw = np.concatenate([np.linspace(1, 100, 2000), np.linspace(1, 100, 2000) * 100])
    files = np.repeat([0, 1], 2000)
    scale = fit_intensity_scale(raw, mode="percentile", files=files)
    out = scale.apply(raw, files)
    np.testing.assert_allclose(out[:2000], out[2000:], rtol=1e-5)  # the same profile, scaled alike


def test_all_zero_intensity_stays_zero():
    scale = fit_intensity_scale(np.zeros(100), mode="percentile")
    assert scale.divisor == 1.0 and not scale.apply(np.zeros(100)).any()
