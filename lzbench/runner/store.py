"""The results document of a run in progress: refuses to overwrite, resumes, saves after every cell.

A cell is (method, dataset, backend, seed): a folder may hold several seeds of one cell (`--seeds`,
or a later `--resume --seed N` adding one), never two scales or two metric modes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lzbench.errors import OutputExistsError
from lzbench.fsutil import LOCK_FILE
from lzbench.results import (
    FINISHED,
    TIMING_ONLY,
    RunFolder,
    cell_key,
    new_document,
    now,
    read_results,
    write_results,
)
from lzbench.runner.plan import Cell

# What a run writes into OUT before results.json exists (eval clouds first, then the first cell)
RUN_ENTRIES = frozenset({"eval", "predictions", "timings"})


def record_mode(rec: dict[str, Any]) -> str:
    """The metric mode a record was scored in (records without one predate `reference`: strict)."""
    return str((rec.get("metrics") or {}).get("mode") or "strict")


class ResultsStore:
    """OUT/results.json, rewritten atomically after every finished, failed or skipped cell."""

    def __init__(
        self,
        folder: RunFolder,
        scale: str,
        seeds: int | Sequence[int],
        env: dict[str, Any],
        resume: bool = False,
        force: bool = False,
        log: Callable[[str], None] = print,
        metric_mode: str | None = None,
        config: dict[str, Any] | None = None,
    ):
        self.folder = folder
        self.scale = scale
        self.seeds = [int(seeds)] if isinstance(seeds, int) else [int(s) for s in seeds]  # this run's
        self.metric_mode = metric_mode
        self.env = env
        self.config = config  # the resolved experiment config, stored as the document's "config"
        self.records: list[dict[str, Any]] = []
        self.failures: list[dict[str, Any]] = []
        self.skipped: list[dict[str, Any]] = []  # cells a backend cannot run (no fixed network)
        self.created = now()
        out = folder.root
        entries = sorted(e.name for e in out.iterdir() if e.name != LOCK_FILE) if out.is_dir() else []
        if entries:
            if not (resume or force):
                raise OutputExistsError(
                    f"{out} is not empty; pass --resume to continue that run or "
                    "--force to recompute (earlier results are never overwritten silently)"
                )
            if self.path.exists():
                self._load(force, log)
            elif not force and not set(entries) <= RUN_ENTRIES | {e for e in entries if e.startswith(".")}:
                # only what a run writes before its first record (a run killed that early): resumable
                raise OutputExistsError(
                    f"{out} is not empty and holds no results.json; choose another --out or pass --force"
                )

    @property
    def path(self) -> Path:
        return self.folder.results

    def _load(self, force: bool, log: Callable[[str], None]) -> None:
        doc, records = read_results(self.path)
        runs = [r.raw for r in records if r.raw.get("kind") != TIMING_ONLY]
        # other seeds may join a folder (their records are other cells); another scale may not
        other = sorted({str(r.get("scale")) for r in runs} - {self.scale})
        if other:
            if not force:
                raise OutputExistsError(
                    f"{self.path} holds results at scale {other[0]!r}, not {self.scale!r}; "
                    "choose another --out or pass --force"
                )
            log(f"--force: dropping {len(runs)} earlier records of another scale from {self.path}")
            return
        modes = sorted({record_mode(r) for r in runs} - {self.metric_mode or record_mode({})})
        if self.metric_mode is not None and modes:
            if not force:
                raise OutputExistsError(
                    f"{self.path} holds results in metric mode {', '.join(modes)}, not {self.metric_mode!r}: "
                    "one run folder holds one mode (choose another --out, pass that --metric-mode, or --force)"
                )
            log(f"--force: dropping {len(runs)} earlier records of metric mode {', '.join(modes)} from {self.path}")
            return
        self.records = [r.raw for r in records]
        self.skipped = list(doc.get("skipped", []))
        self.created = doc.get("created", self.created)
        if self.config is None:
            self.config = doc.get("config")

    @property
    def datasets(self) -> list[str]:
        """The datasets of the records and cells stored so far (a resumed run holds earlier ones)."""
        cells = [*self.records, *self.failures, *self.skipped]
        return list(dict.fromkeys(str(c["dataset"]) for c in cells if c.get("dataset")))

    def finished(self, cell: Cell) -> bool:
        if any(cell_key(s) == cell.key for s in self.skipped):
            return True
        return any(cell_key(r) == cell.key and r.get("status", "ok") in FINISHED for r in self.records)

    def get(self, cell: Cell) -> dict[str, Any] | None:
        return next((r for r in self.records if cell_key(r) == cell.key), None)

    def put(self, record: dict[str, Any]) -> None:
        key = cell_key(record)
        self.records = [r for r in self.records if cell_key(r) != key] + [record]
        self.failures = [f for f in self.failures if cell_key(f) != key]
        self.save()

    def skip(self, cell: Cell, reason: str) -> None:
        self.skipped = [f for f in self.skipped if cell_key(f) != cell.key]
        self.skipped.append({**_cell_fields(cell), "reason": reason})
        self.save()

    def fail(self, cell: Cell, error: str) -> None:
        self.failures = [f for f in self.failures if cell_key(f) != cell.key]
        self.failures.append({**_cell_fields(cell), "error": error})
        self.save()

    def document(self) -> dict[str, Any]:
        return new_document(
            self.env,
            self.records,
            created=self.created,
            failures=self.failures,
            skipped=self.skipped,
            config=self.config,
        )

    def save(self) -> None:
        write_results(self.path, self.document())


def _cell_fields(cell: Cell) -> dict[str, Any]:
    fields = {"method": cell.method, "dataset": cell.dataset, "backend": cell.backend, "seed": cell.seed}
    return {**fields, "train_dataset": cell.train} if cell.train else fields
