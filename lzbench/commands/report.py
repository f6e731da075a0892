"""Write the report of one or several runs: the paper's Tables I-VI, per-stage timings, safety tables,
radar charts, an accuracy-against-throughput (Pareto) plot and top-down figures, as report.md, a
self-contained report.html, tables/*.csv|*.tex and figures/*.png (or pdf, svg).

Reads only results.json files (several are merged, timing-only records from `lzbench time` too) and,
for the qualitative figures, each run folder's eval/ and predictions/ files. Records of several
seeds of one cell are pooled (mean ± std), beside the 95 % interval over evaluation crops where the
records hold one; records selected on the evaluation split are marked †. A RUN_DIR holding sweep.json
(`lzbench sweep`) adds the sweep table and figures. The report goes into the first RUN_DIR unless
--out says otherwise; a folder holding the report of other results is not overwritten without --force.

  lzbench report reports/quick
  lzbench report reports/quick jetson/results.json --out reports/merged --format md,html
  lzbench report reports/quick --out paper --fig-format pdf,png --dpi 300
  lzbench report reports/sweep                      # a folder holding sweep.json
"""

from __future__ import annotations

import argparse

from lzbench.cliargs import positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders, results.json or sweep.json files (merged)")
    p.add_argument("--format", default="md,csv,tex,html", help="comma-separated: md, csv, tex, html (default: all)")
    p.add_argument("--out", default=None, help="folder for the report (default: the first RUN_DIR)")
    p.add_argument(
        "--crops",
        default=None,
        help="comma-separated crop indices for the qualitative figures (default: first and middle)",
    )
    p.add_argument(
        "--vehicle",
        default=None,
        help="vehicle whose landing sites the figures draw (default: the dataset's own: m600, bell412, m300)",
    )
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument(
        "--fig-format",
        default="png",
        help="comma-separated figure formats: png, pdf, svg (default png; pages embed the PNG, or the SVG)",
    )
    p.add_argument("--dpi", type=positive_int, default=150, help="resolution of raster figures (default 150)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar over the figures")
    p.add_argument("--force", action="store_true", help="overwrite a report of other results in --out")


def run(args: argparse.Namespace) -> int:
    from lzbench.errors import DataError
    from lzbench.report.build import build_report

    crops = None
    if args.crops:
        try:
            crops = [int(c) for c in args.crops.split(",") if c.strip()]
        except ValueError as exc:
            raise DataError(None, f"--crops takes comma-separated integers, got {args.crops!r}") from exc
    out = build_report(
        args.runs,
        args.out,
        args.format,
        force=args.force,
        crops=crops,
        vehicle=args.vehicle,
        figures=not args.no_figures,
        fig_formats=args.fig_format,
        dpi=args.dpi,
        progress=not args.no_progress,
    )
    rs = out.results
    data = ", ".join(v for v in rs.values("data") if v != "—")
    scales = ", ".join(v for v in rs.values("scale") if v != "—")
    print(
        f"{len(rs.benchmark)} benchmark record(s), {len(rs.timing_only)} timing-only, from "
        f"{len(rs.sources)} file(s); data {data or '—'}; scale {scales or '—'}"
    )
    if out.sweeps.records:
        print(f"{len(out.sweeps.records)} sweep record(s) from {len(out.sweeps.sources)} sweep.json file(s)")
    for note in out.notes:
        print(f"note: {note}")
    print(f"wrote {len(out.written)} file(s) under {out.out_dir}")
    for name in ("report.md", "report.html"):
        if (out.out_dir / name).exists():
            print(f"  {out.out_dir / name}")
    return 0
