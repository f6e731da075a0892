"""Tiles covering a map and the overlap rule (lzbench.pipeline.tiles): exact membership, exact counts."""

from __future__ import annotations

import numpy as np
import pytest

from lzbench.errors import DataError
from lzbench.pipeline.tiles import box_members, nearest_owner, stitch, tile_grid
from lzbench.types import LZ, NON_LZ, UNLABELED


def _grid_points(lo: float, hi: float, step: float) -> np.ndarray:
    v = np.arange(lo, hi + step / 2, step)
    gx, gy = np.meshgrid(v, v)
    return np.column_stack([gx.ravel(), gy.ravel()])


def _in_box(xy: np.ndarray, lo: np.ndarray, size: float) -> np.ndarray:
    return (xy[:, 0] >= lo[0]) & (xy[:, 0] < lo[0] + size) & (xy[:, 1] >= lo[1]) & (xy[:, 1] < lo[1] + size)


def test_partition_puts_every_point_in_exactly_one_tile_with_known_edges():
    # x, y in [0, 20] on a 1 m lattice (points on every tile edge): 3 x 3 tiles of 10 m centred on
    # the data, so the grid starts at -5 m: tiles [-5, 5), [5, 15), [15, 25)
    xy = _grid_points(0.0, 20.0, 1.0)
    tiling = tile_grid(xy, size=10.0)
    np.testing.assert_array_equal(tiling.origin, [-5.0, -5.0])
    assert len(tiling) == 9 and tiling.stride == 10.0
    assert (tiling.counts(len(xy)) == 1).all()
    for (i, j), centre, idx in zip(tiling.ij, tiling.centres, tiling.indices):
        lo = tiling.origin + np.array([i, j]) * tiling.stride
        np.testing.assert_array_equal(centre, lo + 5.0)
        np.testing.assert_array_equal(idx, np.flatnonzero(_in_box(xy, lo, 10.0)))
    x5 = np.flatnonzero((xy[:, 0] == 5.0) & (xy[:, 1] == 0.0))[0]  # on the edge between tiles 0 and 1
    owner = [t for t, idx in enumerate(tiling.indices) if x5 in idx]
    assert [tuple(tiling.ij[t]) for t in owner] == [(1, 0)]


def test_half_stride_puts_interior_points_in_four_tiles():
    xy = _grid_points(0.0, 40.0, 0.5)
    tiling = tile_grid(xy, size=10.0, coverage=2)
    assert tiling.stride == 5.0
    counts = tiling.counts(len(xy))
    assert counts.min() >= 1 and counts.max() == 4
    x0, y0 = tiling.origin
    interior = (
        (xy[:, 0] >= x0 + 5)
        & (xy[:, 0] < x0 + tiling.stride * (tiling.ij[:, 0].max() + 1))
        & (xy[:, 1] >= y0 + 5)
        & (xy[:, 1] < y0 + tiling.stride * (tiling.ij[:, 1].max() + 1))
    )
    assert (counts[interior] == 4).all()
    for (i, j), idx in zip(tiling.ij, tiling.indices):
        lo = tiling.origin + np.array([i, j]) * tiling.stride
        np.testing.assert_array_equal(idx, np.flatnonzero(_in_box(xy, lo, 10.0)))


def test_a_map_smaller_than_a_tile_sits_in_the_middle_of_one_tile():
    rng = np.random.default_rng(0)
    xy = rng.uniform([700_000, 6_000_000], [700_050, 6_000_040], size=(5000, 2))
    tiling = tile_grid(xy, size=100.0)
    assert len(tiling) == 1 and len(tiling.indices[0]) == 5000
    mid = (xy.min(axis=0) + xy.max(axis=0)) / 2
    np.testing.assert_allclose(tiling.centres[0], mid)


def test_box_members_match_a_brute_force_mask():
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 300, size=(20_000, 2))
    centres = rng.uniform(0, 300, size=(7, 2))
    for c, idx in zip(centres, box_members(xy, centres, 100.0)):
        np.testing.assert_array_equal(idx, np.flatnonzero(_in_box(xy, c - 50.0, 100.0)))


def test_mean_rule_averages_and_ties_are_not_safe():
    indices = [np.array([0, 1, 2]), np.array([1, 2, 3])]
    labels = [np.array([LZ, LZ, LZ]), np.array([NON_LZ, LZ, LZ])]
    scores = [np.array([1.0, 1.0, 1.0]), np.array([0.0, 1.0, 0.6])]
    lab, sc = stitch(5, indices, labels, scores, "mean")
    np.testing.assert_allclose(sc[:4], [1.0, 0.5, 1.0, 0.6])
    assert np.isnan(sc[4])
    np.testing.assert_array_equal(lab, [LZ, NON_LZ, LZ, LZ, UNLABELED])


def test_nearest_rule_takes_the_crop_whose_centre_is_nearest_ties_to_the_first():
    xy = np.array([[0.0, 0.0], [4.0, 0.0], [5.0, 0.0], [9.0, 0.0]])
    indices = [np.array([0, 1, 2, 3]), np.array([0, 1, 2, 3])]
    centres = np.array([[0.0, 0.0], [10.0, 0.0]])
    owner = nearest_owner(xy, indices, centres)
    np.testing.assert_array_equal(owner, [0, 0, 0, 1])  # x = 5 is equidistant: the first crop keeps it
    labels = [np.full(4, LZ), np.full(4, NON_LZ)]
    scores = [np.full(4, 1.0), np.full(4, 0.0)]
    lab, sc = stitch(4, indices, labels, scores, "nearest", owner)
    np.testing.assert_array_equal(lab, [LZ, LZ, LZ, NON_LZ])
    np.testing.assert_array_equal(sc, [1, 1, 1, 0])


def test_partition_gives_the_same_labels_under_both_rules():
    rng = np.random.default_rng(2)
    xy = rng.uniform(0, 250, size=(10_000, 2))
    tiling = tile_grid(xy, size=100.0)
    labels = [np.where(rng.random(len(i)) < 0.5, LZ, NON_LZ).astype(np.uint8) for i in tiling.indices]
    scores = [(v == LZ).astype(np.float32) for v in labels]
    a = stitch(len(xy), tiling.indices, labels, scores, "mean")
    owner = nearest_owner(xy, tiling.indices, tiling.centres)
    b = stitch(len(xy), tiling.indices, labels, scores, "nearest", owner)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    for idx, lab in zip(tiling.indices, labels):  # each point keeps its one tile's label
        np.testing.assert_array_equal(a[0][idx], lab)


def test_bad_input_is_a_data_error():
    with pytest.raises(DataError, match="N > 0"):
        tile_grid(np.zeros((0, 2)))
    with pytest.raises(DataError, match="NaN/inf"):
        tile_grid(np.array([[0.0, np.nan]]))
    with pytest.raises(DataError, match="coverage"):
        tile_grid(np.zeros((3, 2)), coverage=0)
    with pytest.raises(DataError, match="tile size"):
        tile_grid(np.zeros((3, 2)), size=-1)
    with pytest.raises(DataError, match="overlap rule"):
        stitch(1, [], [], [], "max")
    with pytest.raises(DataError, match="owning crop"):
        stitch(1, [np.array([0])], [np.array([LZ])], [np.array([1.0])], "nearest")
