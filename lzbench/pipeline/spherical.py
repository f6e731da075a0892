"""Spherical (range-image) projection of raw scans and the baselines' two back-projections.

Projection (RangeNet/CENet, docs/reference.md §2): ``yaw = -atan2(y, x)``, ``pitch = asin(z / r)``,
``u = (yaw + fov_h/2) / fov_h * W`` (for fov_h = 360 deg this is the code's ``0.5 (yaw/pi + 1) W``),
``v = (1 - (pitch + |fov_down|) / fov) H``, floored and clamped to the image; the nearest point wins a
pixel (the code sorts by descending range and the last write wins; exact ties go to the larger index
here). Five channels: range, x, y, z, intensity; empty pixels -1.

Sensor settings (`SENSOR_FOV`, `SENSOR_FOV_H`, `SENSOR_IMAGE`, `sensor_settings`): the VLP-16 is
16 x 2048 with its nominal +-15 deg vertical FOV. The Livox Avia is forward-looking (+x) with a
70.4 x 77.2 deg (horizontal x vertical) FOV in its non-repetitive mode, so its image spans only that
cone: 96 x 88 pixels of about 0.8 deg, both divisible by 8 for CENet's encoder.

The airborne laser scanner ("als", `lzbench.sim.sensors.ALSScanner`) looks down: its beam at mirror
angle a is (0, sin a, -cos a), a within +-fov/2 = +-20 deg across track. Its raw scan is in the sensor
frame at each pulse's firing time (not deskewed to the scan start), so every point has x = 0 and the
along-track angle atan2(x, -z) is 0 throughout: the along-track dimension lives only in the order of
the pulses (and their times). Its image is therefore a *nadir* image (``image="nadir"``, points in
acquisition order, as the simulator writes them and dropping points keeps them): columns from the
across-track angle, ``u = (fov_h/2 - atan2(y, -z)) / fov_h * W`` (+y, the left, at column 0 as for the other
sensors; straight down at the centre column W/2), and one row per scan line (`scan_lines`: a new line
starts wherever the across-track angle, in the points' acquisition order, reverses direction; rows
beyond H - 1 are clamped to the last). The nearest return wins a pixel and the five channels are the
same. fov_up / fov_down have no meaning there and must be 0. Sizes, measured on `als-survey-sim`
smoke scans (100 kHz, mirror 40 Hz, 0.1 s frames: 8 scan lines of 1,250 pulses, 0.032 deg apart):
H = 8 (the lines of a frame; `scan_lines` puts 99.9 % of the points on the line of their pulse's
time, the rest are turning pulses, which it keeps with the line they end) and W = 1280 (0.03125 deg
columns, finer than the pulse spacing, so each pulse keeps a pixel of its own and only the other
returns of multi-return pulses lose theirs: 91 % of the points win their pixel on average, 96-97 %
on the town, 82-90 % on the wooded farmland, and every pulse but 1 in 155,000; W = 1248 loses 0.17 %
of the pulses, W = 1216 2.7 %). The price: pulses are 1.024 columns apart, so every 42nd column of a
row stays empty (30 of 1280, beside the ~100 that dropouts and water leave empty). Both divide by 8,
and so do W / 2 and W / 8 (cenet-spherical's CPU W_div).

Back-projections:

* `knn_backproject`: RangeNet++'s KNN post-processing with CENet's settings knn 7, search 7,
  sigma 1.0, cutoff 2.0 (docs/reference.md §1.7), vectorised over points in chunks. Votes farther than the
  cutoff and votes for class 0 never win. When no vote is left the released code's argmax over an
  all-zero vector yields class 1 = LZ, an unsafe default; here the default fallback is non-LZ
  (``fallback="non-lz"``), ``fallback="lz"`` reproduces the code and ``"unlabeled"`` gives 0.
* `nla_backproject`: FiDNet's nearest label assignment (docs/reference.md §3a): a point whose range equals its
  pixel's range takes that pixel's label; any other takes the label of the pixel in the 5 x 5
  neighbourhood (zero padded) whose range is closest to its own (first in row-major order on ties).

Both accept an orthographic projection too (anything with px, py, range and range_image), since the
released CENet-LZ runs the same KNN on its orthographic range image.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from lzbench.errors import DataError
from lzbench.pipeline.ortho import pixel_winners, point_range
from lzbench.types import LZ, NON_LZ, UNLABELED

# H, W, fov_up, fov_down (degrees), as the contract fixes; horizontal (for "nadir": across-track)
# FOVs in SENSOR_FOV_H, the image geometry in SENSOR_IMAGE (module docstring). A sensor is added by
# an entry in each of the three.
SENSOR_FOV: dict[str, tuple[int, int, float, float]] = {
    "vlp16": (16, 2048, 15.0, -15.0),
    "avia": (96, 88, 38.6, -38.6),
    "als": (8, 1280, 0.0, 0.0),  # rows are scan lines: no elevation band
}
SENSOR_FOV_H: dict[str, float] = {"vlp16": 360.0, "avia": 70.4, "als": 40.0}
SENSOR_IMAGE: dict[str, str] = {"vlp16": "spherical", "avia": "spherical", "als": "nadir"}
IMAGES = ("spherical", "nadir")
FALLBACKS = {"non-lz": NON_LZ, "lz": LZ, "unlabeled": UNLABELED}
# Steps of the across-track angle smaller than this (radians) are the returns of one pulse (float32
# rounding of one direction: < 1e-7 on the ALS smoke scans), not mirror motion (5.6e-4 per pulse).
LINE_EPS = 1e-6


def sensor_settings(sensor: str) -> dict:
    """Keyword arguments of `project_spherical` for a named sensor ("vlp16", "avia", "als")."""
    if sensor not in SENSOR_FOV:
        raise ValueError(f"unknown sensor {sensor!r}; known: {', '.join(SENSOR_FOV)}")
    h, w, up, down = SENSOR_FOV[sensor]
    return {
        "H": h,
        "W": w,
        "fov_up": up,
        "fov_down": down,
        "fov_h": SENSOR_FOV_H[sensor],
        "image": SENSOR_IMAGE[sensor],
    }


def sensor_option(card: dict) -> dict:
    """`{"sensor": name}` for a dataset card whose sensor has spherical settings, else `{}`.

    Raw-scan methods return this from `Method.options_for_dataset`, so a Livox Avia dataset gets
    the Avia's image and an ALS dataset the nadir image, rather than the VLP-16 default.
    """
    name = (card.get("sensor") or {}).get("name")
    return {"sensor": name} if name in SENSOR_FOV else {}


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


def scan_lines(across: np.ndarray, eps: float = LINE_EPS) -> np.ndarray:
    """(N,) int64 scan line of each point of an oscillating-mirror scan, from its across-track angles
    (radians) in acquisition order: line 0 first, a new line wherever the angle reverses direction.

    Steps below `eps` (the several returns of one pulse) carry no direction; the turning pulse stays
    with the line it ends. Vectorised: one diff, one sign comparison and one cumulative sum.
    """
    a = np.asarray(across, np.float64).reshape(-1)
    n = len(a)
    lines = np.zeros(n, np.int64)
    if n < 3:
        return lines
    d = np.diff(a)
    moving = np.flatnonzero(np.abs(d) > eps)  # step i goes from point i to point i + 1
    rising = d[moving] > 0
    turns = moving[1:][rising[1:] != rising[:-1]]  # steps that reverse the previous one's direction
    lines[turns + 1] = 1
    return np.cumsum(lines, out=lines)


def project_spherical(
    xyz: np.ndarray,
    intensity: np.ndarray | None,
    H: int = 16,
    W: int = 2048,
    fov_up: float = 15.0,
    fov_down: float = -15.0,
    fov_h: float = 360.0,
    image: str = "spherical",
) -> SphericalProjection:
    """Range image of a scan in its sensor frame (module docstring); `fov_h` is centred on +x, or
    for ``image="nadir"`` (a downward-looking scanner, points in acquisition order) on -z."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise DataError(None, f"xyz must have shape (N, 3), got {xyz.shape}")
    xyz = xyz.astype(np.float32, copy=False)
    n = len(xyz)
    if intensity is not None and len(intensity) != n:
        raise DataError(None, f"intensity has {len(intensity)} entries for {n} points")
    if H < 1 or W < 1:
        raise ValueError(f"image size must be positive, got {H} x {W}")
    if image not in IMAGES:
        raise ValueError(f"image must be one of {IMAGES}, got {image!r}")
    up, down = np.radians(fov_up), np.radians(abs(fov_down))
    fov = up + down
    if image == "nadir" and fov != 0:
        raise ValueError(
            f"a nadir image has one row per scan line, no elevation band: fov_up {fov_up}, fov_down {fov_down}"
        )
    if (image == "spherical" and not fov > 0) or not 0 < fov_h <= 360:
        raise ValueError(f"bad field of view: up {fov_up}, down {fov_down}, horizontal {fov_h}")
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rng = point_range(xyz)
    half_h = np.float32(np.radians(fov_h) / 2)
    if image == "nadir":
        across = np.arctan2(y, -z)
        u = np.floor((half_h - across) * np.float32(W / np.radians(fov_h)))
        v = scan_lines(across)
    else:
        yaw = -np.arctan2(y, x)
        # A point at the sensor itself has no direction; give it pitch 0 rather than NaN.
        pitch = np.arcsin(np.clip(z / np.where(rng > 0, rng, np.float32(1)), -1, 1))
        u = np.floor((yaw + half_h) * np.float32(W / np.radians(fov_h)))
        v = np.floor((np.float32(1) - (pitch + np.float32(down)) / np.float32(fov)) * np.float32(H))
    px = np.clip(u, 0, W - 1, out=u).astype(np.int64)
    py = np.clip(v, 0, H - 1, out=v).astype(np.int64)
    slot = py * W
    slot += px
    idx = pixel_winners(slot, rng, H * W, largest=False).reshape(H, W)
    mask = idx >= 0
    channels = np.full((5, H, W), -1.0, np.float32)
    won = idx[mask]
    channels[0][mask] = rng[won]
    channels[1][mask], channels[2][mask], channels[3][mask] = x[won], y[won], z[won]
    channels[4][mask] = 0.0 if intensity is None else np.asarray(intensity)[won]
    return SphericalProjection(image=channels, mask=mask, idx=idx, px=px, py=py, range=rng)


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


def _knn_votes(d: np.ndarray, knn: int, cutoff: np.float32) -> np.ndarray:
    """(M, S) bool: the entries of each row that vote: among its `knn` smallest, those within `cutoff`.

    Where several entries tie at the k-th value, which of them are among the nearest is what
    `np.argpartition` picks (as the previous implementation did), so results stay the same; such rows
    are rare and alone take the argpartition. `d` must be NaN-free (the caller maps NaN to +inf: both
    lie beyond any cutoff, so they never vote either way).
    """
    if knn >= d.shape[1]:
        return d <= cutoff
    # numpy's vectorised sort of short rows beats np.partition here; only the k-th value is needed
    srt = np.sort(d, axis=1)
    kth = srt[:, knn - 1 : knn]
    votes = d <= np.minimum(kth, cutoff)
    # A row whose (k+1)-th value equals its k-th has more than knn entries <= kth: a tie at kth.
    # Ties beyond the cutoff never vote, so only ties within it need the exact selection.
    over = np.flatnonzero((srt[:, knn] == srt[:, knn - 1]) & (srt[:, knn - 1] <= cutoff))
    if len(over):
        dv = d[over]
        picked = np.zeros(dv.shape, bool)
        np.put_along_axis(picked, np.argpartition(dv, knn - 1, axis=1)[:, :knn], True, axis=1)
        votes[over] = picked & (dv <= cutoff)
    return votes


def knn_backproject(
    pred_image: np.ndarray,
    proj,
    knn: int = 7,
    search: int = 7,
    sigma: float = 1.0,
    cutoff: float = 2.0,
    fallback: str = "non-lz",
    nclasses: int = 3,
    chunk: int = 1 << 14,
) -> np.ndarray:
    """(N,) uint8 labels by RangeNet++ KNN voting in each point's search x search window.

    For point i in pixel (py, px): neighbour ranges from the zero-padded range image, empty pixels
    (range < 0) at +inf, the centre replaced by the point's own range; distance
    ``|r_n - r_i| * (1 - G)`` with G the normalised Gaussian; the `knn` smallest vote with the
    predicted classes in the same window (exact ties at the k-th distance resolved as np.argpartition
    does); votes beyond `cutoff` are dropped, and class 0 cannot win (ties go to the lower
    class id, as argmax does). See the module docstring for `fallback`.

    Vectorised over blocks of `chunk` points (the result does not depend on it): the windows are
    strided views of the padded images, the k nearest are found with one `np.partition` on the
    distances (values only, no index sort), and votes are counted per class with boolean sums.
    """
    if fallback not in FALLBACKS:
        raise ValueError(f"fallback must be one of {tuple(FALLBACKS)}, got {fallback!r}")
    if search % 2 == 0 or knn < 1 or knn > search * search:
        raise ValueError(f"need an odd search window and 1 <= knn <= search^2, got {knn}, {search}")
    pred = _check(pred_image, proj)
    pad = search // 2
    ranges = np.pad(np.asarray(proj.range_image, np.float32), pad)  # zero padding, as unfold
    ranges[ranges < 0] = np.inf
    ranges[np.isnan(ranges)] = np.inf  # NaN and inf are both beyond the cutoff (see _knn_votes)
    # Classes that can win (1 .. nclasses - 1) keep their id; every other vote counts for nobody, so
    # it becomes 0, the class that never wins. A small dtype makes the window gathers cheap.
    # Votes are counted with one row sum: class c is stored as 64^(c - 1), and a row holds at most
    # search^2 <= 63 votes per class, so each class's count is one 6-bit digit of the sum. Windows
    # too large or classes too many for int64 digits count class by class instead.
    pred_int = pred.astype(np.int64)
    s2 = search * search
    digits = s2 < 64 and nclasses - 1 <= 10
    votable = (pred_int > 0) & (pred_int < nclasses)
    if digits:
        weight = np.int32 if nclasses - 1 <= 5 else np.int64
        classes = np.where(votable, np.left_shift(1, 6 * np.clip(pred_int - 1, 0, 9)), 0).astype(weight)
    else:
        classes = np.where(votable, pred_int, 0)
    classes = np.pad(classes, pad)
    win_r = np.lib.stride_tricks.sliding_window_view(ranges, (search, search))
    win_c = np.lib.stride_tricks.sliding_window_view(classes, (search, search))
    centre = s2 // 2
    inv_gauss = (1.0 - gaussian_window(search, sigma)).reshape(-1)
    cutoff32 = np.float32(cutoff)
    point_range = np.asarray(proj.range, np.float32)
    px, py = np.asarray(proj.px), np.asarray(proj.py)
    n = len(px)
    out = np.empty(n, np.uint8)
    fallback_label = FALLBACKS[fallback]
    chunk = max(int(chunk), 1)
    for start in range(0, n, chunk):
        sl = slice(start, min(start + chunk, n))
        inside = px[sl] >= 0  # points outside a metric orthographic image get no vote at all
        rows, cols = np.where(inside, py[sl], 0), np.where(inside, px[sl], 0)
        r_i = point_range[sl]
        r_i = np.where(np.isnan(r_i), np.float32(np.inf), r_i)[:, None]
        d = win_r[rows, cols].reshape(-1, s2)  # (M, S) copy of each point's window
        d[:, centre] = r_i[:, 0]
        d -= r_i
        np.abs(d, out=d)
        d *= inv_gauss
        d[np.isnan(d)] = np.inf  # inf - inf: a point at infinity next to empty pixels
        votes = win_c[rows, cols].reshape(-1, s2)
        votes *= _knn_votes(d, knn, cutoff32)  # a vote that does not count becomes class 0
        total = votes.sum(axis=1) if digits else None
        best = np.zeros(len(d), np.int64)
        label = np.full(len(d), fallback_label, np.uint8)
        for c in range(1, nclasses):
            # total is an array whenever digits is set
            count = (cast(np.ndarray, total) >> (6 * (c - 1))) & 63 if digits else np.count_nonzero(votes == c, axis=1)
            better = count > best  # strictly more: ties stay with the lower class, as argmax does
            label[better] = c
            best[better] = count[better]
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
        sel = unmatched[start : start + (1 << 17)]
        window = base[sel, None] + offsets[None, :]
        best = np.argmin(np.abs(ranges[window] - point_range[sel, None]), axis=1)
        out[sel] = classes[np.take_along_axis(window, best[:, None], axis=1)[:, 0]]
    out[~inside] = UNLABELED
    return out.astype(np.uint8, copy=False)
