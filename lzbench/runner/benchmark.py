"""The benchmark: plan the cells, fit each method once per dataset and seed, evaluate it under each backend.

Writes OUT/ after every finished cell (the layout is `lzbench.results.RunFolder`'s): a killed run
keeps what it finished, and `--resume` continues it. Deterministic by seed; each seed of `seeds`
is its own data, fit, checkpoint and records. Per-method option overrides (`options`, from an
experiment config or `--set`) reach `build_method`, so they key the checkpoints as `lzbench train`
keys them.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lzbench.backends import REFERENCE_BACKEND, backend_rank, get_backend_class, list_backends
from lzbench.backends.base import BackendUnavailableError
from lzbench.dataset import Dataset
from lzbench.errors import DataError, UnknownNameError
from lzbench.fsutil import folder_lock
from lzbench.io.semantickitti import read_label, write_frame, write_label_config, write_poses, write_predictions
from lzbench.method import Method
from lzbench.metrics import MODES
from lzbench.mixture import refuse_evaluation_on_mixtures
from lzbench.progress import progress_bar, progress_write
from lzbench.results import EVAL_SEQUENCE, FINISHED, NO_NETWORK, RunFolder, check_dataset_slugs
from lzbench.runner.evaluate import (
    PARITY_MAX_MIOU_DELTA,
    PARITY_MIN_AGREEMENT,
    EvalResult,
    EvalRunner,
    NotDeployable,
    SiteFn,
    default_site_fn,
    deploy,
    parity,
    reference_parity,
    score,
)
from lzbench.runner.fit import BuiltMethod, FitRunner, build_method, fit_group
from lzbench.runner.plan import Cell, plan_cells, shard_cells
from lzbench.runner.sources import (
    DataSource,
    EvalItem,
    PipelineSource,
    raw_scan_refusal,
    scored_share,
    training_refusal,
)
from lzbench.runner.store import ResultsStore
from lzbench.runner.trust import TrustFigures
from lzbench.scales import get_scale
from lzbench.timing import fix_threads, keep_freed_memory, summarise, write_timing_csv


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
    # several seeds: each cell once per seed; None runs `seed` alone
    seeds: list[int] | None = None
    # per-method option overrides over the scale's presets: {"cenet-ortho": {"width": 0.5}}
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    # the resolved experiment config (lzbench.experiment), stored in results.json as "config"
    experiment: dict[str, Any] | None = None
    # where learned methods select (lzbench.pipeline.holdout): "holdout" (default) or "val" (the paper's)
    selection: str = "holdout"
    # fit on these datasets and evaluate on each of `datasets`; None: each dataset on itself
    train_on: list[str] | None = None

    @property
    def run_seeds(self) -> list[int]:
        return [int(s) for s in self.seeds] if self.seeds else [int(self.seed)]


class Benchmark:
    def __init__(
        self,
        config: RunConfig,
        source: DataSource | None = None,
        site_fn: SiteFn | None | Literal["auto"] = "auto",
        log: Callable[[str], None] | None = None,
    ):
        from lzbench.envinfo import cpu_model, environment, gpu_name
        from lzbench.registry import get_method_class, list_datasets

        self.config = config
        if config.metric_mode not in MODES:
            raise UnknownNameError("metric mode", config.metric_mode, list(MODES))
        self.scale = get_scale(config.scale)
        known_backends = list_backends()
        for b in config.backends:
            if b not in known_backends:
                raise UnknownNameError("backend", b, known_backends)
        self.method_classes = {m: get_method_class(m) for m in config.methods}
        check_dataset_slugs([*config.datasets, *(config.train_on or [])])  # again in run(), with a resumed OUT's
        refuse_evaluation_on_mixtures(config.datasets, list_datasets())
        self.source: DataSource = source or PipelineSource(progress=config.progress)
        self.site_fn: SiteFn | None = default_site_fn() if site_fn == "auto" else site_fn
        self.log: Callable[[str], None] = log or progress_write
        self.folder = RunFolder(config.out)
        self.fitter = FitRunner(config.checkpoint_dir, config.retrain, config.progress, self.log)
        self.cells = shard_cells(
            plan_cells(
                config.methods, config.datasets, config.backends, self.uses_backends, config.run_seeds, config.train_on
            ),
            *config.shard,
        )
        self._check_backends(self.cells)
        self.threads = fix_threads(config.threads)
        allocator = keep_freed_memory()
        self.hardware = (gpu_name() if config.device.startswith("cuda") else None) or cpu_model()
        self.env = environment(self.threads) | {"allocator": allocator}
        self._store: ResultsStore | None = None  # opened by run(), under the run folder's lock
        self.evaluations = 0  # eval passes run (tests count on it)

    @property
    def store(self) -> ResultsStore:
        if self._store is None:
            raise RuntimeError("the results store is opened by Benchmark.run()")
        return self._store

    def _open_store(self) -> ResultsStore:
        c = self.config
        store = ResultsStore(
            self.folder,
            c.scale,
            c.run_seeds,
            self.env,
            c.resume,
            c.force,
            self.log,
            metric_mode=c.metric_mode,
            config=c.experiment,
        )
        # this run's datasets and those a resumed results.json holds must not share a folder name
        check_dataset_slugs([*store.datasets, *c.datasets], store.path if store.datasets else None)
        return store

    # -- planning
    def uses_backends(self, method: str) -> bool:
        """Learned methods run under every chosen backend; the others once, as their own code."""
        return bool(self.method_classes[method].learned)

    def plan(self) -> list[Cell]:
        return list(self.cells)

    @staticmethod
    def _check_backends(cells: Sequence[Cell]) -> None:
        for name in sorted({c.backend for c in cells} - {NO_NETWORK}, key=backend_rank):
            reason = get_backend_class(name).unavailable_reason()
            if reason:
                raise BackendUnavailableError(name, reason)

    def _dataset(self, dname: str, seed: int) -> Dataset:
        from lzbench.registry import create_dataset

        dataset = create_dataset(dname, scale=self.config.scale, seed=seed)
        dataset.ensure_ready(progress=self.config.progress)
        return dataset

    def _build(self, mname: str, dname: str, seed: int) -> tuple[Any, BuiltMethod]:
        c = self.config
        dataset = self._dataset(dname, seed)
        built = build_method(mname, dataset, self.scale, seed, c.device, c.options.get(mname), c.selection)
        return dataset, built

    # -- running
    def run(self) -> dict[str, Any]:
        """Run the cells not finished yet; OUT is locked for the whole run (one process per folder).

        The lock, and with it the test that OUT can be written, comes before any data or fitting.
        """
        with folder_lock(self.config.out):
            self._store = self._open_store()
            return self._run()

    def _run(self) -> dict[str, Any]:
        c, store, cells = self.config, self.store, self.cells
        todo = [cell for cell in cells if c.force or not store.finished(cell)]
        if not c.force:
            todo += self._stale_cells([cell for cell in cells if cell not in todo])
            todo.sort(key=lambda cell: cells.index(cell))
        if len(todo) < len(cells):
            self.log(f"resume: {len(cells) - len(todo)} of {len(cells)} cells already finished in {c.out}")
        groups: dict[tuple[str, str, int], list[Cell]] = {}
        for cell in todo:
            groups.setdefault(cell.group, []).append(cell)
        bar = progress_bar(total=len(todo), enabled=c.progress, desc="cells", unit="cell")
        try:
            for (mname, dname, seed), group in groups.items():
                self._run_group(mname, dname, seed, group, bar)
        finally:
            bar.close()
        if not store.path.exists():
            store.save()  # an empty share still leaves a valid results.json for `lzbench merge`
        return store.document()

    def _stale_cells(self, done: Sequence[Cell]) -> list[Cell]:
        """Finished cells whose stored method settings or data differ from what this run would use.

        A resumed run must not keep a result computed with other settings (a method whose preset
        changed since) or on other data (a dataset card that changed, e.g. regenerated by a newer
        generator): those cells are recomputed, and the log says why.
        """
        stale: list[Cell] = []
        current: dict[tuple[str, str, int], BuiltMethod] = {}
        for cell in done:
            rec = self.store.get(cell)
            if rec is None or "config" not in rec:
                continue  # a skipped cell: nothing stored to compare
            key = cell.group
            if key not in current:
                current[key] = self._build(cell.method, cell.train_dataset, cell.seed)[1]
            built, theirs = current[key], rec["config"]
            ours = built.config
            if ours != theirs:
                diff = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
                self.log(
                    f"resume: {cell} was computed with other {cell.method} settings ({', '.join(diff)}); recomputing it"
                )
                stale.append(cell)
            elif rec.get("fit", {}).get("checkpoint_key") not in (None, built.key):
                self.log(
                    f"resume: {cell} was computed on other data of {cell.dataset} (its card, e.g. "
                    "the generator version, changed); recomputing it"
                )
                stale.append(cell)
        return stale

    def _run_group(self, mname: str, fit_dname: str, seed: int, group: list[Cell], bar: Any) -> None:
        """One fit (method, training dataset, seed), then every evaluation dataset and backend of it."""
        dataset, built = self._build(mname, fit_dname, seed)
        method = built.method
        kind = method.input
        refusal = training_refusal(method, dataset, fit_dname)
        if refusal:  # nothing to fit: every cell of the group is skipped with the reason
            for cell in group:
                self._skip(cell, refusal, bar)
            return
        self.log(f"{mname} / {fit_dname} / seed {seed}: data {dataset.root}")
        # the fit never reads the evaluation split under selection "holdout" (lzbench.pipeline.holdout):
        # it gets the fit part and selects on the spatially separate held-out part of the training split
        by_dataset: dict[str, list[Cell]] = {}
        for cell in group:
            by_dataset.setdefault(cell.dataset, []).append(cell)
        targets: dict[str, Dataset] = {}
        for dname, cells in by_dataset.items():  # refused before any fit: nothing is trained for nothing
            eval_ds = dataset if dname == fit_dname else self._dataset(dname, seed)
            refusal = raw_scan_refusal(method, eval_ds, dname)
            if refusal:
                for cell in cells:
                    self._skip(cell, refusal, bar)
            else:
                targets[dname] = eval_ds
        if not targets:
            return
        fitted = fit_group(built, dataset, fit_dname, self.source, self.fitter)
        train, fit = fitted.train, fitted.fit
        trust = TrustFigures(method, train, fitted.holdout)
        for dname, eval_ds in targets.items():
            cells = by_dataset[dname]
            val = self.source.items(eval_ds, kind, "val", self.scale, seed)
            if not val:
                raise DataError(None, f"dataset {dname} gave no val clouds for {kind}")
            self._evaluate_dataset(cells, method, built, fit, eval_ds, dname, val, train, trust, bar)

    def _evaluate_dataset(
        self,
        cells: list[Cell],
        method: Method,
        built: BuiltMethod,
        fit: dict[str, Any],
        dataset: Dataset,
        dname: str,
        val: Sequence[EvalItem],
        train: Sequence[EvalItem],
        trust: TrustFigures,
        bar: Any,
    ) -> None:
        c, kind, seed = self.config, method.input, built.seed
        eval_rel = self._write_eval(dataset, dname, kind, val, seed)
        runner = EvalRunner(self.scale.warmup_frames, c.metric_mode, dataset.material_names, self.site_fn, c.progress)
        reference: EvalResult | None = None
        common = {
            "dataset": dname,
            "train_dataset": cells[0].train_dataset,
            "selection": built.selection,
            "data": dataset.kind,
            "scale": c.scale,
            "seed": seed,
            "input": kind,
            "config": method.config(),
            "params": int(method.num_params()),
            "reference_params": int(getattr(method, "reference_params", 0)),
            "fit": fit,
            "eval": eval_rel,
            "share_scored": scored_share(dataset, kind, val, self.scale),
            "input_drift": trust.drift(val, self.log, f"{method.name} / {dname}"),
        }
        for cell in cells:
            try:
                result, info = self._evaluate(method, cell, runner, train, val)
            except NotDeployable as exc:
                self._skip(cell, str(exc), bar)
                continue
            except Exception as exc:  # noqa: BLE001 - a deployment backend failing must not stop the matrix
                if cell.backend in (REFERENCE_BACKEND, NO_NETWORK):
                    raise
                self._fail(cell, f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:300]}")
                bar.update(1)
                continue
            par = None
            if cell.backend == REFERENCE_BACKEND:
                reference = result
                par = reference_parity(result)
            elif cell.backend != NO_NETWORK:
                reference = reference or self._reference(method, cell, runner, val)
                par = parity(
                    result.predictions, reference.predictions, result.metrics["miou"], reference.metrics["miou"]
                )
            record = self._record(cell, common, result, info, par)
            record.update(trust.uncertainty(result, val, c.metric_mode, seed))
            if cell.backend in (REFERENCE_BACKEND, NO_NETWORK):
                record.update(trust.operating(val, result.scores))
            self.store.put(record)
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
        stages, info = deploy(method, cell.backend, val, train, self.threads, self.config.device)
        self.evaluations += 1
        # the cells that get an operating point take their scores from this pass (trust.operating)
        with_scores = cell.backend in (REFERENCE_BACKEND, NO_NETWORK)
        result = runner.run(method.name, stages, val, desc=f"{cell.method}/{cell.backend}", with_scores=with_scores)
        self._write_cell_files(cell, result)
        return result, info

    def _reference(self, method: Method, of: Cell, runner: EvalRunner, val: Sequence[EvalItem]) -> EvalResult:
        """Eager fp32 labels to check another backend against: from this OUT if the torch cell is
        finished there, else computed now (not recorded)."""
        cell = Cell(method.name, of.dataset, REFERENCE_BACKEND, of.seed, of.train)
        rec = self.store.get(cell)
        # the folder the record names: an older single-seed file keeps its files where it wrote them
        pred_rel = str((rec or {}).get("predictions") or self._predictions_rel(cell))
        pred_dir = self.folder.prediction_dir(pred_rel)
        if rec is not None and rec.get("status", "ok") in FINISHED and pred_dir.is_dir():
            preds = [read_label(pred_dir / f"{i:06d}.label", len(item.cloud)) for i, item in enumerate(val)]
            return score(preds, val, self.config.metric_mode)
        stages, _ = deploy(method, REFERENCE_BACKEND, val, [], self.threads, self.config.device)
        self.evaluations += 1
        quiet = EvalRunner(0, self.config.metric_mode, progress=self.config.progress)
        return quiet.run(method.name, stages, val, desc=f"{method.name}/reference", with_sites=False)

    # -- files
    def _predictions_rel(self, cell: Cell) -> str:
        return self.folder.predictions_rel(cell.method, cell.files_name, cell.backend, cell.seed)

    def _timing_rel(self, cell: Cell) -> str:
        return self.folder.timing_rel(cell.method, cell.files_name, cell.backend, cell.seed)

    def _write_eval(self, dataset: Dataset, dname: str, kind: str, val: Sequence[EvalItem], seed: int) -> str:
        rel = self.folder.eval_rel(dname, kind, seed)
        # semantic-kitti-api's tools read labels.yaml (with `split:`) from the folder they are pointed at;
        # its `materials:` names the materials/ ids in the report's legends
        schema = replace(dataset.schema, materials=dataset.material_names or None)
        write_label_config(self.folder.path(rel), schema, {"val": [EVAL_SEQUENCE]})
        if self.folder.eval_complete(rel, len(val)) and not self.config.force:
            return rel
        seq = self.folder.sequence(rel)
        for i, item in enumerate(val):
            write_frame(seq, i, item.cloud)
        # written last: its presence marks a complete eval folder
        write_poses(seq / "poses.txt", np.stack([item.pose if item.pose is not None else np.eye(4) for item in val]))
        return rel

    def _write_cell_files(self, cell: Cell, result: EvalResult) -> None:
        pred_root = self.folder.path(self._predictions_rel(cell))
        if pred_root.exists():
            shutil.rmtree(pred_root)  # a recomputed cell (--force, or an interrupted one) starts clean
        seq = self.folder.sequence(self._predictions_rel(cell))
        for i, labels in enumerate(result.predictions):
            write_predictions(seq, i, labels)
        write_label_config(pred_root, None, {"val": [EVAL_SEQUENCE]})
        write_timing_csv(self.folder.path(self._timing_rel(cell)), result.timings)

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
            "timing_csv": self._timing_rel(cell),
            "predictions": self._predictions_rel(cell),
        }

    def _skip(self, cell: Cell, reason: str, bar: Any) -> None:
        """A cell that is not run, stored with its reason (results.json "skipped") and logged."""
        self.store.skip(cell, reason)
        self.log(f"SKIPPED {cell}: {reason}")
        bar.update(1)

    def _fail(self, cell: Cell, error: str) -> None:
        self.store.fail(cell, error)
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
