"""A mixture of datasets to train on: `lzbench run --train-on A+B` fits one model on A and B together.

Sim-to-real transfer (docs/sim2real.md) found that presets are good on different real tiles; a
model fitted on their union is the usual next step. A mixture is a training set only: its fit and
held-out parts are its parts' (each split spatially on its own map, lzbench.pipeline.holdout),
concatenated in the order the name gives, so `A+B` and `B+A` are two fits (the sample order, and so
the result, differs). It is never an evaluation target: a score on the union would hide which part
a model fails on, so `--datasets` refuses it; evaluate on each part, or on other data.

The checkpoint key holds every part's card (lzbench.runner.fit.keyed_card), so a change to any part
refits. A raw-scan method needs one spherical image for all of its scans: parts with different
sensors are refused for it (map-crop methods take any mix).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any, ClassVar

from lzbench.dataset import Dataset
from lzbench.errors import DataError, LzbenchError

SEPARATOR = "+"


def _split(name: str, known: Collection[str]) -> list[str]:
    """`name` cut at each `+` that a registered dataset name (one of `known`) follows, so a `+` inside
    a part's path (`semantickitti:/data/a+b`) stays in that part."""
    parts: list[str] = []
    for token in name.split(SEPARATOR):
        if parts and token.partition(":")[0].strip() not in known:
            parts[-1] += SEPARATOR + token
        else:
            parts.append(token)
    return [p.strip() for p in parts]


def is_mixture(name: str, known: Collection[str]) -> bool:
    """Whether a dataset argument names a mixture: `A+B`, each part a dataset argument (`known`: the
    registered dataset names, `lzbench.registry.list_datasets()`)."""
    return SEPARATOR in name and len(_split(name, known)) > 1


def mixture_parts(name: str, known: Collection[str]) -> list[str]:
    """The part names of `A+B[+C...]`, none twice."""
    parts = _split(name, known)
    if len(parts) < 2:
        raise LzbenchError(f"{name!r} is not a mixture: expected dataset names joined by {SEPARATOR!r}")
    if len(set(parts)) != len(parts):
        raise LzbenchError(f"mixture {name!r} names a dataset twice")
    return parts


class MixedDataset(Dataset):
    """Several datasets fitted on as one (module docstring); sources read it part by part."""

    kind: ClassVar[str] = "mixture"
    description: ClassVar[str] = "a mixture of datasets to train on (A+B)"

    def __init__(self, name: str, parts: Sequence[Dataset]):
        super().__init__(scale=parts[0].scale, seed=parts[0].seed)
        self.mixture_name = name
        self.parts = list(parts)

    @property
    def root(self) -> Path:
        return self.parts[0].root  # where messages point; each part reads its own folder

    def ensure_ready(self, progress: bool = True) -> Path:
        for part in self.parts:
            part.ensure_ready(progress=progress)
        return self.root

    def card(self) -> dict[str, Any]:
        cards = [p.card() for p in self.parts]
        card: dict[str, Any] = {
            "name": self.mixture_name,
            "kind": self.kind,
            "scale": self.scale,
            "seed": self.seed,
            "mixture": cards,
        }
        # what every part agrees on is the mixture's too (a raw-scan method reads "sensor")
        for key in ("sensor", "format"):
            values = [c.get(key) for c in cards]
            if values[0] is not None and all(v == values[0] for v in values):
                card[key] = values[0]
        return card

    def sensor_names(self) -> list[str | None]:
        return [(p.card().get("sensor") or {}).get("name") for p in self.parts]

    @property
    def material_names(self) -> dict[int, str]:
        names: dict[int, str] = {}
        for part in self.parts:
            for code, name in part.material_names.items():
                names.setdefault(code, name)
        return names

    def split_sequences(self, split: str) -> list[str]:
        raise DataError(self.root, f"mixture {self.mixture_name!r} has no sequences of its own: read its parts")


def refuse_evaluation_on_mixtures(names: Sequence[str], known: Collection[str]) -> None:
    """`--datasets` takes no mixture (module docstring)."""
    for name in names:
        if is_mixture(name, known):
            parts = " and ".join(mixture_parts(name, known))
            raise LzbenchError(
                f"dataset {name!r} is a mixture, which is a training set only (--train-on {name}): "
                f"evaluate on its parts ({parts}) or on other data"
            )


def mixed_sensor_refusal(dataset: MixedDataset) -> str | None:
    """Why a raw-scan method cannot fit on this mixture (its parts come from different sensors), or None."""
    sensors = dataset.sensor_names()
    if len(set(sensors)) <= 1:
        return None
    listed = ", ".join(f"{p.name or p.root}: {s}" for p, s in zip(dataset.parts, sensors))
    return (
        f"the parts of mixture {dataset.mixture_name!r} come from different sensors ({listed}); a raw-scan "
        "method projects every scan with one sensor's image, so it is not fitted on them"
    )
