"""Domain randomisation of the synthetic world: per-flight draws of sensor, flight and terrain settings.

A preset with a `Randomisation` (the registered `<preset>-dr` variants, lzbench.sim.presets) draws,
for every sequence (one flight over one terrain draw), from the ranges below:

  intensity_gain        log-uniform   per flight: reported intensity x gain (an uncalibrated receiver)
  intensity_offset      uniform       per flight: + offset (a dark-current / AGC bias), then clipped to [0, 1]
  reflectance_spread    log-normal    per material and flight: reflectance x exp(N(0, spread)) (wet,
                                      aged, dry, painted surfaces of the same type)
  altitude_scale        uniform       factor on the part's altitude, capped at 0.8 x the sensor's range
                                      gate (hence point density: ~1 / altitude^2 for a spinning VLP-16,
                                      ~1 / altitude for a fixed-FOV scanner)
  speed_scale           uniform       factor on the part's speed (density ~1 / speed)
  range_noise_m         uniform       the sensor's 1-sigma range noise (m), replaces the datasheet's
  dropout               uniform       share of returns randomly lost (replaces the 0.5 % default)
  pose_drift_per_100m   uniform       SLAM-like random-walk drift of the written poses (m per sqrt(100 m)
                                      flown), with yaw drift and jitter in proportion
  terrain_roughness_m   uniform       std of a ~1 m micro-relief added to the bare terrain
  terrain_slope_deg     uniform       tilt of the whole scene, in a uniform random direction

The draws are a function of (preset, scale, seed, sequence) alone: each sequence draws from its own
generator, seeded from the sequence's key and a stream number no other part of the generator uses, so
a randomised preset is as deterministic as a plain one, and turning randomisation off leaves every
other random stream (scenes, scans) as it is. The values drawn are recorded in dataset.json
(`randomisation.ranges` once, each sequence's `randomisation` draw).

The terrain edit (`apply_terrain`) runs after the part's layout and before the ground truth, so the
labels follow the edited surface: a tilt steeper than the preset's slope limit, or micro-relief
rougher than its roughness limit, turns landable ground into non-LZ as it should. Water stays level:
each connected water body is lowered by the smallest tilt under it (and gets no micro-relief), so a
pond never rises above its banks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from lzbench.sim.materials import KIND, MATERIALS, REFLECTANCE, WATER
from lzbench.sim.scene import Scene, smooth_noise

# the generator's random streams per sequence: 1 scene layout, 2 scans, 3 pose noise (generate.py);
# these two are the randomisation's own
STREAM_DRAW = 7
STREAM_TERRAIN = 8
ROUGHNESS_WAVELENGTH_M = 1.0


@dataclass(frozen=True)
class Randomisation:
    """The ranges drawn from (see the module docstring); a (lo, hi) pair per setting."""

    intensity_gain: tuple[float, float] = (0.33, 3.0)
    intensity_offset: tuple[float, float] = (-0.02, 0.05)
    reflectance_spread: float = 0.25
    altitude_scale: tuple[float, float] = (0.75, 1.35)
    speed_scale: tuple[float, float] = (0.7, 1.4)
    range_noise_m: tuple[float, float] = (0.01, 0.08)
    dropout: tuple[float, float] = (0.0, 0.15)
    pose_drift_per_100m: tuple[float, float] = (0.0, 0.5)
    terrain_roughness_m: tuple[float, float] = (0.0, 0.04)
    terrain_slope_deg: tuple[float, float] = (0.0, 3.0)

    def describe(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    def draw(self, seed_key: tuple[int, ...]) -> Draw:
        """One flight's settings, from the sequence's own generator (the order of the draws is fixed)."""
        rng = np.random.default_rng([*seed_key, STREAM_DRAW])
        lg = np.log(self.intensity_gain)
        return Draw(
            intensity_gain=float(np.exp(rng.uniform(*lg))),
            intensity_offset=float(rng.uniform(*self.intensity_offset)),
            reflectance_factor=tuple(
                float(f) for f in np.exp(rng.normal(0.0, self.reflectance_spread, len(MATERIALS)))
            ),
            altitude_scale=float(rng.uniform(*self.altitude_scale)),
            speed_scale=float(rng.uniform(*self.speed_scale)),
            range_noise_m=float(rng.uniform(*self.range_noise_m)),
            dropout=float(rng.uniform(*self.dropout)),
            pose_drift_per_100m=float(rng.uniform(*self.pose_drift_per_100m)),
            terrain_roughness_m=float(rng.uniform(*self.terrain_roughness_m)),
            terrain_slope_deg=float(rng.uniform(*self.terrain_slope_deg)),
            terrain_slope_azimuth_deg=float(rng.uniform(0.0, 360.0)),
        )


@dataclass(frozen=True)
class Draw:
    """One sequence's randomised settings."""

    intensity_gain: float
    intensity_offset: float
    reflectance_factor: tuple[float, ...]  # one per entry of materials.MATERIALS, in that order
    altitude_scale: float
    speed_scale: float
    range_noise_m: float
    dropout: float
    pose_drift_per_100m: float
    terrain_roughness_m: float
    terrain_slope_deg: float
    terrain_slope_azimuth_deg: float

    def reflectance(self) -> np.ndarray:
        """(256,) reflectance table indexed by material id, each material scaled by its factor."""
        table = REFLECTANCE.copy()
        for m, f in zip(MATERIALS, self.reflectance_factor):
            table[m.id] = m.reflectance * f
        return table

    def pose_noise(self) -> dict[str, float]:
        """Keyword arguments of lzbench.sim.flight.apply_pose_noise: drift as drawn, yaw drift, jitter
        in proportion to the defaults (0.3 m -> 0.2 deg per 100 m, 2 cm and 0.05 deg jitter)."""
        k = self.pose_drift_per_100m / 0.3
        return {
            "drift_per_100m": self.pose_drift_per_100m,
            "yaw_drift_deg_per_100m": 0.2 * k,
            "jitter_m": 0.02 * k,
            "jitter_deg": 0.05 * k,
        }

    def describe(self) -> dict:
        d = {k: round(v, 6) for k, v in asdict(self).items() if k != "reflectance_factor"}
        d["reflectance_factor"] = {m.name: round(f, 4) for m, f in zip(MATERIALS, self.reflectance_factor)}
        return d


def apply_terrain(scene: Scene, draw: Draw, seed_key: tuple[int, ...]) -> None:
    """Tilt the scene and roughen its bare terrain, in place (see the module docstring)."""
    rng = np.random.default_rng([*seed_key, STREAM_TERRAIN])
    ny, nx = scene.shape
    water = KIND[scene.material] == WATER
    bare = (scene.height <= scene.ground + 0.05) & ~water
    if draw.terrain_roughness_m > 0:
        bumps = smooth_noise(scene.shape, scene.res, ROUGHNESS_WAVELENGTH_M, draw.terrain_roughness_m, rng)
        bumps[water] = 0.0
        scene.ground += bumps
        scene.height[bare] += bumps[bare]  # objects (roofs, crowns, cars) keep their tops
    if draw.terrain_slope_deg > 0:
        az = np.radians(draw.terrain_slope_azimuth_deg)
        g = np.tan(np.radians(draw.terrain_slope_deg))
        x = (np.arange(nx) * scene.res)[None, :]
        y = (np.arange(ny) * scene.res)[:, None]
        tilt = g * (x * np.cos(az) + y * np.sin(az))
        tilt = np.broadcast_to(tilt, scene.shape).copy()
        tilt -= float(np.median(tilt))
        if water.any():
            lab, n = ndimage.label(water)
            low = np.asarray(ndimage.minimum(tilt, lab, index=np.arange(1, n + 1)), np.float64)
            tilt[water] = low[lab[water] - 1]
        scene.height += tilt
        scene.ground += tilt
        scene.crown_base += tilt.astype(np.float32)


__all__ = ["Randomisation", "Draw", "apply_terrain"]
