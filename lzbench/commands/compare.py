"""Compare a new results.json with a baseline; exit 1 on a regression (the CI gate).

Per (method, dataset, backend): a regression is mIoU or accuracy dropping by more than its
tolerance, the unsafe-LZ rate or any vehicle's unsafe_site_rate rising beyond its tolerance, or a
cell of the baseline missing from NEW. The tolerance of mIoU, accuracy and unsafe-LZ rate is
max(--tol-*, --ci-scale x the half-width of the baseline cell's 95 % interval, "ci95"); a baseline
without intervals gates on --tol-* alone. Time ratios (new / baseline) are always printed and gate
only with --max-slowdown. Exit 0: no regression; 1: regression; 2: bad input, including a file the
gate could only pass by accident: no runs, a NaN/infinite metric, site or timing value, a cell
without metrics, a baseline cell whose mIoU or accuracy is null, a baseline cell that is a
constant predictor (a class IoU of 0), or a baseline of timing-only records without
--max-slowdown (docs/report.md).

  lzbench compare reports/baselines/smoke.json .cache/smoke-run/results.json
"""

from __future__ import annotations

import argparse
import math


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("baseline", metavar="BASELINE.json", help="the baseline results.json (or its run folder)")
    p.add_argument("new", metavar="NEW.json", help="the new results.json (or its run folder)")
    p.add_argument("--tol-miou", type=float, default=0.01, help="floor of the allowed mIoU drop (default 0.01)")
    p.add_argument("--tol-accuracy", type=float, default=0.01, help="floor of the allowed accuracy drop (default 0.01)")
    p.add_argument(
        "--tol-unsafe", type=float, default=0.01, help="floor of the allowed unsafe-LZ rate rise (default 0.01)"
    )
    p.add_argument(
        "--ci-scale",
        type=float,
        default=1.0,
        metavar="K",
        help="tolerance = max(floor, K x half-width of the baseline's ci95) per cell and metric "
        "(default 1.0; 0: the floors alone)",
    )
    p.add_argument(
        "--tol-unsafe-site",
        type=float,
        default=0.05,
        help="largest allowed rise of any vehicle's unsafe_site_rate (default 0.05)",
    )
    p.add_argument(
        "--max-slowdown",
        type=float,
        default=None,
        help="fail when a runtime grows beyond this factor (default: report ratios, do not gate)",
    )
    p.add_argument("--markdown", default=None, metavar="FILE", help="also write the table as Markdown to FILE")


def run(args: argparse.Namespace) -> int:
    from lzbench.errors import DataError
    from lzbench.fsutil import write_text
    from lzbench.report.compare import Tolerances, compare_results, format_comparison
    from lzbench.results import resolve_results_path

    for name in ("tol_miou", "tol_accuracy", "tol_unsafe", "tol_unsafe_site", "ci_scale"):
        value = getattr(args, name)
        if not math.isfinite(value) or value < 0:
            raise DataError(None, f"--{name.replace('_', '-')} must be a finite number >= 0, got {value:g}")
    if args.max_slowdown is not None and args.max_slowdown <= 0:
        raise DataError(None, "--max-slowdown must be > 0")
    tol = Tolerances(
        miou=args.tol_miou,
        accuracy=args.tol_accuracy,
        unsafe=args.tol_unsafe,
        unsafe_site=args.tol_unsafe_site,
        max_slowdown=args.max_slowdown,
        ci_scale=args.ci_scale,
    )
    cmp = compare_results(resolve_results_path(args.baseline), resolve_results_path(args.new), tol)
    print(format_comparison(cmp), end="")
    if args.markdown:
        write_text(args.markdown, format_comparison(cmp, markdown=True))
    return cmp.exit_code
