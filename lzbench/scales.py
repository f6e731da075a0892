"""Scale presets: `smoke` (seconds, CI), `quick` (minutes on 2 CPU cores, `make bench`), `paper`.

Components read the settings they need from here; per-method training settings per scale live with
each method (its `Options` defaults and `SCALES` overrides, `lzbench.method`), since epochs and
widths differ by method.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from lzbench.errors import UnknownNameError


@dataclass(frozen=True)
class Scale:
    name: str
    train_crops: int  # random training crops (Table I)
    val_crops: int  # validation crops
    crop_size_m: float  # box edge (Algorithm 1 uses 100 m)
    min_crop_points: int  # a crop with fewer points is redrawn (200,000 in the paper)
    max_eval_frames: int  # raw scans evaluated per sequence for raw-scan methods
    timing_frames: int  # frames timed per method (after warm-up)
    warmup_frames: int

    def as_dict(self) -> dict:
        return asdict(self)


SCALES = {
    "smoke": Scale(
        "smoke",
        train_crops=6,
        val_crops=3,
        crop_size_m=100.0,
        min_crop_points=2_000,
        max_eval_frames=6,
        timing_frames=3,
        warmup_frames=1,
    ),
    "quick": Scale(
        "quick",
        train_crops=48,
        val_crops=12,
        crop_size_m=100.0,
        min_crop_points=20_000,
        max_eval_frames=24,
        timing_frames=10,
        warmup_frames=2,
    ),
    "paper": Scale(
        "paper",
        train_crops=480,
        val_crops=120,
        crop_size_m=100.0,
        min_crop_points=200_000,
        max_eval_frames=1000,
        timing_frames=100,
        warmup_frames=10,
    ),
}


def get_scale(name: str) -> Scale:
    if name not in SCALES:
        raise UnknownNameError("scale", name, list(SCALES))
    return SCALES[name]
