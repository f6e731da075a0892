"""The report's trust parts: intervals, seeds, significance, selection marks, training budgets and
learning curves, the safety operating point, the cross-dataset matrix and sweeps. Fixtures are
constructed records (lzbench.report.example with trust=True, then edited), never a benchmark."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lzbench.cli import main
from lzbench.errors import DataError
from lzbench.report import build_report, load_results
from lzbench.report.example import write_example_run
from lzbench.report.render import csv_table, latex_table, markdown_table
from lzbench.report.style import FigureOutput
from lzbench.report.sweep import load_sweeps, read_sweep, table_sweep
from lzbench.report.tables import all_tables, table_i, table_iii, table_materials, table_safety
from lzbench.report.tables_trust import (
    table_budget,
    table_cross,
    table_operating_point,
    table_significance,
    trust_tables,
)
from lzbench.report.trust_figures import cross_figure, learning_curve_figures, operating_figures
from lzbench.results import write_results
from lzbench.stats import paired_bootstrap

DATASETS = ("holyrood-paradise-sim", "hkairport-amtown-sim")


@pytest.fixture(scope="module")
def trust_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("trust")
    write_example_run(out, datasets=DATASETS, crops=8, points=800, trust=True)
    return out


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("seeds")
    write_example_run(out, datasets=DATASETS[:1], crops=8, points=800, trust=True, seeds=(0, 1))
    return out


def runs_of(folder: Path) -> list[dict]:
    return json.loads((folder / "results.json").read_text())["runs"]


def edited(src: Path, dest: Path, edit) -> Path:
    """A copy of src's results.json with `edit(doc)` applied (the clouds are not needed by tables)."""
    doc = json.loads((src / "results.json").read_text())
    edit(doc)
    dest.mkdir(parents=True, exist_ok=True)
    write_results(dest / "results.json", doc)
    return dest


def the(runs: list[dict], **key) -> dict:
    hits = [r for r in runs if all(r.get(k) == v for k, v in key.items())]
    assert len(hits) == 1, (key, len(hits))
    return hits[0]


# ---- intervals -------------------------------------------------------------------------------------


def test_every_accuracy_and_safety_cell_carries_its_interval(trust_run):
    runs = runs_of(trust_run)
    rs = load_results(trust_run)
    t = table_iii(rs)
    assert t.ci_lo is not None and t.ci_hi is not None
    md = markdown_table(t)
    csv = pd.read_csv(pd.io.common.StringIO(csv_table(t)))
    for i, row in t.df.iterrows():
        rec = the(runs, method=row["Method"], dataset=row["Dataset"], backend=row["Backend"])
        for col, key in (("mIoU", "miou"), ("Accuracy", "accuracy")):
            lo, hi = rec["ci95"][key]
            assert (t.ci_lo[col][i], t.ci_hi[col][i]) == (lo, hi)
            assert lo <= row[col] <= hi  # the bootstrap interval holds the point estimate
            assert f"{row[col]:.3f} [{lo:.3f}, {hi:.3f}]" in md
            assert csv[f"{col}_lo"][i] == pytest.approx(lo, abs=1e-12)
            assert csv[f"{col}_hi"][i] == pytest.approx(hi, abs=1e-12)
        assert math.isnan(t.ci_lo["Points"][i])  # counts have no interval
    safety = table_safety(rs)
    rec = the(runs, method="cenet-ortho", dataset=DATASETS[0], backend="torch")
    row = safety.df.index[(safety.df["Method"] == "cenet-ortho") & (safety.df["Dataset"] == DATASETS[0])][0]
    assert [safety.ci_lo["Unsafe-LZ rate"][row], safety.ci_hi["Unsafe-LZ rate"][row]] == rec["ci95"]["unsafe_lz_rate"]
    assert "95 % bootstrap interval" in t.caption
    assert r"$\pm$" not in latex_table(t) and "[" in latex_table(t)


def test_older_results_render_without_the_new_parts(tmp_path):
    write_example_run(tmp_path / "old", datasets=DATASETS[:1], crops=1, points=800)
    rs = load_results(tmp_path / "old")
    assert all(t.ci_lo is None and t.marks is None for t in all_tables(rs))
    assert trust_tables(rs) == []
    assert learning_curve_figures(rs, tmp_path / "f", FigureOutput()) == []
    assert operating_figures(rs, tmp_path / "f", FigureOutput()) == []
    assert cross_figure(rs, tmp_path / "f", FigureOutput()) is None
    out = build_report([tmp_path / "old"], formats=["md", "csv"], figures=False)
    names = {p.name for p in out.written}
    assert "table3_comparison.csv" in names
    assert not names & {"significance.csv", "training_budget.csv", "operating_point.csv", "cross_dataset.csv"}
    assert "[" not in (tmp_path / "old" / "tables" / "table3_comparison.md").read_text()


def test_a_malformed_interval_is_a_note_not_a_crash(trust_run, tmp_path):
    def damage(doc):
        doc["runs"][0]["ci95"]["miou"] = [0.9, 0.1]
        doc["runs"][1]["ci95"] = "wide"

    folder = edited(trust_run, tmp_path / "bad", damage)
    out = build_report([folder], formats=["md"], figures=False)
    notes = [n for n in out.notes if n.startswith("INVALID INTERVALS")]
    assert len(notes) == 2 and "ci95.miou = [0.9, 0.1]" in notes[0] and "not an object" in notes[1]


# ---- seeds -----------------------------------------------------------------------------------------


def test_seeds_show_mean_std_and_the_lowest_seeds_interval(two_seeds):
    runs = runs_of(two_seeds)
    t = table_iii(load_results(two_seeds))
    for i, row in t.df.iterrows():
        recs = [r for r in runs if (r["method"], r["backend"]) == (row["Method"], row["Backend"])]
        assert sorted(r["seed"] for r in recs) == [0, 1] and row["Seeds"] == 2
        mious = [r["metrics"]["miou"] for r in recs]
        assert row["mIoU"] == pytest.approx(np.mean(mious))
        assert t.spread["mIoU"][i] == pytest.approx(np.std(mious, ddof=1))
        seed0 = the(recs, seed=0)
        assert [t.ci_lo["mIoU"][i], t.ci_hi["mIoU"][i]] == seed0["ci95"]["miou"]
        text = markdown_table(t).splitlines()[2 + i]
        assert f"{row['mIoU']:.3f} ± {t.spread['mIoU'][i]:.3f} [{seed0['ci95']['miou'][0]:.3f}," in text
    assert "lowest seed's" in t.caption


# ---- significance ----------------------------------------------------------------------------------


def test_significance_by_paired_bootstrap_marks_ties(trust_run, tmp_path):
    def tie(doc):
        # convpoint scores exactly as cenet-ortho on the first dataset: a tie by construction
        best = the(doc["runs"], method="cenet-ortho", dataset=DATASETS[0], backend="torch")
        twin = the(doc["runs"], method="convpoint", dataset=DATASETS[0])
        twin["crop_confusion"] = copy.deepcopy(best["crop_confusion"])
        twin["metrics"]["miou"] = best["metrics"]["miou"] - 1e-9  # cenet-ortho stays the best

    folder = edited(trust_run, tmp_path / "tie", tie)
    runs = runs_of(folder)
    t = table_significance(load_results(folder))
    rows = {(r["Dataset"], r["Input"], r["Method"]): (i, r) for i, r in t.df.iterrows()}
    # per dataset: map crops (3 methods) give 2 pairs, raw scans (2 methods) 1
    assert len(rows) == 6
    i, tied = rows[(DATASETS[0], "map-crop", "convpoint")]
    assert tied["Best"] == "cenet-ortho" and tied["Significant"] == "no (tie)"
    assert tied["mIoU difference (best - method)"] == 0.0 and tied["p"] == 1.0
    for (dataset, kind, method), (i, row) in rows.items():
        a = the(runs, method=row["Best"], dataset=dataset, input=kind, backend="torch")
        b = next(r for r in runs if (r["method"], r["dataset"]) == (method, dataset) and r["backend"] != "onnxruntime")
        assert a["metrics"]["miou"] >= b["metrics"]["miou"]
        ref = paired_bootstrap(
            np.reshape(a["crop_confusion"], (-1, 3, 3)),
            np.reshape(b["crop_confusion"], (-1, 3, 3)),
            metric="miou",
            mode="strict",
            n_boot=1000,
            seed=0,
        )
        assert row["mIoU difference (best - method)"] == pytest.approx(ref["delta"])
        assert row["p"] == pytest.approx(ref["p_value"])
        assert row["Significant"] == ("yes" if ref["significant"] else "no (tie)")
        if ref["ci95"]:
            assert [
                t.ci_lo["mIoU difference (best - method)"][i],
                t.ci_hi["mIoU difference (best - method)"][i],
            ] == ref["ci95"]
    assert "no (tie)" in markdown_table(t)


def test_pairs_on_different_crops_are_not_tested_but_noted(trust_run, tmp_path):
    def drop_crop(doc):
        the(doc["runs"], method="scherer", dataset=DATASETS[0])["crop_confusion"].pop()

    folder = edited(trust_run, tmp_path / "crops", drop_crop)
    notes: list[str] = []
    t = table_significance(load_results(folder), notes)
    assert not ((t.df["Method"] == "scherer") & (t.df["Dataset"] == DATASETS[0])).any()
    assert any("scherer" in n and "not tested" in n for n in notes)


# ---- selection on the evaluation split ------------------------------------------------------------


def test_records_selected_on_the_evaluation_split_are_marked_everywhere(trust_run, tmp_path):
    def val(doc):
        for r in doc["runs"]:
            if r["method"] == "cenet-ortho":
                r["selection"] = "val"

    rs = load_results(edited(trust_run, tmp_path / "val", val))
    t3 = table_iii(rs)
    marked = [m for m, mark in zip(t3.df["Method"], t3.marks or []) if mark]
    assert marked == ["cenet-ortho", "cenet-ortho"]  # one per dataset, no other method
    md = markdown_table(t3)
    assert md.count("cenet-ortho†") == 2 and "convpoint†" not in md
    assert "selected on the evaluation split (paper practice)" in t3.caption
    csv = pd.read_csv(pd.io.common.StringIO(csv_table(t3)), keep_default_na=False)
    assert list(csv["Selection"]) == ["val" if m == "cenet-ortho" else "" for m in csv["Method"]]
    t1 = table_i(rs)  # every row is cenet-ortho: the mark still has its cell in LaTeX
    assert r"\textdagger" in latex_table(t1) and "†" in markdown_table(t1)
    assert "cenet-ortho†" in table_materials(rs).df.columns
    for t in [*all_tables(rs), *trust_tables(rs)]:
        if not t.empty and t.key != "table2_thresholds":  # the heuristic's table: no cenet-ortho row
            assert "†" in markdown_table(t), t.key
    # nothing is marked where no record says "val"
    assert all(t.marks is None for t in all_tables(load_results(trust_run)))


# ---- training budget and learning curves ----------------------------------------------------------


def test_training_budget_table_copies_the_fit(trust_run, tmp_path):
    runs = runs_of(trust_run)
    t = table_budget(load_results(trust_run))
    assert len(t.df) == len(DATASETS) * 5
    for _, row in t.df.iterrows():
        rec = the(
            runs,
            method=row["Method"],
            dataset=row["Dataset"],
            backend="numpy" if row["Method"] == "scherer" else "torch",
        )
        fit = rec["fit"]
        assert row["Converged"] == ("yes" if fit["converged"] else "no")
        assert row["Seconds"] == fit["seconds"]
        if row["Method"] == "scherer":  # no budget, no curve
            assert math.isnan(row["Steps"]) and math.isnan(row["Best held-out mIoU"])
            continue
        assert (row["Steps"], row["Batch"], row["Samples"]) == (
            fit["budget"]["steps"],
            fit["budget"]["batch_size"],
            fit["budget"]["samples"],
        )
        assert row["Best held-out mIoU"] == max(p["holdout_miou"] for p in fit["learning_curve"])
    assert the(runs, method="cenet-ortho", dataset=DATASETS[0], backend="torch")["fit"]["plateau_rule"] in t.caption
    figs = learning_curve_figures(load_results(trust_run), tmp_path, FigureOutput())
    assert [f.path.name for f in figs] == sorted(f"learning_{d}_smoke.png" for d in DATASETS)
    assert all(f.path.stat().st_size > 0 and f.section == "learning" for f in figs)


def test_figures_are_deterministic(two_seeds, tmp_path):
    rs = load_results(two_seeds)
    a = learning_curve_figures(rs, tmp_path / "a", FigureOutput()) + operating_figures(
        rs, tmp_path / "a", FigureOutput()
    )
    b = learning_curve_figures(rs, tmp_path / "b", FigureOutput()) + operating_figures(
        rs, tmp_path / "b", FigureOutput()
    )
    assert [f.path.read_bytes() for f in a] == [f.path.read_bytes() for f in b]


# ---- operating point -------------------------------------------------------------------------------


def test_operating_point_table_and_figure(trust_run, tmp_path):
    runs = runs_of(trust_run)
    rs = load_results(trust_run)
    t = table_operating_point(rs)
    assert len(t.df) == len(DATASETS) * 5
    cols = {
        "Target unsafe-LZ": "target_unsafe_lz",
        "Threshold": "threshold",
        "Held-out unsafe-LZ": "holdout_unsafe_lz",
        "Held-out LZ recall": "holdout_lz_recall",
        "Unsafe-LZ rate": "unsafe_lz_rate",
        "LZ recall": "lz_recall",
    }
    for _, row in t.df.iterrows():
        op = next(r for r in runs if (r["method"], r["dataset"]) == (row["Method"], row["Dataset"]))["operating_point"]
        for col, key in cols.items():
            assert math.isnan(row[col]) if op[key] is None else row[col] == op[key], (col, row["Method"])
        assert row["Reached"] == ("yes" if op["reached"] else "no")
    figs = operating_figures(rs, tmp_path, FigureOutput())
    assert [f.path.name for f in figs] == sorted(f"operating_{d}_smoke.png" for d in DATASETS)


# ---- cross-dataset ---------------------------------------------------------------------------------


def test_cross_dataset_matrix(trust_run, tmp_path):
    def cross(doc):
        extra = []
        for r in doc["runs"]:
            if (
                r["dataset"] == DATASETS[0]
                and r["method"] in ("cenet-ortho", "scherer")
                and r["backend"] != "onnxruntime"
            ):
                t = copy.deepcopy(r)
                t["dataset"] = "lighthouse-bell412-sim"  # evaluated on a third dataset, trained on the first
                t["metrics"]["miou"] = r["metrics"]["miou"] - 0.3
                t["share_scored"] = 0.4
                t["input_drift"] = {"far": r["method"] == "cenet-ortho", "features": {}, "message": "intensity"}
                extra.append(t)
        doc["runs"] += extra

    folder = edited(trust_run, tmp_path / "cross", cross)
    rs = load_results(folder)
    t = table_cross(rs)
    off = t.df[t.df["Trained on"] != t.df["Evaluated on"]]
    assert sorted(off["Method"]) == ["cenet-ortho", "scherer"]
    for _, row in off.iterrows():
        assert row["Trained on"] == DATASETS[0] and row["Evaluated on"] == "lighthouse-bell412-sim"
        assert row["Share scored"] == 0.4
        assert row["Input drift"] == ("far" if row["Method"] == "cenet-ortho" else "near")
        src = the(
            runs_of(trust_run),
            method=row["Method"],
            dataset=DATASETS[0],
            backend=("numpy" if row["Method"] == "scherer" else "torch"),
        )
        assert row["mIoU"] == pytest.approx(src["metrics"]["miou"] - 0.3)
    assert len(t.df) - len(off) == len(DATASETS) * 5  # the diagonal: every in-domain cell
    # the paper's tables keep to records trained on the dataset they score
    assert "lighthouse-bell412-sim" not in set(table_iii(rs).df["Dataset"])
    fig = cross_figure(rs, tmp_path / "fig", FigureOutput())
    assert fig is not None and fig.path.name == "cross_dataset.png" and fig.path.stat().st_size > 0
    out = build_report([folder], formats=["md"], figures=False)
    assert any("trained on another dataset" in n for n in out.notes)
    assert "Cross-dataset: trained on one dataset" in (folder / "report.md").read_text()


# ---- sweeps ----------------------------------------------------------------------------------------


def sweep_doc() -> dict:
    kinds = {"density": [1, 0.5, 0.25, 0.1], "range_noise_m": [0, 0.02, 0.05, 0.1], "sensor": ["vlp16", "avia", "als"]}
    recs = []
    for j, method in enumerate(("scherer", "cenet-ortho")):
        for seed in (0, 1):
            for kind, values in kinds.items():
                for i, v in enumerate(values):
                    recs.append(
                        {
                            "method": method,
                            "dataset": DATASETS[0],
                            "train_dataset": DATASETS[0],
                            "seed": seed,
                            "perturbation": kind,
                            "value": v,
                            "metrics": {
                                "miou": 0.8 - 0.1 * i - 0.05 * j + 0.02 * seed,
                                "unsafe_lz_rate": 0.05 * (i + 1),
                            },
                            "share_scored": 1.0,
                            "data": "synthetic",
                            "scale": "quick",
                        }
                    )
    return {"records": recs, "env": {}}


def test_a_sweep_folder_gets_its_table_and_figures(tmp_path, capsys):
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "sweep.json").write_text(json.dumps(sweep_doc()))
    sweeps = load_sweeps([tmp_path / "sweep" / "sweep.json"])
    t = table_sweep(sweeps)
    assert len(t.df) == 2 * (4 + 4 + 3) and t.df["Seeds"].eq(2).all()
    assert set(t.df["Data"]) == {"synthetic"} and set(t.df["Scale"]) == {"quick"}
    row = t.df[(t.df["Method"] == "cenet-ortho") & (t.df["Value"] == "0.25")].iloc[0]
    assert row["mIoU"] == pytest.approx(0.8 - 0.2 - 0.05 + 0.01)  # mean of seeds 0 and 1
    assert main(["report", str(tmp_path / "sweep"), "--format", "md,csv"]) == 0
    assert f"{len(sweeps.records)} sweep record(s) from 1 sweep.json file(s)" in capsys.readouterr().out
    figs = sorted(p.name for p in (tmp_path / "sweep" / "figures").iterdir())
    assert figs == ["sweep_density.png", "sweep_range_noise_m.png", "sweep_sensor.png"]
    md = (tmp_path / "sweep" / "report.md").read_text()
    assert "Generalisation sweeps" in md and "figures/sweep_density.png" in md and "Table III" not in md
    assert (tmp_path / "sweep" / "tables" / "sweep.csv").exists()


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (lambda d: d.update(records="x"), "'records' list"),
        (lambda d: d["records"][0].update(perturbation="fog"), "unknown perturbation"),
        (lambda d: d["records"][0].update(value="dense"), "not a finite number"),
        (lambda d: d["records"][0]["metrics"].update(miou=1.5), "not a rate"),
        (lambda d: d["records"].append(dict(d["records"][0])), "same sweep point"),
    ],
)
def test_bad_sweep_files_name_the_file_and_the_problem(tmp_path, edit, problem):
    doc = sweep_doc()
    edit(doc)
    p = tmp_path / "sweep.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(DataError, match=problem) as exc:
        read_sweep(p)
    assert str(p) in str(exc.value)
