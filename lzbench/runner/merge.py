"""`lzbench merge`: shard outputs (and timing-only files from `lzbench time`) into one run folder.

The inputs come from other machines and people, so nothing they name is trusted: every record goes
through `read_results` (file fields inside the run folder, no `..`, no absolute paths), every file
copied must stay inside its input folder (no symbolic links out), and the merged tree is built in a
hidden sibling of `--out` and renamed into place at the end: a failed merge leaves no partial folder
and `--out` as it was.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lzbench.errors import DataError, LzbenchError, OutputExistsError
from lzbench.fsutil import LOCK_FILE, atomic_dir, folder_is_empty, folder_lock, write_bytes
from lzbench.results import (
    FILE_FIELDS,
    RESULTS_FILE,
    TIMING_ONLY,
    ResultSet,
    RunFolder,
    RunRecord,
    cell_key,
    check_dataset_slugs,
    load_results,
    new_document,
    now,
    write_results,
)
from lzbench.runner.store import record_mode


def merge_runs(inputs: Sequence[str | Path], out: str | Path, force: bool = False) -> dict[str, Any]:
    """Combine shard outputs into `out`: what the unsharded run would have written.

    `out` is locked for the merge (one process per folder, `folder_lock`). With `force` a non-empty
    `out` keeps the files it had, the merged ones written over them, as one rename.
    """
    if not inputs:
        raise LzbenchError("nothing to merge")
    out = Path(out)
    rs = load_results(inputs)  # a measurement in two inputs, a record without method: errors there
    if any(src.parent == out.resolve() for src in rs.sources if src.name == RESULTS_FILE):
        raise LzbenchError(f"--out {out} is one of the inputs")
    _check_compatible(rs.benchmark)
    with folder_lock(out):
        if not folder_is_empty(out) and not force:
            raise OutputExistsError(f"{out} is not empty; choose another --out or pass --force")
        with atomic_dir(out, replace=True) as tmp:
            if not folder_is_empty(out):  # --force: today's contents are the base of the new tree
                top = str(out)
                shutil.copytree(
                    out, tmp, symlinks=True, dirs_exist_ok=True, ignore=lambda d, names: [LOCK_FILE] if d == top else []
                )
            merged = _merge_into(rs, RunFolder(tmp))
            # the lock file goes along as a second name of the same file, so the lock this process
            # holds stays the lock of `out` across the rename
            try:
                os.link(out / LOCK_FILE, tmp / LOCK_FILE)
            except OSError:  # no hard links here: `out` is unlocked for the last moments only
                pass
    return merged


def _check_compatible(records: Sequence[RunRecord]) -> None:
    """Refuse inputs whose records cannot stand in one table: other scales, metric modes, or two
    datasets that share a folder name.

    Other seeds are welcome: a seed is part of a record's identity (`RunRecord.identity`), so runs
    of seeds 0, 1 and 2 merge into three records per cell, with their files in separate folders;
    the same cell and seed in two inputs is refused by `load_results`.
    """
    scales = {r.raw.get("scale") for r in records}
    if len(scales) > 1:
        raise LzbenchError(f"inputs mix scales {sorted(map(str, scales))}; merge runs of one scale")
    modes: dict[str, RunRecord] = {}
    for r in records:
        mode = record_mode(r.raw)
        modes.setdefault(mode, r)
        if len(modes) > 1:
            first = next(iter(modes.values()))
            raise DataError(
                r.source,
                f"{r.label} is scored in metric mode {mode!r}, but {first.label} in {first.source} in mode "
                f"{record_mode(first.raw)!r}: merge runs of one --metric-mode",
            )
    check_dataset_slugs(r.raw["dataset"] for r in records if r.raw.get("dataset"))


def _merge_into(rs: ResultSet, target: RunFolder) -> dict[str, Any]:
    docs = rs.documents
    env = next((d.get("env") for d in docs.values() if d.get("runs")), next(iter(docs.values())).get("env"))
    runs = []
    for r in rs.records:
        rec = dict(r.raw)
        src_env = docs[r.source].get("env")
        if rec.get("kind") != TIMING_ONLY and src_env != env:
            rec["env"] = src_env  # measured elsewhere: keep where
        runs.append(rec)
        _copy_files(r.folder, target, rec)
    failures, skipped = [], []
    for doc in docs.values():
        finished = {cell_key(r) for r in doc.get("runs", [])}
        failures += [f for f in doc.get("failures", []) if cell_key(f) not in finished]
        skipped += doc.get("skipped", [])
    created = min((str(d.get("created") or now())) for d in docs.values())
    # shards of one run share its config; inputs of different runs have none in common to keep
    configs = [d["config"] for d in docs.values() if d.get("config") is not None]
    config = configs[0] if configs and all(c == configs[0] for c in configs) else None
    merged = new_document(
        env or {},
        runs,
        created=created,
        failures=failures,
        skipped=skipped,
        config=config,
        merged_from=[str(p) for p in rs.sources],
    )
    write_results(target.results, merged)
    return merged


def _copy_files(src: RunFolder, dst: RunFolder, rec: dict[str, Any]) -> None:
    for key in FILE_FIELDS:
        rel = rec.get(key)
        if not rel:
            continue
        s, d = src.path(rel), dst.path(rel)  # both refuse a path out of their folder
        if s.is_dir():
            if key == "eval" and dst.eval_complete(rel):
                continue  # every shard writes the same validation clouds
            _refuse_links(s, src)
            try:
                shutil.copytree(s, d, dirs_exist_ok=True)
            except shutil.Error as exc:  # one (src, dst, why) per file: say the first and how many
                failures = exc.args[0] if exc.args and isinstance(exc.args[0], list) else []
                first = failures[0][2] if failures and len(failures[0]) == 3 else str(exc)
                more = f" (and {len(failures) - 1} more files)" if len(failures) > 1 else ""
                raise DataError(s, f"could not be copied into the merged folder: {first}{more}") from None
        elif s.is_file():
            write_bytes(d, s.read_bytes())


def _refuse_links(tree: Path, folder: RunFolder) -> None:
    """A run folder holds plain files: a link inside a tree would copy (or later write) elsewhere."""
    for parent, dirs, files in os.walk(tree):
        for name in dirs + files:
            if os.path.islink(os.path.join(parent, name)):
                raise DataError(
                    folder.results, f"{Path(parent, name)} is a symbolic link; a run folder holds plain files"
                )
