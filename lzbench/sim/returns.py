"""From ray hits to what the sensor reports: returns, dropouts, intensity, range noise.

Model [guess, after ../shared/reference/sensors-and-ground-truth.md 2.4]:
  - diffuse (solid) surfaces: effective reflectance rho_eff = rho * cos(incidence); detected if the
    range is within the sensor's detection range for rho_eff, R_det = R_10 * sqrt(rho_eff / 0.1)
    (the extended-target lidar equation, R_10 being the range for a 10 % target), capped by the
    range gate; 0.5 % random dropouts;
  - water is specular: a glint (bright, saturated) when the incidence is within a few degrees of
    the normal, otherwise the pulse is mostly lost (2 % weak returns remain);
  - vegetation splits the pulse: a return from the crown surface, sometimes one from inside the
    crown, and with the material's penetration probability one from the ground beneath, each with
    part of the energy; the sensor's return mode keeps the strongest, the last, both, or all;
  - intensity in [0, 1] is rho_eff * energy * (10 m / R)^gamma times 8 % speckle (gamma small:
    the sensors report calibrated reflectivity); retro-reflective paint exceeds 100/255;
  - range noise is Gaussian along the beam (3 cm VLP-16, 2 cm Avia, 2.5 cm ALS);
  - the ALS scanner reports an uncalibrated 16-bit amplitude instead (~ 1 / R^2, see
    lzbench.sim.sensors.ALSScanner), kept on the common [0, 1] scale.
Every return keeps the firing it came from (time, ring/line) and its true world position, from
which the ground truth is looked up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lzbench.sim.materials import KIND, PENETRATION, REFLECTANCE, VEGETATION, WATER, mid
from lzbench.sim.raycast import Heightfield
from lzbench.sim.scene import Scene, bilinear
from lzbench.sim.sensors import SensorBase

GLINT_DEG = 3.0
WATER_FLOOR = 0.02
SPECKLE = 0.08
DROPOUT = 0.005
_ROOFS = np.zeros(256, bool)
_ROOFS[[mid("roof_flat"), mid("roof_pitched")]] = True


@dataclass
class Returns:
    firing: np.ndarray  # (M,) index of the firing each return belongs to
    range: np.ndarray  # (M,) measured range (with noise)
    world: np.ndarray  # (M, 3) true hit position, scene-local
    intensity: np.ndarray  # (M,) float32 in [0, 1]
    material: np.ndarray  # (M,) uint8
    return_number: np.ndarray | None = None  # (M,) uint16, 1 = the pulse's first kept return
    returns_of_pulse: np.ndarray | None = None  # (M,) uint16, returns kept of that pulse


def respond(
    scene: Scene,
    hf: Heightfield,
    sensor: SensorBase,
    origin: np.ndarray,
    direction: np.ndarray,
    t_hit: np.ndarray,
    rng: np.random.Generator,
    reflectance: np.ndarray | None = None,
    dropout: float = DROPOUT,
    intensity_gain: float = 1.0,
    intensity_offset: float = 0.0,
) -> Returns:
    """Returns for rays with first-surface distances `t_hit` (inf = nothing within range).

    `reflectance` (a (256,) table by material id), `dropout`, `intensity_gain` and
    `intensity_offset` are the domain-randomised settings of one flight (lzbench.sim.randomise); the
    defaults are the plain world's."""
    table = REFLECTANCE if reflectance is None else reflectance
    hit = np.flatnonzero(np.isfinite(t_hit))
    o, d, t = origin[hit], direction[hit], t_hit[hit]
    p = o + t[:, None] * d
    mat = scene.material_at(p[:, 0], p[:, 1])
    nrm = hf.normal_at(p[:, 0], p[:, 1])
    cos_i = np.clip(np.abs((nrm * d).sum(axis=1)), 1e-3, 1.0)
    # a steep hit in a cell that touches a roof is on the wall below the eaves
    wall = _ROOFS[mat] & (nrm[:, 2] < 0.5)
    mat = np.where(wall, mid("building_wall"), mat).astype(np.uint8)
    kind = KIND[mat]
    rho = table[mat]
    u = rng.random((len(hit), 6))

    parts_f, parts_t, parts_e, parts_m, parts_w = [], [], [], [], []

    # --- first-surface returns (all kinds) -------------------------------------------------------
    energy = np.ones(len(hit))
    keep = np.ones(len(hit), bool)
    is_water = kind == WATER
    theta = np.degrees(np.arccos(cos_i))
    glint = np.exp(-((theta / GLINT_DEG) ** 2))
    p_water = WATER_FLOOR + (1 - WATER_FLOOR) * glint
    keep &= ~is_water | (u[:, 0] < p_water)
    rho_eff = np.where(is_water, np.maximum(glint * 1.0, rho * cos_i), rho * cos_i)
    veg = kind == VEGETATION
    first_energy = np.where(veg, 0.3 + 0.6 * u[:, 1], 1.0)
    energy = first_energy
    parts_f.append(hit)
    parts_t.append(t)
    parts_e.append(rho_eff * energy)
    parts_m.append(mat)
    parts_w.append(p)
    keep_list = [keep]

    # --- vegetation: inside the crown and the ground beneath -------------------------------------
    v = np.flatnonzero(veg)
    if len(v):
        vi = hit[v]
        cb = scene.crown_base[
            np.clip(np.rint(p[v, 1] / scene.res).astype(np.int64), 0, scene.shape[0] - 1),
            np.clip(np.rint(p[v, 0] / scene.res).astype(np.int64), 0, scene.shape[1] - 1),
        ]
        down = np.maximum(-d[v, 2], 0.05)
        depth = np.maximum(p[v, 2] - cb, 0.0) / down
        inner = u[v, 2] < 0.5
        t_in = t[v] + depth * (0.2 + 0.7 * u[v, 3])
        rem = 1.0 - first_energy[v]
        e_in = rem * (0.2 + 0.5 * u[v, 4])
        parts_f.append(vi)
        parts_t.append(t_in)
        parts_e.append(rho[v] * e_in)
        parts_m.append(mat[v])
        parts_w.append(o[v] + t_in[:, None] * d[v])
        keep_list.append(inner)
        # ground under the crown: solve o_z + t d_z = ground(o_xy + t d_xy) by fixed-point steps
        tg = t[v].copy()
        for _ in range(4):
            q = o[v] + tg[:, None] * d[v]
            tg = (o[v, 2] - bilinear(scene.ground, scene.res, q[:, 0], q[:, 1])) / down
        reach = (u[v, 5] < PENETRATION[mat[v]]) & (d[v, 2] < -0.05) & (tg > t[v])
        e_g = np.maximum(rem - np.where(inner, e_in, 0.0), 0.05)
        parts_f.append(vi)
        parts_t.append(tg)
        parts_e.append(table[mid("forest_floor")] * e_g)
        parts_m.append(np.full(len(v), mid("forest_floor"), np.uint8))
        parts_w.append(o[v] + tg[:, None] * d[v])
        keep_list.append(reach)

    firing = np.concatenate(parts_f)
    rng_t = np.concatenate(parts_t)
    e = np.concatenate(parts_e)
    m = np.concatenate(parts_m)
    w = np.concatenate(parts_w)
    keep = np.concatenate(keep_list)
    # detection range and gate, dropouts
    r_det = sensor.range_at_10pct_m * np.sqrt(np.maximum(e, 1e-6) / 0.1)
    keep &= (rng_t <= np.minimum(r_det, sensor.max_range_m)) & (rng_t >= sensor.min_range_m)
    keep &= rng.random(len(keep)) >= dropout
    firing, rng_t, e, m, w = firing[keep], rng_t[keep], e[keep], m[keep], w[keep]

    # return mode: order by firing, then range
    order = np.lexsort((rng_t, firing))
    firing, rng_t, e, m, w = firing[order], rng_t[order], e[order], m[order], w[order]
    if sensor.return_mode != "all" and len(firing):
        first_of = np.r_[True, firing[1:] != firing[:-1]]
        last_of = np.r_[firing[1:] != firing[:-1], True]
        grp = np.cumsum(first_of) - 1
        best = np.full(grp[-1] + 1, -1.0)
        np.maximum.at(best, grp, e)
        strongest = e >= best[grp]
        # one strongest per firing (ties: the first)
        strongest &= np.r_[True, ~((firing[1:] == firing[:-1]) & strongest[:-1] & strongest[1:])]
        if sensor.return_mode == "strongest":
            sel = strongest
        elif sensor.return_mode == "last":
            sel = last_of
        else:  # dual: strongest and last (one point when they coincide)
            sel = strongest | last_of
        firing, rng_t, e, m, w = firing[sel], rng_t[sel], e[sel], m[sel], w[sel]

    measured = rng_t + rng.normal(0.0, sensor.range_noise_m, len(rng_t))
    full_scale = getattr(sensor, "intensity_full_scale_dn", None)
    if full_scale is None:  # calibrated reflectivity with a small residual range dependence
        gain = (10.0 / np.maximum(rng_t, 10.0)) ** sensor.intensity_range_exponent
        raw = e * gain * (1 + SPECKLE * rng.standard_normal(len(e)))
        if intensity_gain != 1.0 or intensity_offset != 0.0:
            raw = raw * intensity_gain + intensity_offset
        inten = np.clip(raw, 0.0, 1.0).astype(np.float32)
    else:  # ALS: an uncalibrated 16-bit amplitude, stored as DN / full scale (lzbench.sim.sensors.ALSScanner)
        ref = sensor.intensity_ref_range_m  # type: ignore[attr-defined]
        amp = e * (ref / np.maximum(rng_t, 1.0)) ** sensor.intensity_range_exponent
        amp = amp * (1 + SPECKLE * rng.standard_normal(len(e))) * intensity_gain + intensity_offset
        dn = np.clip(np.rint(amp * full_scale), 0, 65535)
        inten = np.minimum(dn / full_scale, 1.0).astype(np.float32)
    # return number (1 = first) and number of returns of each return's pulse
    if len(firing):
        start = np.r_[True, firing[1:] != firing[:-1]]
        first = np.flatnonzero(start)
        group = np.cumsum(start) - 1
        number = (np.arange(len(firing)) - first[group] + 1).astype(np.uint16)
        count = np.diff(np.r_[first, len(firing)]).astype(np.uint16)[group]
    else:
        number = count = np.zeros(0, np.uint16)
    return Returns(
        firing=firing,
        range=measured,
        world=w,
        intensity=inten,
        material=m.astype(np.uint8),
        return_number=number,
        returns_of_pulse=count,
    )
