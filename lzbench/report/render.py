"""Render tables and figures to Markdown, self-contained HTML, CSV and LaTeX.

Written by hand (no tabulate, no jinja2): pandas' to_markdown and to_latex need optional packages.
CSV keeps full precision (it is what scripts read); the other formats round per the table's
`formats`.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from lzbench.report.table_base import Table

MISSING = "—"


def format_cell(value: Any, spec: str | None = None) -> str:
    """One value as text: NaN/None as "—", numbers per `spec`, integers without a decimal point."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if isinstance(value, float) and math.isnan(value):
            return MISSING
        if spec:
            return format(value, spec)
        if float(value).is_integer() and abs(value) < 1e15:
            return f"{int(value)}"
        return f"{value:.4g}"
    try:  # numpy scalars
        import numpy as np

        if isinstance(value, np.generic):
            return format_cell(value.item(), spec)
    except ImportError:  # pragma: no cover - numpy is a dependency
        pass
    return str(value)


def _columns(frame: pd.DataFrame | None, cols: Sequence[str]) -> dict[str, list[float]]:
    """The float columns of a side frame (spread, ci_lo, ci_hi) among `cols`, as lists."""
    if frame is None:
        return {}
    return {c: [float(v) for v in frame[c]] for c in cols if c in frame.columns}


def table_rows(table: Table, columns: Sequence[str] | None = None) -> tuple[list[str], list[list[str]]]:
    """Header and cells as text; a mean over several seeds reads "mean ± std" (Table.spread), a
    value with a 95 % interval "value [lo, hi]" (Table.ci_lo / ci_hi, in the column's format), and
    the row's mark (Table.marks, e.g. †) follows its `mark_column` cell."""
    cols = [str(c) for c in (table.df.columns if columns is None else columns)]
    spread, ci_lo, ci_hi = (_columns(f, cols) for f in (table.spread, table.ci_lo, table.ci_hi))
    nan = [math.nan] * len(table.df)
    rows = []
    for i, rec in enumerate(table.df[cols].itertuples(index=False, name=None)):
        row = []
        for c, v in zip(cols, rec):
            spec = table.formats.get(c)
            text = format_cell(v, spec)
            sd = spread.get(c, nan)[i]
            if text != MISSING and math.isfinite(sd):
                text += " ± " + format_cell(sd, spec)
            lo, hi = ci_lo.get(c, nan)[i], ci_hi.get(c, nan)[i]
            if text != MISSING and math.isfinite(lo) and math.isfinite(hi):
                text += f" [{format_cell(lo, spec)}, {format_cell(hi, spec)}]"
            if table.marks and c == table.mark_column:
                text += table.marks[i]
            row.append(text)
        rows.append(row)
    return cols, rows


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(table: Table) -> str:
    cols, rows = table_rows(table)
    if not rows:
        return "_No records for this table in the given results._\n"
    numeric = [table.df[c].dtype.kind in "fiu" for c in table.df.columns]
    out = [
        "| " + " | ".join(_md_escape(c) for c in cols) + " |",
        "|" + "|".join("---:" if n else "---" for n in numeric) + "|",
    ]
    out += ["| " + " | ".join(_md_escape(v) for v in row) + " |" for row in rows]
    return "\n".join(out) + "\n"


def html_table(table: Table) -> str:
    cols, rows = table_rows(table)
    if not rows:
        return "<p><em>No records for this table in the given results.</em></p>\n"
    numeric = [table.df[c].dtype.kind in "fiu" for c in table.df.columns]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "\n".join(
        "<tr>"
        + "".join(f'<td class="{"num" if n else "txt"}">{html.escape(v)}</td>' for v, n in zip(row, numeric))
        + "</tr>"
        for row in rows
    )
    return f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody>\n</table>\n"


_TEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "—": "--",
    "²": r"\textsuperscript{2}",
    "±": r"$\pm$",
    "†": r"\textsuperscript{\textdagger}",
    "−": r"$-$",
    "×": r"$\times$",
}


def tex_escape(text: str) -> str:
    return "".join(_TEX_SPECIAL.get(ch, ch) for ch in text)


# A LaTeX table this wide or narrower fits one column of a two-column paper at \footnotesize.
LATEX_MAX_COLUMNS = 6
# Columns that name a row, repeated in every part of a split table (Table.keys overrides them).
KEY_COLUMNS = ("Source", "Method", "Paper dataset", "Dataset", "Material", "Backend")


def _latex_keys(table: Table, varying: list[str]) -> list[str]:
    keys = [k for k in table.keys if k in varying] or [c for c in varying if c in KEY_COLUMNS]
    return keys[:3] or varying[:1]


def latex_parts(table: Table, max_columns: int = LATEX_MAX_COLUMNS) -> tuple[list[list[str]], dict[str, str]]:
    """The column groups of the LaTeX parts, and the text columns with one value in every row.

    Those constant columns (data kind, scale, hardware...) go into the caption instead of a column;
    the rest is cut into parts of at most `max_columns`, each repeating the row's key columns."""
    cols = [str(c) for c in table.df.columns]
    constant: dict[str, str] = {}
    if len(table.df) > 0:
        for c in cols:
            col = table.df[c]
            marked = bool(table.marks) and c == table.mark_column  # a mark needs its cell
            if col.dtype.kind not in "fiu" and col.nunique(dropna=False) == 1 and not marked:
                constant[c] = format_cell(col.iat[0], table.formats.get(c))
    varying = [c for c in cols if c not in constant] or cols[:1]
    keys = _latex_keys(table, varying)
    rest = [c for c in varying if c not in keys]
    per = max(1, max_columns - len(keys))
    groups = [keys + rest[i : i + per] for i in range(0, len(rest), per)] or [keys]
    return groups, {c: v for c, v in constant.items() if c not in keys}


def latex_table(table: Table, max_columns: int = LATEX_MAX_COLUMNS) -> str:
    """booktabs `table` environments (needs \\usepackage{booktabs}) that each fit one column: a table
    wider than `max_columns` is split into parts (labels tab:KEY-a, tab:KEY-b, ...)."""
    groups, constant = latex_parts(table, max_columns)
    common = "; ".join(f"{k}: {v}" for k, v in constant.items())
    out = []
    for n, group in enumerate(groups):
        cols, rows = table_rows(table, group)
        numeric = [table.df[c].dtype.kind in "fiu" for c in group]
        spec = "".join("r" if num else "l" for num in numeric) or "l"
        part = f" (part {n + 1} of {len(groups)})" if len(groups) > 1 else ""
        label = f"tab:{table.key}" + (f"-{chr(ord('a') + n)}" if len(groups) > 1 else "")
        caption = f"{table.title}{part}. {table.caption}" if n == 0 else f"{table.title}{part}."
        if common and n == 0:
            caption += f" All rows: {common}."
        lines = [
            r"\begin{table}[ht]",
            r"\centering",
            r"\footnotesize",
            r"\setlength{\tabcolsep}{3pt}",
            rf"\caption{{{tex_escape(caption)}}}",
            rf"\label{{{label}}}",
            rf"\begin{{tabular}}{{@{{}}{spec}@{{}}}}",
            r"\toprule",
            " & ".join(tex_escape(c) for c in cols) + r" \\",
            r"\midrule",
        ]
        lines += [" & ".join(tex_escape(v) for v in row) + r" \\" for row in rows]
        if not rows:
            lines.append(rf"\multicolumn{{{len(cols)}}}{{l}}{{no records}} \\")
        lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
        out.append("\n".join(lines) + "\n")
    return "\n".join(out)


def _is_count(table: Table, column: str) -> bool:
    """A column of whole numbers (counts, crops, epochs): its format prints no decimals."""
    spec = table.formats.get(column, "")
    return spec.endswith(".0f") or spec.endswith("d")


SELECTION_COLUMN = "Selection"


def csv_table(table: Table) -> str:
    """Full precision; counts as integers (225907, not 225907.0); with several seeds, a
    "COLUMN (std)" column beside each column that pools them; with intervals, "COLUMN_lo" and
    "COLUMN_hi" beside each column that has them; with marked rows (selected on the evaluation
    split), a "Selection" column ("val" on those rows)."""
    df = table.df.copy()
    for c in df.columns:
        col = df[c]
        if col.dtype.kind == "f" and _is_count(table, str(c)):
            finite = col.dropna()
            if len(finite) and (finite == finite.round()).all() and finite.abs().max() < 2**53:
                df[c] = col.round().astype("Int64")
    if table.spread is not None or table.ci_lo is not None:
        out = pd.DataFrame(index=df.index)
        for c in df.columns:
            out[c] = df[c]
            for frame, name in ((table.spread, f"{c} (std)"), (table.ci_lo, f"{c}_lo"), (table.ci_hi, f"{c}_hi")):
                extra = frame[c] if frame is not None and c in frame.columns else None
                if extra is not None and extra.notna().any():
                    out[name] = extra
        df = out
    if table.marks:
        df = df.copy()
        df[SELECTION_COLUMN] = ["val" if m else "" for m in table.marks]
    return df.to_csv(index=False, lineterminator="\n")


# ---- the whole report ------------------------------------------------------------------------


@dataclass
class Figure:
    path: Path  # the main file on disk (the PNG, when PNG is one of the figure formats)
    title: str
    caption: str = ""
    section: str = "figures"  # "radar", "pareto" or "qualitative"
    also: list[Path] = field(default_factory=list)  # the same figure in the other formats (pdf, svg)

    @property
    def paths(self) -> list[Path]:
        return [self.path, *self.also]


@dataclass
class ReportContext:
    """What the header of every report states."""

    title: str
    scales: list[str]
    data_kinds: list[str]
    hardware: list[str]
    commits: list[str]
    sources: list[Path]
    created: list[str]
    notes: list[str] = field(default_factory=list)

    def header_items(self) -> list[tuple[str, str]]:
        return [
            ("Scale", ", ".join(self.scales) or MISSING),
            ("Data", ", ".join(self.data_kinds) or MISSING),
            ("Hardware", "; ".join(self.hardware) or MISSING),
            ("Commit", ", ".join(self.commits) or MISSING),
            ("Results", ", ".join(str(s) for s in self.sources)),
            ("Created", ", ".join(c for c in self.created if c) or MISSING),
        ]


SECTIONS = (
    (
        "The paper's tables",
        (
            "table1_data",
            "table2_thresholds",
            "table3_comparison",
            "table3_paper_vs_lzbench",
            "table4_iou",
            "table5_accuracy",
            "table6_timing",
        ),
    ),
    ("Safety (not in the paper)", ("safety_points", "safety_sites", "safety_materials", "operating_point")),
    ("How far the comparison can be trusted", ("significance", "training_budget")),
    ("Cross-dataset and generalisation", ("cross_dataset", "sweep")),
    ("All timings", ("timing_stages", "timing_all")),
)


def _ordered(tables: Sequence[Table]) -> list[tuple[str, list[Table]]]:
    by_key = {t.key: t for t in tables}
    out: list[tuple[str, list[Table]]] = []
    used: set[str] = set()
    for name, keys in SECTIONS:
        group = [by_key[k] for k in keys if k in by_key]
        used.update(t.key for t in group)
        if group:
            out.append((name, group))
    rest = [t for t in tables if t.key not in used]
    if rest:
        out.append(("Other tables", rest))
    return out


def render_markdown(ctx: ReportContext, tables: Sequence[Table], figures: Sequence[Figure], base: Path) -> str:
    lines = [f"# {ctx.title}", ""]
    lines += [f"- **{k}:** {v}" for k, v in ctx.header_items()]
    lines.append("")
    for note in ctx.notes:
        lines += [f"> {note}", ""]
    for section, group in _ordered(tables):
        lines += [f"## {section}", ""]
        for t in group:
            lines += [f"### {t.title}", "", t.caption, "", markdown_table(t)]
    for section, kind in FIGURE_SECTIONS:
        figs = [f for f in figures if f.section == kind]
        if not figs:
            continue
        lines += [f"## {section}", ""]
        for f in figs:
            rel = [_rel(p, base) for p in f.paths]
            other = ", ".join(f"[{p.suffix[1:].upper()}]({p.as_posix()})" for p in rel[1:])
            shown = (
                f"![{f.title}]({rel[0].as_posix()})"
                if f.path.suffix in EMBEDDABLE
                else f"[{f.title}]({rel[0].as_posix()})"
            )
            lines += [f"### {f.title}", "", shown, "", f.caption + (f" Also as {other}." if other else ""), ""]
    return "\n".join(lines).rstrip() + "\n"


FIGURE_SECTIONS = (
    ("Radar charts (Fig. 5)", "radar"),
    ("Accuracy against throughput", "pareto"),
    ("Time to accuracy (learning curves)", "learning"),
    ("Safety operating point", "operating"),
    ("Cross-dataset", "cross"),
    ("Generalisation sweeps", "sweep"),
    ("Qualitative results (Figs. 6-8)", "qualitative"),
)
EMBEDDABLE = {".png": "image/png", ".svg": "image/svg+xml"}


def _rel(path: Path, base: Path) -> Path:
    return Path(path).resolve().relative_to(base.resolve()) if _inside(path, base) else Path(path)


def _inside(path: Path, base: Path) -> bool:
    try:
        Path(path).resolve().relative_to(base.resolve())
        return True
    except ValueError:
        return False


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto; max-width: 1400px;
       color: #222; padding: 0 1em; }
h1 { border-bottom: 2px solid #2c7bb6; padding-bottom: .2em; }
h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
dl.header { display: grid; grid-template-columns: max-content auto; gap: .2em 1em; }
dl.header dt { font-weight: bold; }
dl.header dd { margin: 0; }
.note { background: #fff8e1; border-left: 4px solid #f0ad4e; padding: .4em .8em; }
.caption { color: #555; font-size: .92em; }
.scroll { overflow-x: auto; }
table { border-collapse: collapse; font-size: .85em; margin: .5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: .25em .5em; }
th { background: #eef3f8; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tbody tr:nth-child(even) { background: #fafafa; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; border: 1px solid #ddd; }
"""


def render_html(ctx: ReportContext, tables: Sequence[Table], figures: Sequence[Figure]) -> str:
    """One self-contained page: CSS inline, every figure embedded as a base64 PNG."""
    e = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{e(ctx.title)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{e(ctx.title)}</h1>",
        '<dl class="header">',
    ]
    parts += [f"<dt>{e(k)}</dt><dd>{e(v)}</dd>" for k, v in ctx.header_items()]
    parts.append("</dl>")
    parts += [f'<p class="note">{e(n)}</p>' for n in ctx.notes]
    for section, group in _ordered(tables):
        parts.append(f"<h2>{e(section)}</h2>")
        for t in group:
            parts += [
                f'<h3 id="{e(t.key)}">{e(t.title)}</h3>',
                f'<p class="caption">{e(t.caption)}</p>',
                f'<div class="scroll">{html_table(t)}</div>',
            ]
    for section, kind in FIGURE_SECTIONS:
        figs = [f for f in figures if f.section == kind]
        if not figs:
            continue
        parts.append(f"<h2>{e(section)}</h2>")
        for f in figs:
            embed = next((p for p in f.paths if p.suffix in EMBEDDABLE), None)
            if embed is None:  # PDF only: a page cannot embed it, so it names the file
                body = f"<p>{e(str(f.path))}</p>"
            else:
                data = base64.b64encode(Path(embed).read_bytes()).decode("ascii")
                body = f'<img alt="{e(f.title)}" src="data:{EMBEDDABLE[embed.suffix]};base64,{data}">'
            parts.append(
                f"<figure>{body}<figcaption><strong>{e(f.title)}</strong>. {e(f.caption)}</figcaption></figure>"
            )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
