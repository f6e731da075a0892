"""Spherical projection and the KNN / NLA back-projections, against loops written from the spec."""

from __future__ import annotations

import numpy as np
import pytest

from lzbench.errors import DataError
from lzbench.pipeline.ortho import project_ortho
from lzbench.pipeline.spherical import (
    SENSOR_FOV,
    gaussian_window,
    knn_backproject,
    nla_backproject,
    project_spherical,
    sensor_settings,
)
from lzbench.types import LZ, NON_LZ


def at_angles(azimuth_deg, pitch_deg, rng_m) -> np.ndarray:
    a, p = np.radians(np.asarray(azimuth_deg, float)), np.radians(np.asarray(pitch_deg, float))
    r = np.asarray(rng_m, float)
    xyz = np.column_stack([r * np.cos(p) * np.cos(a), r * np.cos(p) * np.sin(a), r * np.sin(p)])
    return xyz.astype(np.float32)


def test_vlp16_pixels_of_known_directions():
    xyz = at_angles(
        [0.1, 90.1, -45.05, 0.1, 0.1, 0.1, 0.1],
        [0.9, -0.9, 14.0, -14.0, 40.0, -40.0, 0.9],
        [10, 10, 10, 10, 10, 10, 10],
    )
    proj = project_spherical(xyz, None, **sensor_settings("vlp16"))
    assert SENSOR_FOV["vlp16"] == (16, 2048, 15.0, -15.0)
    np.testing.assert_array_equal(proj.px, [1023, 511, 1280, 1023, 1023, 1023, 1023])
    np.testing.assert_array_equal(proj.py, [7, 8, 0, 15, 0, 15, 7])
    # 0 and 6 share a pixel; so do 3 and 5 (5 is clamped to the last row)
    assert proj.image.shape == (5, 16, 2048) and proj.mask.sum() == 5
    np.testing.assert_allclose(proj.range, 10.0, rtol=1e-6)


def test_azimuth_convention_matches_the_code_formula():
    """u = 0.5 (yaw / pi + 1) W with yaw = -atan2(y, x), floored (docs/reference.md §2)."""
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(5000, 3)).astype(np.float32) * [20, 20, 2]
    proj = project_spherical(xyz, None, H=16, W=2048)
    yaw = -np.arctan2(xyz[:, 1], xyz[:, 0]).astype(np.float64)
    u = np.clip(np.floor(0.5 * (yaw / np.pi + 1.0) * 2048), 0, 2047)
    assert (proj.px == u).mean() > 0.999  # float32 vs float64 may differ at a pixel border


def test_nearest_point_wins():
    xyz = at_angles([10.0, 10.0, 10.0], [2.0, 2.0, 2.0], [20.0, 5.0, 12.0])
    inten = np.array([0.1, 0.5, 0.9], np.float32)
    proj = project_spherical(xyz, inten)
    assert proj.mask.sum() == 1
    r, c = proj.py[0], proj.px[0]
    assert proj.idx[r, c] == 1
    np.testing.assert_allclose(proj.image[:, r, c], [5.0, *xyz[1], 0.5], rtol=1e-5)
    assert np.all(proj.image[:, ~proj.mask] == -1)


def test_avia_forward_cone():
    s = sensor_settings("avia")
    assert s["fov_h"] == pytest.approx(70.4) and s["fov_up"] - s["fov_down"] == pytest.approx(77.2)
    xyz = at_angles([0.1, 30.0, -30.0], [30.0, 0.5, -30.0], [40, 40, 40])
    proj = project_spherical(xyz, None, **s)
    np.testing.assert_array_equal(proj.px, [43, 6, 81])
    np.testing.assert_array_equal(proj.py, [10, 47, 85])
    assert proj.image.shape == (5, 96, 88)


def test_zero_range_point_and_bad_input():
    proj = project_spherical(np.zeros((2, 3), np.float32), None)
    assert np.isfinite(proj.image).all() and proj.mask.sum() == 1
    with pytest.raises(DataError):
        project_spherical(np.zeros((3, 4)), None)
    with pytest.raises(ValueError):
        project_spherical(np.zeros((3, 3)), None, fov_up=0, fov_down=0)


# ---- KNN ----------------------------------------------------------------------------------------


def knn_reference(pred, range_image, px, py, point_range, knn=7, search=7, sigma=1.0, cutoff=2.0, nclasses=3):
    """RangeNet++ KNN as docs/reference.md §1.7 describes it, one point at a time (the code's fallback: LZ)."""
    h, w = pred.shape
    pad = search // 2
    rimg = np.pad(range_image, pad)  # zero padding, as torch unfold
    pimg = np.pad(pred, pad)
    inv_g = 1 - gaussian_window(search, sigma)
    out = []
    for i in range(len(px)):
        win = rimg[py[i] : py[i] + search, px[i] : px[i] + search].copy()
        win[win < 0] = np.inf
        win[pad, pad] = point_range[i]
        d = (np.abs(win - point_range[i]) * inv_g).ravel()
        cls = pimg[py[i] : py[i] + search, px[i] : px[i] + search].ravel()
        pick = np.argsort(d, kind="stable")[:knn]
        votes = np.where(d[pick] > cutoff, nclasses, cls[pick])
        onehot = np.bincount(votes, minlength=nclasses + 1)
        out.append(int(np.argmax(onehot[1:-1])) + 1)
    return np.array(out)


def test_gaussian_window_is_normalised():
    g = gaussian_window(7, 1.0)
    assert g.sum() == pytest.approx(1.0) and g[3, 3] == g.max() and g[0, 0] == g[6, 6]
    assert g[3, 3] == pytest.approx(1 / (2 * np.pi), rel=0.02)


def small_scan(n=1500, seed=0, W=64):
    rng = np.random.default_rng(seed)
    xyz = at_angles(rng.uniform(-180, 180, n), rng.uniform(-14.5, 14.5, n), rng.uniform(3, 12, n))
    proj = project_spherical(xyz, None, H=16, W=W)
    pred = rng.integers(0, 3, size=(16, W)).astype(np.uint8)
    return xyz, proj, pred


def test_knn_matches_the_reference_loop():
    _, proj, pred = small_scan()
    ref = knn_reference(pred, proj.range_image, proj.px, proj.py, proj.range)
    ours_code = knn_backproject(pred, proj, fallback="lz")
    np.testing.assert_array_equal(ours_code, ref)
    ours = knn_backproject(pred, proj)  # default: non-LZ fallback
    assert ours.dtype == np.uint8 and set(np.unique(ours)) <= {LZ, NON_LZ}
    changed = ours != ours_code
    assert np.all(ours[changed] == NON_LZ) and np.all(ours_code[changed] == LZ)
    # chunking does not change the result
    np.testing.assert_array_equal(knn_backproject(pred, proj, chunk=97), ours)


def test_knn_fallback_when_no_vote_survives():
    # one isolated point whose own pixel is predicted 0: no valid vote, so the fallback decides
    xyz = at_angles([0.1], [0.9], [10.0])
    proj = project_spherical(xyz, None, H=16, W=64)
    pred = np.zeros((16, 64), np.uint8)
    assert knn_backproject(pred, proj)[0] == NON_LZ
    assert knn_backproject(pred, proj, fallback="lz")[0] == LZ
    assert knn_backproject(pred, proj, fallback="unlabeled")[0] == 0
    pred[proj.py[0], proj.px[0]] = LZ
    assert knn_backproject(pred, proj)[0] == LZ
    with pytest.raises(ValueError):
        knn_backproject(pred, proj, fallback="safe")


def test_knn_hidden_point_takes_the_label_of_its_range_neighbours():
    # a wall at 10 m (LZ) and one point behind it at 30 m in the same pixel, near a far patch at 30 m (non-LZ)
    az = np.array([0.1, 0.1, -3.0, -3.0 - 360 / 64])
    xyz = at_angles(az, [0.9] * 4, [10.0, 30.0, 30.5, 30.2])
    proj = project_spherical(xyz, None, H=16, W=64)
    pred = np.zeros((16, 64), np.uint8)
    pred[proj.py[0], proj.px[0]] = LZ
    pred[proj.py[2], proj.px[2]] = NON_LZ
    pred[proj.py[3], proj.px[3]] = NON_LZ
    assert proj.px[2] != proj.px[0]
    out = knn_backproject(pred, proj)
    assert out[0] == LZ and out[1] == NON_LZ


def test_knn_on_an_orthographic_projection():
    rng = np.random.default_rng(1)
    xyz = rng.uniform(0, 20, size=(3000, 3)).astype(np.float32)
    proj = project_ortho(xyz, None, size=32)
    pred = rng.integers(0, 3, size=(32, 32)).astype(np.uint8)
    ref = knn_reference(pred, proj.range_image, proj.px, proj.py, proj.range)
    np.testing.assert_array_equal(knn_backproject(pred, proj, fallback="lz"), ref)


# ---- NLA ----------------------------------------------------------------------------------------


def nla_reference(pred, range_image, px, py, point_range, size=5):
    pad = size // 2
    rimg, pimg = np.pad(range_image, pad), np.pad(pred, pad)
    out = []
    for i in range(len(px)):
        if point_range[i] == range_image[py[i], px[i]]:
            out.append(pred[py[i], px[i]])
        else:
            win = rimg[py[i] : py[i] + size, px[i] : px[i] + size].ravel()
            cls = pimg[py[i] : py[i] + size, px[i] : px[i] + size].ravel()
            out.append(cls[np.argmin(np.abs(win - point_range[i]))])
    return np.array(out)


def test_nla_matches_the_reference_loop():
    _, proj, pred = small_scan(seed=2)
    ours = nla_backproject(pred, proj)
    np.testing.assert_array_equal(ours, nla_reference(pred, proj.range_image, proj.px, proj.py, proj.range))
    winners = proj.idx[proj.mask]
    np.testing.assert_array_equal(ours[winners], pred[proj.mask])
    assert ours.dtype == np.uint8


def test_nla_ignore_empty_skips_empty_pixels():
    # orthographic, highest wins: a roof point (range 10) above a hidden ground point (range 0.5).
    # FiDNet's rule lets an empty neighbour (stored range -1, distance 1.5) beat the roof (9.5).
    xyz = np.array([[0.2, 0.2, 10.0], [0.3, 0.3, 0.5]], np.float32)
    proj = project_ortho(xyz, None, size=10, scale="metric", pixel_m=1.0, centre=(0, 0))
    assert proj.idx[5, 5] == 0 and proj.mask.sum() == 1
    pred = np.full((10, 10), NON_LZ, np.uint8)
    pred[5, 5] = LZ
    np.testing.assert_array_equal(nla_backproject(pred, proj), [LZ, NON_LZ])
    np.testing.assert_array_equal(nla_backproject(pred, proj, ignore_empty=True), [LZ, LZ])
