"""Scan-to-map registration with open3d ICP, for data whose poses are missing or poor.

`register_scans` estimates a sensor-to-world pose per scan: each scan (voxel-downsampled, in its
sensor frame) is aligned by ICP to a local map of the scans registered so far (point-to-plane against
map normals by default, point-to-point as an option), starting from

* no poses: the previous estimate advanced by the last relative motion (constant velocity);
* poor poses (``initial``): the given pose corrected by the last estimated correction, so a biased
  or drifting odometry is pulled onto the map.

The first scan anchors the map at ``initial[0]`` (or identity). The local map keeps the registered
scans within `map_radius` of the latest pose, downsampled to `voxel`. `trajectory_drift` measures
an estimate against ground truth. This is a fallback, not FAST-LIO2: no IMU, no deskewing.

Backends: ``"open3d"`` (`open3d.pipelines.registration.registration_icp`) or ``"scipy"``, our own
vectorised point-to-plane / point-to-point ICP on a `scipy.spatial.cKDTree` (Gauss-Newton on the
linearised residuals, normals from the 10-neighbour covariance). ``"auto"`` (default) uses open3d
when it imports (its wheel needs the system's libusb-1.0) and scipy otherwise. open3d is imported
inside the functions so importing lzbench stays light.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from lzbench.types import Frame


def open3d_available() -> bool:
    try:
        import open3d  # noqa: F401
    except ImportError:
        return False
    return True


def voxel_downsample(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the first) per `voxel`-sized cube."""
    if not len(xyz):
        return np.asarray(xyz, np.float64).reshape(0, 3)
    _, keep = np.unique(np.floor(np.asarray(xyz) / voxel).astype(np.int64), axis=0, return_index=True)
    return np.asarray(xyz, np.float64)[np.sort(keep)]


def _normals(xyz: np.ndarray, tree, k: int = 10) -> np.ndarray:
    _, nb = tree.query(xyz, k=min(k, len(xyz)))
    pts = xyz[nb] - xyz[nb].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", pts, pts)
    return np.linalg.eigh(cov)[1][:, :, 0]  # eigenvector of the smallest eigenvalue


def _skew_exp(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def icp_scipy(
    source: np.ndarray,
    target: np.ndarray,
    max_distance: float,
    init: np.ndarray,
    point_to_plane: bool = True,
    max_iterations: int = 40,
    tol: float = 1e-6,
) -> np.ndarray:
    """4x4 transform taking `source` onto `target` (both (N, 3)), by Gauss-Newton ICP."""
    from scipy.spatial import cKDTree

    tree = cKDTree(target)
    normals = _normals(target, tree) if point_to_plane else None
    transform = np.array(init, np.float64)
    for _ in range(max_iterations):
        moved = source @ transform[:3, :3].T + transform[:3, 3]
        dist, j = tree.query(moved, distance_upper_bound=max_distance)
        ok = np.isfinite(dist)
        if ok.sum() < 6:
            break
        p, q = moved[ok], target[j[ok]]
        if point_to_plane:
            assert normals is not None  # computed above whenever point_to_plane
            n = normals[j[ok]]
            jac = np.hstack([np.cross(p, n), n])  # d residual / d (rotation, translation)
            res = np.einsum("ij,ij->i", p - q, n)
        else:
            jac = np.concatenate(
                [np.stack([np.cross(p, e) for e in np.eye(3)], axis=1), np.broadcast_to(np.eye(3), (len(p), 3, 3))],
                axis=2,
            ).reshape(-1, 6)
            res = (p - q).reshape(-1)
        delta = np.linalg.lstsq(jac, -res, rcond=None)[0]
        step = np.eye(4)
        step[:3, :3] = _skew_exp(delta[:3])
        step[:3, 3] = delta[3:]
        transform = step @ transform
        if np.linalg.norm(delta) < tol:
            break
    return transform


def _to_o3d(xyz: np.ndarray):
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(xyz, np.float64))
    return pc


def register_scans(
    frames: Sequence[Frame],
    initial: np.ndarray | None = None,
    voxel: float = 0.5,
    max_distance: float = 2.0,
    map_radius: float = 80.0,
    method: str = "point-to-plane",
    max_iterations: int = 40,
    backend: str = "auto",
) -> np.ndarray:
    """(K, 4, 4) estimated sensor-to-world poses of `frames` (module docstring)."""
    if method not in ("point-to-plane", "point-to-point"):
        raise ValueError(f"method must be 'point-to-plane' or 'point-to-point', got {method!r}")
    if backend == "auto":
        backend = "open3d" if open3d_available() else "scipy"
    if backend not in ("open3d", "scipy"):
        raise ValueError(f"backend must be 'auto', 'open3d' or 'scipy', got {backend!r}")
    plane = method == "point-to-plane"
    if backend == "open3d":
        import open3d as o3d

        reg = o3d.pipelines.registration
        estimation = reg.TransformationEstimationPointToPlane() if plane else reg.TransformationEstimationPointToPoint()
        criteria = reg.ICPConvergenceCriteria(max_iteration=max_iterations)

        def align(src: np.ndarray, dst: np.ndarray, guess: np.ndarray) -> np.ndarray:
            target = _to_o3d(dst)
            if plane:
                target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=10))
            result = reg.registration_icp(_to_o3d(src), target, max_distance, guess, estimation, criteria)
            return np.asarray(result.transformation)
    else:

        def align(src: np.ndarray, dst: np.ndarray, guess: np.ndarray) -> np.ndarray:
            return icp_scipy(src, dst, max_distance, guess, plane, max_iterations)

    init = None if initial is None else np.asarray(initial, np.float64).reshape(-1, 4, 4)
    poses = np.zeros((len(frames), 4, 4))
    map_xyz = np.zeros((0, 3))
    correction = np.eye(4)
    for k, frame in enumerate(frames):
        scan = voxel_downsample(frame.cloud.xyz, voxel)
        if k == 0:
            poses[0] = np.eye(4) if init is None else init[0]
        else:
            if init is not None:
                guess = correction @ init[k]
            elif k >= 2:  # constant velocity: repeat the last relative motion
                guess = poses[k - 1] @ (np.linalg.inv(poses[k - 2]) @ poses[k - 1])
            else:
                guess = poses[k - 1]
            poses[k] = align(scan, map_xyz, guess)
            if init is not None:
                correction = poses[k] @ np.linalg.inv(init[k])
        world = scan @ poses[k][:3, :3].T + poses[k][:3, 3]
        map_xyz = np.concatenate([map_xyz, world])
        near = np.linalg.norm(map_xyz[:, :2] - poses[k][:2, 3], axis=1) < map_radius
        map_xyz = voxel_downsample(map_xyz[near], voxel)
    return poses


def trajectory_drift(estimate: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Errors of an estimated trajectory against ground truth, after aligning the first poses.

    ``final_m``: translation error of the last pose; ``ate_rmse_m``: RMS translation error over all
    poses; ``path_m``: ground-truth path length; ``drift_pct``: final error per path length (%);
    ``final_rot_deg``: rotation error of the last pose.
    """
    est = np.asarray(estimate, np.float64).reshape(-1, 4, 4)
    gt = np.asarray(truth, np.float64).reshape(-1, 4, 4)
    aligned = gt[0] @ np.linalg.inv(est[0]) @ est
    err = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1)
    path = float(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum())
    r = aligned[-1, :3, :3].T @ gt[-1, :3, :3]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
    return {
        "final_m": float(err[-1]),
        "ate_rmse_m": float(np.sqrt(np.mean(err**2))),
        "path_m": path,
        "drift_pct": float(100 * err[-1] / path) if path > 0 else 0.0,
        "final_rot_deg": angle,
    }
