"""The regression gate: compare a new results.json with a baseline, cell by cell.

A cell is (method, dataset, backend). It regresses when, beyond its tolerance, mIoU or accuracy
drops, the unsafe-LZ rate rises, or any vehicle's unsafe_site_rate rises; when a cell (or a
vehicle's site metrics, or a metric) of the baseline is missing from the new results; or when the
data kind, scale or metric mode differ (such numbers are not comparable). Time ratios (new /
baseline) are always reported and gate only when `max_slowdown` is given: shared CI machines are noisy.

Tolerance of mIoU, accuracy and unsafe-LZ rate, per cell: max(floor, k x half-width of the
baseline record's 95 % bootstrap interval of that metric, its "ci95" (lzbench.stats)), with the
floors of `Tolerances` (0.01 each) and k = `ci_scale` (default 1.0: a change no larger than the
baseline's own uncertainty over evaluation crops passes; a drop past it moves the new figure out of
a symmetric interval around the baseline's). A baseline without "ci95", or with a null interval for
the metric, gates on the floor alone, as before intervals existed; k = 0 ignores the intervals.
The site rates have no interval and keep their fixed tolerance.

A gate must not pass by accident, so a file it cannot hold anything to is an input error
(`DataError`, exit 2), not a pass: either file with no runs; a record with no `metrics` that is not
marked `"kind": "timing-only"` (a benchmark cell that lost its numbers); a metric, site or timing
value that is NaN or infinite, or a rate outside [0, 1]; a baseline cell whose mIoU or accuracy is
null (it evaluated no labelled point); a baseline cell that is a constant predictor, i.e. with a
class IoU (iou_lz or iou_non_lz) of 0, or null while the other is defined: it gets a whole class
wrong, so a learning regression in it could not be detected; a "ci95" interval that is not
[lo, hi] with 0 <= lo <= hi <= 1; a baseline of timing-only records alone when no
`max_slowdown` is given. Elsewhere null is a legitimate value (lzbench.metrics: undefined figures):
a new mIoU or accuracy that is null where the baseline has a number is a regression; a null
unsafe_lz_rate (no point predicted LZ) counts as 0 unsafe calls on either side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lzbench.errors import DataError
from lzbench.results import TIMING_ONLY, RunRecord, read_results
from lzbench.stats import CI_METRICS


@dataclass(frozen=True)
class Tolerances:
    miou: float = 0.01
    accuracy: float = 0.01
    unsafe: float = 0.01
    unsafe_site: float = 0.05
    max_slowdown: float | None = None  # new / baseline runtime; None: report only
    # k: a metric's tolerance is max(its floor above, k x the baseline's ci95 half-width)
    ci_scale: float = 1.0

    def limit(self, key: str, base: RunRecord) -> tuple[float, str]:
        """(tolerance, how it was set) of a gated metric for one baseline cell."""
        floor = {"miou": self.miou, "accuracy": self.accuracy, "unsafe_lz_rate": self.unsafe}[key]
        ci = (base.raw.get("ci95") or {}).get(key)
        if not ci or self.ci_scale <= 0:
            return floor, f"{floor:g}"
        scaled = self.ci_scale * (float(ci[1]) - float(ci[0])) / 2
        if scaled <= floor:
            return floor, f"{floor:g} (floor; {self.ci_scale:g} x ci95 half-width {scaled:.4f})"
        return scaled, f"{scaled:.4f} = {self.ci_scale:g} x baseline ci95 half-width"


@dataclass
class CellDiff:
    cell: tuple[str, str, str]
    status: str  # "ok", "regression", "new", "missing"
    baseline: RunRecord | None
    new: RunRecord | None
    deltas: dict[str, float] = field(default_factory=dict)  # metric -> new - baseline
    limits: dict[str, float] = field(default_factory=dict)  # gated metric -> its tolerance for this cell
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


# Ratios by definition: a value outside [0, 1] is a damaged file, whichever way it would move the gate.
RATE_FIELDS = CI_METRICS  # every metric with an interval is a rate
SITE_RATE_FIELDS = ("unsafe_site_rate", "site_found_rate")
# What the gate holds a cell to: a baseline cell where these are null would be skipped, i.e. pass.
REQUIRED_METRICS = ("miou", "accuracy")
CLASS_IOUS = {"iou_lz": "LZ", "iou_non_lz": "non-LZ"}


def constant_predictor(metrics: dict[str, Any]) -> str | None:
    """Why a cell's metrics are those of a constant predictor, or None: a class IoU of 0 (no point
    of that class labelled right, e.g. every point labelled the other class), or a class IoU null
    while the other is defined (the class neither in the ground truth nor predicted)."""
    values = {k: metrics.get(k) for k in CLASS_IOUS}
    if all(v is None for v in values.values()):
        return None  # a record without per-class IoUs: nothing to tell
    for key, v in values.items():
        if v is None:
            return f"metrics.{key} is null while the other class IoU is defined"
        if float(v) == 0.0:
            return f"metrics.{key} is 0 (no {CLASS_IOUS[key]} point labelled {CLASS_IOUS[key]})"
    return None


def ci_problems(rec: RunRecord) -> list[str]:
    """Entries of a record's "ci95" that no bootstrap interval can be, each as `ci95.key = value`."""
    ci = rec.raw.get("ci95")
    if ci is None:
        return []
    if not isinstance(ci, dict):
        return [f"ci95 = {ci!r} (not an object of metric -> [lo, hi])"]
    out = []
    for key, v in ci.items():
        if v is None:
            continue
        ok = (
            isinstance(v, list)
            and len(v) == 2
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        )
        if ok:
            lo, hi = float(v[0]), float(v[1])
            ok = lo <= hi and (key not in RATE_FIELDS or (0.0 <= lo and hi <= 1.0))
        if not ok:
            out.append(f"ci95.{key} = {v!r}")
    return out


def lacks_metrics(rec: RunRecord) -> bool:
    """A record read as timing-only only because `metrics` is absent: a benchmark cell that lost its
    numbers (`lzbench time` marks its records `"kind": "timing-only"`)."""
    return "metrics" not in rec.raw and rec.raw.get("kind") != TIMING_ONLY


def bad_values(rec: RunRecord) -> list[str]:
    """Fields of a record whose value no measurement can have: NaN or infinite anywhere, a rate
    outside [0, 1]. Each as `section.key = value`."""
    out: list[str] = []

    def check(where: str, section: dict[str, Any], rates: tuple[str, ...]) -> None:
        # every number of the section, not only the known fields: a NaN anywhere means a broken writer
        for key, v in section.items():
            if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
                continue  # null is "undefined"; types are read_results' check
            if not math.isfinite(v) or (key in rates and not 0.0 <= v <= 1.0):
                out.append(f"{where}.{key} = {v!r}")

    check("metrics", rec.metrics, RATE_FIELDS)
    for name, entry in (rec.metrics.get("per_material") or {}).items():
        check(f"metrics.per_material.{name}", entry, ("accuracy",))
    for vehicle, entry in rec.sites.items():
        check(f"sites.{vehicle}", entry, SITE_RATE_FIELDS)
    check("timing", rec.timing, ())
    return out


def check_gateable(path: Path, records: list[RunRecord], role: str, tol: Tolerances) -> None:
    """Refuse a file the gate could only pass by accident (see the module docstring)."""
    if not records:
        raise DataError(path, f"the {role} file has no runs: there is nothing to compare, so the gate cannot pass")
    for r in records:
        where = f"runs[{r.index}] ({r.label})"
        if lacks_metrics(r):
            raise DataError(
                path,
                f'{where} has no \'metrics\' and is not marked "kind": "{TIMING_ONLY}": '
                "a benchmark cell without metrics cannot be compared",
            )
        bad = bad_values(r) + ci_problems(r)
        if bad:
            raise DataError(
                path, f"{where}: {', '.join(bad)} is not a valid measurement (NaN, infinite or out of range)"
            )
        if role == "baseline" and not r.timing_only:
            for key in REQUIRED_METRICS:
                if r.metrics.get(key) is None:
                    raise DataError(
                        path,
                        f"{where}: metrics.{key} is null (no labelled point was evaluated): "
                        "a baseline cell without it holds the new results to nothing",
                    )
            constant = constant_predictor(r.metrics)
            if constant:
                raise DataError(
                    path,
                    f"{where} is a constant predictor: {constant}. It gets a whole class wrong, so a "
                    "learning regression in it cannot be detected; size its configuration until both "
                    "class IoUs are above 0 and regenerate the baseline",
                )
    if role == "baseline" and tol.max_slowdown is None and all(r.timing_only for r in records):
        raise DataError(
            path,
            "the baseline holds only timing-only records, and timings gate only with --max-slowdown: "
            "nothing would be checked",
        )


def _cells(path: Path, role: str, tol: Tolerances) -> dict[tuple[str, str, str], RunRecord]:
    _, records = read_results(path)
    check_gateable(path, records, role, tol)
    out: dict[tuple[str, str, str], RunRecord] = {}
    for r in records:
        if r.timing_only:
            key = (r.method, r.dataset, f"{r.backend} @ {r.hardware} (timing-only)")
        else:  # seed 0 keeps the plain key, so single-seed baselines and runs compare as before
            key = r.cell if r.seed == 0 else (r.method, r.dataset, f"{r.backend} (seed {r.seed})")
        if key in out:
            raise DataError(
                path,
                f"runs[{out[key].index}] and runs[{r.index}] are both {'/'.join(key)}: "
                "a file to compare holds one record per (method, dataset, backend, seed)",
            )
        out[key] = r
    return out


def _value(section: dict[str, Any], key: str) -> float | None:
    v = section.get(key)
    return None if v is None else float(v)


def _gated(metrics: dict[str, Any], key: str) -> float | None:
    """A gated metric; a null unsafe_lz_rate (no point predicted LZ) is 0 unsafe calls, so that a
    baseline that never said "land here" still holds the new run to saying it safely."""
    if key == "unsafe_lz_rate" and key in metrics and metrics[key] is None:
        return 0.0
    return _value(metrics, key)


def compare_cells(base: RunRecord, new: RunRecord, tol: Tolerances) -> CellDiff:
    diff = CellDiff(base.cell, "ok", base, new)
    if not base.timing_only:
        for attr in ("data", "scale"):
            if getattr(base, attr) != getattr(new, attr):
                diff.reasons.append(f"{attr} differs: baseline {getattr(base, attr)}, new {getattr(new, attr)}")
        # strict and reference scoring of the same labels differ (lzbench.metrics): not comparable
        b_mode, n_mode = base.metrics.get("mode", "strict"), new.metrics.get("mode", "strict")
        if b_mode != n_mode:
            diff.reasons.append(f"metric mode differs: baseline {b_mode}, new {n_mode}")
        # (metric, +1 if higher is better)
        for key, better in (("miou", +1), ("accuracy", +1), ("unsafe_lz_rate", -1)):
            b, n = _gated(base.metrics, key), _gated(new.metrics, key)
            if b is None:
                continue  # absent from an older baseline: nothing to hold the new run to
            limit, how = tol.limit(key, base)
            diff.limits[key] = limit
            if n is None:
                diff.reasons.append(f"{key} missing in the new results (absent or null), baseline {b:.4f}")
                continue
            diff.deltas[key] = n - b
            if better * (n - b) < -limit - 1e-12:
                word = "dropped" if better > 0 else "rose"
                diff.reasons.append(f"{key} {word} {b:.4f} -> {n:.4f} ({n - b:+.4f}, tolerance {how})")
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
    base_cells, new_cells = _cells(Path(baseline), "baseline", tol), _cells(Path(new), "new", tol)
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
        (
            f"           (mIoU, accuracy, unsafe-LZ: floors; per cell max(floor, {tol.ci_scale:g} x the "
            "baseline's ci95 half-width) where the baseline has intervals)"
            if tol.ci_scale > 0
            else "           (fixed: baseline intervals ignored)"
        ),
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
