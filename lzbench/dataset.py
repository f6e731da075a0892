"""The Dataset interface, and the SemanticKITTI-layout dataset every concrete dataset builds on.

A dataset gives raw scans with poses per split. Map crops are not the dataset's job: they come
from the pipeline (`lzbench.pipeline`), the same for every dataset.

Synthetic presets generate their SemanticKITTI tree into the cache on first use
(`ensure_ready`), then read it back through exactly the code path real data takes.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

from lzbench.errors import DataError
from lzbench.io.semantickitti import SequenceDir
from lzbench.labels import LabelSchema
from lzbench.types import Frame

SPLITS = ("train", "val")
# A sequence name is one folder under sequences/: a plain name, never a path
SEQUENCE_NAME = re.compile(r"[A-Za-z0-9_-]+")


def sequence_name(name: object, source: str | Path | None = None) -> str:
    """`name` as the folder under sequences/ it names: digits padded to two ("1" -> "01"), as the
    reference readers do; anything but letters, digits, `_` and `-` (a separator, `..`) is refused.

    Sequence names come from dataset.json files and command lines of other people: one that was
    a path would read or write outside the dataset.
    """
    text = str(name)
    if isinstance(name, bool) or not isinstance(name, (str, int)) or not SEQUENCE_NAME.fullmatch(text):
        raise DataError(source, f"sequence name {text!r} is not a plain name (letters, digits, '_', '-')")
    return f"{int(text):02d}" if text.isdigit() else text


class Dataset:
    name: ClassVar[str] = ""
    kind: ClassVar[str] = "real"  # "synthetic" or "real"
    description: ClassVar[str] = ""

    def __init__(
        self,
        root: str | Path | None = None,
        scale: str = "quick",
        seed: int = 0,
        splits: dict[str, list[str]] | None = None,
        label_yaml: str | Path | None = None,
    ):
        self.scale = scale
        self.seed = int(seed)
        self._root = Path(root) if root is not None else None
        self._splits = splits
        self._label_yaml = label_yaml

    # ---- where the data is -------------------------------------------------------------------
    @property
    def root(self) -> Path:
        if self._root is None:
            raise DataError(None, f"dataset {self.name!r} needs a root folder")
        return self._root

    def ensure_ready(self, progress: bool = True) -> Path:
        """Make sure the SemanticKITTI tree exists (synthetic datasets generate it) and return it."""
        if not (self.root / "sequences").is_dir():
            raise DataError(self.root, "no sequences/ folder: not a SemanticKITTI dataset")
        return self.root

    def card(self) -> dict[str, Any]:
        """dataset.json if the tree has one, else a minimal description."""
        p = self.ensure_ready(progress=False) / "dataset.json"
        try:
            info = json.loads(p.read_text()) if p.exists() else {}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DataError(p, f"unreadable dataset card: {exc}") from exc
        if not isinstance(info, dict):
            raise DataError(p, f"top level is a {type(info).__name__}, not an object")
        self._check_scale(p, info)
        return {"name": self.name, "kind": self.kind, "scale": self.scale, "seed": self.seed, **info}

    def _check_scale(self, card_path: Path, info: dict[str, Any]) -> None:
        """Generated data records the scale it was made at; run at another scale, it would be scored
        (and recorded in results.json) as that other scale's data. Imported data records none."""
        made_at = info.get("scale")
        if made_at is not None and str(made_at) != self.scale:
            raise DataError(
                card_path,
                f"this dataset was generated at scale {made_at!r} but --scale is {self.scale!r}; "
                f"run with --scale {made_at} or generate the folder again with --scale {self.scale}",
            )

    @property
    def schema(self) -> LabelSchema:
        if self._label_yaml:
            return LabelSchema.from_yaml(self._label_yaml)
        p = self.root / "labels.yaml"
        return LabelSchema.from_yaml(p) if p.exists() else LabelSchema.default()

    @property
    def material_names(self) -> dict[int, str]:
        legend = self.card().get("materials", {})
        return {int(k): (v["name"] if isinstance(v, dict) else str(v)) for k, v in legend.items()}

    # ---- what is in it -----------------------------------------------------------------------
    def split_sequences(self, split: str) -> list[str]:
        if split not in SPLITS:
            raise DataError(None, f"unknown split {split!r}; known: {', '.join(SPLITS)}")
        splits = self._splits or self.card().get("splits") or {"train": ["00"], "val": ["01"]}
        return [sequence_name(s, self.root / "dataset.json") for s in splits[split]]

    def sequences(self, split: str) -> list[SequenceDir]:
        root = self.ensure_ready()
        seqs = []
        for s in self.split_sequences(split):
            # checked here too: subclasses (datasets/real.py) list the names their own way
            path = root / "sequences" / sequence_name(s, root / "dataset.json")
            if not path.is_dir():
                raise DataError(path, f"sequence {s} of split {split!r} is missing")
            seqs.append(SequenceDir(path, self.schema))
        return seqs

    def frames(self, split: str, labels: bool = True) -> Iterator[Frame]:
        for seq in self.sequences(split):
            yield from seq.frames(labels=labels)


# imported point-cloud maps (`lzbench import las|laz|ply|pcd`): tiles of a survey, no flight and no raw scans
MAP_FORMATS = ("las", "laz", "ply", "pcd")


def has_flight(card: dict[str, Any]) -> bool:
    """Whether a dataset's sequences are scans along a flight (synthetic presets, SemanticKITTI, bags),
    as opposed to an imported map cut into tiles (whose "poses" are tile positions, not a trajectory)."""
    return str(card.get("format", "")).lower() not in MAP_FORMATS
