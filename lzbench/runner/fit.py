"""Build a method for a dataset, then fit it or load the checkpoint an identical fit cached.

`build_method` is the one place that turns (method name, dataset, scale, seed, overrides) into a
method and its checkpoint key; `lzbench run`, its resume check and `lzbench train` all call it,
so they cannot disagree on which checkpoint belongs to which run.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lzbench.dataset import Dataset
from lzbench.errors import DataError
from lzbench.fsutil import atomic_path
from lzbench.method import Method
from lzbench.scales import Scale
from lzbench.types import PointCloud

CHECKPOINT_FORMAT = "lzbench-checkpoint/1"


def keyed_card(dataset: Dataset, card: dict[str, Any]) -> dict[str, Any]:
    """The card a checkpoint is keyed by: real data without dataset.json is told apart by its folder."""
    return {**card, "root": str(dataset.root)} if dataset.kind == "real" else card


def checkpoint_key(method: Method, card: dict[str, Any], seed: int, scale: Scale) -> str:
    material = {
        "method": method.config(),
        "input": method.input,
        "dataset": card,
        "seed": int(seed),
        "scale": scale.as_dict(),
    }
    blob = json.dumps(material, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


@dataclass
class BuiltMethod:
    """A method built for one dataset, with the card and key its checkpoint is cached under."""

    method: Method
    card: dict[str, Any]  # the keyed card
    scale: Scale
    seed: int
    key: str

    @property
    def config(self) -> dict[str, Any]:
        """The method's settings as results.json stores them (JSON round trip: tuples become lists)."""
        return json.loads(json.dumps(self.method.config(), default=str))


def build_method(
    name: str,
    dataset: Dataset,
    scale: Scale,
    seed: int,
    device: str = "cpu",
    overrides: dict[str, Any] | None = None,
) -> BuiltMethod:
    """The method `name` as a run on `dataset` builds it: the dataset's options, then `overrides`."""
    from lzbench.registry import create_method, get_method_class

    card = dataset.card()
    options = {**get_method_class(name).options_for_dataset(card), **(overrides or {})}
    method = create_method(name, scale=scale.name, seed=seed, device=device, **options)
    keyed = keyed_card(dataset, card)
    return BuiltMethod(method, keyed, scale, int(seed), checkpoint_key(method, keyed, seed, scale))


class FitRunner:
    """Fit on the train split, or load the checkpoint an identical fit left in the cache."""

    def __init__(
        self,
        checkpoint_dir: Path,
        retrain: bool = False,
        progress: bool = True,
        log: Callable[[str], None] = print,
        save: bool = True,
    ):
        self.checkpoint_dir = Path(checkpoint_dir)
        self.retrain = retrain
        self.progress = progress
        self.log = log
        self.save = save  # False on the other ranks of a torchrun training: rank 0 writes the file
        self.fits = 0  # how many times a method was really trained (tests count on it)

    def path_for(self, built: BuiltMethod) -> Path:
        return self.checkpoint_dir / f"{built.method.name}-{built.key}.pt"

    def run(self, built: BuiltMethod, train: Sequence[PointCloud], val: Sequence[PointCloud]) -> dict[str, Any]:
        import torch

        method, key = built.method, built.key
        path = self.path_for(built)
        if path.exists() and not self.retrain:
            # our own cache file (state dicts may hold numpy thresholds), so a full unpickle is fine
            saved = torch.load(path, map_location="cpu", weights_only=False)
            method.load_state_dict(saved["state"])
            return {**saved["fit"], "cached": True, "checkpoint": str(path)}
        self.fits += 1
        t0 = time.perf_counter()
        report = method.fit(list(train), list(val), progress=self.progress) or {}
        seconds = time.perf_counter() - t0
        fit = {
            **{k: v for k, v in report.items() if k != "seconds"},
            "seconds": seconds,
            "train_crops": len(train),
            "val_crops": len(val),
            "checkpoint_key": key,
        }
        blob = {
            "format": CHECKPOINT_FORMAT,
            "method": method.name,
            "config": method.config(),
            "init": {"scale": method.scale, "seed": method.seed, "options": method.options},
            "key": key,
            "dataset": built.card.get("name"),
            "fit": fit,
            "state": method.state_dict(),
        }
        if self.save:
            with atomic_path(path) as tmp:
                torch.save(blob, tmp)
        return {**fit, "cached": False, "checkpoint": str(path)}


def load_checkpoint_method(path: str | Path, device: str = "cpu") -> Method:
    """Rebuild a fitted method from a checkpoint FitRunner wrote (for `lzbench export`)."""
    import torch

    from lzbench.registry import create_method

    path = Path(path)
    if not path.exists():
        raise DataError(path, "checkpoint not found")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is bad input here
        raise DataError(path, f"not a readable checkpoint: {exc}") from exc
    if not isinstance(saved, dict) or saved.get("format") != CHECKPOINT_FORMAT:
        raise DataError(path, "not an lzbench checkpoint (written by `lzbench run`)")
    init = saved["init"]
    method: Method = create_method(
        saved["method"], scale=init["scale"], seed=init["seed"], device=device, **init["options"]
    )
    method.load_state_dict(saved["state"])
    return method
