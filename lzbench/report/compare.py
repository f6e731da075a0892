"""The regression gate: compare a new results.json with a baseline, cell by cell.

A cell is (method, dataset, backend). It regresses when, beyond its tolerance, mIoU or accuracy
drops, the unsafe-LZ rate rises, or any vehicle's unsafe_site_rate rises; when a cell (or a
vehicle's site metrics, or a metric) of the baseline is missing from the new results; or when the
data kind or scale differ (such numbers are not comparable). Time ratios (new / baseline) are
always reported and gate only when `max_slowdown` is given: shared CI machines are noisy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lzbench.errors import DataError
from lzbench.results import RunRecord, read_results


@dataclass(frozen=True)
class Tolerances:
    miou: float = 0.01
    accuracy: float = 0.01
    unsafe: float = 0.01
    unsafe_site: float = 0.05
    max_slowdown: float | None = None  # new / baseline runtime; None: report only


@dataclass
class CellDiff:
    cell: tuple[str, str, str]
    status: str  # "ok", "regression", "new", "missing"
    baseline: RunRecord | None
    new: RunRecord | None
    deltas: dict[str, float] = field(default_factory=dict)  # metric -> new - baseline
    ratios: dict[str, float] = field(default_factory=dict)  # time field -> new / baseline
    reasons: list[str] = field(default_factory=list)

    @property
    def regressed(self) -> bool:
        return self.status in ("regression", "missing")


@dataclass
class Comparison:
    baseline: Path
    new: Path
    tolerances: Tolerances
    cells: list[CellDiff]

    @property
    def regressions(self) -> list[CellDiff]:
        return [c for c in self.cells if c.regressed]

    @property
    def exit_code(self) -> int:
        return 1 if self.regressions else 0


TIME_FIELDS = ("runtime_ms", "end_to_end_ms")


def _cells(path: Path) -> dict[tuple[str, str, str], RunRecord]:
    _, records = read_results(path)
    out: dict[tuple[str, str, str], RunRecord] = {}
    for r in records:
        key = r.cell if not r.timing_only else (r.method, r.dataset, f"{r.backend} @ {r.hardware} (timing-only)")
        if key in out:
            raise DataError(
                path,
                f"runs[{out[key].index}] and runs[{r.index}] are both {'/'.join(key)}: "
                "a file to compare holds one record per (method, dataset, backend)",
            )
        out[key] = r
    return out


def _value(section: dict[str, Any], key: str) -> float | None:
    v = section.get(key)
    return None if v is None else float(v)


def compare_cells(base: RunRecord, new: RunRecord, tol: Tolerances) -> CellDiff:
    diff = CellDiff(base.cell, "ok", base, new)
    if not base.timing_only:
        for attr in ("data", "scale"):
            if getattr(base, attr) != getattr(new, attr):
                diff.reasons.append(f"{attr} differs: baseline {getattr(base, attr)}, new {getattr(new, attr)}")
        # (metric, tolerance, +1 if higher is better)
        for key, limit, better in (
            ("miou", tol.miou, +1),
            ("accuracy", tol.accuracy, +1),
            ("unsafe_lz_rate", tol.unsafe, -1),
        ):
            b, n = _value(base.metrics, key), _value(new.metrics, key)
            if b is None or math.isnan(b):
                continue  # nothing to hold the new run to
            if n is None or math.isnan(n):
                diff.reasons.append(f"{key} missing in the new results")
                continue
            diff.deltas[key] = n - b
            if better * (n - b) < -limit - 1e-12:
                word = "dropped" if better > 0 else "rose"
                diff.reasons.append(f"{key} {word} {b:.4f} -> {n:.4f} ({n - b:+.4f}, tolerance {limit:g})")
        for vehicle, site in base.sites.items():
            b = _value(site, "unsafe_site_rate")
            if b is None:
                continue
            new_site = new.sites.get(vehicle)
            n = None if new_site is None else _value(new_site, "unsafe_site_rate")
            if n is None:
                diff.reasons.append(f"unsafe_site_rate of {vehicle} missing in the new results")
                continue
            diff.deltas[f"unsafe_site_rate[{vehicle}]"] = n - b
            if n - b > tol.unsafe_site + 1e-12:
                diff.reasons.append(
                    f"unsafe_site_rate of {vehicle} rose {b:.3f} -> {n:.3f} ({n - b:+.3f}, "
                    f"tolerance {tol.unsafe_site:g})"
                )
    if new.raw.get("status") == "parity-failed" and base.raw.get("status", "ok") != "parity-failed":
        diff.reasons.append("status parity-failed: this backend's labels no longer agree with the reference")
    for key in TIME_FIELDS:
        b, n = _value(base.timing, key), _value(new.timing, key)
        if b and n is not None and b > 0:
            diff.ratios[key] = n / b
    if tol.max_slowdown is not None:
        for key, ratio in diff.ratios.items():
            if ratio > tol.max_slowdown:
                diff.reasons.append(f"{key} {ratio:.2f}x the baseline (limit {tol.max_slowdown:g}x)")
    if diff.reasons:
        diff.status = "regression"
    return diff


def compare_results(baseline: str | Path, new: str | Path, tol: Tolerances | None = None) -> Comparison:
    tol = tol or Tolerances()
    base_cells, new_cells = _cells(Path(baseline)), _cells(Path(new))
    cells = []
    for key, b in base_cells.items():
        n = new_cells.get(key)
        if n is None:
            cells.append(CellDiff(key, "missing", b, None, reasons=["in the baseline, missing from the new results"]))
        else:
            cells.append(compare_cells(b, n, tol))
    cells += [CellDiff(key, "new", None, n) for key, n in new_cells.items() if key not in base_cells]
    return Comparison(Path(baseline), Path(new), tol, cells)


# ---- the readable table ----------------------------------------------------------------------


def _metric_text(c: CellDiff, key: str) -> str:
    b = None if c.baseline is None else _value(c.baseline.metrics, key)
    n = None if c.new is None else _value(c.new.metrics, key)
    if b is None and n is None:
        return "—"
    if b is None or n is None:
        return f"{'—' if b is None else f'{b:.4f}'} -> {'—' if n is None else f'{n:.4f}'}"
    return f"{b:.4f} -> {n:.4f} ({n - b:+.4f})"


def _site_text(c: CellDiff) -> str:
    keys = [k for k in c.deltas if k.startswith("unsafe_site_rate[")]
    if not keys or c.baseline is None or c.new is None:
        return "—"
    worst = max(keys, key=lambda k: c.deltas[k])
    vehicle = worst[len("unsafe_site_rate[") : -1]
    b = float(c.baseline.sites[vehicle]["unsafe_site_rate"])
    n = float(c.new.sites[vehicle]["unsafe_site_rate"])
    return f"{vehicle} {b:.3f} -> {n:.3f}"


def comparison_rows(cmp: Comparison) -> tuple[list[str], list[list[str]]]:
    head = [
        "method",
        "dataset",
        "backend",
        "mIoU",
        "accuracy",
        "unsafe-LZ rate",
        "worst unsafe site",
        "runtime x",
        "end-to-end x",
        "status",
    ]
    rows = []
    for c in cmp.cells:
        ratio = {k: (f"{c.ratios[k]:.2f}" if k in c.ratios else "—") for k in TIME_FIELDS}
        rows.append(
            [
                *c.cell,
                _metric_text(c, "miou"),
                _metric_text(c, "accuracy"),
                _metric_text(c, "unsafe_lz_rate"),
                _site_text(c),
                ratio["runtime_ms"],
                ratio["end_to_end_ms"],
                {
                    "ok": "ok",
                    "new": "new (not in baseline)",
                    "missing": "MISSING",
                    "regression": "REGRESSION",
                }[c.status],
            ]
        )
    return head, rows


def format_comparison(cmp: Comparison, markdown: bool = False) -> str:
    head, rows = comparison_rows(cmp)
    tol = cmp.tolerances
    lines = [
        f"baseline: {cmp.baseline}",
        f"new:      {cmp.new}",
        f"tolerances: mIoU -{tol.miou:g}, accuracy -{tol.accuracy:g}, unsafe-LZ +{tol.unsafe:g}, unsafe site "
        f"+{tol.unsafe_site:g}, slowdown "
        + (f"{tol.max_slowdown:g}x" if tol.max_slowdown is not None else "not gated (ratios reported)"),
        "",
    ]
    if markdown:
        lines += ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
    else:
        widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
        lines.append("  ".join(h.ljust(w) for h, w in zip(head, widths)))
        lines.append("  ".join("-" * w for w in widths))
        lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    lines.append("")
    regs = cmp.regressions
    if regs:
        lines.append(f"{len(regs)} regression(s):")
        lines += [f"  {'/'.join(c.cell)}: {'; '.join(c.reasons)}" for c in regs]
    else:
        lines.append(f"no regression in {sum(c.status == 'ok' for c in cmp.cells)} compared cell(s)")
    return "\n".join(lines) + "\n"
