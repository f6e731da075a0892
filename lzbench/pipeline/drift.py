"""Input statistics, and their drift from a checkpoint's training data.

A network normalises its inputs with its training data's statistics, so an input far from them is
scored by a model that never saw anything like it (issue 14: LAS intensity divided by 65535 averages
0.002-0.024 on real tiles, the synthetic world's 0.15-0.19; the common intensity scale that cures
that is `lzbench.pipeline.intensity`'s). Two parts:

**Input statistics** (`input_statistics`): intensity mean / std / p5 / p95, height above the cloud's
lowest point (p50, p95, std), points per occupied square metre, counts. Moments are exact over every
point; percentiles come from a deterministic stride of at most `SAMPLE_PER_CLOUD` points a cloud,
so a pass over a large training split stays cheap (one cloud alive at a time).

**Drift** (`compare_statistics`): each feature gets a standardised difference `z`:

- locations (intensity mean / p5 / p95, height p50 / p95): (eval - train) / the training spread of
  the same variable (intensity std, height std);
- scales (intensity std, height std, point density): Z_FAR * log(eval / train) / log(RATIO_FAR), so
  |z| = 3 at a ratio of 3 or 1/3.

The input is "far" when any |z| > Z_FAR (3): a 10x intensity gain is far, an identical set is not.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from lzbench.types import PointCloud

# ---- input statistics ----------------------------------------------------------------------------
SAMPLE_PER_CLOUD = 20_000  # points a cloud gives to the percentiles (a deterministic stride)
DENSITY_CELL_M = 1.0
Z_FAR = 3.0
RATIO_FAR = 3.0
# feature -> (kind, the training statistic its difference is divided by, for locations)
FEATURES: dict[str, tuple[str, str | None]] = {
    "intensity_mean": ("location", "intensity_std"),
    "intensity_std": ("scale", None),
    "intensity_p5": ("location", "intensity_std"),
    "intensity_p95": ("location", "intensity_std"),
    "height_p50": ("location", "height_std"),
    "height_p95": ("location", "height_std"),
    "height_std": ("scale", None),
    "density_per_m2": ("scale", None),
}


def input_statistics(clouds: Iterable[PointCloud]) -> dict[str, Any]:
    """Statistics of a set of clouds (map crops or scans): module docstring. JSON-able floats.

    Intensity features are None when no cloud has intensity; heights are above each cloud's own
    lowest point; density is points per occupied DENSITY_CELL_M square cell."""
    n_clouds = n_points = 0
    n_i, s_i, ss_i = 0, 0.0, 0.0
    n_z, s_z, ss_z = 0, 0.0, 0.0
    cells = 0
    i_samples: list[np.ndarray] = []
    z_samples: list[np.ndarray] = []
    for cloud in clouds:
        n = len(cloud)
        n_clouds += 1
        if n == 0:
            continue
        n_points += n
        xyz = np.asarray(cloud.xyz)
        z = xyz[:, 2].astype(np.float64)
        h = z - z.min()
        n_z += n
        s_z += float(h.sum())
        ss_z += float(np.dot(h, h))
        step = max(1, -(-n // SAMPLE_PER_CLOUD))
        z_samples.append(h[::step])
        ij = np.floor(xyz[:, :2].astype(np.float64) / DENSITY_CELL_M).astype(np.int64)
        ij -= ij.min(axis=0)
        cells += len(np.unique(ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]))
        if cloud.intensity is not None:
            inten = np.asarray(cloud.intensity, np.float64)
            n_i += n
            s_i += float(inten.sum())
            ss_i += float(np.dot(inten, inten))
            i_samples.append(inten[::step])
    out: dict[str, Any] = {"clouds": n_clouds, "points": n_points}
    if n_i:
        mean = s_i / n_i
        qi = np.percentile(np.concatenate(i_samples), (5, 95))
        out.update(
            intensity_mean=mean,
            intensity_std=math.sqrt(max(ss_i / n_i - mean * mean, 0.0)),
            intensity_p5=float(qi[0]),
            intensity_p95=float(qi[1]),
        )
    else:
        out.update(intensity_mean=None, intensity_std=None, intensity_p5=None, intensity_p95=None)
    if n_z:
        mean = s_z / n_z
        qz = np.percentile(np.concatenate(z_samples), (50, 95))
        out.update(
            height_p50=float(qz[0]),
            height_p95=float(qz[1]),
            height_std=math.sqrt(max(ss_z / n_z - mean * mean, 0.0)),
            density_per_m2=n_points / (cells * DENSITY_CELL_M**2),
        )
    else:
        out.update(height_p50=None, height_p95=None, height_std=None, density_per_m2=None)
    return out


def _feature_z(name: str, train: Mapping[str, Any], ev: Mapping[str, Any]) -> float | None:
    kind, spread = FEATURES[name]
    t, e = train.get(name), ev.get(name)
    if t is None or e is None:
        return None
    t, e = float(t), float(e)
    if kind == "scale":
        if t <= 0 or e <= 0:
            return None if t == e else (math.inf if e > t else -math.inf)
        return Z_FAR * math.log(e / t) / math.log(RATIO_FAR)
    s = train.get(spread) if spread else None
    if s is None or not float(s) > 0:
        return 0.0 if e == t else (math.inf if e > t else -math.inf)
    return (e - t) / float(s)


def compare_statistics(train_stats: Mapping[str, Any], eval_stats: Mapping[str, Any]) -> dict[str, Any]:
    """{"far": bool, "features": {name: {"train", "eval", "z"}}, "message": str} (module docstring).

    Features missing on either side (no intensity) are left out. An infinite z (a spread or a value
    of 0 on one side only) is reported as +-1e9, so results.json stays valid JSON."""
    features: dict[str, dict[str, float]] = {}
    far_names: list[str] = []
    for name in FEATURES:
        z = _feature_z(name, train_stats, eval_stats)
        if z is None:
            continue
        zf = float(np.clip(z, -1e9, 1e9))
        features[name] = {"train": float(train_stats[name]), "eval": float(eval_stats[name]), "z": round(zf, 4)}
        if abs(zf) > Z_FAR:
            far_names.append(name)
    if far_names:
        worst = sorted(far_names, key=lambda n: -abs(features[n]["z"]))
        parts = [
            f"{n} {features[n]['eval']:.4g} vs {features[n]['train']:.4g} (z {features[n]['z']:+.1f})" for n in worst
        ]
        message = f"input far from the training data (|z| > {Z_FAR:g}): " + "; ".join(parts)
    else:
        message = f"input statistics within |z| <= {Z_FAR:g} of the training data's ({len(features)} features)"
    return {"far": bool(far_names), "features": features, "message": message}
