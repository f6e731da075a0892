"""Flights: trajectories with altitude, speed, heading and attitude, sampled as odometry poses.

A flight plan is a dense path (survey lines, a loop, an approach and hover, a straight pass) flown
at a set speed. It is sampled at the odometry rate (10 Hz, one key pose per scan start); between
two keys the body moves linearly and turns by slerp, which is also how lzbench.pipeline.mapping
interpolates poses for motion compensation, so a noise-free map is exact.

Attitude: heading follows the path; roll is the coordinated-turn bank atan(v^2 kappa / g); pitch is
the nose-down tilt a multirotor or helicopter needs to hold forward speed (about 1 degree per m/s
[guess], capped), zero in a hover. Body frame: x forward, y left, z up; world: z up.

`pose_noise` imitates SLAM error on the *written* poses (the scans are simulated with the true
ones): a random-walk drift proportional to distance flown plus white jitter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

G = 9.81


@dataclass
class Trajectory:
    times: np.ndarray  # (K,) key times (s), one per scan start, plus one after the last scan
    positions: np.ndarray  # (K, 3) body origin in the scene-local frame
    rotations: Rotation  # (K,) body-to-world

    def __len__(self) -> int:
        return len(self.times)

    def interpolate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body positions (N, 3) and rotation matrices (N, 3, 3) at times t: linear in position,
        slerp in rotation, R(t) = R_k exp(s log(R_k^T R_k+1)), between the two keys around t."""
        t = np.clip(np.asarray(t, np.float64), self.times[0], self.times[-1])
        pos = np.stack([np.interp(t, self.times, self.positions[:, a]) for a in range(3)], axis=1)
        k = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        s = (t - self.times[k]) / (self.times[k + 1] - self.times[k])
        if self._rel is None:
            self._mats = self.rotations.as_matrix()
            self._rel = (self.rotations[:-1].inv() * self.rotations[1:]).as_rotvec()
        rv = self._rel[k] * s[:, None]
        return pos, self._mats[k] @ rodrigues(rv)

    _rel: np.ndarray | None = None
    _mats: np.ndarray | None = None

    def rotate_in_scan(self, k: int, s: np.ndarray, body_vectors: np.ndarray) -> np.ndarray:
        """Body vectors (N, 3) of rays fired at fractions s (N,) of the interval from key k to k+1,
        rotated to world: R_k exp(s log(R_k^T R_k+1)) v, without building N matrices."""
        if self._rel is None:
            self._mats = self.rotations.as_matrix()
            self._rel = (self.rotations[:-1].inv() * self.rotations[1:]).as_rotvec()
        w = self._rel[k]
        theta = float(np.linalg.norm(w))
        v = body_vectors
        if theta > 1e-12:
            axis = w / theta
            a = s[:, None] * theta
            cos_a, sin_a = np.cos(a), np.sin(a)
            v = v * cos_a + np.cross(axis, v) * sin_a + np.outer(v @ axis, axis) * (1 - cos_a)
        return v @ self._mats[k].T

    def sensor_poses(self, mount: np.ndarray, lever_arm=(0.0, 0.0, -0.2)) -> np.ndarray:
        """(K, 4, 4) sensor-to-world (scene-local) poses at the key times."""
        R = self.rotations.as_matrix() @ mount
        out = np.tile(np.eye(4), (len(self), 1, 1))
        out[:, :3, :3] = R
        out[:, :3, 3] = self.positions + self.rotations.apply(np.asarray(lever_arm, np.float64))
        return out

    @property
    def speed(self) -> np.ndarray:
        return np.linalg.norm(np.diff(self.positions, axis=0), axis=1) / np.diff(self.times)


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of rotation vectors (vectorised Rodrigues formula)."""
    theta = np.linalg.norm(rotvec, axis=1)
    small = theta < 1e-12
    k = rotvec / np.where(small, 1.0, theta)[:, None]
    K = np.zeros((len(rotvec), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    st, ct = np.sin(theta)[:, None, None], (1 - np.cos(theta))[:, None, None]
    return np.eye(3)[None] + st * K + ct * (K @ K)


# ---- paths (dense xy polylines at fixed spacing, z separately) ----------------------------------
def survey_path(
    start_xy, heading_deg: float, line_length: float, spacing: float, length: float, ds: float = 0.05
) -> np.ndarray:
    """Lawnmower lines `line_length` long, `spacing` apart, joined by half-circle turns, cut to
    `length` metres of path. Returns (M, 2) points ds apart."""
    per_line = line_length + np.pi * spacing / 2
    n_lines = int(np.ceil(length / per_line)) + 1
    s = np.arange(0.0, length + ds, ds)
    seg = np.minimum((s // per_line).astype(np.int64), n_lines - 1)
    r = s - seg * per_line
    on_line = r <= line_length
    direction = np.where(seg % 2 == 0, 1.0, -1.0)
    # along-track coordinate u and cross-track v in the survey frame
    u_line = np.where(direction > 0, r, line_length - r)
    phi = np.clip((r - line_length) / (spacing / 2), 0, np.pi)  # turn angle
    u_turn = np.where(direction > 0, line_length + (spacing / 2) * np.sin(phi), -(spacing / 2) * np.sin(phi))
    v_turn = seg * spacing + (spacing / 2) * (1 - np.cos(phi))
    u = np.where(on_line, u_line, u_turn)
    v = np.where(on_line, seg * spacing, v_turn)
    h = np.radians(heading_deg)
    c, si = np.cos(h), np.sin(h)
    return np.stack([start_xy[0] + u * c - v * si, start_xy[1] + u * si + v * c], axis=1)


def loop_path(centre_xy, radius: float, length: float, start_deg: float = 0.0, ds: float = 0.05) -> np.ndarray:
    """Counter-clockwise circle of `radius`, `length` metres of it (several turns if longer)."""
    s = np.arange(0.0, length + ds, ds)
    a = np.radians(start_deg) + s / radius
    return np.stack([centre_xy[0] + radius * np.cos(a), centre_xy[1] + radius * np.sin(a)], axis=1)


def line_path(start_xy, heading_deg: float, length: float, ds: float = 0.05) -> np.ndarray:
    s = np.arange(0.0, length + ds, ds)
    h = np.radians(heading_deg)
    return np.stack([start_xy[0] + s * np.cos(h), start_xy[1] + s * np.sin(h)], axis=1)


# ---- flying a path ------------------------------------------------------------------------------
def fly(
    path_xy: np.ndarray,
    altitude: np.ndarray | float,
    speed: float,
    n_scans: int,
    scan_period: float = 0.1,
    ground_z: float = 0.0,
    hover_s: float = 0.0,
    tilt_deg_per_mps: float = 1.0,
    max_tilt_deg: float = 12.0,
    ds: float = 0.05,
    max_bank_deg: float | None = None,
) -> Trajectory:
    """Fly `path_xy` (dense, ds apart) at `speed` and `altitude` above `ground_z` for `n_scans` scans.

    The path is flown from its start; if it is too short the vehicle hovers at its end (an
    approach-and-hover when `hover_s` is set or the path simply ends). Key poses are at every scan
    start and one more at the end of the last scan. `max_bank_deg` caps the roll (an aircraft's
    survey turns are flown wider than the lines' spacing; the simulated path keeps its turn, the
    attitude stays what a pilot would fly); `tilt_deg_per_mps=0` flies level (a fixed-wing aircraft).
    """
    times = np.arange(n_scans + 1) * scan_period
    s_path = np.arange(len(path_xy)) * ds
    s = np.minimum(speed * times, s_path[-1])
    x = np.interp(s, s_path, path_xy[:, 0])
    y = np.interp(s, s_path, path_xy[:, 1])
    alt = np.broadcast_to(np.asarray(altitude, np.float64), (len(path_xy),))
    z = ground_z + np.interp(s, s_path, alt)
    # heading, curvature from the dense path (central differences), evaluated at s
    tang = np.gradient(path_xy, ds, axis=0)
    heading = np.unwrap(np.arctan2(tang[:, 1], tang[:, 0]))
    curv = np.gradient(heading, ds)
    yaw = np.interp(s, s_path, heading)
    kappa = np.interp(s, s_path, curv)
    moving = (speed * times < s_path[-1]).astype(np.float64)
    v = speed * moving
    roll = np.arctan(v * v * kappa / G)  # bank into the turn (positive kappa = left turn = roll left)
    if max_bank_deg is not None:
        roll = np.clip(roll, -np.radians(max_bank_deg), np.radians(max_bank_deg))
    pitch = np.radians(np.minimum(tilt_deg_per_mps * v, max_tilt_deg))  # nose down: +pitch about y
    # body-to-world: yaw about z, then pitch about y (nose down is positive rotation about +y for a
    # forward-x, left-y, up-z body), then roll about x (left wing down is negative roll)
    rot = Rotation.from_euler("ZYX", np.stack([yaw, pitch, -roll], axis=1))
    return Trajectory(times=times, positions=np.stack([x, y, z], axis=1), rotations=rot)


def apply_pose_noise(
    poses: np.ndarray,
    rng: np.random.Generator,
    drift_per_100m: float = 0.3,
    yaw_drift_deg_per_100m: float = 0.2,
    jitter_m: float = 0.02,
    jitter_deg: float = 0.05,
) -> np.ndarray:
    """Imitate SLAM error: drift growing as a random walk with distance flown, plus white jitter."""
    poses = np.array(poses, np.float64)
    step = np.r_[0.0, np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)]
    scale = np.sqrt(step / 100.0)
    drift = np.cumsum(rng.standard_normal((len(poses), 3)) * scale[:, None] * drift_per_100m, axis=0)
    yaw = np.cumsum(rng.standard_normal(len(poses)) * scale * np.radians(yaw_drift_deg_per_100m))
    jit_r = Rotation.from_rotvec(rng.standard_normal((len(poses), 3)) * np.radians(jitter_deg))
    # (N, 1), not (N,): scipy >= 1.17 reads a flat array for one axis as one rotation's angles
    yaw_r = Rotation.from_euler("z", yaw[:, None])
    out = poses.copy()
    out[:, :3, :3] = (yaw_r * jit_r).as_matrix() @ poses[:, :3, :3]
    out[:, :3, 3] = poses[:, :3, 3] + drift + rng.standard_normal((len(poses), 3)) * jitter_m
    return out
