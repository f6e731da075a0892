"""CENet's training augmentation on point clouds (docs/reference.md §1.3), vectorised numpy.

The reference (parser L166-174, laserscan L94-133) switches augmentation on for half the samples;
inside that branch translation, the y-flip and the z-rotation each happen with probability 0.5 and
point dropping always happens, with a fraction drawn from U(0, 0.5). Applied in the reference's
order: drop, flip, translate, rotate. Every probability and range is a named option.

Quirks kept as options:
- `drop_with_replacement=True` (reference): the indices to drop are drawn with replacement from
  [0, N-1), so fewer distinct points go than the fraction says and the last point is never dropped.
  False drops exactly round(fraction * N) distinct points.
- The rotation angle is N(0, 90 deg), not uniform.

One addition of lzbench, off by default (`p_partial=0`, the reference): a **partial-map crop**. An
in-flight Algorithm-1 crop holds only what is mapped so far, so near the aircraft's track it is cut
off along one side (on the synthetic presets' validation crops the mapped part spans 36-100 m of
the 100 m box), while random training crops of the finished map are always full. With probability
`p_partial` a training sample keeps only the points within a fraction ~ U(partial_keep) of its
extent along a random axis, from a random side, before the other steps.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from lzbench.types import PointCloud


@dataclass(frozen=True)
class AugmentConfig:
    p_augment: float = 0.5  # probability that a sample is augmented at all
    p_translate: float = 0.5
    translate_x: tuple[float, float] = (-5.0, 5.0)  # metres, uniform
    translate_y: tuple[float, float] = (-3.0, 3.0)
    translate_z: tuple[float, float] = (-1.0, 0.0)
    p_flip: float = 0.5  # y -> -y
    p_rotate: float = 0.5
    rotate_std_deg: float = 90.0  # angle about z ~ N(0, std)
    drop_max: float = 0.5  # fraction dropped ~ U(0, drop_max), whenever a sample is augmented
    drop_with_replacement: bool = True
    p_partial: float = 0.0  # lzbench: cut to a partial-map crop (module docstring); 0 = the reference
    partial_keep: tuple[float, float] = (0.35, 1.0)  # kept fraction of the extent, uniform

    def as_dict(self) -> dict:
        return asdict(self)


NO_AUGMENT = AugmentConfig(p_augment=0.0)


def drop_points_index(n: int, fraction: float, rng: np.random.Generator, with_replacement: bool = True) -> np.ndarray:
    """Indices of the points kept after dropping `fraction` of `n` points."""
    count = int(n * fraction)
    keep = np.ones(n, dtype=bool)
    if count and n > 1:
        if with_replacement:
            keep[rng.integers(0, n - 1, size=count)] = False
        else:
            keep[rng.choice(n, size=min(count, n - 1), replace=False)] = False
    return np.flatnonzero(keep)


def rotation_z(angle_deg: float) -> np.ndarray:
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def partial_crop_index(xyz: np.ndarray, rng: np.random.Generator, keep_range: tuple[float, float]) -> np.ndarray:
    """Indices of the points within a kept fraction of the extent along x or y, from one side."""
    axis, from_low = int(rng.integers(0, 2)), bool(rng.integers(0, 2))
    v = xyz[:, axis]
    lo, hi = float(v.min()), float(v.max())
    cut = rng.uniform(*keep_range) * (hi - lo)
    keep = v <= lo + cut if from_low else v >= hi - cut
    return np.flatnonzero(keep)


def augment_xyz(
    xyz: np.ndarray, rng: np.random.Generator, config: AugmentConfig = AugmentConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """(augmented xyz, index of the kept input points). xyz keeps its dtype."""
    n = len(xyz)
    base = np.arange(n)
    if config.p_partial > 0 and n and rng.random() < config.p_partial:
        base = partial_crop_index(xyz, rng, config.partial_keep)
        xyz, n = xyz[base], len(base)
    if rng.random() >= config.p_augment:
        return xyz, base
    do_translate = rng.random() < config.p_translate
    do_flip = rng.random() < config.p_flip
    do_rotate = rng.random() < config.p_rotate
    keep = drop_points_index(n, rng.uniform(0.0, config.drop_max), rng, config.drop_with_replacement)
    out = xyz[keep].astype(np.float64)
    keep = base[keep]
    if do_flip:
        out[:, 1] = -out[:, 1]
    if do_translate:
        out += np.array(
            [rng.uniform(*config.translate_x), rng.uniform(*config.translate_y), rng.uniform(*config.translate_z)]
        )
    if do_rotate:
        out = out @ rotation_z(rng.normal(0.0, config.rotate_std_deg)).T
    return out.astype(xyz.dtype), keep


def augment_cloud(cloud: PointCloud, rng: np.random.Generator, config: AugmentConfig = AugmentConfig()) -> PointCloud:
    """The cloud with augmented xyz; dropped points leave every per-point field (labels included)."""
    xyz, keep = augment_xyz(cloud.xyz, rng, config)
    if len(keep) == len(cloud) and xyz is cloud.xyz:
        return cloud
    return cloud.subset(keep).with_fields(xyz=xyz)
