"""Orthographic projection (Algorithm 2): parity with the released code's rule, winners, scales."""

from __future__ import annotations

import numpy as np
import pytest

from lzbench.errors import DataError
from lzbench.pipeline.ortho import (
    CHANNEL_NAMES,
    KITTI_MEAN,
    KITTI_STD,
    backproject_ortho,
    channel_stats,
    kitti_stats,
    normalise,
    project_ortho,
)
from lzbench.types import LZ, NON_LZ


def reference_rule(points: np.ndarray, remission: np.ndarray, img_size: int = 300):
    """The released code's projection written from docs/reference.md §1.2 (laserscan.py L230-284)."""
    x, y = points[:, 0], points[:, 1]
    depth = np.linalg.norm(points, 2, axis=1)
    x_normalized = (x - np.min(x)) / (np.max(x) - np.min(x))
    y_normalized = (y - np.min(y)) / (np.max(y) - np.min(y))
    x_img = np.int32(x_normalized * (img_size - 1))
    y_img = np.int32(y_normalized * (img_size - 1))
    proj_range = np.full((img_size, img_size), -1, np.float32)
    proj_xyz = np.full((img_size, img_size, 3), -1, np.float32)
    proj_remission = np.full((img_size, img_size), -1, np.float32)
    proj_idx = np.full((img_size, img_size), -1, np.int32)
    indices = np.arange(depth.shape[0])
    order = np.argsort(depth)[::-1]
    depth, indices, pts, rem = depth[order], indices[order], points[order], remission[order]
    py, px = y_img[order], x_img[order]
    proj_range[py, px] = depth
    proj_xyz[py, px] = pts
    proj_remission[py, px] = rem
    proj_idx[py, px] = indices
    image = np.concatenate([proj_range[None], proj_xyz.transpose(2, 0, 1), proj_remission[None]])
    return image, proj_idx, x_img, y_img


def random_cloud(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xyz = (rng.random((n, 3)) * [80.0, 60.0, 12.0] + [-40.0, -25.0, -3.0]).astype(np.float32)
    return xyz, rng.random(n).astype(np.float32)


def test_nearest_minmax_equals_released_code_rule():
    xyz, inten = random_cloud(60_000, seed=1)
    xyz[0] = [0.01, 0.01, 0.0]  # the nearest point of all, so point 0 surely wins its pixel
    ref_image, ref_idx, ref_x, ref_y = reference_rule(xyz, inten)
    proj = project_ortho(xyz, inten, size=300, winner="nearest", scale="minmax")
    np.testing.assert_array_equal(proj.px, ref_x)
    np.testing.assert_array_equal(proj.py, ref_y)
    np.testing.assert_array_equal(proj.idx, ref_idx)
    np.testing.assert_array_equal(proj.image, ref_image)
    assert proj.image.shape == (5, 300, 300) and proj.image.dtype == np.float32
    # max x lands exactly in the last column, min in the first (int truncation)
    assert proj.px[np.argmax(xyz[:, 0])] == 299 and proj.px[np.argmin(xyz[:, 0])] == 0
    # the code's mask drops the pixel won by point 0; ours does not unless asked
    assert proj.mask.sum() == (ref_idx >= 0).sum()
    bug = project_ortho(xyz, inten, winner="nearest", drop_index0=True)
    assert (ref_idx == 0).sum() == 1
    np.testing.assert_array_equal(bug.mask, ref_idx > 0)


def test_drop_index0_reproduces_the_code_off_by_one():
    xyz = np.array([[0, 0, 1], [10, 10, 1]], np.float32)
    good = project_ortho(xyz, None, size=4, winner="nearest")
    bad = project_ortho(xyz, None, size=4, winner="nearest", drop_index0=True)
    assert good.mask.sum() == 2 and bad.mask.sum() == 1
    assert not bad.mask[0, 0] and good.idx[0, 0] == 0


def scene_with_roof_and_canopy():
    """Ground at z=0 on a 1 m grid over 0..99 m; a flat roof at z=8 over x,y in [20,40); canopy at
    z=15 over [60,75) with the ground still sampled below it. Labels: ground LZ, roof/canopy non-LZ."""
    g = np.arange(0.5, 100, 1.0)
    gx, gy = np.meshgrid(g, g)
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    inside_roof = (ground[:, 0] >= 20) & (ground[:, 0] < 40) & (ground[:, 1] >= 20) & (ground[:, 1] < 40)
    roof = ground[inside_roof] + [0, 0, 8.0]
    in_canopy = (ground[:, 0] >= 60) & (ground[:, 0] < 75) & (ground[:, 1] >= 60) & (ground[:, 1] < 75)
    canopy = ground[in_canopy] + [0, 0, 15.0]
    ground = ground[~inside_roof | (np.arange(len(ground)) % 2 == 0)]  # some ground under the roof edge
    xyz = np.concatenate([ground, roof, canopy]).astype(np.float32)
    labels = np.concatenate([np.full(len(ground), LZ), np.full(len(roof) + len(canopy), NON_LZ)])
    labels = labels.astype(np.uint8)
    return xyz, labels


def test_highest_puts_roof_and_canopy_on_top():
    xyz, labels = scene_with_roof_and_canopy()
    proj = project_ortho(xyz, None, size=100, winner="highest", scale="metric", pixel_m=1.0, centre=(50, 50))
    z = proj.image[CHANNEL_NAMES.index("z")]
    # pixel (row, col) covers y in [row, row+1), x in [col, col+1)
    assert np.all(z[20:40, 20:40] == 8.0)
    assert np.all(z[60:75, 60:75] == 15.0)
    assert np.all(z[0:20, :] == 0.0)
    assert proj.mask.all()
    pixel_labels = labels[proj.idx]
    assert np.all(pixel_labels[20:40, 20:40] == NON_LZ) and np.all(pixel_labels[60:75, 60:75] == NON_LZ)
    assert (pixel_labels == NON_LZ).sum() == 20 * 20 + 15 * 15
    # `lowest` sees the ground under the canopy instead
    low = project_ortho(xyz, None, size=100, winner="lowest", scale="metric", pixel_m=1.0, centre=(50, 50))
    assert np.all(low.image[3][60:75, 60:75] == 0.0)


def test_nearest_is_highest_only_when_the_origin_is_above():
    xyz, _ = scene_with_roof_and_canopy()
    above = xyz - np.array([50, 50, 60], np.float32)  # sensor-centred frame, sensor 60 m up
    near = project_ortho(above, None, size=100, winner="nearest", scale="metric", pixel_m=1.0, centre=(0, 0))
    high = project_ortho(above, None, size=100, winner="highest", scale="metric", pixel_m=1.0, centre=(0, 0))
    np.testing.assert_array_equal(near.idx, high.idx)
    below = xyz - np.array([50, 50, -60], np.float32)  # origin under the scene: nearest picks the ground
    near_b = project_ortho(below, None, size=100, winner="nearest", scale="metric", pixel_m=1.0, centre=(0, 0))
    assert np.all(near_b.image[3][60:75, 60:75] == 60.0)


def test_known_pixels_minmax():
    xyz = np.array([[0, 0, 0], [10, 20, 1], [5, 10, 2], [10, 0, 3]], np.float32)
    proj = project_ortho(xyz, np.array([0.1, 0.2, 0.3, 0.4], np.float32), size=(21, 11))
    np.testing.assert_array_equal(proj.px, [0, 10, 5, 10])
    np.testing.assert_array_equal(proj.py, [0, 20, 10, 0])
    assert proj.image.shape == (5, 21, 11)
    np.testing.assert_allclose(proj.image[:, 10, 5], [np.sqrt(125 + 4), 5, 10, 2, 0.3], rtol=1e-6)
    assert proj.mask.sum() == 4


@pytest.mark.parametrize("scale", ["minmax", "metric"])
def test_degenerate_inputs_give_valid_images(scale):
    one = project_ortho(np.array([[3.0, 4.0, 5.0]], np.float32), None, scale=scale)
    assert np.isfinite(one.image).all() and one.mask.sum() == 1
    assert one.image[0][one.mask][0] == pytest.approx(np.sqrt(50))
    line = np.column_stack([np.full(50, 2.0), np.linspace(0, 49, 50), np.zeros(50)]).astype(np.float32)
    proj = project_ortho(line, None, scale=scale)
    assert np.isfinite(proj.image).all() and proj.mask.sum() == 50
    assert len(np.unique(proj.px)) == 1 and len(np.unique(proj.py)) == 50
    empty = project_ortho(np.zeros((0, 3), np.float32), None, scale=scale)
    assert not empty.mask.any() and np.all(empty.image == -1) and len(empty.px) == 0
    assert len(backproject_ortho(np.zeros((300, 300), np.uint8), empty)) == 0


def test_metric_keeps_aspect_and_centres():
    rng = np.random.default_rng(3)
    xyz = np.column_stack([rng.uniform(-50, 50, 5000), rng.uniform(-25, 25, 5000), rng.uniform(0, 5, 5000)])
    proj = project_ortho(xyz.astype(np.float32), None, size=300, scale="metric", pixel_m=1.0, centre=(0, 0))
    assert proj.px.min() == 100 and proj.px.max() == 199 and proj.py.min() == 125 and proj.py.max() == 174
    assert proj.pixel_m == (1.0, 1.0)
    fit = project_ortho(xyz.astype(np.float32), None, size=300, scale="metric")
    span_x, span_y = np.ptp(fit.px), np.ptp(fit.py)
    assert span_x == 299 and abs(span_y / span_x - 0.5) < 0.02  # aspect ratio kept


def test_metric_points_outside_backproject_to_zero():
    xyz = np.array([[0, 0, 0], [1.2, 0, 0], [30, 0, 0], [-30, 5, 1]], np.float32)
    proj = project_ortho(xyz, None, size=10, scale="metric", pixel_m=1.0, centre=(0, 0))
    np.testing.assert_array_equal(proj.px, [5, 6, -1, -1])
    np.testing.assert_array_equal(proj.py, [5, 5, -1, -1])
    labels = backproject_ortho(np.full((10, 10), LZ, np.uint8), proj)
    np.testing.assert_array_equal(labels, [LZ, LZ, 0, 0])
    assert proj.mask.sum() == 2


def test_backprojection_round_trips_pixel_labels():
    xyz, labels = scene_with_roof_and_canopy()
    proj = project_ortho(xyz, None, size=300)
    gt_image = np.where(proj.mask, labels[np.maximum(proj.idx, 0)], 0).astype(np.uint8)
    back = backproject_ortho(gt_image, proj)
    assert back.dtype == np.uint8 and back.shape == (len(xyz),)
    winners = proj.idx[proj.mask]
    np.testing.assert_array_equal(back[winners], labels[winners])
    # every point gets exactly its pixel's label
    np.testing.assert_array_equal(back, gt_image[proj.py, proj.px])
    with pytest.raises(ValueError):
        backproject_ortho(gt_image[:10], proj)


def test_channel_order_and_normalisation():
    xyz, inten = random_cloud(2000, seed=4)
    default = project_ortho(xyz, inten)
    paper = project_ortho(xyz, inten, channels=("x", "y", "z", "range", "intensity"))
    np.testing.assert_array_equal(paper.image, default.image[[1, 2, 3, 0, 4]])
    mean, std = kitti_stats()
    np.testing.assert_array_equal(mean, KITTI_MEAN)
    np.testing.assert_array_equal(std, KITTI_STD)
    pm, ps = kitti_stats(paper.channels)
    np.testing.assert_array_equal(pm, KITTI_MEAN[[1, 2, 3, 0, 4]])
    norm = normalise(default.image, default.mask, mean, std)
    assert np.all(norm[:, ~default.mask] == 0)
    r, c = np.argwhere(default.mask)[0]
    np.testing.assert_allclose(norm[:, r, c], (default.image[:, r, c] - KITTI_MEAN) / KITTI_STD, rtol=1e-6)
    batched = normalise(default.image[None], default.mask[None], mean, std)
    np.testing.assert_array_equal(batched[0], norm)


def test_channel_stats_from_training_projections():
    a = project_ortho(np.array([[0, 0, 1], [2, 2, 3]], np.float32), np.array([0.2, 0.4], np.float32), size=4)
    b = project_ortho(np.array([[0, 0, 5], [2, 2, 7]], np.float32), np.array([0.6, 0.8], np.float32), size=4)
    mean, std = channel_stats([a, b])
    z = np.array([1, 3, 5, 7.0])
    assert mean[3] == pytest.approx(z.mean()) and std[3] == pytest.approx(z.std())
    assert mean[4] == pytest.approx(0.5) and mean[1] == pytest.approx(1.0)
    assert std.min() > 0
    with pytest.raises(ValueError):
        channel_stats([])


def test_bad_input_and_options():
    with pytest.raises(DataError):
        project_ortho(np.zeros((4, 2)), None)
    with pytest.raises(DataError):
        project_ortho(np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ValueError):
        project_ortho(np.zeros((4, 3)), None, winner="median")
    with pytest.raises(ValueError):
        project_ortho(np.zeros((4, 3)), None, scale="log")
    with pytest.raises(ValueError):
        project_ortho(np.zeros((4, 3)), None, channels=("range", "rgb"))


def test_float64_world_coordinates_keep_pixels():
    xyz, inten = random_cloud(5000, seed=5)
    world = xyz.astype(np.float64) + [6.0e5, 5.0e6, 100.0]
    proj = project_ortho(world, inten, winner="highest")
    local = project_ortho(xyz, inten, winner="highest")
    assert (proj.px == local.px).mean() > 0.999 and np.isfinite(proj.image).all()


# ---- the fused metric pass (quick scale's projection) is bit-identical to the general path ----------


def _general_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """Send project_ortho down its general (unfused) path: extrema that hold NaN refuse the fast path."""
    from lzbench.pipeline import ortho

    monkeypatch.setattr(ortho, "column_extrema", lambda a: (np.full(3, np.nan, a.dtype),) * 2)


def crop_like_cloud(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 100 m crop: uneven ground, boxes, exact duplicates (ties) and points beyond the image."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-55, 55, (n, 2))
    z = 0.3 * np.sin(xy[:, 0] / 7) + 0.01 * rng.normal(size=n) + 4.0 * ((np.abs(xy[:, 1] - 10) < 6) & (xy[:, 0] > 5))
    xyz = np.c_[xy, z - 1.0].astype(np.float32)  # negative z too: the signed key packing
    xyz[: n // 50] = xyz[n // 50 : 2 * (n // 50)]  # exact ties: the larger index wins
    return xyz, rng.random(n).astype(np.float32)


METRIC_CASES = [
    dict(size=128, scale="metric", pixel_m=100.0 / 128),  # the quick preset
    dict(size=128, scale="metric", pixel_m=100.0 / 128, winner="nearest"),
    dict(size=(40, 96), scale="metric", pixel_m=0.5, centre=(3.0, -2.0), winner="lowest"),
    dict(size=64, scale="metric"),  # pixel_m from the extent
    dict(size=300),  # minmax, the paper preset
]


def assert_same_projection(a, b) -> None:
    np.testing.assert_array_equal(a.image.view(np.uint32), b.image.view(np.uint32))  # bit for bit
    np.testing.assert_array_equal(a.idx, b.idx)
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_array_equal(a.px, b.px)
    np.testing.assert_array_equal(a.py, b.py)
    assert (a.outside, a.pixel_m, a.bounds) == (b.outside, b.pixel_m, b.bounds)
    labels = np.random.default_rng(0).integers(0, 3, a.mask.shape).astype(np.uint8)
    np.testing.assert_array_equal(backproject_ortho(labels, a), backproject_ortho(labels, b))


@pytest.mark.parametrize("case", METRIC_CASES, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_fused_metric_pass_equals_the_general_path(case, monkeypatch):
    xyz, intensity = crop_like_cloud(150_000)  # over two blocks of the fused pass
    fast = project_ortho(xyz, intensity, **case)
    assert fast.outside > 0 or case.get("scale") != "metric" or case.get("pixel_m") is None
    with monkeypatch.context() as m:
        _general_path(m)
        slow = project_ortho(xyz, intensity, **case)
    assert_same_projection(fast, slow)


@pytest.mark.slow
def test_fused_projection_is_bit_identical_on_simulated_crops(monkeypatch):
    """Real Algorithm-1 crops of a simulated preset (smoke scale): the fused passes give today's image."""
    from lzbench.pipeline import splits
    from lzbench.registry import create_dataset
    from lzbench.scales import get_scale

    crops = splits.map_crops(create_dataset("holyrood-paradise-sim", scale="smoke"), "val", get_scale("smoke"))
    assert crops
    for crop in crops:
        for case in METRIC_CASES:
            fast = project_ortho(crop.cloud.xyz, crop.cloud.intensity, **case)
            with monkeypatch.context() as m:
                _general_path(m)
                slow = project_ortho(crop.cloud.xyz, crop.cloud.intensity, **case)
            assert_same_projection(fast, slow)
