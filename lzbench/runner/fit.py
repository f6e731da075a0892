"""Build a method for a dataset, then fit it or load the checkpoint an identical fit cached.

`build_method` is the one place that turns (method name, dataset, scale, seed, overrides) into a
method and its checkpoint key; `lzbench run`, its resume check and `lzbench train` all call it,
so they cannot disagree on which checkpoint belongs to which run. `fit_group` is the one fit of a
(method, training dataset, seed) that `lzbench run` and `lzbench sweep` score: the items of the fit
splits, then `FitRunner.run` on them.
"""

from __future__ import annotations

import copy
import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lzbench.checkpoints import read_checkpoint, save_checkpoint
from lzbench.dataset import Dataset
from lzbench.errors import DataError, LzbenchError, UnknownNameError
from lzbench.fsutil import cache_dir
from lzbench.method import Method
from lzbench.runner.sources import DataSource, EvalItem, clouds_of
from lzbench.scales import Scale
from lzbench.types import PointCloud


def keyed_card(dataset: Dataset, card: dict[str, Any]) -> dict[str, Any]:
    """The card a checkpoint is keyed by: real data without dataset.json is told apart by its folder;
    a mixture by its parts' keyed cards, in order."""
    from lzbench.mixture import MixedDataset

    if isinstance(dataset, MixedDataset):
        return {**card, "mixture": [keyed_card(p, c) for p, c in zip(dataset.parts, card["mixture"])]}
    return {**card, "root": str(dataset.root)} if dataset.kind == "real" else card


def checkpoint_key(method: Method, card: dict[str, Any], seed: int, scale: Scale, selection: str = "holdout") -> str:
    material = {
        "method": method.config(),
        "input": method.input,
        "dataset": card,
        "seed": int(seed),
        "scale": scale.as_dict(),
        # what the fit saw: the fit part + holdout (lzbench.pipeline.holdout), or train + val
        "selection": selection,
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
    selection: str = "holdout"

    @property
    def splits(self) -> tuple[str, str]:
        """The (fit, select) splits its fit reads: never the evaluation split under "holdout"."""
        return fit_splits(self.selection)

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
    selection: str = "holdout",
) -> BuiltMethod:
    """The method `name` as a run on `dataset` builds it: the dataset's options, then `overrides`;
    `selection` says where its fit selects (`fit_splits`), and keys the checkpoint."""
    from lzbench.registry import create_method, get_method_class

    fit_splits(selection)  # an unknown selection fails here, before any data
    card = dataset.card()
    options = {**get_method_class(name).options_for_dataset(card), **(overrides or {})}
    method = create_method(name, scale=scale.name, seed=seed, device=device, **options)
    keyed = keyed_card(dataset, card)
    key = checkpoint_key(method, keyed, seed, scale, selection)
    return BuiltMethod(method, keyed, scale, int(seed), key, selection)


def fit_splits(selection: str) -> tuple[str, str]:
    """The splits a fit trains and selects on: ("fit", "holdout"), the two spatially separate parts of
    the training split (default; lzbench.pipeline.holdout), ("fit-matched", "holdout-matched") with
    the holdout band placed to match the training split's class mix, or ("train", "val"), the paper's practice."""
    from lzbench.pipeline.holdout import FIT, HOLDOUT, SELECTION_PLACEMENT, SELECTIONS, part_name

    if selection not in SELECTION_PLACEMENT:
        raise UnknownNameError("selection", selection, list(SELECTIONS))
    placement = SELECTION_PLACEMENT[selection]
    if placement is None:
        return "train", "val"
    return part_name(FIT, placement), part_name(HOLDOUT, placement)


def default_checkpoint_dir() -> Path:
    """Where fits are cached unless a run names another folder: $LZBENCH_CACHE/checkpoints."""
    return cache_dir() / "checkpoints"


class FitRunner:
    """Fit on the train split, or load the checkpoint an identical fit left in the cache."""

    def __init__(
        self,
        checkpoint_dir: Path | None,  # None: default_checkpoint_dir()
        retrain: bool = False,
        progress: bool = True,
        log: Callable[[str], None] = print,
        save: bool = True,
    ):
        self.checkpoint_dir = default_checkpoint_dir() if checkpoint_dir is None else Path(checkpoint_dir)
        self.retrain = retrain
        self.progress = progress
        self.log = log
        self.save = save  # False on the other ranks of a torchrun training: rank 0 writes the file
        self.fits = 0  # how many times a method was really trained (tests count on it)

    def path_for(self, built: BuiltMethod) -> Path:
        return self.checkpoint_dir / f"{built.method.name}-{built.key}.pt"

    def run(self, built: BuiltMethod, train: Sequence[PointCloud], val: Sequence[PointCloud]) -> dict[str, Any]:
        method, key = built.method, built.key
        path = self.path_for(built)
        if path.exists() and not self.retrain:
            cached = self._load_cached(built, path)
            if cached is not None:
                return {**cached, "cached": True, "checkpoint": str(path)}
        self.fits += 1
        t0 = time.perf_counter()
        # clouds from the crop cache (`--scale paper`) are handed on as a view that maps each crop
        # afresh, so a pass over all of them holds one crop's pages (lzbench.pipeline.cropcache)
        from lzbench.pipeline.cropcache import lazy_clouds

        report = method.fit(lazy_clouds(train), lazy_clouds(val), progress=self.progress) or {}
        seconds = time.perf_counter() - t0
        fit = {
            **{k: v for k, v in report.items() if k != "seconds"},
            "seconds": seconds,
            "train_crops": len(train),
            "val_crops": len(val),
            "selection": built.selection,
            "checkpoint_key": key,
        }
        if method.learned:  # a run stopped by max_steps says so in results.json's `fit`
            fit["cut_short"] = bool(report.get("cut_short", False))
        blob = {
            "method": method.name,
            "config": method.config(),
            "init": {"scale": method.scale, "seed": method.seed, "options": method.options},
            "key": key,
            "dataset": built.card.get("name"),
            "fit": fit,
            "state": method.state_dict(),
        }
        if self.save:
            save_checkpoint(path, blob)
        return {**fit, "cached": False, "checkpoint": str(path)}

    def _load_cached(self, built: BuiltMethod, path: Path) -> dict[str, Any] | None:
        """The cached fit report with its state loaded into the method, or None (logged) to fit again.

        The cache may be shared, so its files are input like any other: read without pickle, and a
        file that is damaged, needs pickle or belongs to another run is replaced by a new fit.
        """
        method = built.method
        try:
            saved = read_checkpoint(path)
            if saved["method"] != method.name or saved["key"] != built.key:
                raise DataError(path, f"holds {saved['method']} with key {saved['key']}, not this run's")
        except DataError as exc:
            self.log(f"checkpoint {path} is unreadable ({exc.problem}): fitting again")
            return None
        # a state that fails half way leaves the method half loaded: the refit must start from the
        # untouched initial state (a network's initial weights), or it would not reproduce the run
        try:
            before: dict[str, Any] | None = copy.deepcopy(method.state_dict())
        except Exception:  # noqa: BLE001 - an unfitted method may have no state yet: fit() sets all of it
            before = None
        try:
            method.load_state_dict(saved["state"])
        except Exception as exc:  # noqa: BLE001 - the file's content is untrusted; any failure means refit
            if before is not None:
                method.load_state_dict(before)
            problem = exc.problem if isinstance(exc, DataError) else _gist(exc)
            self.log(
                f"checkpoint {path} is unreadable (its state does not fit {method.name}: {problem}): fitting again"
            )
            return None
        return dict(saved["fit"])


@dataclass
class FitGroup:
    """One fit of a run or a sweep: a method built for its training dataset and seed, fitted once on
    that dataset's fit splits (or its cached checkpoint loaded); every evaluation of the group scores it."""

    built: BuiltMethod
    train: Sequence[EvalItem]  # the fit split's items (also what a backend calibrates on)
    select: Sequence[EvalItem]  # the items the fit selected on
    fit: dict[str, Any]  # `FitRunner.run`'s report: results.json's "fit"

    @property
    def holdout(self) -> Sequence[EvalItem] | None:
        """The held-out part the fit selected on, under a holdout selection; None under "val" (the
        paper's practice: it selected on the evaluation split itself)."""
        from lzbench.pipeline.holdout import uses_holdout

        return self.select if uses_holdout(self.built.selection) else None


def fit_group(
    built: BuiltMethod,
    dataset: Dataset,
    name: str,
    source: DataSource,
    fitter: FitRunner,
    label: str | None = None,
) -> FitGroup:
    """Fit `built` on `dataset`'s fit splits (`built.splits`: never the evaluation split under
    "holdout"), or load the checkpoint an identical fit cached (`fitter`).

    `name` is the dataset as the run names it; the checkpoint is logged (the fitter's log) under
    `label`, by default "METHOD / NAME / seed SEED". A split without clouds for the method's input
    is a DataError naming the dataset's folder, raised before anything is fitted.
    """
    kind = built.method.input
    fit_split, select_split = built.splits
    train = source.items(dataset, kind, fit_split, built.scale, built.seed)
    select = source.items(dataset, kind, select_split, built.scale, built.seed)
    if not train or not select:
        raise DataError(
            dataset.root,
            f"dataset {name} gave {len(train)} {fit_split} and {len(select)} {select_split} clouds for {kind}",
        )
    fit = fitter.run(built, clouds_of(train), clouds_of(select))
    how = "cached" if fit.get("cached") else "fitted now"
    label = label or f"{built.method.name} / {name} / seed {built.seed}"
    fitter.log(f"{label}: checkpoint {fit.get('checkpoint')} ({how})")
    return FitGroup(built, train, select, fit)


def load_checkpoint_method(path: str | Path, device: str = "cpu") -> Method:
    """Rebuild a fitted method from a checkpoint FitRunner wrote (for `lzbench export`).

    Reads without pickle; a file that needs pickle is refused (lzbench.checkpoints).
    Every problem with the file, including a method or options this lzbench does not know, is a
    DataError naming it.
    """
    from lzbench.registry import create_method

    path = Path(path)
    saved = read_checkpoint(path)
    init = saved["init"]
    try:
        method: Method = create_method(
            saved["method"], scale=init["scale"], seed=init["seed"], device=device, **init["options"]
        )
    except (LzbenchError, TypeError, ValueError) as exc:  # an option this method does not take
        raise DataError(path, f"cannot rebuild its method: {exc}") from exc
    try:
        method.load_state_dict(saved["state"])
    except Exception as exc:  # noqa: BLE001 - the state is input: a mismatch is a bad file, not a bug here
        problem = exc.problem if isinstance(exc, DataError) else _gist(exc)
        raise DataError(path, f"its state does not fit {saved['method']}: {problem}") from exc
    return method


def _gist(exc: BaseException) -> str:
    """An exception in one line; torch's load_state_dict puts the tensor it refused on the second."""
    return f"{type(exc).__name__}: {' '.join(line.strip() for line in str(exc).splitlines()[:2])}"
