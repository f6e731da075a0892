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

from lzbench.report.tables import Table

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


def table_rows(table: Table) -> tuple[list[str], list[list[str]]]:
    cols = [str(c) for c in table.df.columns]
    rows = [
        [format_cell(v, table.formats.get(c)) for c, v in zip(cols, rec)]
        for rec in table.df.itertuples(index=False, name=None)
    ]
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
}


def tex_escape(text: str) -> str:
    return "".join(_TEX_SPECIAL.get(ch, ch) for ch in text)


def latex_table(table: Table) -> str:
    """A booktabs `table` environment (needs \\usepackage{booktabs})."""
    cols, rows = table_rows(table)
    numeric = [table.df[c].dtype.kind in "fiu" for c in table.df.columns]
    spec = "".join("r" if n else "l" for n in numeric) or "l"
    lines = [
        r"\begin{table}[ht]",
        r"\centering",
        r"\small",
        rf"\caption{{{tex_escape(table.title)}. {tex_escape(table.caption)}}}",
        rf"\label{{tab:{table.key}}}",
        rf"\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(tex_escape(c) for c in cols) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join(tex_escape(v) for v in row) + r" \\" for row in rows]
    if not rows:
        lines.append(rf"\multicolumn{{{len(cols)}}}{{l}}{{no records}} \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def csv_table(table: Table) -> str:
    return table.df.to_csv(index=False, lineterminator="\n")


# ---- the whole report ------------------------------------------------------------------------


@dataclass
class Figure:
    path: Path  # the PNG on disk
    title: str
    caption: str = ""
    section: str = "figures"  # "radar" or "qualitative"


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
    ("Safety (not in the paper)", ("safety_points", "safety_sites", "safety_materials")),
    ("All timings", ("timing_all",)),
)


def _ordered(tables: Sequence[Table]) -> list[tuple[str, list[Table]]]:
    by_key = {t.key: t for t in tables}
    out, used = [], set()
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
    for section, kind in (
        ("Radar charts (Fig. 5)", "radar"),
        ("Qualitative results (Figs. 6-8)", "qualitative"),
    ):
        figs = [f for f in figures if f.section == kind]
        if not figs:
            continue
        lines += [f"## {section}", ""]
        for f in figs:
            rel = Path(f.path).resolve().relative_to(base.resolve()) if _inside(f.path, base) else f.path
            lines += [f"### {f.title}", "", f"![{f.title}]({Path(rel).as_posix()})", "", f.caption, ""]
    return "\n".join(lines).rstrip() + "\n"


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
    for section, kind in (
        ("Radar charts (Fig. 5)", "radar"),
        ("Qualitative results (Figs. 6-8)", "qualitative"),
    ):
        figs = [f for f in figures if f.section == kind]
        if not figs:
            continue
        parts.append(f"<h2>{e(section)}</h2>")
        for f in figs:
            data = base64.b64encode(Path(f.path).read_bytes()).decode("ascii")
            parts.append(
                f'<figure><img alt="{e(f.title)}" src="data:image/png;base64,{data}">'
                f"<figcaption><strong>{e(f.title)}</strong>. {e(f.caption)}</figcaption></figure>"
            )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
