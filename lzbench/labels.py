"""Label YAML (SemanticKITTI style) and the mapping between on-disk ids and internal ids.

Internally 0 = unlabeled (ignored), 1 = LZ, 2 = non-LZ. On disk the paper's data uses 0 / 44 / 70.
`color_map` (BGR, as semantic-kitti-api stores it) is the one colour scheme of every figure and
coloured export (`rgb`); an optional `materials:` mapping (material id -> name) names the
materials/ ids of a dataset for the figures' legends.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from lzbench.errors import DataError

REQUIRED_KEYS = ("labels", "color_map", "learning_map", "learning_map_inv", "learning_ignore")


@dataclass(frozen=True)
class LabelSchema:
    labels: dict[int, str]
    color_map: dict[int, list[int]]
    learning_map: dict[int, int]
    learning_map_inv: dict[int, int]
    learning_ignore: dict[int, bool]
    content: dict[int, float] | None = None
    name: str = "lzdm-landing-zones"
    materials: dict[int, str] | None = None  # material id -> name (optional)

    @classmethod
    def from_yaml(cls, path: str | Path) -> LabelSchema:
        try:
            data = yaml.safe_load(Path(path).read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise DataError(path, f"cannot read label YAML: {exc}") from exc
        if not isinstance(data, dict):
            raise DataError(path, "label YAML is not a mapping")
        missing = [k for k in REQUIRED_KEYS if k not in data]
        if missing:
            raise DataError(path, f"label YAML lacks {', '.join(missing)}")
        as_int = lambda d: {int(k): v for k, v in d.items()}  # noqa: E731
        return cls(
            labels=as_int(data["labels"]),
            color_map=as_int(data["color_map"]),
            learning_map={int(k): int(v) for k, v in data["learning_map"].items()},
            learning_map_inv={int(k): int(v) for k, v in data["learning_map_inv"].items()},
            learning_ignore={int(k): bool(v) for k, v in data["learning_ignore"].items()},
            content=as_int(data["content"]) if data.get("content") else None,
            name=str(data.get("name", Path(path).stem)),
            materials=_material_names(data.get("materials"), path),
        )

    @classmethod
    def default(cls) -> LabelSchema:
        with resources.as_file(resources.files("lzbench") / "config" / "lz-labels.yaml") as p:
            return cls.from_yaml(p)

    def to_yaml(self) -> str:
        data = {k: getattr(self, k) for k in ("name", *REQUIRED_KEYS)}
        if self.content:
            data["content"] = self.content
        if self.materials:
            data["materials"] = self.materials
        return yaml.safe_dump(data, sort_keys=False)

    def rgb(self, internal: int) -> tuple[float, float, float]:
        """The colour (RGB, 0-1) of an internal label (0 unlabeled, 1 LZ, 2 non-LZ): color_map's
        entry for its on-disk id, which is stored BGR; black when the map has none."""
        disk = self.learning_map_inv.get(int(internal), int(internal))
        bgr = self.color_map.get(disk, [0, 0, 0])
        if len(bgr) != 3:
            raise DataError(None, f"color_map entry of label {disk} is {bgr!r}, not three 0-255 values")
        b, g, r = (min(max(float(v), 0.0), 255.0) / 255.0 for v in bgr)
        return (r, g, b)

    def _lut(self, mapping: dict[int, int]) -> np.ndarray:
        lut = np.zeros(max(mapping) + 1, dtype=np.int64)
        for k, v in mapping.items():
            lut[k] = v
        return lut

    def to_internal(self, raw: np.ndarray, source: str | Path | None = None) -> np.ndarray:
        """Map on-disk semantic ids (low 16 bits of uint32) to internal 0/1/2; unknown ids raise."""
        sem = np.asarray(raw).astype(np.uint32) & 0xFFFF
        known = np.zeros(max(max(self.learning_map), int(sem.max(initial=0))) + 1, bool)
        known[list(self.learning_map)] = True
        if not known[sem].all():
            bad = np.unique(sem[~known[sem]])[:5].tolist()
            raise DataError(source, f"label ids {bad} are not in the label map {sorted(self.learning_map)}")
        lut = self._lut(self.learning_map)
        return lut[sem].astype(np.uint8)

    def to_disk(self, internal: np.ndarray) -> np.ndarray:
        return self._lut(self.learning_map_inv)[np.asarray(internal, dtype=np.int64)].astype(np.uint32)

    @property
    def ignore_ids(self) -> list[int]:
        return [k for k, v in self.learning_ignore.items() if v]


def _material_names(raw: object, path: str | Path) -> dict[int, str] | None:
    """`materials:` as {id: name}; an entry may be a name or a mapping with `name` (dataset.json's form)."""
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise DataError(path, f"materials: is a {type(raw).__name__}, not a mapping of id to name")
    out = {}
    for k, v in raw.items():
        try:
            mid = int(k)
        except (TypeError, ValueError) as exc:
            raise DataError(path, f"materials: id {k!r} is not an integer") from exc
        out[mid] = str(v.get("name", mid)) if isinstance(v, dict) else str(v)
    return out
