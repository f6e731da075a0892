"""`lzbench compare`: the regression gate's exit codes on seeded regressions and identical input."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from lzbench.cli import main
from lzbench.errors import DataError
from lzbench.report.compare import Tolerances, compare_results, format_comparison
from lzbench.report.example import write_example_run


def record(method: str, dataset: str = "holyrood-paradise-sim", backend: str = "torch", **metrics) -> dict:
    """A benchmark record as docs/contracts.md specifies it (the fields the gate reads, and more)."""
    m = {
        "miou": 0.90,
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
        "per_material": {"grass": {"points": 800, "accuracy": 0.97}},
    }
    m.update(metrics)
    return {
        "method": method,
        "dataset": dataset,
        "backend": backend,
        "data": "synthetic",
        "scale": "smoke",
        "seed": 0,
        "input": "map-crop",
        "config": {},
        "params": 10,
        "reference_params": 10,
        "fit": {"seconds": 1.0, "epochs": 2, "train_crops": 6, "val_crops": 3, "best_val_miou": 0.9},
        "metrics": m,
        "sites": {
            "m600": {"unsafe_site_rate": 0.0, "site_found_rate": 1.0, "site_offset_m": 0.5, "crops": 3},
            "bell412": {"unsafe_site_rate": 0.1, "site_found_rate": 0.5, "site_offset_m": 2.0, "crops": 3},
        },
        "timing": {
            "crop_ms": 0.2,
            "projection_ms": 5.0,
            "network_ms": 90.0,
            "reprojection_ms": 2.0,
            "inference_ms": 92.0,
            "runtime_ms": 92.2,
            "end_to_end_ms": 97.2,
            "end_to_end_hz": 10.3,
            "throughput_pts_s": 1.0e6,
            "rate_hz": 10.8,
            "p50_ms": 92.0,
            "p90_ms": 95.0,
            "p99_ms": 99.0,
            "frames": 3,
            "warmup": 1,
            "points_per_frame": 1000,
            "hardware": "CPU",
        },
        "timing_csv": f"timings/{method}__{dataset}__{backend}.csv",
        "predictions": f"predictions/{method}/{dataset}/{backend}",
        "eval": f"eval/{dataset}/map-crop",
    }


BASE_DOC = {
    "schema": "lzbench-results/1",
    "created": "2026-01-01T00:00:00Z",
    "env": {"cpu": "CPU", "cores": 2, "threads": 2, "gpu": None, "git_commit": "abc"},
    "runs": [record("cenet-ortho"), record("scherer", backend="numpy"), record("fidnet")],
}


def write(path: Path, doc: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture
def base(tmp_path) -> Path:
    return write(tmp_path / "base.json", BASE_DOC)


def changed(tmp_path: Path, edit) -> Path:
    doc = copy.deepcopy(BASE_DOC)
    edit(doc["runs"])
    return write(tmp_path / "new.json", doc)


def test_identical_input_passes(base, capsys):
    cmp = compare_results(base, base)
    assert cmp.exit_code == 0 and not cmp.regressions
    assert all(c.status == "ok" for c in cmp.cells) and len(cmp.cells) == 3
    assert main(["compare", str(base), str(base)]) == 0
    out = capsys.readouterr().out
    assert "no regression in 3 compared cell(s)" in out and "1.00" in out


def test_identical_example_run_passes(tmp_path):
    p = write_example_run(tmp_path / "run", datasets=("holyrood-paradise-sim",), crops=1, points=1500)
    assert main(["compare", str(p), str(p.parent)]) == 0  # a run folder stands for its results.json


@pytest.mark.parametrize(
    "edit, reason",
    [
        (lambda runs: runs[0]["metrics"].update(miou=0.88), "miou dropped"),
        (lambda runs: runs[1]["metrics"].update(accuracy=0.93), "accuracy dropped"),
        (lambda runs: runs[2]["metrics"].update(unsafe_lz_rate=0.035), "unsafe_lz_rate rose"),
        (
            lambda runs: runs[0]["sites"]["bell412"].update(unsafe_site_rate=0.2),
            "unsafe_site_rate of bell412 rose",
        ),
        (lambda runs: runs[0]["sites"].pop("m600"), "unsafe_site_rate of m600 missing"),
        (lambda runs: runs.pop(1), "missing from the new results"),
        (lambda runs: runs[0].update(scale="quick"), "scale differs"),
        (lambda runs: runs[0]["metrics"].update(miou=None), "miou missing"),
        (lambda runs: runs[0].update(status="parity-failed"), "status parity-failed"),
    ],
)
def test_seeded_regression_fails(base, tmp_path, capsys, edit, reason):
    new = changed(tmp_path, edit)
    cmp = compare_results(base, new)
    assert cmp.exit_code == 1
    assert any(reason in r for c in cmp.regressions for r in c.reasons), [c.reasons for c in cmp.cells]
    assert main(["compare", str(base), str(new)]) == 1
    out = capsys.readouterr().out
    assert ("REGRESSION" in out or "MISSING" in out) and reason in out


@pytest.mark.parametrize(
    "edit",
    [
        lambda runs: runs[0]["metrics"].update(miou=0.8905),  # within 0.01
        lambda runs: runs[0]["metrics"].update(miou=0.99, accuracy=0.99, unsafe_lz_rate=0.0),  # better
        lambda runs: runs[2]["metrics"].update(unsafe_lz_rate=0.029),
        lambda runs: runs[0]["sites"]["bell412"].update(unsafe_site_rate=0.14),  # within 0.05
        lambda runs: runs.append(record("convpoint")),  # a new cell is reported, not a regression
    ],
)
def test_changes_within_tolerance_pass(base, tmp_path, edit):
    assert compare_results(base, changed(tmp_path, edit)).exit_code == 0


def test_new_cell_is_listed(base, tmp_path):
    cmp = compare_results(base, changed(tmp_path, lambda runs: runs.append(record("convpoint"))))
    assert [c.cell for c in cmp.cells if c.status == "new"] == [("convpoint", "holyrood-paradise-sim", "torch")]
    assert "new (not in baseline)" in format_comparison(cmp)


def test_tolerances_are_options(base, tmp_path):
    new = changed(tmp_path, lambda runs: runs[0]["metrics"].update(miou=0.88))
    assert main(["compare", str(base), str(new), "--tol-miou", "0.05"]) == 0
    assert compare_results(base, new, Tolerances(miou=0.05)).exit_code == 0
    site = changed(tmp_path, lambda runs: runs[0]["sites"]["m600"].update(unsafe_site_rate=0.04))
    assert main(["compare", str(base), str(site)]) == 0
    assert main(["compare", str(base), str(site), "--tol-unsafe-site", "0.01"]) == 1


def test_slowdown_reported_always_gated_only_when_asked(base, tmp_path, capsys):
    def slower(runs):
        runs[0]["timing"].update(runtime_ms=184.4, end_to_end_ms=194.4)

    new = changed(tmp_path, slower)
    cmp = compare_results(base, new)
    assert cmp.exit_code == 0
    assert cmp.cells[0].ratios == {"runtime_ms": pytest.approx(2.0), "end_to_end_ms": pytest.approx(2.0)}
    assert main(["compare", str(base), str(new)]) == 0
    assert "2.00" in capsys.readouterr().out
    assert main(["compare", str(base), str(new), "--max-slowdown", "1.5"]) == 1
    assert "runtime_ms 2.00x the baseline" in capsys.readouterr().out
    assert main(["compare", str(base), str(new), "--max-slowdown", "2.5"]) == 0


def test_markdown_output(base, tmp_path):
    md = tmp_path / "diff.md"
    assert main(["compare", str(base), str(base), "--markdown", str(md)]) == 0
    text = md.read_text()
    assert text.count("| cenet-ortho |") == 1 and "| ok |" in text


def test_bad_input(base, tmp_path, capsys):
    with pytest.raises(DataError, match="not found"):
        compare_results(base, tmp_path / "nope.json")
    broken = write(tmp_path / "broken.json", {"schema": "lzbench-results/1", "runs": [{"method": "x"}]})
    with pytest.raises(DataError) as err:
        compare_results(base, broken)
    assert err.value.path == str(broken) and "backend" in err.value.problem
    assert main(["compare", str(base), str(broken)]) == 2
    assert str(broken) in capsys.readouterr().err
    dup = changed(tmp_path, lambda runs: runs.append(copy.deepcopy(runs[0])))
    with pytest.raises(DataError, match="both cenet-ortho"):
        compare_results(base, dup)
