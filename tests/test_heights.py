"""lzbench.pipeline.heights (heights above local ground) and cenet-ortho's `height_ref` option."""

from __future__ import annotations

import typing

import numpy as np
import pytest

from lzbench.errors import DataError
from lzbench.pipeline.heights import (
    GROUND_PERCENTILE,
    HEIGHT_REFS,
    ground_offset,
    relative_xyz,
    terrain_surface,
)
from lzbench.types import LZ, NON_LZ, PointCloud


def _scene(seed: int = 0, n: int = 6000, slope: float = 0.0, datum: float = 0.0) -> PointCloud:
    """60 x 60 m ground (z = datum + slope * x, 3 cm noise) with a 10 x 10 m box 5 m tall."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-30, 30, (n, 2))
    z = datum + slope * xy[:, 0] + rng.normal(0, 0.03, n)
    box = np.all(np.abs(xy - 5.0) < 5.0, axis=1)
    z[box] += 5.0
    labels = np.where(box, NON_LZ, LZ).astype(np.uint8)
    inten = np.where(box, 0.6, 0.3).astype(np.float32)
    return PointCloud(np.column_stack([xy, z]).astype(np.float32), intensity=inten, labels=labels)


def test_map_returns_the_same_array():
    xyz = _scene().xyz
    assert relative_xyz(xyz, "map") is xyz


def test_ground_removes_the_datum_and_keeps_relative_heights():
    low, high = _scene(datum=0.0), _scene(datum=137.25)
    a, b = relative_xyz(low.xyz, "ground"), relative_xyz(high.xyz, "ground")
    assert a.dtype == np.float32 and a is not low.xyz
    np.testing.assert_array_equal(a[:, :2], low.xyz[:, :2])
    np.testing.assert_allclose(a[:, 2], b[:, 2], atol=2e-4)
    np.testing.assert_allclose(a[:, 2], low.xyz[:, 2] - np.percentile(low.xyz[:, 2], GROUND_PERCENTILE), atol=1e-5)
    ground = low.labels == LZ
    assert abs(float(np.median(a[ground, 2]))) < 0.1  # the ground sits at ~0
    assert float(np.median(a[~ground, 2])) == pytest.approx(5.0, abs=0.15)
    assert ground_offset(np.zeros(0)) == 0.0


def test_terrain_removes_a_slope_but_not_an_object_narrower_than_the_window():
    cloud = _scene(slope=0.1)  # 6 m of rise across the crop
    h = relative_xyz(cloud.xyz, "terrain")[:, 2]
    ground = cloud.labels == LZ
    assert np.percentile(np.abs(h[ground]), 95) < 0.5  # "ground" leaves up to 6 m of slope
    assert np.percentile(relative_xyz(cloud.xyz, "ground")[ground, 2], 95) > 4.0
    assert float(np.median(h[~ground])) == pytest.approx(5.0, abs=0.6)  # the box stands out
    assert terrain_surface(np.zeros((0, 3))).shape == (0,)


def test_bad_reference_and_far_outlier_are_errors():
    xyz = _scene().xyz
    with pytest.raises(DataError, match="height reference 'sea'"):
        relative_xyz(xyz, "sea")
    far = np.vstack([xyz, [[1e6, 1e6, 0.0]]]).astype(np.float32)
    with pytest.raises(DataError, match="terrain grid"):
        relative_xyz(far, "terrain")
    assert len(relative_xyz(np.zeros((0, 3), np.float32), "ground")) == 0


def test_cenet_option_lists_the_same_references():
    from lzbench.methods.cenet import CENetOrthoOptions

    hints = typing.get_type_hints(CENetOrthoOptions)
    assert set(typing.get_args(hints["height_ref"])) == set(HEIGHT_REFS)
    assert CENetOrthoOptions().height_ref == "map"


TINY = {"width": 0.125, "size": 32, "batch_size": 2, "augment": False, "ortho_scale": "metric", "pixel_m": 2.0}


def test_cenet_ortho_default_is_bit_identical_and_ground_ignores_the_datum():
    from lzbench.registry import create_method

    low, high = _scene(datum=0.0), _scene(datum=80.0)
    default = create_method("cenet-ortho", scale="smoke", **TINY)
    explicit = create_method("cenet-ortho", scale="smoke", height_ref="map", **TINY)
    np.testing.assert_array_equal(default.prepare(low)["image"], explicit.prepare(low)["image"])
    np.testing.assert_array_equal(default.project(low).image, explicit.project(low).image)
    # the map frame sees the 80 m datum; the ground reference does not
    z = list(default.project(low).channels).index("z")
    assert not np.allclose(default.project(low).image[z], default.project(high).image[z], atol=1.0)
    ground = create_method("cenet-ortho", scale="smoke", height_ref="ground", **TINY)
    a, b = ground.project(low), ground.project(high)
    np.testing.assert_array_equal(a.idx, b.idx)
    np.testing.assert_allclose(a.image, b.image, atol=1e-3)
    labels = ground.finish(ground.forward(ground.prepare(low)), ground.prepare(low), low)
    assert labels.shape == (len(low),)
    assert ground.config()["height_ref"] == "ground"
