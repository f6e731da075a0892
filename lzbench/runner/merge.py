"""`lzbench merge`: shard outputs (and timing-only files from `lzbench time`) into one run folder."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lzbench.errors import LzbenchError, OutputExistsError
from lzbench.fsutil import write_bytes
from lzbench.results import (
    FILE_FIELDS,
    RESULTS_FILE,
    TIMING_ONLY,
    RunFolder,
    cell_key,
    load_results,
    new_document,
    now,
    write_results,
)


def merge_runs(inputs: Sequence[str | Path], out: str | Path, force: bool = False) -> dict[str, Any]:
    """Combine shard outputs into `out`: what the unsharded run would have written."""
    target = RunFolder(Path(out))
    if not inputs:
        raise LzbenchError("nothing to merge")
    rs = load_results(inputs)  # a measurement in two inputs is an error there
    if any(src.parent == target.root.resolve() for src in rs.sources if src.name == RESULTS_FILE):
        raise LzbenchError(f"--out {target.root} is one of the inputs")
    if target.root.exists() and any(target.root.iterdir()) and not force:
        raise OutputExistsError(f"{target.root} is not empty; choose another --out or pass --force")
    scales = {(r.raw.get("scale"), r.raw.get("seed")) for r in rs.benchmark}
    if len(scales) > 1:
        raise LzbenchError(f"inputs mix scales/seeds {sorted(map(str, scales))}; merge runs of one scale and seed")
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
    merged = new_document(
        env or {}, runs, created=created, failures=failures, skipped=skipped, merged_from=[str(p) for p in rs.sources]
    )
    write_results(target.results, merged)
    return merged


def _copy_files(src: RunFolder, dst: RunFolder, rec: dict[str, Any]) -> None:
    for key in FILE_FIELDS:
        rel = rec.get(key)
        if not rel:
            continue
        s, d = src.path(rel), dst.path(rel)
        if s.is_dir():
            if key == "eval" and dst.eval_complete(rel):
                continue  # every shard writes the same validation clouds
            shutil.copytree(s, d, dirs_exist_ok=True)
        elif s.is_file():
            write_bytes(d, s.read_bytes())
