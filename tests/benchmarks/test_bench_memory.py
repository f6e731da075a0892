"""Peak RSS of `lzbench import las` on a 3.2-million-point tile (issue 13: under 1 GiB).

Skipped unless benchmarks are enabled (it builds a 3.2 M point LAZ under /tmp, ~10 s, and imports it
twice, ~40 s on the 2-core machine):
    .venv/bin/python -m pytest tests/benchmarks/test_bench_memory.py --benchmark-enable
The measurement is docs/perf/las_memory.py's (figures in docs/perf/memory.md); the peak RSS is in
each benchmark's extra_info.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "docs" / "perf" / "las_memory.py"
GIB_MIB = 1024.0


def _script():
    spec = importlib.util.spec_from_file_location("las_memory", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("outlier_km", [0.0, 50.0])
def test_bench_import_las_peak_rss(benchmark, outlier_km):
    if benchmark.disabled:
        pytest.skip("a 3.2 M point import: run with --benchmark-enable")
    lm = _script()
    if not lm.DELFT.exists():
        pytest.skip("the shared Delft tile is not on this machine")
    tile = Path(f"/tmp/lzbench-mem/delft-x5{f'-ne{outlier_km:g}km' if outlier_km else ''}.laz")
    if not tile.exists():
        lm.build_tile(tile, 5, outlier_km)
    res = benchmark.pedantic(lm.measure, args=(tile, None, 8.0), rounds=1, iterations=1)
    benchmark.extra_info.update(res)
    assert res["rc"] == 0, res["last_line"]
    assert res["peak_rss_mib"] < GIB_MIB
