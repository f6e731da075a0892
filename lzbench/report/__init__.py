"""lzbench.report: the paper's tables and figures from results.json files, and the regression gate.

    from lzbench.report import build_report, compare_results, load_results
    build_report(["reports/quick"], formats=["md", "html"])       # tables/, figures/, report.md|html
    cmp = compare_results("reports/baselines/smoke.json", "new/results.json")
    print(format_comparison(cmp)); sys.exit(cmp.exit_code)

Everything here reads only results.json (and, for the qualitative figures, the run folder's eval/
and predictions/ files): reports can be rebuilt, merged across machines and compared without
re-running anything.
"""

from lzbench.report.build import FORMATS, ReportOutput, build_report
from lzbench.report.compare import Comparison, Tolerances, compare_results, format_comparison
from lzbench.report.tables import Table, all_tables, paper_numbers
from lzbench.results import ResultSet, RunRecord, load_results, read_results

__all__ = [
    "FORMATS",
    "Comparison",
    "ReportOutput",
    "ResultSet",
    "RunRecord",
    "Table",
    "Tolerances",
    "all_tables",
    "build_report",
    "compare_results",
    "format_comparison",
    "load_results",
    "paper_numbers",
    "read_results",
]
