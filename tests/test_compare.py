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


# ---- tolerance from the baseline's intervals; constant predictors refused ------------------------


def with_ci(runs: list[dict], i: int = 0, **ci) -> None:
    runs[i]["ci95"] = {"miou": [0.86, 0.94], "accuracy": [0.949, 0.951], "unsafe_lz_rate": [0.0, 0.06], **ci}


def test_tolerance_scales_with_the_baseline_interval(tmp_path, capsys):
    doc = copy.deepcopy(BASE_DOC)
    with_ci(doc["runs"])  # mIoU half-width 0.04, accuracy 0.001 (below the floor), unsafe 0.03
    base = write(tmp_path / "ci-base.json", doc)

    def new_with(**metrics) -> Path:
        d = copy.deepcopy(BASE_DOC)
        d["runs"][0]["metrics"].update(metrics)
        return write(tmp_path / "new.json", d)

    # a 0.02 mIoU drop: beyond the 0.01 floor, within the baseline's own uncertainty
    cmp = compare_results(base, new_with(miou=0.88))
    assert cmp.exit_code == 0 and cmp.cells[0].limits["miou"] == pytest.approx(0.04)
    assert compare_results(write(tmp_path / "plain.json", BASE_DOC), new_with(miou=0.88)).exit_code == 1
    cmp = compare_results(base, new_with(miou=0.855))
    assert cmp.exit_code == 1
    assert "tolerance 0.0400 = 1 x baseline ci95 half-width" in cmp.regressions[0].reasons[0]
    # the narrow accuracy interval keeps the floor
    cmp = compare_results(base, new_with(accuracy=0.935))
    assert cmp.exit_code == 1 and cmp.cells[0].limits["accuracy"] == 0.01 and "floor" in cmp.regressions[0].reasons[0]
    assert compare_results(base, new_with(accuracy=0.9405)).exit_code == 0
    # unsafe-LZ: half-width 0.03
    assert compare_results(base, new_with(unsafe_lz_rate=0.045)).exit_code == 0
    assert compare_results(base, new_with(unsafe_lz_rate=0.055)).exit_code == 1
    # other cells of the same baseline have no interval: the floors
    assert compare_results(base, changed(tmp_path, lambda runs: runs[2]["metrics"].update(miou=0.88))).exit_code == 1
    # k is an option; 0 gives the floors alone
    new = new_with(miou=0.88)
    assert main(["compare", str(base), str(new)]) == 0
    assert "1 x the baseline's ci95 half-width" in capsys.readouterr().out
    assert main(["compare", str(base), str(new), "--ci-scale", "0"]) == 1
    assert main(["compare", str(base), str(new), "--ci-scale", "0.4"]) == 1  # 0.016 < 0.02
    assert main(["compare", str(base), str(new), "--ci-scale", "0.6"]) == 0  # 0.024
    assert compare_results(base, new, Tolerances(ci_scale=0.6)).exit_code == 0
    assert main(["compare", str(base), str(new), "--ci-scale", "-1"]) == 2
    # a null interval (undefined metric) falls back to the floor
    doc["runs"][0]["ci95"]["miou"] = None
    assert compare_results(write(tmp_path / "null-ci.json", doc), new).exit_code == 1


@pytest.mark.parametrize(
    "bad", [[0.94, 0.86], [0.86], [0.86, float("nan")], [-0.1, 0.5], ["a", "b"], "wide", [True, 1]]
)
def test_bad_interval_is_refused(tmp_path, bad):
    doc = copy.deepcopy(BASE_DOC)
    with_ci(doc["runs"], 1, miou=bad)
    path = write(tmp_path / "bad-ci.json", doc)
    for args in ((path, write(tmp_path / "ok.json", BASE_DOC)), (write(tmp_path / "ok.json", BASE_DOC), path)):
        with pytest.raises(DataError, match=r"runs\[1\] \(scherer/holyrood-paradise-sim/numpy\): ci95.miou") as err:
            compare_results(*args)
        assert err.value.path == str(path)
    assert main(["compare", str(path), str(path)]) == 2


@pytest.mark.parametrize(
    "metrics, words",
    [
        ({"iou_non_lz": 0.0, "miou": 0.46}, "metrics.iou_non_lz is 0 (no non-LZ point labelled non-LZ)"),
        ({"iou_lz": 0.0, "miou": 0.44}, "metrics.iou_lz is 0 (no LZ point labelled LZ)"),
        ({"iou_lz": None, "miou": 0.88}, "metrics.iou_lz is null while the other class IoU is defined"),
    ],
)
def test_constant_predictor_baseline_is_refused(tmp_path, capsys, metrics, words):
    doc = copy.deepcopy(BASE_DOC)
    doc["runs"][2]["metrics"].update(metrics)
    base = write(tmp_path / "const.json", doc)
    with pytest.raises(DataError) as err:
        compare_results(base, write(tmp_path / "new.json", BASE_DOC))
    assert err.value.path == str(base)
    assert "runs[2] (fidnet/holyrood-paradise-sim/torch) is a constant predictor" in err.value.problem
    assert words in err.value.problem
    assert main(["compare", str(base), str(base)]) == 2
    assert "fidnet/holyrood-paradise-sim/torch" in capsys.readouterr().err
    # as the new side it is no input error: it regresses through its mIoU
    new = write(tmp_path / "new-const.json", doc)
    assert compare_results(write(tmp_path / "base.json", BASE_DOC), new).exit_code == 1


def test_record_without_class_ious_is_not_judged(tmp_path):
    doc = copy.deepcopy(BASE_DOC)
    for run in doc["runs"]:
        del run["metrics"]["iou_lz"], run["metrics"]["iou_non_lz"]
    old = write(tmp_path / "old.json", doc)
    assert compare_results(old, old).exit_code == 0
