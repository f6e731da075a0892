"""Perturbed copies of evaluation clouds, for generalisation sweeps (`lzbench sweep`, docs/sweeps.md).

Pure, vectorised functions PointCloud -> PointCloud; the input cloud is never modified, and every
per-point field (labels, materials, intensity, time, ring) stays aligned with the points.

- `subsample(cloud, fraction, seed)`: point density. Keeps round(fraction * N) points (at least one
  of a non-empty cloud), drawn without replacement, in their original order. The draw is one
  seeded permutation, so for one seed the cloud at 0.25 is a subset of the cloud at 0.5.
- `range_noise(cloud, sigma_m, seed, sensor=None)`: Gaussian noise of standard deviation sigma_m
  along each point's ray from the sensor (a range error, as a LiDAR makes it), see `ray_directions`.
  For one seed the unit normal draws are the same whatever sigma, so the sweep's noise levels are
  scaled copies of one another.
- `intensity_gain(cloud, gain)`: intensity times gain, clipped to the common [0, 1] scale
  (`lzbench.types.PointCloud`); a cloud without intensity is returned unchanged.

A seed is anything `numpy.random.default_rng` takes (an int, a sequence of ints, a Generator).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lzbench.types import PointCloud

INTENSITY_RANGE = (0.0, 1.0)  # the common intensity scale of lzbench clouds (lzbench.types)
NADIR = np.array([0.0, 0.0, 1.0])  # the ray direction used when no sensor position is known

# the cloud perturbations, as sweep.json names them, with the values issue 14 asks for;
# the identity value of each is part of its list (the unperturbed baseline of the curve)
CLOUD_VALUES: dict[str, tuple[float, ...]] = {
    "density": (1.0, 0.5, 0.25, 0.1),
    "range_noise_m": (0.0, 0.02, 0.05, 0.10),
    "intensity_gain": (0.1, 1.0, 10.0),
}
IDENTITY: dict[str, float] = {"density": 1.0, "range_noise_m": 0.0, "intensity_gain": 1.0}
# every perturbation of a sweep (`lzbench sweep --perturb`): command-line name -> sweep.json name. The
# sensor swap is no function of a cloud: the runner scores the dataset generated with another sensor
# (lzbench.runner.sweep.sensor_dataset)
SENSOR = "sensor"
NAMES: dict[str, str] = {
    "density": "density",
    "range_noise": "range_noise_m",
    "intensity_gain": "intensity_gain",
    "sensor": SENSOR,
}
DEFAULT_VALUES: dict[str, tuple[float | str, ...]] = {**CLOUD_VALUES, SENSOR: ("vlp16", "avia", "als")}


def subsample(cloud: PointCloud, fraction: float, seed: Any = 0) -> PointCloud:
    """A seeded random share `fraction` (0 < fraction <= 1) of the cloud's points, fields kept in step."""
    fraction = float(fraction)
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"density fraction must be in (0, 1], got {fraction}")
    n = len(cloud)
    if fraction == 1.0 or n == 0:
        return cloud.subset(np.arange(n))
    k = max(1, int(round(fraction * n)))
    order = np.random.default_rng(seed).permutation(n)
    return cloud.subset(np.sort(order[:k]))


def ray_directions(xyz: np.ndarray, sensor: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) unit vectors from the sensor to each point, in the cloud's frame (float64).

    sensor None: no sensor position known, every ray is vertical (NADIR: the airborne approximation,
    exact below a nadir-looking sensor, off by the scan angle elsewhere). sensor (3,): one position
    (a raw scan in its sensor frame has it at the origin). sensor (M, 3): positions along a
    trajectory; each point's ray comes from the nearest of them (for a scanner on a moving platform,
    the position closest to a point is about where it was scanned from). A point at its sensor
    position gets NADIR.
    """
    xyz = np.asarray(xyz, np.float64)
    if sensor is None:
        return np.broadcast_to(NADIR, xyz.shape).copy()
    s = np.asarray(sensor, np.float64)
    if s.ndim == 1:
        if s.shape != (3,):
            raise ValueError(f"a sensor position must have shape (3,), got {s.shape}")
        rays = xyz - s
    else:
        if s.ndim != 2 or s.shape[1] != 3 or len(s) == 0:
            raise ValueError(f"sensor positions must have shape (M, 3) with M >= 1, got {s.shape}")
        if len(s) == 1:
            rays = xyz - s[0]
        else:
            from scipy.spatial import cKDTree

            _, nearest = cKDTree(s).query(xyz, k=1)
            rays = xyz - s[nearest]
    norm = np.linalg.norm(rays, axis=1, keepdims=True)
    ok = norm[:, 0] > 1e-9
    out = np.broadcast_to(NADIR, xyz.shape).copy()
    out[ok] = rays[ok] / norm[ok]
    return out


def range_noise(cloud: PointCloud, sigma_m: float, seed: Any = 0, sensor: np.ndarray | None = None) -> PointCloud:
    """Each point moved along its ray by a N(0, sigma_m^2) range error (`ray_directions` for `sensor`)."""
    sigma_m = float(sigma_m)
    if not (np.isfinite(sigma_m) and sigma_m >= 0.0):
        raise ValueError(f"range noise sigma must be a finite number >= 0, got {sigma_m}")
    out = cloud.subset(np.arange(len(cloud)))
    if sigma_m == 0.0 or len(cloud) == 0:
        return out
    xyz = np.asarray(cloud.xyz, np.float64)
    step = np.random.default_rng(seed).standard_normal(len(xyz)) * sigma_m
    out.xyz = (xyz + ray_directions(xyz, sensor) * step[:, None]).astype(cloud.xyz.dtype)
    return out


def intensity_gain(cloud: PointCloud, gain: float) -> PointCloud:
    """Intensity scaled by `gain` (> 0) and clipped to INTENSITY_RANGE."""
    gain = float(gain)
    if not (np.isfinite(gain) and gain > 0.0):
        raise ValueError(f"intensity gain must be a finite number > 0, got {gain}")
    out = cloud.subset(np.arange(len(cloud)))
    if cloud.intensity is not None and gain != 1.0:
        scaled = np.asarray(cloud.intensity, np.float64) * gain
        out.intensity = np.clip(scaled, *INTENSITY_RANGE).astype(cloud.intensity.dtype)
    return out


def perturb(
    cloud: PointCloud, perturbation: str, value: float, seed: Any = 0, sensor: np.ndarray | None = None
) -> PointCloud:
    """One cloud perturbation by its sweep.json name (a key of CLOUD_VALUES); `sensor` for range noise."""
    if perturbation == "density":
        return subsample(cloud, value, seed)
    if perturbation == "range_noise_m":
        return range_noise(cloud, value, seed, sensor)
    if perturbation == "intensity_gain":
        return intensity_gain(cloud, value)
    raise ValueError(f"unknown cloud perturbation {perturbation!r}; known: {', '.join(CLOUD_VALUES)}")
