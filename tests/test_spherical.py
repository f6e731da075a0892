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
    scan_lines,
    sensor_option,
    sensor_settings,
)
from lzbench.sim.sensors import ALSScanner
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


def test_vlp16_and_avia_settings_are_unchanged_by_the_als_image():
    assert sensor_settings("vlp16") == {
        "H": 16, "W": 2048, "fov_up": 15.0, "fov_down": -15.0, "fov_h": 360.0, "image": "spherical"
    }  # fmt: skip
    assert sensor_settings("avia") == {
        "H": 96, "W": 88, "fov_up": 38.6, "fov_down": -38.6, "fov_h": 70.4, "image": "spherical"
    }  # fmt: skip
    # the image kind is the default of project_spherical, so both images are the ones they were
    rng = np.random.default_rng(3)
    xyz = at_angles(rng.uniform(-180, 180, 2000), rng.uniform(-40, 40, 2000), rng.uniform(2, 60, 2000))
    for sensor in ("vlp16", "avia"):
        kw = sensor_settings(sensor)
        a, b = (
            project_spherical(xyz, None, **kw),
            project_spherical(xyz, None, **{k: kw[k] for k in kw if k != "image"}),
        )
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(a.idx, b.idx)


def als_beams(angle_deg, rng_m) -> np.ndarray:
    """Points of the ALS beam (0, sin a, -cos a) at mirror angles a (lzbench.sim.sensors.ALSScanner)."""
    a = np.radians(np.asarray(angle_deg, float))
    r = np.asarray(rng_m, float)
    return np.column_stack([np.zeros_like(a), r * np.sin(a), -r * np.cos(a)]).astype(np.float32)


def test_als_nadir_pixels_of_known_directions():
    s = sensor_settings("als")
    assert s == {"H": 8, "W": 1280, "fov_up": 0.0, "fov_down": 0.0, "fov_h": 40.0, "image": "nadir"}
    assert s["fov_h"] == ALSScanner().fov_deg
    # one sweep from +20 (left, +y) to -20 deg: straight down is the centre column, the edges are the
    # edge columns, 10 deg left a quarter of the way; a point beyond the FOV is clamped to the edge
    angles = [20.0, 9.99, 0.01, 0.0, -0.01, -10.01, -19.99, -25.0]
    ranges = [400.0, 400.0, 400.0, 399.0, 400.0, 400.0, 400.0, 400.0]
    proj = project_spherical(als_beams(angles, ranges), None, **s)
    np.testing.assert_array_equal(proj.px, [0, 320, 639, 640, 640, 960, 1279, 1279])
    np.testing.assert_array_equal(proj.py, 0)  # the angle never reverses: one scan line
    np.testing.assert_allclose(proj.range, ranges, rtol=1e-6)
    assert proj.image.shape == (5, 8, 1280) and proj.mask.sum() == 6  # 3 and 4, 6 and 7 share pixels
    assert proj.idx[0, 640] == 3  # the nearer of the two
    np.testing.assert_allclose(proj.image[:4, 0, 640], [399.0, 0.0, 0.0, -399.0], atol=1e-4)
    # a nadir image has no elevation band
    with pytest.raises(ValueError, match="no elevation band"):
        project_spherical(als_beams([0.0], [400.0]), None, **(s | {"fov_up": 8.0}))
    with pytest.raises(ValueError, match="image must be one of"):
        project_spherical(als_beams([0.0], [400.0]), None, **(s | {"image": "cylinder"}))


def test_als_rows_are_scan_lines_of_the_mirror():
    """Rows come from the mirror's reversals in acquisition order; returns of one pulse share a pixel."""
    als = ALSScanner()
    f = als.firings(0.0)
    angle = np.degrees(np.arctan2(f.direction[:, 1], -f.direction[:, 2]))
    line = np.floor(f.time * 2 * als.mirror_hz + 1e-9).astype(np.int64)  # the line of each pulse's time
    assert line.max() == 7  # 8 lines of 1,250 pulses per 0.1 s frame
    keep = np.random.default_rng(0).random(len(angle)) > 0.3  # pulses without a return
    keep[(angle < -15) & (line == 3)] = False  # a canal at the swath edge: no return near one turn
    returns = np.where(np.arange(keep.sum()) % 4 == 0, 3, 1)  # every 4th pulse has 3 returns
    pulses = np.repeat(np.flatnonzero(keep), returns)
    number = np.arange(len(pulses)) - np.repeat(np.cumsum(returns) - returns, returns)  # 0 = first return
    rng_m = 400.0 + 2.0 * number  # later returns are farther
    proj = project_spherical(als_beams(angle[pulses], rng_m), None, **sensor_settings("als"))
    np.testing.assert_array_equal(scan_lines(np.radians(angle[pulses])), proj.py)
    # the turning pulse ends its line (time puts it at the start of the next one): all others agree
    agree = proj.py == line[pulses]
    turning = np.abs(angle[pulses]) > 20 - 0.1  # within 3 pulses of a turn
    assert agree[~turning].all() and not agree.all()
    # every pulse has its own pixel, taken by its nearest return
    assert len(np.unique(proj.idx[proj.mask])) == len(np.unique(pulses))
    won = np.zeros(len(pulses), bool)
    won[proj.idx[proj.mask]] = True
    assert np.all(rng_m[won] == 400.0)
    assert scan_lines(np.zeros(0)).shape == (0,) and scan_lines(np.zeros(2)).tolist() == [0, 0]


def test_als_back_projections_match_the_reference_loops():
    als = ALSScanner()
    f = als.firings(0.0)
    angle = np.degrees(np.arctan2(f.direction[:, 1], -f.direction[:, 2]))
    rng = np.random.default_rng(4)
    pulses = np.sort(rng.choice(len(angle), 4000, replace=False))
    xyz = als_beams(angle[pulses], rng.uniform(380, 420, len(pulses)))
    kw = sensor_settings("als") | {"W": 160}  # cenet-spherical's smoke W_div of 8: pixels shared
    proj = project_spherical(xyz, None, **kw)
    pred = rng.integers(0, 3, size=(8, 160)).astype(np.uint8)
    knn_ref = knn_reference(pred, proj.range_image, proj.px, proj.py, proj.range, cutoff=20.0)
    np.testing.assert_array_equal(knn_backproject(pred, proj, fallback="lz", cutoff=20.0), knn_ref)
    nla = nla_backproject(pred, proj)
    np.testing.assert_array_equal(nla, nla_reference(pred, proj.range_image, proj.px, proj.py, proj.range))
    assert len(np.unique(proj.px)) == 160 and len(np.unique(proj.py)) == 8


def test_sensor_option_names_the_als_image():
    assert sensor_option({"sensor": {"name": "als", "fov_deg": 40.0}}) == {"sensor": "als"}
    assert sensor_option({"sensor": {"name": "avia"}}) == {"sensor": "avia"}
    assert sensor_option({"sensor": {"name": "ouster"}}) == {} and sensor_option({}) == {}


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
