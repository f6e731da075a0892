"""Generalisation sweeps: trained methods scored on perturbed copies of the evaluation data.

`Sweep(config).run()` writes OUT/sweep.json (docs/sweeps.md; the format is `lzbench.sweepfile`'s).
For each seed, method and (training dataset, evaluation dataset) pair it builds and fits the method
as `lzbench run` does (`build_method` + `fit_group` on the TRAINING dataset, so a cached checkpoint
is reused), takes the evaluation items as `run` does (`PipelineSource.items(dataset, method.input,
"val", scale, seed)`) and scores it, through `deploy` + `EvalRunner`, on:

- density: a seeded random share of each cloud's points (`lzbench.pipeline.perturb.subsample`);
- range_noise_m: Gaussian range noise along each point's ray from the sensor (`range_noise`); the
  sensor positions are those of `sensor_positions`;
- intensity_gain: intensity scaled and clipped to [0, 1] (`intensity_gain`);
- sensor: the same dataset generated with another sensor (`sensor_dataset`), where the dataset's
  generator offers it; otherwise the point is listed under "skipped" with the reason.

The perturbed clouds are a pure function of (seed, dataset, perturbation, crop index), the same for
every method, so methods are compared on identical inputs (and `crop_confusion` allows a paired
bootstrap). sweep.json is rewritten (atomically) after every record; `resume` skips the records it
holds, so an interrupted sweep continues where it stopped.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.backends import REFERENCE_BACKEND
from lzbench.dataset import Dataset, has_flight
from lzbench.errors import DataError, LzbenchError, OutputExistsError, UnknownNameError
from lzbench.fsutil import folder_lock
from lzbench.lazyseq import LazySequence
from lzbench.metrics import MODES
from lzbench.mixture import refuse_evaluation_on_mixtures
from lzbench.pipeline import perturb
from lzbench.results import NO_NETWORK
from lzbench.runner.evaluate import EvalResult, EvalRunner, NotDeployable, deploy
from lzbench.runner.fit import BuiltMethod, FitRunner, build_method, fit_group
from lzbench.runner.sources import (
    DataSource,
    EvalItem,
    PipelineSource,
    raw_scan_refusal,
    scored_share,
    training_refusal,
)
from lzbench.runner.trust import crop_confusion
from lzbench.scales import get_scale
from lzbench.sweepfile import PERTURBATIONS, SENSOR, SWEEP_FILE, new_sweep, point_key, read_sweep, write_sweep

PERTURBATION_NAMES = perturb.NAMES  # command-line name -> sweep.json name
DEFAULT_VALUES = perturb.DEFAULT_VALUES
# ConfusionMatrix.compute's figures that are not scalars (kept out of a record's "metrics")
NOT_SCALAR = ("mode", "confusion", "per_material")


def parse_perturbations(text: str | Sequence[str]) -> list[str]:
    """'density,range_noise,...' (command-line or sweep.json names) -> sweep.json names, in order."""
    parts = [p.strip() for p in text.split(",")] if isinstance(text, str) else [str(p).strip() for p in text]
    out: list[str] = []
    for part in (p for p in parts if p):
        name = PERTURBATION_NAMES.get(part, part if part in PERTURBATIONS else None)
        if name is None:
            raise UnknownNameError("perturbation", part, list(PERTURBATION_NAMES))
        if name not in out:
            out.append(name)
    if not out:
        raise LzbenchError(f"no perturbation named in {text!r}; known: {', '.join(PERTURBATION_NAMES)}")
    return out


@dataclass
class SweepConfig:
    methods: list[str]
    datasets: list[str]  # evaluation datasets
    train_on: list[str] | None = None  # None: each evaluation dataset is its own training dataset
    perturbations: list[str] = field(default_factory=lambda: list(PERTURBATIONS))
    values: dict[str, list[Any]] = field(default_factory=dict)  # per perturbation; DEFAULT_VALUES otherwise
    scale: str = "quick"
    seeds: list[int] = field(default_factory=lambda: [0])
    backend: str | None = None  # None: torch for learned methods, the method's own code otherwise
    metric_mode: str = "strict"
    selection: str = "holdout"  # where learned methods select (lzbench.runner.fit.fit_splits), as `run` does
    device: str = "cpu"
    threads: int | None = None
    out: Path = Path("sweep")
    force: bool = False
    resume: bool = False
    retrain: bool = False
    progress: bool = True
    checkpoint_dir: Path | None = None
    options: dict[str, dict[str, Any]] = field(default_factory=dict)

    def values_of(self, perturbation: str) -> list[Any]:
        return list(self.values.get(perturbation) or DEFAULT_VALUES[perturbation])


@dataclass(frozen=True)
class Point:
    """One record of the sweep: a method, trained on one dataset, scored on one perturbed dataset."""

    method: str
    dataset: str
    train_dataset: str
    seed: int
    perturbation: str
    value: float | str

    @property
    def key(self) -> tuple[str, str, str, int, str, str]:
        return point_key(self.__dict__)

    def __str__(self) -> str:
        trained = "" if self.train_dataset == self.dataset else f" (trained on {self.train_dataset})"
        return f"{self.method} / {self.dataset}{trained} / seed {self.seed} / {self.perturbation} {self.value}"


def check_values(perturbation: str, values: Sequence[Any]) -> list[Any]:
    """The values of one perturbation, checked (a bad one raises LzbenchError naming it)."""
    if perturbation == SENSOR:
        return [str(v) for v in values]
    out = []
    for v in values:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise LzbenchError(f"{perturbation}: {v!r} is not a number") from None
        ok = {
            "density": 0.0 < x <= 1.0,
            "range_noise_m": np.isfinite(x) and x >= 0.0,
            "intensity_gain": np.isfinite(x) and x > 0.0,
        }[perturbation]
        if not ok:
            need = {"density": "in (0, 1]", "range_noise_m": ">= 0 (metres)", "intensity_gain": "> 0"}[perturbation]
            raise LzbenchError(f"{perturbation}: {v!r} must be {need}")
        out.append(x)
    return out


# ---- the data a point is scored on ----------------------------------------------------------------
def item_seed(seed: int, dataset: str, perturbation: str, index: int) -> list[int]:
    """The random stream of one perturbed cloud: the same for every method (paired comparisons)."""
    return [int(seed), zlib.crc32(dataset.encode()), zlib.crc32(perturbation.encode()), int(index)]


def sensor_track(dataset: Dataset) -> np.ndarray | None:
    """World positions of the sensor over the evaluation split (every scan start), or None when the
    dataset has no flight (an imported map: its poses.txt holds tile positions)."""
    if not has_flight(dataset.card()):
        return None
    tracks = [seq.poses()[:, :3, 3] for seq in dataset.sequences("val") if (seq.path / "poses.txt").exists()]
    tracks = [t for t in tracks if len(t)]
    return np.concatenate(tracks) if tracks else None


def sensor_positions(item: EvalItem, input_kind: str, track: np.ndarray | None) -> np.ndarray | None:
    """Where the rays of `item`'s points start, in its cloud's frame (`perturb.ray_directions`):
    a raw scan is in its sensor's frame (the origin); a map crop's points come from the flight, so
    each point's ray starts at the nearest scan-start position of the track; None (vertical rays)
    when the dataset has no sensor track."""
    if input_kind != "map-crop":
        return np.zeros(3)
    if track is None:
        return None
    return track - item.cloud.origin


class PerturbedItems(LazySequence[EvalItem]):
    """The items with one perturbation applied, each perturbed when indexed (the same every time)."""

    def __init__(
        self,
        items: Sequence[EvalItem],
        perturbation: str,
        value: float,
        seed: int,
        dataset: str,
        input_kind: str,
        track: np.ndarray | None,
    ):
        self.items, self.perturbation, self.value = items, perturbation, float(value)
        self.seed, self.dataset, self.input_kind, self.track = int(seed), dataset, input_kind, track

    def __len__(self) -> int:
        return len(self.items)

    def item(self, i: int) -> EvalItem:
        item, p = self.items[i], self.perturbation
        sensor = sensor_positions(item, self.input_kind, self.track) if p == "range_noise_m" else None
        seed = item_seed(self.seed, self.dataset, p, item.index)
        return replace(item, cloud=perturb.perturb(item.cloud, p, self.value, seed, sensor))


def perturbed_items(
    items: Sequence[EvalItem],
    perturbation: str,
    value: float,
    seed: int,
    dataset: str,
    input_kind: str,
    track: np.ndarray | None,
) -> Sequence[EvalItem]:
    """The perturbed items: a list for in-memory items, a lazy view of streamed ones (`--scale
    paper`), so no pass holds every perturbed crop at once."""
    view = PerturbedItems(items, perturbation, value, seed, dataset, input_kind, track)
    return list(view) if isinstance(items, list) else view


def sensor_dataset(name: str, sensor: str, scale: str, seed: int) -> Dataset:
    """`name` generated again with `sensor` (the same preset, terrain and flights, another scanner).

    A dataset class offers this by listing the sensors it can be generated with in `SENSORS` and
    taking `sensor=` when created. Raises LzbenchError (the reason the point is skipped) otherwise.
    """
    from lzbench.registry import create_dataset, get_dataset_class

    cls = get_dataset_class(name)
    offered = tuple(getattr(cls, "SENSORS", ()) or ())
    if sensor not in offered:
        why = f"it offers {', '.join(offered)}" if offered else "its generator offers no sensor swap"
        raise LzbenchError(f"dataset {name} cannot be generated with sensor {sensor!r} ({why})")
    return create_dataset(name, scale=scale, seed=seed, sensor=sensor)


def native_sensor(dataset: Dataset) -> str | None:
    sensor = dataset.card().get("sensor")
    return str(sensor.get("name")) if isinstance(sensor, dict) and sensor.get("name") else None


def scalar_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if k not in NOT_SCALAR}


# ---- the sweep -------------------------------------------------------------------------------------
class Sweep:
    def __init__(
        self,
        config: SweepConfig,
        source: DataSource | None = None,
        log: Callable[[str], None] | None = None,
    ):
        from lzbench.backends import list_backends
        from lzbench.envinfo import environment
        from lzbench.progress import progress_write
        from lzbench.registry import get_method_class, list_datasets
        from lzbench.timing import fix_threads

        self.config = config
        if config.metric_mode not in MODES:
            raise UnknownNameError("metric mode", config.metric_mode, list(MODES))
        if config.backend is not None and config.backend not in list_backends():
            raise UnknownNameError("backend", config.backend, list_backends())
        self.scale = get_scale(config.scale)
        self.perturbations = parse_perturbations(config.perturbations)
        self.values = {p: check_values(p, config.values_of(p)) for p in self.perturbations}
        self.method_classes = {m: get_method_class(m) for m in config.methods}
        refuse_evaluation_on_mixtures(config.datasets, list_datasets())
        self.source: DataSource = source or PipelineSource(progress=config.progress)
        self.log: Callable[[str], None] = log or progress_write
        self.fitter = FitRunner(config.checkpoint_dir, config.retrain, config.progress, self.log)
        self.threads = fix_threads(config.threads)
        self.env = environment(self.threads)
        self.path = Path(config.out) / SWEEP_FILE
        self.records: list[dict[str, Any]] = []
        self.skipped: list[dict[str, Any]] = []
        self._datasets: dict[tuple[str, int, str | None], Dataset] = {}
        self._shares: dict[tuple[str, str], float | None] = {}

    # -- planning
    def pairs(self) -> list[tuple[str, str]]:
        """(training dataset, evaluation dataset) pairs."""
        c = self.config
        if not c.train_on:
            return [(d, d) for d in c.datasets]
        return [(a, d) for a in c.train_on for d in c.datasets]

    def plan(self) -> list[Point]:
        return [
            Point(m, d, a, int(s), p, v)
            for s in self.config.seeds
            for m in self.config.methods
            for a, d in self.pairs()
            for p in self.perturbations
            for v in self.values[p]
        ]

    def backend_for(self, method: str) -> str:
        if not self.method_classes[method].learned:
            return NO_NETWORK
        return self.config.backend or REFERENCE_BACKEND

    # -- running
    def run(self) -> dict[str, Any]:
        with folder_lock(self.config.out):
            self._open()
            # skipped points are tried again: what was missing (a generator's sensor swap) may be there now
            self.skipped = []
            done = {point_key(r) for r in self.records}
            todo = [p for p in self.plan() if p.key not in done]
            if len(todo) < len(self.plan()):
                self.log(f"resume: {len(self.plan()) - len(todo)} of {len(self.plan())} sweep points in {self.path}")
            groups: dict[tuple[str, str, int], list[Point]] = {}
            for p in todo:
                groups.setdefault((p.method, p.train_dataset, p.seed), []).append(p)
            for (mname, train_name, seed), points in groups.items():
                self._run_group(mname, train_name, seed, points)
            self._save()
            return self.document()

    def document(self) -> dict[str, Any]:
        c = self.config
        return new_sweep(
            scale=c.scale,
            metric_mode=c.metric_mode,
            seeds=c.seeds,
            perturbations={p: self.values[p] for p in self.perturbations},
            records=self.records,
            skipped=self.skipped,
            env=self.env,
        )

    def _open(self) -> None:
        c = self.config
        if not self.path.exists():
            return
        if not (c.resume or c.force):
            raise OutputExistsError(f"{self.path} exists; --resume continues that sweep, --force replaces it")
        if c.force:
            return
        try:
            doc = read_sweep(self.path)
        except DataError as exc:
            raise DataError(self.path, f"cannot resume from it: {exc.problem}") from exc
        for name, ours in (("scale", c.scale), ("metric_mode", c.metric_mode)):
            if doc.get(name) != ours:
                raise DataError(
                    self.path,
                    f"was computed with {name} {doc.get(name)!r}, this sweep uses {ours!r}; use another --out",
                )
        self.records, self.skipped = doc["records"], doc["skipped"]

    def _save(self) -> None:
        write_sweep(self.path, self.document())

    def _dataset(self, name: str, seed: int, sensor: str | None = None) -> Dataset:
        from lzbench.registry import create_dataset

        key = (name, int(seed), sensor)
        if key not in self._datasets:
            c = self.config
            if sensor is None:
                ds = create_dataset(name, scale=c.scale, seed=seed)
            else:
                ds = sensor_dataset(name, sensor, c.scale, seed)
            ds.ensure_ready(progress=c.progress)
            self._datasets[key] = ds
        return self._datasets[key]

    def _fit(self, mname: str, train_name: str, seed: int) -> tuple[BuiltMethod, Sequence[EvalItem]]:
        """The method fitted as `lzbench run` fits it (the same checkpoint), and its fit split's items."""
        c = self.config
        dataset = self._dataset(train_name, seed)
        built = build_method(mname, dataset, self.scale, seed, c.device, c.options.get(mname), c.selection)
        label = f"{mname} / trained on {train_name} / seed {seed}"
        group = fit_group(built, dataset, train_name, self.source, self.fitter, label)
        return group.built, group.train

    def _run_group(self, mname: str, train_name: str, seed: int, points: list[Point]) -> None:
        refusal = training_refusal(self.method_classes[mname], self._dataset(train_name, seed), train_name)
        if refusal:  # nothing to fit: every point of the group is skipped with the reason
            for p in points:
                self._skip(p, refusal)
            return
        built, train = self._fit(mname, train_name, seed)
        by_data: dict[tuple[str, str | None], list[Point]] = {}
        for p in points:
            try:
                sensor = str(p.value) if p.perturbation == SENSOR else None
                if sensor is not None and sensor == native_sensor(self._dataset(p.dataset, seed)):
                    sensor = None  # the dataset as it is: the unperturbed baseline
                by_data.setdefault((p.dataset, sensor), []).append(p)
            except LzbenchError as exc:
                self._skip(p, str(exc))
        for (dname, sensor), group in by_data.items():
            try:
                dataset = self._dataset(dname, seed, sensor)
            except LzbenchError as exc:
                for p in group:
                    self._skip(p, str(exc))
                continue
            self._score(built, train, dataset, group, swapped=sensor is not None)

    def _score(
        self,
        built: BuiltMethod,
        train: Sequence[EvalItem],
        dataset: Dataset,
        points: list[Point],
        swapped: bool,
    ) -> None:
        """Score one method on one dataset's evaluation items under each point's perturbation.

        The unperturbed points (density 1, no noise, gain 1, the dataset's own sensor) are one
        evaluation, scored once and recorded under each of them."""
        c, method = self.config, built.method
        kind = method.input
        refusal = raw_scan_refusal(method, dataset, points[0].dataset)
        if refusal:
            for p in points:
                self._skip(p, refusal)
            return
        items = self.source.items(dataset, kind, "val", self.scale, points[0].seed)
        if not items:
            for p in points:
                self._skip(p, f"dataset {p.dataset} gives no {kind} evaluation clouds")
            return
        backend = self.backend_for(method.name)
        try:
            stages, info = deploy(method, backend, items, train, self.threads, c.device)
        except NotDeployable as exc:
            for p in points:
                self._skip(p, str(exc))
            return
        runner = EvalRunner(0, c.metric_mode, progress=c.progress)
        share = self._share(dataset, kind, items)
        track = sensor_track(dataset) if any(p.perturbation == "range_noise_m" for p in points) else None
        baseline: tuple[EvalResult, float] | None = None
        for p in points:
            identity = p.perturbation == SENSOR or float(p.value) == perturb.IDENTITY[p.perturbation]
            if identity and baseline is not None:
                result, seconds = baseline
                scored = items
            else:
                scored = (
                    items
                    if identity
                    else perturbed_items(items, p.perturbation, float(p.value), p.seed, p.dataset, kind, track)
                )
                t0 = time.perf_counter()
                result = runner.run(
                    method.name, stages, scored, desc=f"{p.method}/{p.perturbation}={p.value}", with_sites=False
                )
                seconds = time.perf_counter() - t0
                if identity:
                    baseline = (result, seconds)
            m = scalar_metrics(result.metrics)
            record = {
                "method": p.method,
                "dataset": p.dataset,
                "train_dataset": p.train_dataset,
                "seed": p.seed,
                "scale": c.scale,
                "data": dataset.kind,
                "input": kind,
                "backend": info.get("backend", backend),
                "perturbation": p.perturbation,
                "value": p.value,
                "data_path": str(dataset.root),
                "sensor": native_sensor(dataset),
                "selection": built.selection,
                "checkpoint_key": built.key,
                "metrics": m,
                "share_scored": share,
                **self._uncertainty(result, scored, p.seed),
                "seconds": round(seconds, 3),
            }
            self.records.append(record)
            self._save()
            self.log(f"{p}: mIoU {_fmt(m['miou'])}, unsafe-LZ {_fmt(m['unsafe_lz_rate'])}, {m['points']:,} points")

    def _uncertainty(self, result: EvalResult, items: Sequence[EvalItem], seed: int) -> dict[str, Any]:
        """Per-crop confusion matrices and bootstrap intervals, as `run` records them (lzbench.runner.trust)."""
        from lzbench.stats import bootstrap_ci

        confs = crop_confusion(result.predictions, items)
        return {"crop_confusion": confs, "ci95": bootstrap_ci(confs, self.config.metric_mode, seed=seed)}

    def _share(self, dataset: Dataset, kind: str, items: Sequence[EvalItem]) -> float | None:
        key = (str(dataset.root), kind)
        if key not in self._shares:
            self._shares[key] = scored_share(dataset, kind, items, self.scale)
        return self._shares[key]

    def _skip(self, p: Point, reason: str) -> None:
        self.skipped.append({**{k: getattr(p, k) for k in p.__dataclass_fields__}, "reason": reason})
        self._save()
        self.log(f"SKIPPED {p}: {reason}")


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"
