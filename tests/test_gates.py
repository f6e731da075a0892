"""Gates that cannot pass by accident, undefined metrics as null, and byte-identical generation.

`lzbench compare` refuses (exit 2) files it could only pass by accident; `lzbench report` lists the
records it cannot tabulate; ConfusionMatrix reports undefined figures as None, shown as "—"; the
same preset, scale and seed give the same bytes in every generated file but the timing file.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lzbench.cli import main
from lzbench.errors import DataError
from lzbench.metrics import ConfusionMatrix
from lzbench.report import build_report, load_results
from lzbench.report.compare import compare_results
from lzbench.report.render import markdown_table
from lzbench.report.tables import table_safety, table_timing
from lzbench.types import LZ, NON_LZ, UNLABELED

NAN = float("nan")
SMOKE_BASELINE = Path(__file__).resolve().parents[1] / "reports" / "baselines" / "smoke.json"


def record(method: str = "cenet-ortho", backend: str = "torch", **metrics) -> dict:
    m = {
        "miou": 0.9,
        "accuracy": 0.95,
        "iou_lz": 0.92,
        "iou_non_lz": 0.88,
        "correct": 950,
        "points": 1000,
        "precision": 0.9,
        "recall": 0.9,
        "f1": 0.9,
        "unsafe_lz_rate": 0.02,
        "missed_lz_rate": 0.05,
        "mode": "strict",
    }
    m.update(metrics)
    return {
        "method": method,
        "dataset": "holyrood-paradise-sim",
        "backend": backend,
        "data": "synthetic",
        "scale": "smoke",
        "seed": 0,
        "input": "map-crop",
        "metrics": m,
        "sites": {"m600": {"unsafe_site_rate": 0.0, "site_found_rate": 1.0, "site_offset_m": 0.5, "crops": 3}},
        "timing": {"runtime_ms": 92.2, "end_to_end_ms": 97.2, "rate_hz": 10.8, "network_ms": 90.0},
    }


def doc(*runs: dict) -> dict:
    return {"schema": "lzbench-results/1", "env": {"cpu": "CPU"}, "runs": list(runs)}


def write(path: Path, document: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    # allow_nan (the default) writes NaN / Infinity, as a careless writer would
    path.write_text(json.dumps(document))
    return path


GOOD = doc(record(), record("scherer", "numpy"))


def without_metrics(rec: dict) -> dict:
    rec = copy.deepcopy(rec)
    del rec["metrics"]
    return rec


# ---- compare: exit 2 on a file it could only pass by accident ----------------------------------------
@pytest.mark.parametrize(
    "bad_doc, words",
    [
        (doc(record(miou=float("nan")), record("scherer", "numpy")), ["runs[0]", "metrics.miou = nan"]),
        (doc(), ["no runs"]),
        (doc(without_metrics(record()), record("scherer", "numpy")), ["runs[0]", "cenet-ortho", "no 'metrics'"]),
        (doc(record(miou=None), record("scherer", "numpy")), ["runs[0]", "metrics.miou is null"]),
        (doc(record(accuracy=1.5), record("scherer", "numpy")), ["metrics.accuracy = 1.5"]),
        (doc(record(), {**record("scherer", "numpy"), "timing": {"runtime_ms": float("inf")}}), ["timing.runtime_ms"]),
    ],
    ids=["nan-miou", "no-runs", "cell-without-metrics", "null-miou", "rate-out-of-range", "inf-timing"],
)
def test_compare_refuses_bad_baseline(tmp_path, capsys, bad_doc, words):
    base = write(tmp_path / "base.json", bad_doc)
    new = write(tmp_path / "new.json", GOOD)
    with pytest.raises(DataError) as err:
        compare_results(base, new)
    assert err.value.path == str(base)
    for w in words:
        assert w in err.value.problem, err.value.problem
    assert main(["compare", str(base), str(new)]) == 2
    assert str(base) in capsys.readouterr().err


@pytest.mark.parametrize(
    "bad_doc, words",
    [
        (doc(record(miou=float("nan")), record("scherer", "numpy")), ["metrics.miou = nan"]),
        (doc(), ["no runs"]),
        (doc(record(), without_metrics(record("scherer", "numpy"))), ["runs[1]", "scherer/holyrood-paradise-sim"]),
        (doc(record(), {**record("scherer", "numpy"), "sites": {"m600": {"unsafe_site_rate": NAN}}}), ["m600"]),
    ],
    ids=["nan-miou", "no-runs", "cell-without-metrics", "nan-site"],
)
def test_compare_refuses_bad_new_file(tmp_path, bad_doc, words):
    base = write(tmp_path / "base.json", GOOD)
    new = write(tmp_path / "new.json", bad_doc)
    with pytest.raises(DataError) as err:
        compare_results(base, new)
    assert err.value.path == str(new)
    for w in words:
        assert w in err.value.problem, err.value.problem
    assert main(["compare", str(base), str(new)]) == 2


def test_compare_timing_only_baseline_needs_max_slowdown(tmp_path):
    timing = {"method": "cenet-ortho", "backend": "torch", "kind": "timing-only", "timing": {"network_ms": 50.0}}
    base = write(tmp_path / "base.json", doc(timing))
    new = write(tmp_path / "new.json", doc(timing))
    assert main(["compare", str(base), str(new)]) == 2
    assert main(["compare", str(base), str(new), "--max-slowdown", "2"]) == 0


def test_compare_gates_mode_and_null_unsafe_rate(tmp_path):
    base = write(tmp_path / "base.json", GOOD)
    mode = write(tmp_path / "mode.json", doc(record(mode="reference"), record("scherer", "numpy")))
    cmp = compare_results(base, mode)
    assert cmp.exit_code == 1 and "metric mode differs" in cmp.regressions[0].reasons[0]
    # a baseline that predicted no LZ (unsafe rate null) still holds the new run to safe LZ calls
    never = write(tmp_path / "never.json", doc(record(unsafe_lz_rate=None), record("scherer", "numpy")))
    unsafe = write(tmp_path / "unsafe.json", doc(record(unsafe_lz_rate=0.3), record("scherer", "numpy")))
    cmp = compare_results(never, unsafe)
    assert cmp.exit_code == 1 and "unsafe_lz_rate rose 0.0000 -> 0.3000" in cmp.regressions[0].reasons[0]
    assert compare_results(never, never).exit_code == 0


def test_smoke_baseline_still_passes_against_itself():
    assert main(["compare", str(SMOKE_BASELINE), str(SMOKE_BASELINE)]) == 0


# ---- report: records it cannot tabulate are listed -------------------------------------------------
def test_report_lists_record_without_metrics(tmp_path, capsys):
    src = write(tmp_path / "run" / "results.json", doc(record(), without_metrics(record("fidnet"))))
    out = tmp_path / "report"
    assert main(["report", str(src), "--out", str(out), "--no-figures", "--format", "md,csv"]) == 0
    stdout = capsys.readouterr().out
    line = f"NOT TABULATED {src.resolve()} runs[1] (fidnet/holyrood-paradise-sim/torch)"
    assert line in stdout
    assert line in (out / "report.md").read_text()
    timing = (out / "tables" / "timing_all.csv").read_text()
    assert "fidnet,holyrood-paradise-sim,torch,CPU,no metrics" in timing
    assert "fidnet" not in (out / "tables" / "table3_comparison.csv").read_text()


def test_report_lists_nan_values(tmp_path):
    src = write(tmp_path / "run" / "results.json", doc(record(miou=float("nan"))))
    result = build_report([src], tmp_path / "report", ["md"], figures=False)
    assert any("INVALID VALUES" in n and "metrics.miou = nan" in n for n in result.notes), result.notes


def test_report_of_good_records_has_no_such_note(tmp_path):
    src = write(tmp_path / "run" / "results.json", GOOD)
    result = build_report([src], tmp_path / "report", ["md"], figures=False)
    assert not [n for n in result.notes if "NOT TABULATED" in n or "INVALID" in n]


# ---- undefined metrics are None, shown as "—" ------------------------------------------------------
def confusion(gt: list[int], pred: list[int], mode: str = "strict") -> dict:
    cm = ConfusionMatrix(mode)
    cm.update(np.array(pred), np.array(gt))
    return cm.compute()


def test_no_lz_in_ground_truth():
    r = confusion([NON_LZ] * 4, [NON_LZ, NON_LZ, NON_LZ, LZ])
    assert r["missed_lz_rate"] is None  # 0 / 0 LZ points: undefined, not 0.0
    assert r["unsafe_lz_rate"] == 1.0 and r["iou_lz"] == 0.0  # LZ was predicted: a scored failure
    r = confusion([NON_LZ] * 4, [NON_LZ] * 4)
    assert r["iou_lz"] is None and r["unsafe_lz_rate"] is None and r["missed_lz_rate"] is None
    assert r["miou"] == 1.0 and r["iou_non_lz"] == 1.0  # the mean of the classes present
    assert r["precision"] == 1.0 and r["recall"] == 1.0 and r["f1"] == 1.0


def test_nothing_predicted_lz_and_nothing_evaluated():
    r = confusion([LZ, NON_LZ], [NON_LZ, NON_LZ])
    assert r["unsafe_lz_rate"] is None and r["missed_lz_rate"] == 1.0
    assert r["iou_lz"] == 0.0 and r["precision"] == pytest.approx(0.25)  # never predicted: precision 0 counts
    empty = confusion([UNLABELED] * 3, [LZ] * 3)  # unlabeled ground truth never counts
    for key in ("miou", "accuracy", "iou_lz", "iou_non_lz", "precision", "recall", "f1"):
        assert empty[key] is None, key
    assert empty["points"] == 0 and empty["correct"] == 0


def test_smoke_baseline_metrics_recompute_exactly():
    """The stored confusion matrices of the smoke baseline give back every stored figure, bit for bit
    (several of its methods predict no non-LZ point at all)."""
    for rec in json.loads(SMOKE_BASELINE.read_text())["runs"]:
        m = rec["metrics"]
        cm = ConfusionMatrix(m["mode"])
        cm.conf = np.array(m["confusion"], dtype=np.int64)
        got = cm.compute()
        for key in ("miou", "accuracy", "iou_lz", "iou_non_lz", "precision", "recall", "f1"):
            assert got[key] == m[key], (rec["method"], key)
        assert got["unsafe_lz_rate"] == m["unsafe_lz_rate"] and got["missed_lz_rate"] == m["missed_lz_rate"]


def test_null_metric_is_null_in_results_and_a_dash_in_tables(tmp_path):
    metrics = confusion([NON_LZ] * 4, [NON_LZ] * 3 + [LZ])
    src = write(tmp_path / "results.json", doc(record(**{k: metrics[k] for k in ("missed_lz_rate", "iou_lz")})))
    assert json.loads(src.read_text())["runs"][0]["metrics"]["missed_lz_rate"] is None
    table = table_safety(load_results(src))
    row = markdown_table(table).splitlines()[2].split(" | ")
    header = markdown_table(table).splitlines()[0].split(" | ")
    assert row[header.index("Missed-LZ rate")] == "—"
    assert row[header.index("Unsafe-LZ rate")] == "0.0200"
    assert table_timing(load_results(src)).df["Record"].tolist() == ["benchmark"]


# ---- determinism ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_generate_twice_is_byte_identical_but_the_timing_file(tmp_path):
    from lzbench.sim.generate import TIMING_FILE, generate

    # --pose-noise and --preview too: every option's files (pose noise failed outright on scipy >= 1.17)
    a = generate(
        "hkairport-amtown-sim", "smoke", 5, tmp_path / "a", progress=False, scans=1, preview=True, pose_noise=True
    )
    # the second in another interpreter with another hash seed: set and dict order may not leak into files
    script = (
        "import sys; from lzbench.sim.generate import generate; "
        "generate('hkairport-amtown-sim', 'smoke', 5, sys.argv[1], progress=False, scans=1, "
        "preview=True, pose_noise=True)"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-c", script, str(tmp_path / "b")], check=True, env=env)
    b = tmp_path / "b"
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files_a == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert Path(TIMING_FILE) in files_a and Path("preview.png") in files_a and len(files_a) > 10
    differ = [rel for rel in files_a if (a / rel).read_bytes() != (b / rel).read_bytes()]
    assert differ in ([], [Path(TIMING_FILE)])  # the one file allowed to differ
    assert set(json.loads((a / TIMING_FILE).read_text())) == {"seconds"}
    text = (a / "dataset.json").read_text()
    assert "seconds" not in text and str(tmp_path) not in text
