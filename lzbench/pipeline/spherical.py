"""Spherical (range-image) projection of raw scans and the baselines' two back-projections.

Projection (RangeNet/CENet, methods.md §2): ``yaw = -atan2(y, x)``, ``pitch = asin(z / r)``,
``u = (yaw + fov_h/2) / fov_h * W`` (for fov_h = 360 deg this is the code's ``0.5 (yaw/pi + 1) W``),
``v = (1 - (pitch + |fov_down|) / fov) H``, floored and clamped to the image; the nearest point wins a
pixel (the code sorts by descending range and the last write wins; exact ties go to the larger index
here). Five channels: range, x, y, z, intensity; empty pixels -1.

Sensor settings (`SENSOR_FOV`, `sensor_settings`): the VLP-16 is 16 x 2048 with its nominal +-15 deg
vertical FOV. The Livox Avia is forward-looking (+x) with a 70.4 x 77.2 deg (horizontal x vertical) FOV
in its non-repetitive mode, so its image spans only that cone: 96 x 88 pixels of about 0.8 deg, both
divisible by 8 for CENet's encoder.

Back-projections:

* `knn_backproject`: RangeNet++'s KNN post-processing with CENet's settings knn 7, search 7,
  sigma 1.0, cutoff 2.0 (methods.md §1.7), vectorised over points in chunks. Votes farther than the
  cutoff and votes for class 0 never win. When no vote is left the released code's argmax over an
  all-zero vector yields class 1 = LZ, an unsafe default; here the default fallback is non-LZ
  (``fallback="non-lz"``), ``fallback="lz"`` reproduces the code and ``"unlabeled"`` gives 0.
* `nla_backproject`: FiDNet's nearest label assignment (methods.md §3a): a point whose range equals its
  pixel's range takes that pixel's label; any other takes the label of the pixel in the 5 x 5
  neighbourhood (zero padded) whose range is closest to its own (first in row-major order on ties).

Both accept an orthographic projection too (anything with px, py, range and range_image), since the
released CENet-LZ runs the same KNN on its orthographic range image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lzbench.errors import DataError
from lzbench.pipeline.ortho import pixel_winners, point_range
from lzbench.types import LZ, NON_LZ, UNLABELED

# H, W, fov_up, fov_down (degrees), as the contract fixes; horizontal FOVs in SENSOR_FOV_H.
SENSOR_FOV: dict[str, tuple[int, int, float, float]] = {
    "vlp16": (16, 2048, 15.0, -15.0),
    "avia": (96, 88, 38.6, -38.6),
}
SENSOR_FOV_H: dict[str, float] = {"vlp16": 360.0, "avia": 70.4}
FALLBACKS = {"non-lz": NON_LZ, "lz": LZ, "unlabeled": UNLABELED}


def sensor_settings(sensor: str) -> dict:
    """Keyword arguments of `project_spherical` for a named sensor ("vlp16", "avia")."""
    if sensor not in SENSOR_FOV:
        raise ValueError(f"unknown sensor {sensor!r}; known: {', '.join(SENSOR_FOV)}")
    h, w, up, down = SENSOR_FOV[sensor]
    return {"H": h, "W": w, "fov_up": up, "fov_down": down, "fov_h": SENSOR_FOV_H[sensor]}


@dataclass
class SphericalProjection:
    """image: (5, H, W) float32 [range, x, y, z, intensity], -1 where empty.  mask: (H, W) bool.
    idx: (H, W) int64 winning point or -1.  px, py: (N,) int64 column and row of every point.
    range: (N,) float32 range of every point."""

    image: np.ndarray
    mask: np.ndarray
    idx: np.ndarray
    px: np.ndarray
    py: np.ndarray
    range: np.ndarray

    @property
    def range_image(self) -> np.ndarray:
        return self.image[0]

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape


def project_spherical(xyz: np.ndarray, intensity: np.ndarray | None, H: int = 16, W: int = 2048,
                      fov_up: float = 15.0, fov_down: float = -15.0, fov_h: float = 360.0
                      ) -> SphericalProjection:
    """Range image of a scan in its sensor frame (module docstring); `fov_h` is centred on +x."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise DataError(None, f"xyz must have shape (N, 3), got {xyz.shape}")
    xyz = xyz.astype(np.float32, copy=False)
    n = len(xyz)
    if intensity is not None and len(intensity) != n:
        raise DataError(None, f"intensity has {len(intensity)} entries for {n} points")
    if H < 1 or W < 1:
        raise ValueError(f"image size must be positive, got {H} x {W}")
    up, down = np.radians(fov_up), np.radians(abs(fov_down))
    fov = up + down
    if not fov > 0 or not 0 < fov_h <= 360:
        raise ValueError(f"bad field of view: up {fov_up}, down {fov_down}, horizontal {fov_h}")
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rng = point_range(xyz)
    yaw = -np.arctan2(y, x)
    # A point at the sensor itself has no direction; give it pitch 0 rather than NaN.
    pitch = np.arcsin(np.clip(z / np.where(rng > 0, rng, np.float32(1)), -1, 1))
    half_h = np.float32(np.radians(fov_h) / 2)
    u = np.floor((yaw + half_h) * np.float32(W / np.radians(fov_h)))
    v = np.floor((np.float32(1) - (pitch + np.float32(down)) / np.float32(fov)) * np.float32(H))
    px = np.clip(u, 0, W - 1, out=u).astype(np.int64)
    py = np.clip(v, 0, H - 1, out=v).astype(np.int64)
    slot = py * W
    slot += px
    idx = pixel_winners(slot, rng, H * W, largest=False).reshape(H, W)
    mask = idx >= 0
    image = np.full((5, H, W), -1.0, np.float32)
    won = idx[mask]
    image[0][mask] = rng[won]
    image[1][mask], image[2][mask], image[3][mask] = x[won], y[won], z[won]
    image[4][mask] = 0.0 if intensity is None else np.asarray(intensity)[won]
    return SphericalProjection(image=image, mask=mask, idx=idx, px=px, py=py, range=rng)


def gaussian_window(size: int, sigma: float) -> np.ndarray:
    """(size, size) Gaussian normalised to sum 1, as RangeNet++'s KNN builds it."""
    c = np.arange(size, dtype=np.float64) - (size - 1) / 2
    g = np.exp(-(c[:, None] ** 2 + c[None, :] ** 2) / (2 * sigma**2))
    return (g / g.sum()).astype(np.float32)


def _window_offsets(search: int, padded_w: int) -> np.ndarray:
    r = np.arange(search) - search // 2
    return (r[:, None] * padded_w + r[None, :]).reshape(-1)


def _check(pred_image: np.ndarray, proj) -> np.ndarray:
    pred = np.asarray(pred_image)
    if pred.shape != tuple(proj.mask.shape):
        raise ValueError(f"prediction has shape {pred.shape}, the projection {tuple(proj.mask.shape)}")
    return pred


def knn_backproject(pred_image: np.ndarray, proj, knn: int = 7, search: int = 7, sigma: float = 1.0,
                    cutoff: float = 2.0, fallback: str = "non-lz", nclasses: int = 3,
                    chunk: int = 1 << 17) -> np.ndarray:
    """(N,) uint8 labels by RangeNet++ KNN voting in each point's search x search window.

    For point i in pixel (py, px): neighbour ranges from the zero-padded range image, empty pixels
    (range < 0) at +inf, the centre replaced by the point's own range; distance
    ``|r_n - r_i| * (1 - G)`` with G the normalised Gaussian; the `knn` smallest vote with the
    predicted classes in the same window; votes beyond `cutoff` are dropped, and class 0 cannot win
    (ties go to the lower class id, as argmax does). See the module docstring for `fallback`.
    """
    if fallback not in FALLBACKS:
        raise ValueError(f"fallback must be one of {tuple(FALLBACKS)}, got {fallback!r}")
    if search % 2 == 0 or knn < 1 or knn > search * search:
        raise ValueError(f"need an odd search window and 1 <= knn <= search^2, got {knn}, {search}")
    pred = _check(pred_image, proj)
    h, w = pred.shape
    pad = search // 2
    ranges = np.pad(np.asarray(proj.range_image, np.float32), pad).reshape(-1)  # zero padding, as unfold
    ranges = np.where(ranges < 0, np.float32(np.inf), ranges)
    classes = np.pad(pred.astype(np.int64), pad).reshape(-1)
    wp = w + 2 * pad
    offsets = _window_offsets(search, wp)
    centre = (search * search) // 2
    inv_gauss = (1.0 - gaussian_window(search, sigma)).reshape(-1)
    point_range = np.asarray(proj.range, np.float32)
    px, py = np.asarray(proj.px), np.asarray(proj.py)
    n = len(px)
    out = np.empty(n, np.uint8)
    fallback_label = FALLBACKS[fallback]
    for start in range(0, n, chunk):
        sl = slice(start, min(start + chunk, n))
        inside = px[sl] >= 0  # points outside a metric orthographic image get no vote at all
        base = (np.where(inside, py[sl], 0).astype(np.int64) + pad) * wp + (np.where(inside, px[sl], 0) + pad)
        window = base[:, None] + offsets[None, :]
        d = ranges[window]
        d[:, centre] = point_range[sl]
        d = np.abs(d - point_range[sl, None]) * inv_gauss
        if knn < d.shape[1]:
            nearest = np.argpartition(d, knn - 1, axis=1)[:, :knn]
        else:
            nearest = np.broadcast_to(np.arange(d.shape[1]), d.shape)
        votes = np.take_along_axis(classes[window], nearest, axis=1)
        valid = (np.take_along_axis(d, nearest, axis=1) <= cutoff) & (votes > 0) & (votes < nclasses)
        m = len(base)
        slots = (np.arange(m)[:, None] * nclasses + votes)[valid]
        counts = np.bincount(slots, minlength=m * nclasses).reshape(m, nclasses)
        label = counts[:, 1:].argmax(axis=1) + 1
        label[counts[:, 1:].max(axis=1) == 0] = fallback_label
        label[~inside] = UNLABELED
        out[sl] = label
    return out


def nla_backproject(pred_image: np.ndarray, proj, size: int = 5, ignore_empty: bool = False) -> np.ndarray:
    """(N,) labels by FiDNet's nearest label assignment (module docstring), vectorised.

    ``ignore_empty=True`` keeps empty pixels (range -1) and the padding out of the search; the
    default follows FiDNet, where they take part with their stored range (-1, padding 0).
    """
    if size % 2 == 0:
        raise ValueError(f"window size must be odd, got {size}")
    pred = _check(pred_image, proj)
    h, w = pred.shape
    pad = size // 2
    rimg = np.asarray(proj.range_image, np.float32)
    ranges = np.pad(rimg, pad, constant_values=np.inf if ignore_empty else 0).reshape(-1)
    if ignore_empty:
        ranges = np.where(ranges < 0, np.float32(np.inf), ranges)
    classes = np.pad(pred, pad).reshape(-1)
    wp = w + 2 * pad
    offsets = _window_offsets(size, wp)
    px, py = np.asarray(proj.px), np.asarray(proj.py)
    point_range = np.asarray(proj.range, np.float32)
    inside = px >= 0
    base = (np.where(inside, py, 0).astype(np.int64) + pad) * wp + (np.where(inside, px, 0) + pad)
    out = classes[base].copy()
    unmatched = np.flatnonzero(inside & (ranges[base] != point_range))
    for start in range(0, len(unmatched), 1 << 17):  # chunks bound the (M, size^2) temporaries
        sel = unmatched[start:start + (1 << 17)]
        window = base[sel, None] + offsets[None, :]
        best = np.argmin(np.abs(ranges[window] - point_range[sel, None]), axis=1)
        out[sel] = classes[np.take_along_axis(window, best[:, None], axis=1)[:, 0]]
    out[~inside] = UNLABELED
    return out.astype(np.uint8, copy=False)
