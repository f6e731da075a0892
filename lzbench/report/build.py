"""Write a report: tables (md, csv, tex, html), figures, report.md and report.html, into one folder.

Beside the paper's tables it shows how far the comparison can be trusted, where the records hold
the fields (older results.json files simply lack those parts): intervals in every accuracy and
safety cell, significance, training budgets and learning curves, the safety operating point, the
cross-dataset matrix (lzbench.report.tables_trust, trust_figures), and the generalisation sweeps
of a folder holding sweep.json (lzbench.report.sweep).

Records the tables cannot show as they stand are listed, never dropped silently: each gets a line
in the report's notes (and `lzbench report` prints it): a record without `metrics` that is not
marked `"kind": "timing-only"` (a benchmark cell that lost its numbers: only its timing is shown,
marked "no metrics"), and a value that is NaN, infinite or a rate outside [0, 1] (shown as "—").
Undefined metrics (null in results.json, lzbench.metrics) are shown as "—" without a note.

The folder keeps `report-manifest.json`, naming the results.json files the report was built from.
Rebuilding a report from the same files overwrites it (a run folder's own report is refreshed as
the run goes on); a folder holding the report of other results is refused unless `force`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lzbench.errors import DataError, OutputExistsError
from lzbench.fsutil import folder_lock, write_json, write_text
from lzbench.progress import progress_bar
from lzbench.report import figures as figs
from lzbench.report import render
from lzbench.report.compare import bad_values, lacks_metrics
from lzbench.report.pareto import pareto_figure
from lzbench.report.style import DEFAULT_DPI, FigureOutput
from lzbench.report.sweep import SweepSet, find_sweep, load_sweeps, sweep_figures, table_sweep
from lzbench.report.table_base import ci_problems, cross_dataset
from lzbench.report.tables import Table, all_tables, hardware_of
from lzbench.report.tables_trust import trust_tables
from lzbench.report.trust_figures import trust_figures
from lzbench.results import RESULTS_FILE, ResultSet, load_results

FORMATS = ("md", "csv", "tex", "html")
MANIFEST = "report-manifest.json"
REPORT_FILES = ("report.md", "report.html")


@dataclass
class ReportOutput:
    out_dir: Path
    results: ResultSet
    tables: list[Table]
    figures: list[render.Figure]
    sweeps: SweepSet = field(default_factory=SweepSet)
    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def parse_formats(text: str | Sequence[str]) -> list[str]:
    items = text.split(",") if isinstance(text, str) else list(text)
    out = [f.strip().lower() for f in items if f.strip()]
    bad = [f for f in out if f not in FORMATS]
    if bad or not out:
        raise DataError(None, f"unknown report format(s) {', '.join(bad) or '(none)'}; known: {', '.join(FORMATS)}")
    return list(dict.fromkeys(out))


def check_output(out_dir: Path, sources: Sequence[Path], force: bool) -> None:
    """Refuse to overwrite the report of other results (see the module docstring)."""
    manifest = out_dir / MANIFEST
    existing = [out_dir / f for f in REPORT_FILES if (out_dir / f).exists()]
    if force or (not manifest.exists() and not existing):
        return
    if not manifest.exists():
        raise OutputExistsError(
            f"{out_dir} already holds {existing[0].name} from an unknown source; "
            "use --out for another folder or --force to overwrite it"
        )
    try:
        old = json.loads(manifest.read_text()).get("sources", [])
    except (json.JSONDecodeError, OSError, AttributeError) as exc:
        raise DataError(manifest, f"unreadable report manifest ({exc}); use --force to overwrite") from exc
    if sorted(map(str, old)) != sorted(str(s) for s in sources):
        raise OutputExistsError(
            f"{out_dir} holds the report of {', '.join(map(str, old))}; refusing to overwrite "
            "it with the report of other results (use --out for another folder, or --force)"
        )


def untabulated(rs: ResultSet) -> list[str]:
    """One note per record the tables cannot show as it stands (see the module docstring)."""
    notes = []
    for r in rs.records:
        where = f"{r.source} runs[{r.index}] ({r.label})"
        if lacks_metrics(r):
            notes.append(
                f'NOT TABULATED {where}: no \'metrics\' and not marked "kind": "timing-only"; it has no row in '
                "the accuracy, safety and material tables (its timing is shown, marked 'no metrics')"
            )
        bad = bad_values(r)
        if bad:
            notes.append(f"INVALID VALUES {where}: {', '.join(bad)}: not a measurement, shown as —")
        bad_ci = ci_problems(r.raw)
        if bad_ci:
            notes.append(f"INVALID INTERVALS {where}: {'; '.join(bad_ci)}: shown without an interval")
    cross = [r for r in rs.benchmark if cross_dataset(r)]
    if cross:
        notes.append(
            f"{len(cross)} record(s) were trained on another dataset than the one they are scored on "
            "(train_dataset): they are shown in the cross-dataset table and figure only, not in the "
            "paper's, safety and timing tables"
        )
    return notes


def split_inputs(paths: Sequence[str | Path]) -> tuple[list[str | Path], list[Path]]:
    """The results.json inputs and the sweep.json inputs of the report's arguments: a folder may
    hold either or both; a folder with neither is a results input (whose error names it)."""
    results: list[str | Path] = []
    sweeps: list[Path] = []
    for p in paths:
        sweep = find_sweep(p)
        if sweep is not None:
            sweeps.append(sweep)
        if sweep is None or (Path(p).is_dir() and (Path(p) / RESULTS_FILE).exists()):
            results.append(p)
    return results, sweeps


def context(rs: ResultSet, title: str) -> render.ReportContext:
    notes = []
    kinds = rs.values("data")
    if "synthetic" in kinds:
        notes.append(
            "Synthetic data: the synthetic presets stand in for the paper's datasets (which cannot be "
            "downloaded here); their numbers are lzbench's, not the paper's, and the paper's published "
            "figures appear only in the columns and rows labelled 'paper'."
        )
    if any("note" in env for env in rs.envs.values()):
        notes += [f"{src.name}: {env['note']}" for src, env in rs.envs.items() if env.get("note")]
    notes += [
        f"FAILED {f.get('method')}/{f.get('dataset')}/{f.get('backend')}: {f.get('error', '')} "
        f"({f['source']}); it has no row in the tables"
        for f in rs.failures
    ]
    notes += [
        f"{r.label}: parity check against {(r.raw.get('parity') or {}).get('reference_backend', 'torch')} "
        "failed (status parity-failed); its numbers are shown but disagree with the reference backend"
        for r in rs.records
        if r.raw.get("status") == "parity-failed"
    ]
    return render.ReportContext(
        title=title,
        scales=[s for s in rs.values("scale") if s != "—"],
        data_kinds=[k for k in kinds if k != "—"],
        hardware=list(dict.fromkeys(hardware_of(r) for r in rs.records)),
        commits=rs.values("commit"),
        sources=list(rs.sources),
        created=list(rs.created.values()),
        notes=notes,
    )


def _write_figures(
    result: ReportOutput,
    fig_dir: Path,
    crops: Sequence[int] | None,
    vehicle: str | None,
    output: FigureOutput,
    progress: bool,
) -> None:
    """Radar charts, the Pareto plot, then one qualitative figure per chosen crop (one bar step each)."""
    rs = result.results
    jobs, notes = figs.qualitative_jobs(rs, crops)
    result.notes += notes
    tasks: list[tuple[str, Any]] = [
        ("radar", None),
        ("pareto", None),
        ("trust", None),
        ("sweep", None),
        *(("qualitative", j) for j in jobs),
    ]
    for kind, job in progress_bar(tasks, enabled=progress, total=len(tasks), desc="figures", unit="fig", leave=False):
        if kind == "radar":
            result.figures += figs.radar_figures(rs, fig_dir, output)
        elif kind == "pareto":
            fig = pareto_figure(rs, fig_dir, output)
            result.figures += [fig] if fig is not None else []
        elif kind == "trust":
            result.figures += trust_figures(rs, fig_dir, output)
        elif kind == "sweep":
            methods = [r.method for r in rs.benchmark]
            result.figures += sweep_figures(result.sweeps, fig_dir, output, methods)
        else:
            q, seq, c = job
            fig, more = figs.qualitative_one(q, seq, c, fig_dir, vehicle, output)
            result.figures.append(fig)
            result.notes += more
    result.written += [p for f in result.figures for p in f.paths]


def build_report(
    paths: Sequence[str | Path],
    out: str | Path | None = None,
    formats: Sequence[str] = FORMATS,
    *,
    force: bool = False,
    crops: Sequence[int] | None = None,
    vehicle: str | None = None,
    figures: bool = True,
    title: str = "lzbench report",
    fig_formats: str | Sequence[str] = "png",
    dpi: int = DEFAULT_DPI,
    progress: bool = False,
) -> ReportOutput:
    """Read results.json files (or run folders), write the report, return what was written.

    A folder (or file) holding sweep.json adds the sweep table and figures; one holding only
    sweep.json gives a report of the sweep alone.
    out defaults to the first run folder. Figures need matplotlib; qualitative ones need the run
    folder's eval/ and predictions/ files, and are left out (with a note) when those are absent.
    fig_formats (png, pdf, svg) and dpi say how each figure is written; progress shows a bar over
    the figures (on a terminal only, lzbench.progress).
    """
    if not paths:
        raise DataError(None, "no run folder or results.json given")
    formats = parse_formats(formats)
    output = FigureOutput.parse(fig_formats, dpi)
    result_paths, sweep_paths = split_inputs(paths)
    rs = load_results(result_paths) if result_paths else ResultSet()
    sweeps = load_sweeps(sweep_paths)
    first = rs.sources[0] if rs.sources else sweeps.sources[0]
    out_dir = Path(out) if out is not None else first.parent
    with folder_lock(out_dir):  # one process per folder: a run, merge or report there is refused
        return _write_report(rs, sweeps, out_dir, formats, force, crops, vehicle, figures, title, output, progress)


def _write_report(
    rs: ResultSet,
    sweeps: SweepSet,
    out_dir: Path,
    formats: list[str],
    force: bool,
    crops: Sequence[int] | None,
    vehicle: str | None,
    figures: bool,
    title: str,
    output: FigureOutput,
    progress: bool,
) -> ReportOutput:
    sources = [*rs.sources, *sweeps.sources]
    check_output(out_dir, sources, force)
    notes = untabulated(rs)
    tables = [*all_tables(rs), *trust_tables(rs, notes)] if rs.records or not sweeps.records else []
    if sweeps.records:
        tables.append(table_sweep(sweeps))
    result = ReportOutput(out_dir, rs, tables, [], sweeps=sweeps, notes=notes)
    if figures:
        _write_figures(result, out_dir / "figures", crops, vehicle, output, progress)
    ctx = context(rs, title)
    ctx.sources += sweeps.sources
    ctx.notes += result.notes
    table_dir = out_dir / "tables"
    writers = {
        "csv": render.csv_table,
        "tex": render.latex_table,
        "md": render.markdown_table,
        "html": render.html_table,
    }
    for fmt in formats:
        for t in tables:
            p = table_dir / f"{t.key}.{fmt}"
            write_text(p, writers[fmt](t))
            result.written.append(p)
    if "md" in formats:
        p = out_dir / "report.md"
        write_text(p, render.render_markdown(ctx, tables, result.figures, out_dir))
        result.written.append(p)
    if "html" in formats:
        p = out_dir / "report.html"
        write_text(p, render.render_html(ctx, tables, result.figures))
        result.written.append(p)
    if "tex" in formats:
        p = out_dir / "report.tex"
        body = "\n".join(render.latex_table(t) for t in tables)
        write_text(p, "% lzbench report tables; \\input{} this file (needs booktabs)\n" + body)
        result.written.append(p)
    write_json(
        out_dir / MANIFEST,
        {
            "sources": [str(s) for s in sources],
            "formats": formats,
            "written": [str(p.relative_to(out_dir)) if p.is_relative_to(out_dir) else str(p) for p in result.written],
        },
    )
    return result
