"""The benchmark runner: methods x datasets x backends -> results.json, timings, predictions.

In the style of timm's benchmark.py, one runner class per kind of measurement, each producing a
flat block of the run record:

    FitRunner    trains a method on the train split (val split for selection), or loads the
                 checkpoint cached under a hash of (method config, dataset card, seed)   -> "fit"
    EvalRunner   runs the validation frames through prepare / network (a backend) / finish,
                 timing every step with device sync, warm-up excluded; confusion matrix,
                 per-material accuracy and landing-site metrics                -> "metrics", "sites", "timing"
    Benchmark    plans the cells, shards them, resumes, checks every backend's parity
                 against eager fp32, and writes OUT/ after every finished cell (docs/contracts.md)

`merge_runs` combines shard outputs into one run folder.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import re
import shutil
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from lzbench.dataset import Dataset, cache_dir
from lzbench.envinfo import cpu_model, environment, gpu_name
from lzbench.errors import DataError, LzbenchError, OutputExistsError, UnknownNameError
from lzbench.fsutil import atomic_path, write_json, write_text
from lzbench.io.semantickitti import read_label, write_frame, write_poses, write_predictions
from lzbench.method import Method, check_cloud
from lzbench.metrics import MODES, ConfusionMatrix
from lzbench.scales import Scale, get_scale
from lzbench.timing import FrameTiming, StepTimer, fix_threads, summarise, write_timing_csv
from lzbench.types import PointCloud

SCHEMA = "lzbench-results/1"
DEFAULT_DATASETS = ("holyrood-paradise-sim", "lighthouse-bell412-sim", "hkairport-amtown-sim")
NO_NETWORK_BACKEND = "numpy"  # methods without a network run once, under this name
REFERENCE_BACKEND = "torch"  # eager fp32: what every other backend is checked against
BACKEND_ORDER = (NO_NETWORK_BACKEND, "torch", "cpu-bf16", "onnxruntime", "ort-int8", "tensorrt")
PARITY_MIN_AGREEMENT = 0.999  # share of points with the eager fp32 label
PARITY_MAX_MIOU_DELTA = 0.005
CALIBRATION_FRAMES = 8  # training frames for static int8 calibration
EVAL_SEQUENCE = "00"
FINISHED = ("ok", "parity-failed")


class NotDeployable(LzbenchError):
    """The method has no fixed network a backend could take (e.g. ConvPoint's sampler): skipped."""


# ---- cells, plans, shards -------------------------------------------------------------------------
def slug(name: str) -> str:
    """A file-name-safe form of a dataset argument (`semantickitti:/data/x` -> `semantickitti_data_x`)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "dataset"


@dataclass(frozen=True, order=True)
class Cell:
    method: str
    dataset: str
    backend: str

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.method, self.dataset, self.backend)

    @property
    def stem(self) -> str:
        return f"{self.method}__{slug(self.dataset)}__{self.backend}"

    def __str__(self) -> str:
        return f"{self.method} / {self.dataset} / {self.backend}"


def backend_rank(name: str) -> tuple[int, str]:
    return (BACKEND_ORDER.index(name) if name in BACKEND_ORDER else len(BACKEND_ORDER), name)


def cell_sort_key(method: str, dataset: str, backend: str) -> tuple:
    return (method, dataset, backend_rank(backend))


def record_sort_key(rec: dict[str, Any]) -> tuple:
    return (
        rec.get("kind") == "timing-only",
        *cell_sort_key(rec["method"], rec.get("dataset") or "", rec["backend"]),
    )


def plan_cells(
    methods: Sequence[str],
    datasets: Sequence[str],
    backends: Sequence[str],
    has_network: Callable[[str], bool],
) -> list[Cell]:
    """Every (method, dataset, backend) cell, in canonical order; no-network methods get one cell."""
    cells = set()
    for m in methods:
        for d in datasets:
            for b in backends if has_network(m) else [NO_NETWORK_BACKEND]:
                cells.add(Cell(m, d, b))
    return sorted(cells, key=lambda c: cell_sort_key(*c.key))


def parse_shard(text: str) -> tuple[int, int]:
    """'i/n' with 0 <= i < n (SLURM: --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT)."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m or int(m.group(2)) < 1 or int(m.group(1)) >= int(m.group(2)):
        raise LzbenchError(f"bad shard {text!r}: expected i/n with 0 <= i < n, e.g. 0/4")
    return int(m.group(1)), int(m.group(2))


def shard_cells(cells: Sequence[Cell], index: int, count: int) -> list[Cell]:
    """A deterministic share: (method, dataset) groups dealt round-robin in canonical order.

    Sharding by group, not by cell, keeps a method's training and all its backends on one shard,
    so no two shards train the same checkpoint.
    """
    groups = sorted({(c.method, c.dataset) for c in cells})
    mine = {g for i, g in enumerate(groups) if i % count == index}
    return [c for c in cells if (c.method, c.dataset) in mine]


def resolve_names(
    kind: str, requested: Iterable[str] | None, known: list[str], default: Sequence[str]
) -> list[str]:
    """Comma lists / globs -> names, in the order asked; an unmatched name raises UnknownNameError."""
    out: list[str] = []
    for item in requested or default:
        for part in [p.strip() for p in str(item).split(",") if p.strip()]:
            base = part.partition(":")[0] if kind == "dataset" else part
            if kind == "dataset" and ":" in part:
                matched = [part] if base in known else []
            else:
                matched = [n for n in known if fnmatch.fnmatchcase(n, part)]
            if not matched:
                raise UnknownNameError(kind, part, known)
            out.extend(n for n in matched if n not in out)
    return out


# ---- data -----------------------------------------------------------------------------------------
@dataclass
class EvalItem:
    """One cloud a method sees, with what the runner needs around it."""

    cloud: PointCloud
    index: int
    crop_ms: float = 0.0
    pose: np.ndarray | None = None  # local/sensor -> world, for the eval folder's poses.txt
    gravity: np.ndarray | None = None  # (3, 3) rotation into a gravity-aligned frame (raw scans)


class DataSource(Protocol):
    def items(
        self, dataset: Dataset, input_kind: str, split: str, scale: Scale, seed: int
    ) -> list[EvalItem]: ...


class PipelineSource:
    """The real thing: map crops or raw scans from lzbench.pipeline.splits (docs/contracts.md)."""

    def items(self, dataset: Dataset, input_kind: str, split: str, scale: Scale, seed: int) -> list[EvalItem]:
        from lzbench.pipeline import splits

        if input_kind == "map-crop":
            out = []
            for i, crop in enumerate(splits.map_crops(dataset, split, scale, seed)):
                pose = np.eye(4)
                pose[:3, 3] = crop.cloud.origin
                out.append(EvalItem(crop.cloud, i, float(crop.crop_ms), pose))
            return out
        return [
            EvalItem(f.cloud, i, 0.0, f.pose, f.pose[:3, :3])
            for i, f in enumerate(splits.raw_scans(dataset, split, scale))
        ]


# ---- sites ----------------------------------------------------------------------------------------
SiteFn = Callable[[np.ndarray, np.ndarray, np.ndarray], dict[str, dict[str, Any]]]


def default_site_fn() -> SiteFn | None:
    try:
        from lzbench.sites import site_metrics
    except ImportError:
        return None
    return site_metrics


def aggregate_sites(per_frame: Sequence[dict[str, dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Per vehicle: unsafe_site_rate (over crops), site_found_rate (over crops whose ground truth
    holds a safe site), mean site_offset_m (where defined), crops."""
    out: dict[str, dict[str, Any]] = {}
    for vehicle in dict.fromkeys(v for frame in per_frame for v in frame):
        rows = [frame[vehicle] for frame in per_frame if vehicle in frame]
        found = [r["site_found"] for r in rows if r.get("site_found") is not None]
        offset = [r["site_offset_m"] for r in rows if r.get("site_offset_m") is not None]
        out[vehicle] = {
            "unsafe_site_rate": float(np.mean([r["unsafe_site"] for r in rows])),
            "site_found_rate": float(np.mean(found)) if found else None,
            "site_offset_m": float(np.mean(offset)) if offset else None,
            "crops": len(rows),
        }
    return out


# ---- fitting --------------------------------------------------------------------------------------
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


class FitRunner:
    """Fit on the train split, or load the checkpoint an identical fit left in the cache."""

    def __init__(self, checkpoint_dir: Path, retrain: bool = False, progress: bool = True, log=print,
                 save: bool = True):
        self.checkpoint_dir = Path(checkpoint_dir)
        self.retrain = retrain
        self.progress = progress
        self.log = log
        self.save = save  # False on the other ranks of a torchrun training: rank 0 writes the file
        self.fits = 0  # how many times a method was really trained (tests count on it)

    def path_for(self, method: Method, key: str) -> Path:
        return self.checkpoint_dir / f"{method.name}-{key}.pt"

    def run(
        self,
        method: Method,
        card: dict[str, Any],
        scale: Scale,
        seed: int,
        train: Sequence[PointCloud],
        val: Sequence[PointCloud],
    ) -> dict[str, Any]:
        import torch

        key = checkpoint_key(method, card, seed, scale)
        path = self.path_for(method, key)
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
            "format": "lzbench-checkpoint/1",
            "method": method.name,
            "config": method.config(),
            "init": {"scale": method.scale, "seed": method.seed, "options": method.options},
            "key": key,
            "dataset": card.get("name"),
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
    if not isinstance(saved, dict) or saved.get("format") != "lzbench-checkpoint/1":
        raise DataError(path, "not an lzbench checkpoint (written by `lzbench run`)")
    init = saved["init"]
    method = create_method(
        saved["method"], scale=init["scale"], seed=init["seed"], device=device, **init["options"]
    )
    method.load_state_dict(saved["state"])
    return method


# ---- evaluation -----------------------------------------------------------------------------------
@dataclass
class Stages:
    """prepare / network / finish as the runner times them; a backend replaces only `network`."""

    prepare: Callable[[PointCloud], tuple[dict[str, Any], Any]]
    network: Callable[[Any], Any]
    finish: Callable[[Any, dict[str, Any], PointCloud], np.ndarray]
    sync: Callable[[], None] | None = None


def method_stages(method: Method) -> Stages:
    """The method's own three stages (heuristics; the eager reference when there is no network)."""
    return Stages(
        prepare=lambda cloud: (lambda i: (i, i))(method.prepare(cloud)),
        network=method.forward,
        finish=method.finish,
    )


def backend_stages(method: Method, backend: Any) -> Stages:
    """network_inputs is part of the projection step: the backend times the network alone."""

    def prepare(cloud: PointCloud) -> tuple[dict[str, Any], Any]:
        inputs = method.prepare(cloud)
        return inputs, method.network_inputs(inputs)

    return Stages(prepare=prepare, network=backend.predict, finish=method.finish, sync=backend.synchronize)


@dataclass
class EvalResult:
    predictions: list[np.ndarray]
    timings: list[FrameTiming]
    metrics: dict[str, Any]
    confusion: ConfusionMatrix
    sites: dict[str, dict[str, Any]] = field(default_factory=dict)


class EvalRunner:
    """Validation frames through the three stages: labels, per-frame timings, metrics, sites."""

    def __init__(
        self,
        warmup: int,
        metric_mode: str = "strict",
        material_names: dict[int, str] | None = None,
        site_fn: SiteFn | None = None,
        progress: bool = True,
    ):
        self.warmup = int(warmup)
        self.metric_mode = metric_mode
        self.material_names = material_names or {}
        self.site_fn = site_fn
        self.progress = progress

    def _frame(
        self, stages: Stages, timer: StepTimer, item: EvalItem, warmup: bool, method_name: str
    ) -> tuple[np.ndarray, FrameTiming]:
        cloud = item.cloud
        (inputs, args), projection_ms = timer(stages.prepare, cloud)
        outputs, network_ms = timer(stages.network, args)
        labels, reprojection_ms = timer(stages.finish, outputs, inputs, cloud)
        labels = np.asarray(labels)
        if labels.shape != (len(cloud),):
            raise LzbenchError(f"method {method_name} returned {labels.shape} labels for {len(cloud)} points")
        return labels, FrameTiming(
            item.index, len(cloud), item.crop_ms, projection_ms, network_ms, reprojection_ms, warmup
        )

    def run(
        self,
        method_name: str,
        stages: Stages,
        items: Sequence[EvalItem],
        desc: str = "",
        with_sites: bool = True,
    ) -> EvalResult:
        from tqdm import tqdm

        for item in items:
            check_cloud(item.cloud, f"validation cloud {item.index}")
            if item.cloud.labels is None:
                raise DataError(
                    None, f"validation cloud {item.index} has no labels: nothing to score against"
                )
        timer = StepTimer(stages.sync)
        timings: list[FrameTiming] = []
        # Warm-up: the first frames once through the whole pipeline (caches, allocator, lazy init),
        # kept in the CSV with warmup=1 and out of every figure.
        for item in items[: self.warmup]:
            timings.append(self._frame(stages, timer, item, True, method_name)[1])
        conf = ConfusionMatrix(self.metric_mode)
        preds: list[np.ndarray] = []
        per_frame_sites = []
        for item in tqdm(
            items, desc=desc or "evaluate", unit="frame", leave=False, disable=not self.progress
        ):
            labels, t = self._frame(stages, timer, item, False, method_name)
            bad = ~np.isin(labels, (1, 2))
            if bad.any():
                raise LzbenchError(
                    f"method {method_name} returned labels {np.unique(labels[bad])[:5].tolist()} "
                    "outside {1 LZ, 2 non-LZ}"
                )
            labels = labels.astype(np.uint8)
            timings.append(t)
            preds.append(labels)
            conf.update(labels, item.cloud.labels, item.cloud.materials)
            if with_sites and self.site_fn is not None:
                xyz = np.asarray(item.cloud.xyz, dtype=np.float64)
                if item.gravity is not None:  # raw scans: sensor frame -> gravity-aligned, z up
                    xyz = xyz @ np.asarray(item.gravity, dtype=np.float64).T
                per_frame_sites.append(self.site_fn(xyz, labels, item.cloud.labels))
        metrics = conf.compute(self.material_names)
        return EvalResult(preds, timings, metrics, conf, aggregate_sites(per_frame_sites))


def parity(
    labels: Sequence[np.ndarray], reference: Sequence[np.ndarray], miou: float, reference_miou: float
) -> dict[str, Any]:
    a, b = np.concatenate(list(labels)), np.concatenate(list(reference))
    agreement = float(np.mean(a == b)) if len(a) else 1.0
    delta = abs(float(miou) - float(reference_miou))
    return {
        "reference_backend": REFERENCE_BACKEND,
        "label_agreement": agreement,
        "miou_delta": delta,
        "points": int(len(a)),
        "passed": bool(agreement >= PARITY_MIN_AGREEMENT and delta <= PARITY_MAX_MIOU_DELTA),
        "thresholds": {"label_agreement": PARITY_MIN_AGREEMENT, "miou_delta": PARITY_MAX_MIOU_DELTA},
    }


# ---- the results file -----------------------------------------------------------------------------
class ResultsStore:
    """OUT/results.json: refuses to overwrite, resumes, and rewrites itself atomically per cell."""

    def __init__(
        self,
        out: str | Path,
        scale: str,
        seed: int,
        env: dict[str, Any],
        resume: bool = False,
        force: bool = False,
        log=print,
    ):
        self.out = Path(out)
        self.path = self.out / "results.json"
        self.scale, self.seed = scale, int(seed)
        self.env = env
        self.records: list[dict[str, Any]] = []
        self.failures: list[dict[str, Any]] = []
        self.skipped: list[dict[str, Any]] = []  # cells a backend cannot run (no fixed network)
        self.created = _now()
        if self.out.exists() and any(self.out.iterdir()):
            if not (resume or force):
                raise OutputExistsError(
                    f"{self.out} is not empty; pass --resume to continue that run or "
                    "--force to recompute (earlier results are never overwritten silently)"
                )
            if self.path.exists():
                self._load(force, log)
            elif not force:
                raise OutputExistsError(
                    f"{self.out} is not empty and holds no results.json; choose another --out or pass --force"
                )

    def _load(self, force: bool, log) -> None:
        try:
            data = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(self.path, f"cannot read earlier results: {exc}") from exc
        if data.get("schema") != SCHEMA:
            raise DataError(self.path, f"schema {data.get('schema')!r} is not {SCHEMA!r}")
        runs = [r for r in data.get("runs", []) if r.get("kind") != "timing-only"]
        other = {(r.get("scale"), r.get("seed")) for r in runs} - {(self.scale, self.seed)}
        if other:
            s, sd = next(iter(other))
            if not force:
                raise OutputExistsError(
                    f"{self.path} holds results at scale {s!r} seed {sd}, not {self.scale!r} "
                    f"seed {self.seed}; choose another --out or pass --force"
                )
            log(f"--force: dropping {len(runs)} earlier records of another scale/seed from {self.path}")
            return
        self.records = list(data.get("runs", []))
        self.skipped = list(data.get("skipped", []))
        self.created = data.get("created", self.created)

    def finished(self, cell: Cell) -> bool:
        if any(_rec_key(s) == cell.key for s in self.skipped):
            return True
        return any(_rec_key(r) == cell.key and r.get("status", "ok") in FINISHED for r in self.records)

    def skip(self, cell: Cell, reason: str) -> None:
        self.skipped = [f for f in self.skipped if _rec_key(f) != cell.key]
        self.skipped.append(
            {"method": cell.method, "dataset": cell.dataset, "backend": cell.backend, "reason": reason}
        )
        self.save()

    def get(self, cell: Cell) -> dict[str, Any] | None:
        return next((r for r in self.records if _rec_key(r) == cell.key), None)

    def put(self, record: dict[str, Any]) -> None:
        key = _rec_key(record)
        self.records = [r for r in self.records if _rec_key(r) != key] + [record]
        self.failures = [f for f in self.failures if _rec_key(f) != key]
        self.save()

    def fail(self, cell: Cell, error: str) -> None:
        self.failures = [f for f in self.failures if _rec_key(f) != cell.key]
        self.failures.append(
            {"method": cell.method, "dataset": cell.dataset, "backend": cell.backend, "error": error}
        )
        self.save()

    def document(self) -> dict[str, Any]:
        doc = {
            "schema": SCHEMA,
            "created": self.created,
            "updated": _now(),
            "env": self.env,
            "runs": sorted(self.records, key=record_sort_key),
        }
        if self.failures:
            doc["failures"] = sorted(self.failures, key=lambda f: cell_sort_key(*_rec_key(f)))
        if self.skipped:
            doc["skipped"] = sorted(self.skipped, key=lambda f: cell_sort_key(*_rec_key(f)))
        return doc

    def save(self) -> None:
        write_json(self.path, self.document())


def _rec_key(rec: dict[str, Any]) -> tuple[str, str, str]:
    return (rec["method"], rec.get("dataset") or "", rec["backend"])


def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


# ---- the benchmark --------------------------------------------------------------------------------
@dataclass
class RunConfig:
    methods: list[str]
    datasets: list[str]
    backends: list[str] = field(default_factory=lambda: [REFERENCE_BACKEND])
    scale: str = "quick"
    seed: int = 0
    out: Path = Path("results")
    resume: bool = False
    force: bool = False
    retrain: bool = False
    shard: tuple[int, int] = (0, 1)
    threads: int | None = None
    metric_mode: str = "strict"
    device: str = "cpu"
    progress: bool = True
    checkpoint_dir: Path | None = None


class Benchmark:
    def __init__(
        self,
        config: RunConfig,
        source: DataSource | None = None,
        site_fn: SiteFn | None | str = "auto",
        log: Callable[[str], None] | None = None,
    ):
        from lzbench.registry import get_method_class, list_backends

        self.config = config
        if config.metric_mode not in MODES:
            raise UnknownNameError("metric mode", config.metric_mode, list(MODES))
        self.scale = get_scale(config.scale)
        known_backends = list_backends()
        for b in config.backends:
            if b not in known_backends:
                raise UnknownNameError("backend", b, known_backends)
        self.method_classes = {m: get_method_class(m) for m in config.methods}
        self.source = source or PipelineSource()
        self.site_fn = default_site_fn() if site_fn == "auto" else site_fn
        self.log = log or _tqdm_log
        self.fitter = FitRunner(
            config.checkpoint_dir or cache_dir() / "checkpoints", config.retrain, config.progress, self.log
        )
        self.evaluations = 0  # eval passes run (tests count on it)

    # -- planning
    def has_network(self, method: str) -> bool:
        return bool(getattr(self.method_classes[method], "learned", False))

    def plan(self) -> list[Cell]:
        c = self.config
        cells = plan_cells(c.methods, c.datasets, c.backends, self.has_network)
        return shard_cells(cells, *c.shard)

    def _check_backends(self, cells: Sequence[Cell]) -> None:
        from lzbench.registry import _BACKENDS

        for name in sorted({c.backend for c in cells} - {NO_NETWORK_BACKEND}, key=backend_rank):
            reason = _BACKENDS[name]().unavailable_reason()
            if reason:
                from lzbench.backends.base import BackendUnavailableError

                raise BackendUnavailableError(name, reason)

    # -- running
    def run(self) -> dict[str, Any]:
        from tqdm import tqdm

        c = self.config
        cells = self.plan()
        self._check_backends(cells)
        threads = fix_threads(c.threads)
        self.threads = threads
        env = environment(threads)
        self.hardware = (gpu_name() if c.device.startswith("cuda") else None) or cpu_model()
        store = ResultsStore(c.out, c.scale, c.seed, env, c.resume, c.force, self.log)
        self.store = store
        todo = [cell for cell in cells if c.force or not store.finished(cell)]
        if not c.force:
            todo += self._stale_cells([cell for cell in cells if cell not in todo], store)
            todo.sort(key=lambda cell: cells.index(cell))
        if len(todo) < len(cells):
            self.log(f"resume: {len(cells) - len(todo)} of {len(cells)} cells already finished in {c.out}")
        groups: dict[tuple[str, str], list[Cell]] = {}
        for cell in todo:
            groups.setdefault((cell.method, cell.dataset), []).append(cell)
        bar = tqdm(total=len(todo), desc="cells", unit="cell", disable=not c.progress)
        try:
            for (mname, dname), group in groups.items():
                self._run_group(mname, dname, group, store, bar)
        finally:
            bar.close()
        if not store.path.exists():
            store.save()  # an empty share still leaves a valid results.json for `lzbench merge`
        return store.document()

    def _stale_cells(self, done: Sequence[Cell], store: ResultsStore) -> list[Cell]:
        """Finished cells whose stored method settings or data differ from what this run would use.

        A resumed run must not keep a result computed with other settings (a method whose preset
        changed since) or on other data (a dataset card that changed, e.g. regenerated by a newer
        generator): those cells are recomputed, and the log says why.
        """
        from lzbench.registry import create_dataset, create_method, get_method_class

        c = self.config
        stale: list[Cell] = []
        current: dict[tuple[str, str], dict[str, Any]] = {}
        for cell in done:
            rec = store.get(cell)
            if rec is None or "config" not in rec:
                continue  # a skipped cell: nothing stored to compare
            key = (cell.method, cell.dataset)
            if key not in current:
                dataset = create_dataset(cell.dataset, scale=c.scale, seed=c.seed)
                card = dataset.card()
                cls = get_method_class(cell.method)
                method = create_method(cell.method, scale=c.scale, seed=c.seed, device=c.device,
                                       **cls.options_for_dataset(card))
                current[key] = (json.loads(json.dumps(method.config(), default=str)),
                                checkpoint_key(method, keyed_card(dataset, card), c.seed, self.scale))
            (ours, fit_key), theirs = current[key], rec["config"]
            if ours != theirs:
                diff = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
                self.log(f"resume: {cell} was computed with other {cell.method} settings "
                         f"({', '.join(diff)}); recomputing it")
                stale.append(cell)
            elif rec.get("fit", {}).get("checkpoint_key") not in (None, fit_key):
                self.log(f"resume: {cell} was computed on other data of {cell.dataset} (its card, e.g. "
                         "the generator version, changed); recomputing it")
                stale.append(cell)
        return stale

    def _run_group(self, mname: str, dname: str, group: list[Cell], store: ResultsStore, bar: Any) -> None:
        from lzbench.registry import create_dataset, create_method, get_method_class

        c = self.config
        dataset = create_dataset(dname, scale=c.scale, seed=c.seed)
        dataset.ensure_ready(progress=c.progress)
        card = dataset.card()
        method_cls = get_method_class(mname)
        method = create_method(mname, scale=c.scale, seed=c.seed, device=c.device,
                               **method_cls.options_for_dataset(card))
        kind = method.input
        train = self.source.items(dataset, kind, "train", self.scale, c.seed)
        val = self.source.items(dataset, kind, "val", self.scale, c.seed)
        if not train or not val:
            raise DataError(
                None, f"dataset {dname} gave {len(train)} train and {len(val)} val clouds for {kind}"
            )
        card = keyed_card(dataset, card)
        fit = self.fitter.run(
            method, card, self.scale, c.seed, [i.cloud for i in train], [i.cloud for i in val]
        )
        eval_rel = self._write_eval(dname, kind, val)
        runner = EvalRunner(
            self.scale.warmup_frames, c.metric_mode, dataset.material_names, self.site_fn, c.progress
        )
        reference: EvalResult | None = None
        common = {
            "dataset": dname,
            "data": dataset.kind,
            "scale": c.scale,
            "seed": c.seed,
            "input": kind,
            "config": method.config(),
            "params": int(method.num_params()),
            "reference_params": int(getattr(method, "reference_params", 0)),
            "fit": fit,
            "eval": eval_rel,
        }
        for cell in group:
            try:
                result, info = self._evaluate(method, cell, runner, train, val)
            except NotDeployable as exc:
                store.skip(cell, str(exc))
                self.log(f"SKIPPED {cell}: {exc}")
                bar.update(1)
                continue
            except Exception as exc:  # noqa: BLE001 - a deployment backend failing must not stop the matrix
                if cell.backend in (REFERENCE_BACKEND, NO_NETWORK_BACKEND):
                    raise
                self._fail(store, cell, f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:300]}")
                bar.update(1)
                continue
            if cell.backend == REFERENCE_BACKEND:
                reference = result
            par = None
            if cell.backend not in (REFERENCE_BACKEND, NO_NETWORK_BACKEND):
                reference = reference or self._reference(method, dname, runner, val)
                par = parity(
                    result.predictions,
                    reference.predictions,
                    result.metrics["miou"],
                    reference.metrics["miou"],
                )
            elif cell.backend == REFERENCE_BACKEND:
                par = {
                    "reference_backend": REFERENCE_BACKEND,
                    "label_agreement": 1.0,
                    "miou_delta": 0.0,
                    "points": int(sum(len(p) for p in result.predictions)),
                    "passed": True,
                    "reference": True,
                }
            record = self._record(cell, common, result, info, par)
            store.put(record)
            bar.update(1)
            self._announce(cell, record)

    def _evaluate(
        self,
        method: Method,
        cell: Cell,
        runner: EvalRunner,
        train: Sequence[EvalItem],
        val: Sequence[EvalItem],
    ) -> tuple[EvalResult, dict[str, Any]]:
        if cell.backend == NO_NETWORK_BACKEND:
            stages, info = method_stages(method), {"backend": NO_NETWORK_BACKEND, "threads": self.threads}
        else:
            stages, info = self._backend_stages(method, cell.backend, val, train)
        self.evaluations += 1
        result = runner.run(method.name, stages, val, desc=f"{cell.method}/{cell.backend}")
        self._write_cell_files(cell, result)
        return result, info

    def _backend_stages(
        self, method: Method, name: str, val: Sequence[EvalItem], train: Sequence[EvalItem]
    ) -> tuple[Stages, dict[str, Any]]:
        from lzbench.registry import create_backend

        network = method.network()
        if network is None:
            if name != REFERENCE_BACKEND:
                raise NotDeployable(f"{method.name} exposes no network, so backend {name!r} cannot run it")
            return method_stages(method), {"backend": name, "mode": "method.forward", "threads": self.threads}
        try:
            example = tuple(method.network_inputs(method.prepare(val[0].cloud)))
        except NotImplementedError:
            if name != REFERENCE_BACKEND:
                raise NotDeployable(
                    f"{method.name} gives no network_inputs, so backend {name!r} cannot run it"
                ) from None
            return method_stages(method), {"backend": name, "mode": "method.forward", "threads": self.threads}
        backend = create_backend(name, threads=self.threads, device=self.config.device)
        if backend.wants_calibration:
            backend.calibration = [
                tuple(method.network_inputs(method.prepare(i.cloud))) for i in train[:CALIBRATION_FRAMES]
            ]
        backend.load(network, example)
        return backend_stages(method, backend), backend.describe()

    def _reference(
        self, method: Method, dname: str, runner: EvalRunner, val: Sequence[EvalItem]
    ) -> EvalResult:
        """Eager fp32 labels to check another backend against: from this OUT if the torch cell is
        finished there, else computed now (not recorded)."""
        cell = Cell(method.name, dname, REFERENCE_BACKEND)
        rec = self.store.get(cell)
        pred_dir = self.config.out / self._pred_rel(cell) / "sequences" / EVAL_SEQUENCE / "predictions"
        if rec is not None and rec.get("status", "ok") in FINISHED and pred_dir.is_dir():
            preds = [read_label(pred_dir / f"{i:06d}.label", len(item.cloud)) for i, item in enumerate(val)]
            conf = ConfusionMatrix(self.config.metric_mode)
            for p, item in zip(preds, val):
                conf.update(p, item.cloud.labels)
            return EvalResult(preds, [], conf.compute(), conf)
        stages, _ = self._backend_stages(method, REFERENCE_BACKEND, val, [])
        self.evaluations += 1
        quiet = EvalRunner(0, self.config.metric_mode, progress=self.config.progress)
        return quiet.run(method.name, stages, val, desc=f"{method.name}/reference", with_sites=False)

    # -- files
    def _pred_rel(self, cell: Cell) -> str:
        return f"predictions/{cell.method}/{slug(cell.dataset)}/{cell.backend}"

    def _write_eval(self, dname: str, kind: str, val: Sequence[EvalItem]) -> str:
        rel = f"eval/{slug(dname)}/{kind}"
        seq = self.config.out / rel / "sequences" / EVAL_SEQUENCE
        done = seq / "poses.txt"
        if (
            done.exists()
            and len(list((seq / "velodyne").glob("*.bin"))) == len(val)
            and not self.config.force
        ):
            return rel
        for i, item in enumerate(val):
            write_frame(seq, i, item.cloud)
        # written last: its presence marks a complete eval folder
        write_poses(done, np.stack([item.pose if item.pose is not None else np.eye(4) for item in val]))
        return rel

    def _write_cell_files(self, cell: Cell, result: EvalResult) -> None:
        out = self.config.out
        pred_root = out / self._pred_rel(cell)
        if pred_root.exists():
            shutil.rmtree(pred_root)  # a recomputed cell (--force, or an interrupted one) starts clean
        seq = pred_root / "sequences" / EVAL_SEQUENCE
        for i, labels in enumerate(result.predictions):
            write_predictions(seq, i, labels)
        write_timing_csv(out / "timings" / f"{cell.stem}.csv", result.timings)

    def _record(
        self,
        cell: Cell,
        common: dict[str, Any],
        result: EvalResult,
        info: dict[str, Any],
        par: dict[str, Any] | None,
    ) -> dict[str, Any]:
        timing = summarise(result.timings, self.hardware)
        timing["threads"] = self.threads
        status = "ok" if par is None or par["passed"] else "parity-failed"
        return {
            "method": cell.method,
            "backend": cell.backend,
            **common,
            "status": status,
            "metrics": result.metrics,
            "sites": result.sites,
            "timing": timing,
            "parity": par,
            "backend_info": info,
            "timing_csv": f"timings/{cell.stem}.csv",
            "predictions": self._pred_rel(cell),
        }

    def _fail(self, store: ResultsStore, cell: Cell, error: str) -> None:
        store.fail(cell, error)
        self.log(f"FAILED {cell}: {error}")

    def _announce(self, cell: Cell, rec: dict[str, Any]) -> None:
        m, t = rec["metrics"], rec["timing"]
        line = (
            f"{cell}: mIoU {m['miou']:.3f}, accuracy {m['accuracy']:.3f}, runtime {t['runtime_ms']:.1f} ms "
            f"({t['rate_hz']:.1f} Hz), end-to-end {t['end_to_end_ms']:.1f} ms"
        )
        par = rec.get("parity")
        if par and not par.get("reference"):
            line += f", parity {par['label_agreement']:.4%} / dmIoU {par['miou_delta']:.4f}"
        if rec["status"] == "parity-failed":
            line = (
                f"PARITY FAILED {line}: needs >= {PARITY_MIN_AGREEMENT:.1%} label agreement and "
                f"mIoU within {PARITY_MAX_MIOU_DELTA} of eager fp32; marked 'parity-failed' in results.json"
            )
        self.log(line)


def _tqdm_log(msg: str) -> None:
    from tqdm import tqdm

    tqdm.write(msg, file=sys.stderr)


# ---- merge ----------------------------------------------------------------------------------------
def _results_path(p: str | Path) -> Path:
    p = Path(p)
    path = p / "results.json" if p.is_dir() else p
    if not path.exists():
        raise DataError(path, "results.json not found (give a run folder or a results file)")
    return path


def merge_runs(inputs: Sequence[str | Path], out: str | Path, force: bool = False) -> dict[str, Any]:
    """Combine shard outputs (and timing-only files from `lzbench time`) into one run folder."""
    out = Path(out)
    paths = [_results_path(p) for p in inputs]
    if not paths:
        raise LzbenchError("nothing to merge")
    if any(p.parent.resolve() == out.resolve() for p in paths if p.name == "results.json"):
        raise LzbenchError(f"--out {out} is one of the inputs")
    if out.exists() and any(out.iterdir()) and not force:
        raise OutputExistsError(f"{out} is not empty; choose another --out or pass --force")
    docs = []
    for p in paths:
        try:
            doc = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(p, f"cannot read: {exc}") from exc
        if doc.get("schema") != SCHEMA:
            raise DataError(p, f"schema {doc.get('schema')!r} is not {SCHEMA!r}")
        docs.append((p, doc))
    scales = {
        (r.get("scale"), r.get("seed"))
        for _, d in docs
        for r in d.get("runs", [])
        if r.get("kind") != "timing-only"
    }
    if len(scales) > 1:
        raise LzbenchError(
            f"inputs mix scales/seeds {sorted(map(str, scales))}; merge runs of one scale and seed"
        )
    env = next((d.get("env") for _, d in docs if d.get("runs")), docs[0][1].get("env"))
    seen: dict[tuple, Path] = {}
    runs, failures, skipped = [], [], []
    for p, doc in docs:
        for rec in doc.get("runs", []):
            key = (
                rec.get("kind", "run"),
                *_rec_key(rec),
                json.dumps(rec.get("env", {}), sort_keys=True) if rec.get("kind") == "timing-only" else "",
            )
            if key in seen:
                raise LzbenchError(
                    f"{rec['method']}/{rec.get('dataset')}/{rec['backend']} is in both {seen[key]} and {p}"
                )
            seen[key] = p
            rec = dict(rec)
            if rec.get("kind") != "timing-only" and doc.get("env") != env:
                rec["env"] = doc.get("env")  # measured elsewhere: keep where
            runs.append(rec)
            _copy_run_files(p.parent, out, rec)
        finished = {_rec_key(r) for r in doc.get("runs", [])}
        failures.extend(f for f in doc.get("failures", []) if _rec_key(f) not in finished)
        skipped.extend(doc.get("skipped", []))
    merged = {
        "schema": SCHEMA,
        "created": min((d.get("created") or _now()) for _, d in docs),
        "updated": _now(),
        "env": env,
        "merged_from": [str(p) for p in paths],
        "runs": sorted(runs, key=record_sort_key),
    }
    if failures:
        merged["failures"] = sorted(failures, key=lambda f: cell_sort_key(*_rec_key(f)))
    if skipped:
        merged["skipped"] = sorted(skipped, key=lambda f: cell_sort_key(*_rec_key(f)))
    write_json(out / "results.json", merged)
    return merged


def _copy_run_files(src: Path, dst: Path, rec: dict[str, Any]) -> None:
    for key in ("timing_csv", "predictions", "eval"):
        rel = rec.get(key)
        if not rel:
            continue
        s, d = src / rel, dst / rel
        if s.is_dir():
            if key == "eval" and (d / "sequences" / EVAL_SEQUENCE / "poses.txt").exists():
                continue  # every shard writes the same validation clouds
            shutil.copytree(s, d, dirs_exist_ok=True)
        elif s.is_file():
            d.parent.mkdir(parents=True, exist_ok=True)
            write_text(d, s.read_text())
