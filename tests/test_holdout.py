"""Where the held-out part of a training split lies (lzbench.pipeline.holdout): the far end ("end")
or a band whose class mix matches the fit side's ("matched")."""

from __future__ import annotations

import numpy as np
import pytest

from lzbench.pipeline.holdout import (
    FIT,
    GUARD_M,
    HOLDOUT,
    PARTS,
    Region,
    parse_part,
    part_name,
    region,
    uses_holdout,
)


def _strip(n: int = 40_000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0, 400, n), rng.uniform(0, 60, n)], axis=1)  # longer along x


def test_end_placement_is_the_far_quarter_behind_a_guard():
    xy = _strip()
    held, fit = region(xy, HOLDOUT), region(xy, FIT)
    assert held == Region(0, held.cut, HOLDOUT) and held.end == float("inf")
    assert held.cut == pytest.approx(np.quantile(xy[:, 0], 0.75))
    h, f = held.contains(xy), fit.contains(xy)
    assert not (h & f).any()
    assert xy[h, 0].min() >= held.cut + GUARD_M / 2 and xy[f, 0].max() < held.cut - GUARD_M / 2
    assert 0.2 < h.mean() < 0.25  # a quarter, less the guard's half


def test_matched_band_avoids_an_end_that_holds_a_surface_the_rest_lacks():
    xy = _strip()
    # grass everywhere, asphalt in the first half, concrete only beyond x = 300 (the far end)
    strata = np.where(xy[:, 0] > 300, 4, np.where((xy[:, 0] < 200) & (np.arange(len(xy)) % 3 == 0), 3, 1))
    end = region(xy, HOLDOUT)
    band = region(xy, HOLDOUT, placement="matched", strata=strata)
    fit = region(xy, FIT, placement="matched", strata=strata)
    assert band.end < float("inf")  # not the far end
    h, f = band.contains(xy), fit.contains(xy)
    assert h.any() and f.any() and not (h & f).any()
    # every guard point is in neither side, and the band is the same on both sides
    assert (band.cut, band.end) == (fit.cut, fit.end)
    lo, hi = band.cut, band.end
    near = (np.abs(xy[:, 0] - lo) < GUARD_M / 2) | (np.abs(xy[:, 0] - hi) < GUARD_M / 2)
    assert not (h | f)[near].any()

    def tv(held: np.ndarray, rest: np.ndarray) -> float:
        p = np.bincount(strata[held], minlength=5) / held.sum()
        q = np.bincount(strata[rest], minlength=5) / rest.sum()
        return 0.5 * float(np.abs(p - q).sum())

    end_fit = region(xy, FIT)
    assert tv(h, f) < 0.5 * tv(end.contains(xy), end_fit.contains(xy))


def test_matched_band_on_uniform_classes_keeps_the_end():
    xy = _strip()
    strata = np.ones(len(xy), np.int64)  # nothing to match: every band ties, the far end wins
    band = region(xy, HOLDOUT, placement="matched", strata=strata)
    assert band.end == float("inf") and band.cut == pytest.approx(np.quantile(xy[:, 0], 0.75))


def test_part_names_and_selections():
    assert part_name(FIT, "end") == "fit" and part_name(HOLDOUT, "matched") == "holdout-matched"
    assert set(PARTS) == {"fit", "holdout", "fit-matched", "holdout-matched"}
    assert all(parse_part(part_name(*parse_part(p))) == parse_part(p) for p in PARTS)
    with pytest.raises(ValueError):
        parse_part("val")
    with pytest.raises(ValueError, match="strata"):
        region(_strip(100), HOLDOUT, placement="matched")
    assert uses_holdout("holdout") and uses_holdout("holdout-matched") and not uses_holdout("val")
