"""The paper's Tables I-VI, the safety tables it lacks, and "paper vs lzbench", as pandas DataFrames.

The tables live by concern: lzbench.report.table_base (the Table type, record choice, seeds),
tables_accuracy (Tables I-V, paper vs lzbench), tables_timing (Table VI, all timings, per-stage
times) and tables_safety (unsafe/missed LZ, sites, materials). This module gathers them; see
table_base for the rules every table follows (nothing recomputed but means over seeds).
"""

from __future__ import annotations

from lzbench.report.table_base import (
    HEURISTIC,
    PROPOSED,
    UNOPTIMISED_BACKEND,
    SeedGroup,
    Stat,
    Table,
    hardware_of,
    method_category,
    method_order,
    paper_dataset,
    paper_numbers,
    primary_records,
    seed_groups,
)
from lzbench.report.tables_accuracy import (
    T3_FORMATS,
    THRESHOLD_COLUMNS,
    table_i,
    table_ii,
    table_iii,
    table_iv,
    table_paper_vs_lzbench,
    table_v,
)
from lzbench.report.tables_safety import SITE_FIELDS, table_materials, table_safety, table_sites
from lzbench.report.tables_timing import (
    STAGE_FIELDS,
    T6_COLUMNS,
    TIMING_FIELDS,
    record_kind,
    table_stages,
    table_timing,
    table_vi,
)
from lzbench.results import ResultSet

__all__ = [
    "HEURISTIC",
    "PROPOSED",
    "SITE_FIELDS",
    "STAGE_FIELDS",
    "T3_FORMATS",
    "T6_COLUMNS",
    "THRESHOLD_COLUMNS",
    "TIMING_FIELDS",
    "UNOPTIMISED_BACKEND",
    "SeedGroup",
    "Stat",
    "Table",
    "all_tables",
    "hardware_of",
    "method_category",
    "method_order",
    "paper_dataset",
    "paper_numbers",
    "primary_records",
    "record_kind",
    "seed_groups",
    "table_i",
    "table_ii",
    "table_iii",
    "table_iv",
    "table_materials",
    "table_paper_vs_lzbench",
    "table_safety",
    "table_sites",
    "table_stages",
    "table_timing",
    "table_v",
    "table_vi",
]


def all_tables(rs: ResultSet) -> list[Table]:
    return [
        table_i(rs),
        table_ii(rs),
        table_iii(rs),
        table_paper_vs_lzbench(rs),
        table_iv(rs),
        table_v(rs),
        table_vi(rs),
        table_stages(rs),
        table_timing(rs),
        table_safety(rs),
        table_sites(rs),
        table_materials(rs),
    ]
