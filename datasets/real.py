"""Real-data datasets: any SemanticKITTI-layout tree (`semantickitti:PATH`), and one adapter per dataset
card (`mun-frl:PATH`, `mars-lvig:PATH`, `holyrood-paradise:PATH`) for trees made by `lzbench import`.

Splits come, in this order, from the `splits` option, from the tree's dataset.json (`"splits"`,
written by `lzbench import --splits`), or from the class default: train 00 / val 01 (the layout
CENet-LZ's released data uses). The cards in `datasets/cards/` say how each real dataset is
obtained and converted.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import ClassVar

from lzbench.dataset import SPLITS, Dataset
from lzbench.errors import DataError
from lzbench.registry import register_dataset


class RealDataset(Dataset):
    """A SemanticKITTI tree on disk; the root is required (`name:PATH`)."""

    kind: ClassVar[str] = "real"
    default_splits: ClassVar[dict[str, list[str]]] = {"train": ["00"], "val": ["01"]}
    card_file: ClassVar[str | None] = None  # datasets/cards/<card_file>

    def ensure_ready(self, progress: bool = True) -> Path:
        if self._root is None:
            hint = f" (see `datasets/cards/{self.card_file}`)" if self.card_file else ""
            raise DataError(None, f"dataset {self.name!r} needs a root: use '{self.name}:PATH'{hint}")
        if not self.root.is_dir():
            raise DataError(self.root, f"dataset {self.name!r}: no such folder")
        return super().ensure_ready(progress)

    def split_sequences(self, split: str) -> list[str]:
        if split not in SPLITS:
            raise DataError(None, f"unknown split {split!r}; known: {', '.join(SPLITS)}")
        splits = self._splits or self.card().get("splits") or self.default_splits
        if split not in splits:
            raise DataError(self.root / "dataset.json", f"no {split!r} split; it has {', '.join(splits)}")
        return [f"{int(s):02d}" if str(s).isdigit() else str(s) for s in splits[split]]

    @classmethod
    def card_text(cls) -> str:
        """The markdown dataset card, '' if the class has none."""
        if not cls.card_file:
            return ""
        return (resources.files("lzbench.datasets") / "cards" / cls.card_file).read_text()


@register_dataset("semantickitti")
class SemanticKittiDataset(RealDataset):
    description = "any SemanticKITTI-layout tree: semantickitti:PATH (e.g. from `lzbench import`)"


@register_dataset("mun-frl")
class MunFrlDataset(RealDataset):
    description = "MUN-FRL VLP-16 bags (Lighthouse, Bell412-1/-6) from `lzbench import bag`: mun-frl:PATH"
    card_file = "mun-frl.md"


@register_dataset("mars-lvig")
class MarsLvigDataset(RealDataset):
    description = "MARS-LVIG Livox Avia bags (HKairport02, AMtown03) from `import bag`: mars-lvig:PATH"
    card_file = "mars-lvig.md"


@register_dataset("holyrood-paradise")
class HolyroodParadiseDataset(RealDataset):
    description = "MUN's Holyrood and Paradise VLP-16 maps from `lzbench import pcd`: holyrood-paradise:PATH"
    card_file = "holyrood-paradise.md"
