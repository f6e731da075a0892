"""Map accumulation, motion compensation, the grid-indexed crop, Algorithm 1, training crops, splits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from lzbench.dataset import Dataset
from lzbench.errors import DataError
from lzbench.io.semantickitti import write_frame, write_poses
from lzbench.pipeline import splits
from lzbench.pipeline.crop import algorithm1_steps, inference_crops, stream_crops, training_crops
from lzbench.pipeline.mapping import PointMap, build_map, compensate_motion
from lzbench.scales import Scale
from lzbench.types import Frame, PointCloud


def pose(t=(0, 0, 0), rotvec=(0, 0, 0)) -> np.ndarray:
    p = np.eye(4)
    p[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    p[:3, 3] = t
    return p


def random_frames(n_frames=6, n=3000, seed=0, extent=200.0):
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n_frames):
        lo, hi = [-extent / 2, -extent / 2, -5], [extent / 2, extent / 2, 20]
        xyz = rng.uniform(lo, hi, (n, 3)).astype(np.float32)
        cloud = PointCloud(
            xyz,
            intensity=rng.random(n).astype(np.float32),
            labels=rng.integers(0, 3, n).astype(np.uint8),
            materials=rng.integers(0, 9, n).astype(np.uint8),
        )
        frames.append(Frame(cloud, pose((i * 7.0, -i * 3.0, 40.0), (0, 0, 0.1 * i)), index=i))
    return frames


def world_of(frames):
    xyz = np.concatenate([f.cloud.xyz.astype(np.float64) @ f.pose[:3, :3].T + f.pose[:3, 3] for f in frames])
    names = ("intensity", "labels", "materials")
    cat = {
        k: np.concatenate([getattr(f.cloud, k) for f in frames])
        for k in names
        if getattr(frames[0].cloud, k) is not None
    }
    return xyz, cat


def brute_crop(xyz, fields, centre, size):
    m = (
        (xyz[:, 0] >= centre[0] - size[0] / 2)
        & (xyz[:, 0] < centre[0] + size[0] / 2)
        & (xyz[:, 1] >= centre[1] - size[1] / 2)
        & (xyz[:, 1] < centre[1] + size[1] / 2)
    )
    return xyz[m], {k: v[m] for k, v in fields.items()}


def assert_same_points(xyz, fields, ref_xyz, ref_fields, atol=2e-3):
    """Same points (matched one to one by nearest neighbour) with the same per-point fields."""
    assert len(xyz) == len(ref_xyz)
    if not len(xyz):
        return
    dist, j = cKDTree(ref_xyz).query(xyz)
    assert dist.max() < atol and len(np.unique(j)) == len(j)
    for k, v in fields.items():
        np.testing.assert_array_equal(v, ref_fields[k][j], err_msg=k)


def test_map_keeps_every_point_in_the_world_frame():
    frames = random_frames()
    pmap = build_map(frames, motion_compensate=False)
    xyz, fields = world_of(frames)
    assert len(pmap) == len(xyz) == 6 * 3000 and pmap.n_chunks == 1
    got = pmap.points()
    assert got.xyz.dtype == np.float64
    assert_same_points(got.xyz, {k: getattr(got, k) for k in fields}, xyz, fields, atol=1e-9)
    assert pmap.trajectory.shape == (6, 4, 4)
    np.testing.assert_array_equal(pmap.trajectory[3], frames[3].pose)
    assert pmap.bounds[4] == pytest.approx(xyz[:, 2].min())
    assert pmap.bounds[5] == pytest.approx(xyz[:, 2].max())


@pytest.mark.parametrize("compact", [False, True])
def test_grid_crop_equals_brute_force(compact):
    frames = random_frames(n_frames=9, seed=1)
    pmap = PointMap(cell=5.0)
    for f in frames:
        pmap.add(f, motion_compensate=False)
    if compact:
        pmap.compact()
    else:
        assert pmap.n_chunks > 1  # the log-structured merge keeps several sorted chunks
    xyz, fields = world_of(frames)
    rng = np.random.default_rng(2)
    boxes = [
        ((20.0, -10.0), (100.0, 100.0)),
        ((0.0, 0.0), (3.0, 3.0)),
        ((2.5, 2.5), (5.0, 5.0)),
        ((160.0, -100.0), (100.0, 60.0)),
        ((5000.0, 0.0), (100.0, 100.0)),
    ]
    boxes += [(tuple(rng.uniform(-80, 120, 2)), tuple(rng.uniform(1, 150, 2))) for _ in range(20)]
    for centre, size in boxes:
        crop = pmap.crop_box(np.array(centre), size)
        ref_xyz, ref = brute_crop(xyz, fields, centre, size)
        assert len(crop) == len(ref_xyz), (centre, size)
        assert crop.xyz.dtype == np.float32 and crop.labels.dtype == np.uint8
        origin = np.array([centre[0], centre[1], pmap.z_min])
        np.testing.assert_array_equal(crop.origin, origin)
        assert_same_points(crop.xyz + origin, {k: getattr(crop, k) for k in ref}, ref_xyz, ref)
    empty = pmap.crop_box(np.array([5000.0, 0.0]))
    assert len(empty) == 0 and empty.labels is not None and empty.materials is not None


def test_crop_local_frame_origin_is_box_centre_at_map_min_z():
    frames = random_frames(n_frames=3, seed=3)
    pmap = build_map(frames, motion_compensate=False)
    crop = pmap.crop_box(np.array([10.0, -5.0]), (40.0, 30.0))
    assert crop.xyz[:, 0].min() >= -20 and crop.xyz[:, 0].max() < 20
    assert crop.xyz[:, 1].min() >= -15 and crop.xyz[:, 1].max() < 15
    assert crop.xyz[:, 2].min() >= 0  # heights above the lowest mapped point


def test_world_scale_coordinates_survive_the_crop():
    xyz = np.array([[0.25, 0.5, 1.0], [3.0, -4.0, 2.0]], np.float32)
    far = pose((612_345.0, 5_123_456.0, 100.0))
    pmap = build_map([Frame(PointCloud(xyz, intensity=np.ones(2, np.float32)), far)])
    crop = pmap.crop_box(np.array([612_345.0, 5_123_456.0]), (20.0, 20.0))
    order = np.argsort(crop.xyz[:, 2])  # points come out in cell order
    np.testing.assert_allclose(crop.xyz[order], xyz - [0, 0, 1.0], atol=1e-6)  # z above the map's min z


def moving_sensor_scan(rotvec_rate, velocity, period=0.1, n=4000, seed=4):
    """A static world sampled by a sensor moving at constant velocity and turn rate during one scan."""
    rng = np.random.default_rng(seed)
    world = rng.uniform([-30, -30, -40], [30, 30, -35], (n, 3))
    t = np.sort(rng.uniform(0, period, n))
    r0 = Rotation.from_rotvec([0.05, -0.02, 0.3])
    r_t = r0 * Rotation.from_rotvec(np.outer(t, rotvec_rate))
    trans = np.array([100.0, 50.0, 60.0]) + np.outer(t, velocity)
    local = r_t.inv().apply(world - trans)
    p0, p1 = np.eye(4), np.eye(4)
    p0[:3, :3], p0[:3, 3] = r0.as_matrix(), trans[0] - np.asarray(velocity) * t[0]
    r1 = r0 * Rotation.from_rotvec(np.asarray(rotvec_rate) * period)
    p1[:3, :3], p1[:3, 3] = r1.as_matrix(), p0[:3, 3] + np.asarray(velocity) * period
    ident = (np.arange(n) / n).astype(np.float32)  # intensity as a point id: maps reorder points
    frame = Frame(PointCloud(local, time=t, intensity=ident), p0, end_pose=p1)
    return frame, world


def in_input_order(pmap):
    pts = pmap.points()
    return pts.xyz[np.argsort(pts.intensity)]


def test_motion_compensation_recovers_the_static_world():
    frame, world = moving_sensor_scan(rotvec_rate=[0.1, 0.2, 1.5], velocity=[12.0, 3.0, -1.0])
    comp = PointMap(scan_period=0.1)
    comp.add(frame)
    np.testing.assert_allclose(in_input_order(comp), world, atol=1e-6)
    raw = PointMap()
    raw.add(frame, motion_compensate=False)
    err = np.linalg.norm(in_input_order(raw) - world, axis=1)
    assert err.max() > 1.0  # 12 m/s for 0.1 s, plus the turn: uncompensated maps smear by > 1 m
    # without a period the last point's time stands in for it: close, not exact
    approx = PointMap()
    approx.add(frame)
    assert np.linalg.norm(in_input_order(approx) - world, axis=1).max() < 0.05


def test_compensate_motion_endpoints():
    p0, p1 = pose((1, 2, 3), (0, 0, 0)), pose((5, 2, 3), (0, 0, np.pi / 2))
    pts = np.array([[1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    out = compensate_motion(pts, p0, p1, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(out[0], [2, 2, 3], atol=1e-12)
    np.testing.assert_allclose(out[1], [3 + np.cos(np.pi / 4), 2 + np.sin(np.pi / 4), 3], atol=1e-12)
    np.testing.assert_allclose(out[2], [5, 3, 3], atol=1e-12)


def test_bad_frame_raises():
    bad = Frame(PointCloud(np.array([[np.nan, 0, 0]])), np.eye(4), index=7)
    with pytest.raises(DataError, match="frame 7"):
        PointMap().add(bad)


# ---- Algorithm 1 and training crops -------------------------------------------------------------


def trajectory_frames(n_frames=16, step=4.0, seed=5):
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n_frames):
        xyz = rng.uniform([-15, -15, -42], [15, 15, -38], (800, 3)).astype(np.float32)
        cloud = PointCloud(xyz, labels=np.full(800, 1 + i % 2, np.uint8), intensity=np.zeros(800, np.float32))
        frames.append(Frame(cloud, pose((i * step, 0.0, 40.0)), index=i, sequence="07"))
    return frames


def test_algorithm1_steps():
    assert algorithm1_steps(14, lag=10) == [(10, 0), (11, 1), (12, 2), (13, 3)]
    assert algorithm1_steps(14, lag=10, every=2) == [(10, 0), (12, 2)]
    assert algorithm1_steps(5, lag=10) == [(4, 0)]
    assert algorithm1_steps(0) == []


def test_inference_crops_follow_the_lagged_pose():
    frames = trajectory_frames()
    pmap = build_map(frames)
    crops = list(inference_crops(pmap, pmap.trajectory, size=(30.0, 30.0), lag=10))
    assert len(crops) == 6 and pmap.sequence == "07"
    for i, crop in enumerate(crops):
        np.testing.assert_array_equal(crop.centre, pmap.trajectory[i, :3, 3])
        np.testing.assert_array_equal(crop.pose, pmap.trajectory[i + 10])
        assert crop.cloud.origin[0] == 4.0 * i and crop.crop_ms >= 0 and crop.sequence == "07"
        xyz, fields = world_of(frames)
        ref, _ = brute_crop(xyz, fields, crop.centre, (30.0, 30.0))
        assert len(crop.cloud) == len(ref)


def test_stream_crops_see_only_the_map_so_far():
    frames = trajectory_frames()
    crops = list(stream_crops(frames, size=(30.0, 30.0), lag=10))
    assert len(crops) == 6
    for i, crop in enumerate(crops):
        k = i + 10
        xyz, fields = world_of(frames[: k + 1])
        ref, _ = brute_crop(xyz, fields, frames[i].pose[:3, 3], (30.0, 30.0))
        assert len(crop.cloud) == len(ref)
    full = build_map(frames).crop_box(frames[0].pose[:3, 3][:2], (30.0, 30.0))
    assert len(full) >= len(crops[0].cloud)
    picked = list(stream_crops(frames, size=(30.0, 30.0), at=[3, 12]))
    assert [c.pose[0, 3] for c in picked] == [12.0, 48.0]


def test_training_crops_reproducible_and_dense_enough():
    pmap = build_map(random_frames(n_frames=4, seed=6))
    a = training_crops(pmap, 5, size=(50.0, 50.0), min_points=400, seed=3)
    b = training_crops(pmap, 5, size=(50.0, 50.0), min_points=400, seed=3)
    c = training_crops(pmap, 5, size=(50.0, 50.0), min_points=400, seed=4)
    assert len(a) == 5 and all(len(x.cloud) >= 400 for x in a)
    assert [x.centre.tolist() for x in a] == [x.centre.tolist() for x in b]
    assert [x.centre.tolist() for x in a] != [x.centre.tolist() for x in c]
    assert all(x.pose is None for x in a) and [x.index for x in a] == list(range(5))
    x0, x1, y0, y1, _, _ = pmap.bounds
    assert all(x0 + 25 <= x.centre[0] <= x1 - 25 and y0 + 25 <= x.centre[1] <= y1 - 25 for x in a)
    with pytest.raises(DataError, match="min_points"):
        training_crops(pmap, 2, size=(50.0, 50.0), min_points=10**7, seed=0, max_draws=20)


# ---- splits on a tiny SemanticKITTI tree -----------------------------------------------------------


def write_tiny_tree(root, n_frames=14):
    rng = np.random.default_rng(7)
    for seq in ("00", "01"):
        seq_dir = root / "sequences" / seq
        poses = []
        for i in range(n_frames):
            p = pose((i * 3.0, 0.0, 30.0))
            xyz = rng.uniform([-12, -12, -31], [12, 12, -29], (600, 3)).astype(np.float32)
            labels = np.where(xyz[:, 0] > 0, 1, 2).astype(np.uint8)
            cloud = PointCloud(
                xyz,
                intensity=rng.random(600).astype(np.float32),
                labels=labels,
                materials=labels.copy(),
                time=np.linspace(0, 0.1, 600),
            )
            write_frame(seq_dir, i, cloud)
            poses.append(p)
        write_poses(seq_dir / "poses.txt", np.array(poses))


TINY = Scale(
    "tiny",
    train_crops=4,
    val_crops=3,
    crop_size_m=20.0,
    min_crop_points=300,
    max_eval_frames=5,
    timing_frames=1,
    warmup_frames=0,
)


def test_map_crops_and_raw_scans_from_a_semantickitti_tree(tmp_path, monkeypatch):
    write_tiny_tree(tmp_path)
    splits.clear_cache()
    built = []
    real_build = splits.build_map
    monkeypatch.setattr(splits, "build_map", lambda *a, **k: built.append(1) or real_build(*a, **k))
    ds = Dataset(root=tmp_path, splits={"train": ["00"], "val": ["01"]})
    train = splits.map_crops(ds, "train", TINY, seed=0)
    assert len(train) == 4 and all(len(c.cloud) >= 300 for c in train)
    assert all(c.sequence == "00" and c.cloud.labels is not None and c.cloud.materials is not None for c in train)
    assert splits.map_crops(ds, "train", TINY, seed=0) is train  # cached
    again = splits.map_crops(ds, "train", TINY, seed=1)  # other seed: new crops from the same map
    assert [c.centre.tolist() for c in again] != [c.centre.tolist() for c in train]
    assert len(built) == 1  # one map for the train split, built once
    val = splits.map_crops(ds, "val", TINY)
    assert len(val) == 3 and all(c.sequence == "01" and c.pose is not None for c in val)
    # evenly spaced over Algorithm 1's steps k = 10..13: k = 10, 12 (rounded 11.5), 13
    assert [c.pose[0, 3] for c in val] == [30.0, 36.0, 39.0]
    np.testing.assert_array_equal([c.centre[0] for c in val], [0.0, 6.0, 9.0])
    scans = splits.raw_scans(ds, "val", TINY)
    assert [f.index for f in scans] == [0, 3, 6, 10, 13]
    assert all(f.sequence == "01" and len(f.cloud) == 600 and f.cloud.labels is not None for f in scans)
    np.testing.assert_array_equal(scans[1].pose[:3, 3], [9.0, 0.0, 30.0])
    splits.clear_cache()


# ---- registration ---------------------------------------------------------------------------------


def structured_world(rng):
    """Bumpy terrain plus two boxes: enough shape to pin all six degrees of freedom."""
    g = np.arange(-20, 80, 0.5)
    gx, gy = np.meshgrid(g, np.arange(-30, 30, 0.5))
    gz = 1.5 * np.sin(gx / 5.0) * np.cos(gy / 7.0) + 0.02 * gx
    parts = [np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])]
    for cx, cy, h in ((15.0, 8.0, 6.0), (45.0, -10.0, 9.0)):
        s = np.arange(-4, 4, 0.4)
        u, w = np.meshgrid(s, np.arange(0, h, 0.4))
        for sgn in (-1, 1):
            parts.append(np.column_stack([cx + u.ravel(), np.full(u.size, cy + sgn * 4), w.ravel()]))
            parts.append(np.column_stack([np.full(u.size, cx + sgn * 4), cy + u.ravel(), w.ravel()]))
    return np.concatenate(parts)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["scipy", "open3d"])
def test_icp_registration_drift_against_ground_truth(backend):
    from lzbench.pipeline.registration import open3d_available, register_scans, trajectory_drift

    if backend == "open3d" and not open3d_available():
        pytest.skip("open3d does not import here (its wheel needs the system library libusb-1.0)")

    rng = np.random.default_rng(8)
    world = structured_world(rng)
    truth, frames = [], []
    for k in range(10):
        p = pose((2.0 * k, 0.3 * k, 20.0), (0.0, 0.0, 0.02 * k))
        near = np.linalg.norm(world[:, :2] - p[:2, 3], axis=1) < 30
        local = (world[near] - p[:3, 3]) @ p[:3, :3] + rng.normal(0, 0.01, (near.sum(), 3))
        truth.append(p)
        frames.append(Frame(PointCloud(local.astype(np.float32)), np.eye(4), index=k))
    truth = np.array(truth)
    est = register_scans(frames, initial=None, voxel=0.5, backend=backend)
    drift = trajectory_drift(est, truth)
    assert drift["path_m"] == pytest.approx(10 * 9 * np.hypot(2.0, 0.3) / 10, rel=1e-6)
    assert drift["final_m"] < 0.15 and drift["final_rot_deg"] < 0.5, drift
    # poor poses: a 0.8 m bias that grows along the flight is pulled back onto the map
    noisy = truth.copy()
    noisy[:, :3, 3] += np.outer(np.arange(10), [0.08, -0.05, 0.03])
    assert trajectory_drift(noisy, truth)["final_m"] > 0.8
    refined = register_scans(frames, initial=noisy, voxel=0.5, backend=backend)
    assert trajectory_drift(refined, truth)["final_m"] < 0.15
