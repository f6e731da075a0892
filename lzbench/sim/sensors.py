"""LiDAR sensor models: what each firing looks like in the sensor frame, and when it fires.

Velodyne VLP-16 [facts: ../shared/reference/sensors-and-ground-truth.md 2.1, from ros-drivers
VLP16db.yaml]: 16 lasers in firing order with elevations -15, +1, -13, ... +15 degrees and vertical
offsets; one laser every 2.304 us, a 16-laser sequence every 55.296 us; the azimuth of each firing
is interpolated from its time (the ros-drivers formula, at the set rpm). A scan is one revolution;
it holds the whole firing sequences that fit in it (1808 at 600 rpm = 28,928 firings, under the
28,935 the firing rate allows: the sensor's 25 us remainder is left out rather than split).
Sensor frame: x forward, y left, z up (spin axis); azimuth turns clockwise seen from above.
`ring` is the ROS convention, lasers numbered by elevation (0 = -15 deg); `laser` is the firing order.

Livox Avia [facts: same file 2.2]: a three-prism Risley scanner (wedge angles 30.8856, 29.7735,
3.1351 degrees; rotor rates -131.5463, 40.8032, 213.1611 Hz; n = 1.51) with 6 channels whose beams
enter slightly apart, 6 x 40 kHz = 240,000 pts/s. Each prism has an inclined face whose normal
turns with the rotor and a flat face normal to the axis; the beam is refracted by the vector form of
Snell's law at each face in turn (entering by the inclined face, which is what gives the
datasheet FOV). The prisms never return to the same relative phase, so the rosette fills in
over successive frames as the real one does. Sensor frame: x along the
optical axis, y left, z up; the pattern's 77 degree extent is vertical (FOV 70.4 H x 77.2 V), and
the few rays the thin-prism model sends past the datasheet's box are dropped.

ALS (`ALSScanner`): an airborne laser scanner with an oscillating mirror sweeping one beam across
the track at 300-1500 m above ground (see the class).

Each model returns `Firings`: per-firing time (s from the scan start), unit direction and beam
origin in the sensor frame, and the channel ids. Mounting (sensor to body) is a separate rotation,
`mount_rpy_deg`, so any tilt can be simulated (MUN-FRL's mount is not documented; a drone's VLP-16
is usually tilted down or spun about a horizontal axis).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

VLP16_ELEVATIONS_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], np.float64)
VLP16_VERT_OFFSET_M = (
    np.array([11.2, -0.7, 9.7, -2.2, 8.1, -3.7, 6.6, -5.1, 5.1, -6.6, 3.7, -8.1, 2.2, -9.7, 0.7, -11.2], np.float64)
    * 1e-3
)
VLP16_FIRING_DT = 2.304e-6
VLP16_SEQUENCE_DT = 55.296e-6
# ring (by elevation, 0 = lowest) of each laser id (firing order)
VLP16_RING = np.argsort(np.argsort(VLP16_ELEVATIONS_DEG)).astype(np.uint16)

AVIA_PRISMS = ((30.8856, -131.5463), (29.7735, 40.8032), (3.1351, 213.1611))  # (wedge deg, rotor Hz)
AVIA_CHANNEL_X = (-0.05216, -0.03238, -0.01080, 0.01080, 0.03238, 0.05301)
AVIA_INDEX = 1.51


@dataclass
class Firings:
    time: np.ndarray  # (N,) float64 s from the scan start
    direction: np.ndarray  # (N, 3) float64 unit, sensor frame
    origin: np.ndarray  # (N, 3) float64 beam origin, sensor frame
    channel: np.ndarray  # (N,) uint16 ring (VLP-16) or line (Avia)

    def __len__(self) -> int:
        return len(self.time)


def rpy_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll), angles in degrees."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class SensorBase:
    name: str = ""
    max_range_m: float = 100.0  # hard limit of the range gate
    range_at_10pct_m: float = 100.0  # detection range for a 10 % diffuse target at normal incidence
    min_range_m: float = 1.0
    range_noise_m: float = 0.03
    return_mode: str = "strongest"  # strongest | last | dual | all (vegetation gives several)
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    intensity_range_exponent: float = 0.3  # residual range dependence after the sensor's calibration

    @property
    def scan_rate_hz(self) -> float:
        return 10.0

    @property
    def scan_period(self) -> float:
        return 1.0 / self.scan_rate_hz

    @property
    def mount(self) -> np.ndarray:
        return rpy_matrix(*self.mount_rpy_deg)

    def describe(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    def firings(self, scan_start: float) -> Firings:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass(frozen=True)
class VLP16(SensorBase):
    name: str = "vlp16"
    rpm: float = 600.0
    max_range_m: float = 100.0
    range_at_10pct_m: float = 100.0
    range_noise_m: float = 0.03
    return_mode: str = "dual"  # the VLP-16 offers strongest, last or dual

    @property
    def scan_rate_hz(self) -> float:
        return self.rpm / 60.0

    @property
    def sequences_per_scan(self) -> int:
        return int(np.floor(self.scan_period / VLP16_SEQUENCE_DT + 1e-9))

    @property
    def azimuth_step_deg(self) -> float:
        return self.rpm / 60.0 * 360.0 * VLP16_SEQUENCE_DT

    def firings(self, scan_start: float = 0.0) -> Firings:
        """One revolution: laser k of sequence f fires at f * 55.296 us + k * 2.304 us."""
        nseq = self.sequences_per_scan
        t = (np.arange(nseq)[:, None] * VLP16_SEQUENCE_DT + np.arange(16)[None, :] * VLP16_FIRING_DT).ravel()
        laser = np.tile(np.arange(16), nseq)
        az = 2 * np.pi * self.rpm / 60.0 * t  # each scan starts at azimuth 0 (one revolution per scan)
        el = np.radians(VLP16_ELEVATIONS_DEG[laser])
        ce = np.cos(el)
        direction = np.stack([ce * np.cos(az), -ce * np.sin(az), np.sin(el)], axis=1)
        origin = np.zeros((len(t), 3))
        origin[:, 2] = VLP16_VERT_OFFSET_M[laser]
        return Firings(time=t, direction=direction, origin=origin, channel=VLP16_RING[laser])


def _refract(d: np.ndarray, n: np.ndarray, eta: float) -> np.ndarray:
    """Vector Snell's law: unit d through a surface with unit normal n (any orientation), with
    eta = n_from / n_to. Total internal reflection does not occur at these angles."""
    cos_i = -(d * n).sum(axis=1, keepdims=True)
    n = np.where(cos_i < 0, -n, n)
    cos_i = np.abs(cos_i)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    out = eta * d + (eta * cos_i - np.sqrt(np.maximum(k, 0.0))) * n
    return out / np.linalg.norm(out, axis=1, keepdims=True)


@dataclass(frozen=True)
class LivoxAvia(SensorBase):
    name: str = "avia"
    channels: int = 6
    channel_rate_hz: float = 40_000.0
    max_range_m: float = 450.0
    range_at_10pct_m: float = 190.0
    range_noise_m: float = 0.02
    return_mode: str = "strongest"  # 240,000 pts/s is the single-return rate
    fov_h_deg: float = 70.4
    fov_v_deg: float = 77.2
    prisms: tuple = AVIA_PRISMS
    refractive_index: float = AVIA_INDEX
    channel_x: tuple = AVIA_CHANNEL_X
    mount_rpy_deg: tuple[float, float, float] = (0.0, 90.0, 0.0)  # optical axis straight down
    frame_rate_hz: float = 10.0

    @property
    def scan_rate_hz(self) -> float:
        return self.frame_rate_hz

    @property
    def points_per_second(self) -> float:
        return self.channels * self.channel_rate_hz

    def directions_at(self, t_abs: np.ndarray, channel: np.ndarray) -> np.ndarray:
        """Beam directions (sensor frame) at absolute times for the given channels."""
        cx = np.asarray(self.channel_x)[channel]
        d = np.stack([cx, np.ones_like(cx), np.zeros_like(cx)], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        n = self.refractive_index
        flat = np.array([[0.0, -1.0, 0.0]])
        for wedge_deg, rotor_hz in self.prisms:
            a = np.radians(wedge_deg)
            phase = 2 * np.pi * rotor_hz * t_abs
            inclined = np.stack(
                [np.sin(phase) * np.sin(a), -np.full_like(phase, np.cos(a)), np.cos(phase) * np.sin(a)],
                axis=1,
            )
            # the beam enters through the inclined face and leaves through the flat one; this order
            # reproduces the datasheet FOV (77.1 x 70.5 deg), the reverse order would exceed 130 deg
            d = _refract(d, inclined, 1.0 / n)
            d = _refract(d, np.broadcast_to(flat, d.shape), n)
        # prism frame (beam along +y, wide pattern axis along x) -> sensor frame (x along the axis,
        # z up along the 77 degree extent)
        return np.stack([d[:, 1], -d[:, 2], d[:, 0]], axis=1)

    def angles(self, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal and vertical angles (degrees) of sensor-frame directions, as the FOV counts them."""
        x = direction[:, 0]
        return (
            np.degrees(np.arctan2(direction[:, 1], x)),
            np.degrees(np.arctan2(direction[:, 2], np.hypot(x, direction[:, 1]))),
        )

    def in_fov(self, direction: np.ndarray) -> np.ndarray:
        h, v = self.angles(direction)
        return (np.abs(h) <= self.fov_h_deg / 2) & (np.abs(v) <= self.fov_v_deg / 2) & (direction[:, 0] > 0)

    def firings(self, scan_start: float = 0.0) -> Firings:
        """The 0.1 s frame starting at absolute time `scan_start`: 6 channels x 4,000 rays, the channels
        interleaved by 1/240 kHz. The prism phases run on absolute time, so frames differ."""
        per_channel = int(round(self.channel_rate_hz * self.scan_period))
        j = np.repeat(np.arange(per_channel), self.channels)
        channel = np.tile(np.arange(self.channels), per_channel)
        t = j / self.channel_rate_hz + channel / self.points_per_second
        d = self.directions_at(scan_start + t, channel)
        keep = self.in_fov(d)
        return Firings(
            time=t[keep],
            direction=d[keep],
            origin=np.zeros((int(keep.sum()), 3)),
            channel=channel[keep].astype(np.uint16),
        )


@dataclass(frozen=True)
class ALSScanner(SensorBase):
    """An airborne laser scanner with an oscillating mirror (Leica ALS / Optech style): one beam
    swept across the track, at `pulse_rate_hz`, by a mirror oscillating `mirror_hz` times a second
    (two scan lines per period) over `fov_deg`. `pattern` "zigzag" is the linearised mirror (constant
    angular rate, the usual ALS setting), "sine" the free-running one (dense at the swath edges).
    The mirror phase runs on absolute time, so consecutive frames continue the pattern.

    Sensor frame: x forward (along the body's x), y left, z up; the beam at mirror angle a points
    (0, sin a, -cos a), so the mount is the identity: the scanner looks down through the floor.
    Ground point density ~ pulse_rate / (swath x speed), swath = 2 h tan(fov / 2): 100 kHz over a
    40 degree swath at 500 m and 50 m/s is 5.5 pts/m2 per strip, more under strip overlap and in
    vegetation (several returns per pulse).

    Intensity: the receiver's 16-bit amplitude (DN), uncalibrated: DN = rho_eff x energy x
    (intensity_ref_range_m / R)^2 x intensity_full_scale_dn, rounded and clipped to 0-65535, as a LAS
    file would hold it. What is stored is the project's common [0, 1] scale, DN /
    intensity_full_scale_dn clipped to 1: 1.0 is a 100 % diffuse target at the reference range
    (dataset.json `intensity` records the mapping). Returns: every return of a pulse ("all": crown,
    inside the crown, the ground beneath); the `rings` file holds each point's return number (1 = first).
    """

    name: str = "als"
    pulse_rate_hz: float = 100_000.0
    mirror_hz: float = 40.0
    fov_deg: float = 40.0
    pattern: str = "zigzag"
    max_range_m: float = 2500.0
    range_at_10pct_m: float = 1800.0
    min_range_m: float = 50.0
    range_noise_m: float = 0.025
    return_mode: str = "all"
    intensity_range_exponent: float = 2.0
    intensity_ref_range_m: float = 500.0
    intensity_full_scale_dn: int = 40_000
    frame_rate_hz: float = 10.0

    # the `rings` channel holds the return number (generate.simulate reads this)
    ring_is_return_number = True

    @property
    def scan_rate_hz(self) -> float:
        return self.frame_rate_hz

    @property
    def rays_per_scan(self) -> int:
        return int(round(self.pulse_rate_hz * self.scan_period))

    def mirror_angle(self, t_abs: np.ndarray) -> np.ndarray:
        """Across-track mirror angle (radians) at absolute times."""
        half = np.radians(self.fov_deg) / 2
        phase = np.mod(np.asarray(t_abs, np.float64) * self.mirror_hz, 1.0)
        if self.pattern == "zigzag":
            return half * (4.0 * np.abs(phase - 0.5) - 1.0)
        if self.pattern == "sine":
            return half * np.sin(2 * np.pi * phase)
        raise ValueError(f"unknown ALS scan pattern {self.pattern!r}: expected 'zigzag' or 'sine'")

    def firings(self, scan_start: float = 0.0) -> Firings:
        n = self.rays_per_scan
        t = np.arange(n) / self.pulse_rate_hz
        a = self.mirror_angle(scan_start + t)
        direction = np.stack([np.zeros(n), np.sin(a), -np.cos(a)], axis=1)
        return Firings(time=t, direction=direction, origin=np.zeros((n, 3)), channel=np.zeros(n, np.uint16))


SENSORS = {"vlp16": VLP16, "avia": LivoxAvia, "als": ALSScanner}


def make_sensor(name: str, **overrides) -> SensorBase:
    cls = SENSORS[name]
    return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in overrides.items()})


__all__ = ["VLP16", "LivoxAvia", "ALSScanner", "Firings", "make_sensor", "rpy_matrix", "SENSORS"]
