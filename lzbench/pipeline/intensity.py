"""The common intensity scale of lzbench clouds, and how each source's raw intensity reaches it.

A network normalises its inputs with its training data's statistics, so intensity on another scale
is scored by a model that never saw anything like it (issue 14: LAS intensity divided by 65535
averages 0.002-0.024 on real tiles, the synthetic world's 0.15-0.19). lzbench clouds carry
intensity in [0, 1] on one scale (`IntensityScale`, `fit_intensity_scale`): 8-bit calibrated
reflectivity / 255, which is what the synthetic world models (VLP-16 and Livox report 0-255,
diffuse targets 0-100 % at 0-100 (VLP-16) and retro-reflectors above, docs/synthetic-world.md).
How a source gets there (`mode`):

- ``reflectivity``: raw / 255, clipped. 8-bit sensor reflectivity (VLP-16, Livox bags, 8-bit PLY/PCD)
  is already on the scale.
- ``unit``: values already in [0, 1] (lzbench's own exports, a normalised PLY) are kept.
- ``percentile``: raw * TARGET_P99 / p99, clipped, where p99 is the 99th percentile of the file's
  intensity (of each flight line's, when the lines' levels differ by more than LINE_SPREAD). For
  sources in arbitrary units: LAS "intensity" is 16-bit, but what 1 unit means depends on the sensor,
  its gain and the producer (real tiles span 16-2,032 and 12,276-56,338); one divisor for all of them
  cannot work. TARGET_P99 = 0.45 is the synthetic presets' 99th percentile (0.29-0.63, mean 0.46) and
  puts the six real tiles of ../shared/data at means 0.08-0.36 against the presets' 0.15-0.19
  (docs/interop.md, "Intensity").
- ``raw``: the old behaviour, raw / `source_max` (LAS 65535), for comparisons.

`map_cloud_intensity` maps a whole cloud (an imported file, a `predict` input), `stream_intensity`
a source read scan by scan (bags); dataset.json records the mapping (`IntensityScale.to_dict`).
Whether an evaluation's inputs then sit near the training data's is `lzbench.pipeline.drift`'s job.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.types import PointCloud

COMMON_SCALE = "lzbench-reflectivity-v1"  # dataset.json's name of the scale below
INTENSITY_MODES = ("auto", "percentile", "reflectivity", "unit", "raw")
TARGET_P99 = 0.45  # where `percentile` puts a source's 99th percentile (the synthetic presets': 0.29-0.63)
REFLECTIVITY_MAX = 255.0
LINE_SPREAD = 3.0  # flight lines are scaled one by one when their p99 differ by more than this factor
MIN_LINE_POINTS = 1000  # a smaller line takes its file's divisor


@dataclass(frozen=True)
class IntensityScale:
    """How raw intensity becomes the common scale: common = clip(raw / divisor, 0, 1).

    `divisors` maps a group id (file or flight line, see `fit_intensity_scale`) to its own divisor;
    every other point uses `divisor`. `source_range` is the raw p1 and p99 (source units)."""

    mode: str
    source: str
    divisor: float
    source_range: tuple[float, float] = (0.0, 0.0)
    per: str = "file"  # "file" or "line": what a divisor was fitted on
    divisors: dict[int, float] = field(default_factory=dict)
    clipped: float = 0.0  # share of the fitted values mapped above 1 (clipped)

    def apply(self, raw: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
        """(N,) float32 on the common scale for `raw` (source units).

        groups: the ids the divisors were fitted on (`fit_intensity_scale`'s `groups`, else its
        `files`); a point of an unknown group, or every point when None, takes `divisor`."""
        raw = np.asarray(raw, np.float64)
        div: np.ndarray | float = self.divisor
        if self.divisors and groups is not None:
            groups = np.asarray(groups, np.int64)
            if len(groups) != len(raw):
                raise DataError(None, f"{len(groups)} group ids for {len(raw)} intensities")
            keys = np.array(sorted(self.divisors), np.int64)
            values = np.array([self.divisors[int(k)] for k in keys], np.float64)
            at = np.clip(np.searchsorted(keys, groups), 0, len(keys) - 1)
            div = np.where(keys[at] == groups, values[at], self.divisor)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.clip(raw / div, 0.0, 1.0)
        return out.astype(np.float32)

    def to_dict(self, mapped: np.ndarray | None = None) -> dict[str, Any]:
        """What dataset.json records ("intensity"), with `mapped`'s statistics when given."""
        d: dict[str, Any] = {
            "scale": "raw" if self.mode == "raw" else COMMON_SCALE,
            "mode": self.mode,
            "source": self.source,
            "mapping": _MAPPING_TEXT[self.mode].format(target=TARGET_P99, divisor=self.divisor),
            "divisor": _round(self.divisor),
            "source_range": [_round(v) for v in self.source_range],
            "per": self.per,
            "clipped_share": round(float(self.clipped), 6),
        }
        if self.mode == "percentile":
            d["target_p99"] = TARGET_P99
        if self.divisors:
            d["line_divisors"] = {str(k): _round(v) for k, v in sorted(self.divisors.items())}
        if mapped is not None and len(mapped):
            m = np.asarray(mapped, np.float64)
            d["mapped"] = {
                "mean": round(float(m.mean()), 4),
                "std": round(float(m.std()), 4),
                **{f"p{q}": round(float(v), 4) for q, v in zip((5, 50, 95), np.percentile(m, (5, 50, 95)))},
            }
        return d


_MAPPING_TEXT = {
    "percentile": "clip(raw * {target} / p99(raw), 0, 1) per file (per flight line when their p99 differ > 3x)",
    "reflectivity": "clip(raw / 255, 0, 1): 8-bit reflectivity is the common scale",
    "unit": "raw kept: already in [0, 1]",
    "raw": "clip(raw / {divisor:g}, 0, 1): the source's nominal maximum (no common scale)",
}


def _round(v: float) -> float:
    return float(f"{float(v):.6g}")


def resolve_intensity_mode(mode: str, source_max: float) -> str:
    """`auto` by the source's range: <= 1 unit, <= 255 reflectivity, above that percentile."""
    if mode not in INTENSITY_MODES:
        raise DataError(None, f"intensity mode {mode!r}: expected one of {', '.join(INTENSITY_MODES)}")
    if mode != "auto":
        return mode
    if source_max <= 1.0:
        return "unit"
    return "reflectivity" if source_max <= REFLECTIVITY_MAX else "percentile"


def fit_intensity_scale(
    raw: np.ndarray,
    *,
    mode: str = "auto",
    source: str = "unknown",
    source_max: float | None = None,
    groups: np.ndarray | None = None,
    files: np.ndarray | None = None,
    where: str | Path | None = None,
) -> IntensityScale:
    """The mapping of `raw` intensity (source units) onto the common scale (module docstring).

    source_max: the source's nominal maximum (LAS 65535; 255 for 8-bit; None: the largest value).
    groups: (N,) flight-line ids; files: (N,) file ids. With `percentile`, each file gets its own
    divisor, and each line of a file whose lines' p99 differ by more than LINE_SPREAD gets its own.
    """
    raw = np.asarray(raw, np.float64).ravel()
    finite = raw[np.isfinite(raw)]
    top = float(finite.max()) if len(finite) else 0.0
    nominal = float(source_max) if source_max is not None else top
    mode = resolve_intensity_mode(mode, nominal)
    p1, p99 = (float(v) for v in np.percentile(finite, (1, 99))) if len(finite) else (0.0, 0.0)
    if mode == "raw":
        if not nominal > 0:
            raise DataError(where, f"intensity maximum must be positive, got {nominal}")
        divisor = nominal
    elif mode == "reflectivity":
        divisor = REFLECTIVITY_MAX
    elif mode == "unit":
        divisor = 1.0
    else:
        return _fit_percentile(raw, source, (p1, p99), groups, files)
    clipped = float(np.mean(finite > divisor)) if len(finite) else 0.0
    return IntensityScale(mode, source, divisor, (p1, p99), clipped=clipped)


def _p99_divisor(values: np.ndarray) -> float:
    """raw / this puts the 99th percentile at TARGET_P99; a flat-zero set keeps 1."""
    p = float(np.percentile(values, 99)) if len(values) else 0.0
    if not p > 0:
        p = float(values.max()) if len(values) else 0.0
    return p / TARGET_P99 if p > 0 else 1.0


def _fit_percentile(
    raw: np.ndarray,
    source: str,
    source_range: tuple[float, float],
    groups: np.ndarray | None,
    files: np.ndarray | None,
) -> IntensityScale:
    """Per file (`files`), and per flight line (`groups`, nested in files) where a file's lines differ."""
    ok = np.isfinite(raw)
    files = np.zeros(len(raw), np.int64) if files is None else np.asarray(files, np.int64)
    lines = files if groups is None else np.asarray(groups, np.int64)
    divisor = _p99_divisor(raw[ok])
    per_group: dict[int, float] = {}
    per = "file"
    file_ids = np.unique(files).tolist()
    for f in file_ids:
        in_file = ok & (files == f)
        d_file = _p99_divisor(raw[in_file])
        ids, counts = np.unique(lines[in_file], return_counts=True)
        own = {
            int(g): _p99_divisor(raw[in_file & (lines == g)])
            for g, n in zip(ids.tolist(), counts.tolist())
            if n >= MIN_LINE_POINTS
        }
        split = len(own) > 1 and max(own.values()) > LINE_SPREAD * min(own.values())
        per = "line" if split else per
        for g in ids.tolist():
            per_group[int(g)] = own.get(int(g), d_file) if split else d_file
        if len(file_ids) == 1 and not split:
            divisor, per_group = d_file, {}
    group_ids = lines if per_group else None
    scale = IntensityScale("percentile", source, divisor, source_range, per=per, divisors=per_group)
    mapped = scale.apply(raw[ok], None if group_ids is None else group_ids[ok])
    clipped = float(np.mean(mapped >= 1.0)) if len(mapped) else 0.0
    return IntensityScale("percentile", source, divisor, source_range, per=per, divisors=per_group, clipped=clipped)


def map_cloud_intensity(
    cloud: PointCloud,
    nominal: float,
    *,
    mode: str = "auto",
    source: str = "unknown",
    lines: list[np.ndarray] | None = None,
    where: str | Path | None = None,
) -> dict[str, Any]:
    """Map `cloud.intensity`, read as raw / `nominal`, onto the common scale (in place, except in
    `raw` mode); returns dataset.json's record. `lines`: `read_las`'s `lines_out` (per file, the
    flight-line id of each point, files in the cloud's order), for per-file and per-line scaling."""
    if cloud.intensity is None:
        return {"scale": "none", "source": "no intensity field"}
    raw = cloud.intensity.astype(np.float64) * nominal
    files = groups = None
    if lines:
        files = np.repeat(np.arange(len(lines)), [len(a) for a in lines])
        offsets = np.cumsum([0] + [int(a.max()) + 1 if len(a) else 0 for a in lines[:-1]])
        groups = np.concatenate([np.asarray(a, np.int64) + o for a, o in zip(lines, offsets)])  # unique ids
    scale = fit_intensity_scale(
        raw, mode=mode, source=source, source_max=nominal, groups=groups, files=files, where=where
    )
    if scale.mode != "raw":
        cloud.intensity = scale.apply(raw, groups)
    return scale.to_dict(cloud.intensity)


@dataclass
class StreamedIntensity:
    """One scale for scan after scan (bags): `map(raw)` each scan's raw values, then `record()`,
    whose source_range and clipped share come from a strided sample of every scan."""

    scale: IntensityScale
    seen: list[np.ndarray] = field(default_factory=list)
    mapped: list[np.ndarray] = field(default_factory=list)

    def map(self, raw: np.ndarray) -> np.ndarray:
        out = self.scale.apply(raw)
        step = max(1, len(raw) // 2000)
        self.seen.append(np.asarray(raw, np.float64)[::step])
        self.mapped.append(out[::step])
        return out

    def record(self) -> dict[str, Any]:
        if not self.seen:
            return {"scale": "none", "source": "no intensity field"}
        seen = np.concatenate(self.seen)
        p1, p99 = (float(v) for v in np.percentile(seen, (1, 99)))
        clipped = float(np.mean(seen > self.scale.divisor))
        self.scale = dataclasses.replace(self.scale, source_range=(p1, p99), clipped=clipped)
        return self.scale.to_dict(np.concatenate(self.mapped))


def stream_intensity(
    mode: str, source: str, nominal: float, first_pass: Callable[[], Iterable[np.ndarray]]
) -> StreamedIntensity:
    """The StreamedIntensity of a source read scan by scan; `percentile` draws its p99 from
    `first_pass()` (every scan's raw intensities: the source is read twice), the others need none."""
    mode = resolve_intensity_mode(mode, nominal)
    sample = np.zeros(0)
    if mode == "percentile":
        parts = [np.asarray(r, np.float64)[:: max(1, len(r) // 2000)] for r in first_pass()]
        sample = np.concatenate(parts) if parts else sample
    return StreamedIntensity(fit_intensity_scale(sample, mode=mode, source=source, source_max=nominal))


def source_name(fmt: str, nominal: float | None, given: float | None = None) -> str:
    """dataset.json's name of an intensity source: FMT-unit / -8bit / -16bit by its nominal maximum,
    or FMT-max-X where the user gave the maximum X (--intensity-max)."""
    if given is not None:
        return f"{fmt}-max-{given:g}"
    return {1.0: f"{fmt}-unit", 255.0: f"{fmt}-8bit", 65535.0: f"{fmt}-16bit"}.get(float(nominal or 0), fmt)


def clipped_warning(record: Mapping[str, Any], where: str | Path) -> str | None:
    """A warning when a fixed mapping (reflectivity, unit) clipped over 1 % of the values."""
    if record.get("mode") in ("reflectivity", "unit") and record.get("clipped_share", 0.0) > 0.01:
        return (
            f"{where}: {record['clipped_share']:.1%} of the intensities exceed {record['divisor']:g} and were "
            "clipped: not 8-bit reflectivity? use --intensity percentile"
        )
    return None


def dataset_intensity(old: Mapping[str, Any] | None, new: dict[str, Any]) -> dict[str, Any]:
    """The dataset-level record after adding a sequence mapped as `new` to one mapped as `old`
    (None: nothing yet): `new`, or "mixed" when the two differ in scale or mode."""
    if old is None or (old.get("scale"), old.get("mode")) == (new.get("scale"), new.get("mode")):
        return new
    return {"scale": "mixed", "sequences": "see each sequence's intensity"}
