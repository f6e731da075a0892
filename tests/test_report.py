"""`lzbench report`: every table number equals the results.json it came from; figures are written."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pandas as pd
import pytest

from lzbench.cli import main
from lzbench.errors import DataError, OutputExistsError
from lzbench.report import build_report, load_results
from lzbench.report.example import write_example_run, write_timing_only
from lzbench.report.tables import (
    THRESHOLD_COLUMNS,
    all_tables,
    paper_numbers,
    table_i,
    table_ii,
    table_iii,
    table_iv,
    table_materials,
    table_paper_vs_lzbench,
    table_safety,
    table_sites,
    table_v,
    table_vi,
)

PAPER_TEXT = Path("/work/shared/reference/lzdm-paper.txt")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run")
    write_example_run(out, datasets=("holyrood-paradise-sim", "hkairport-amtown-sim"), crops=2, points=5000)
    return out


@pytest.fixture(scope="module")
def timing_file(tmp_path_factory) -> Path:
    return write_timing_only(tmp_path_factory.mktemp("jetson") / "results.json")


def raw_runs(path: Path) -> list[dict]:
    """The records exactly as the file holds them, read without lzbench."""
    return json.loads((path / "results.json" if path.is_dir() else path).read_text())["runs"]


def find(runs: list[dict], **key) -> dict:
    hits = [r for r in runs if all(r.get(k) == v for k, v in key.items())]
    assert len(hits) == 1, (key, len(hits))
    return hits[0]


def same(a, b) -> bool:
    if b is None:
        return isinstance(a, float) and math.isnan(a)
    return a == b


# ---- tables ----------------------------------------------------------------------------------


def test_table_iii_numbers_equal_results(run_dir):
    runs = raw_runs(run_dir)
    t = table_iii(load_results(run_dir))
    benchmark = {(r["method"], r["dataset"]) for r in runs}
    assert len(t.df) == len(benchmark) == 10  # 5 methods x 2 datasets, one backend each
    for row in t.df.to_dict("records"):
        rec = find(runs, method=row["Method"], dataset=row["Dataset"], backend=row["Backend"])
        assert row["Backend"] == "torch" or rec["method"] == "scherer"  # the reference backend, not onnxruntime
        assert row["Correct (TP+TN)"] == rec["metrics"]["correct"]
        assert row["Points"] == rec["metrics"]["points"]
        assert row["mIoU"] == rec["metrics"]["miou"]
        assert row["Accuracy"] == rec["metrics"]["accuracy"]
        assert row["Throughput (pts/s)"] == rec["timing"]["throughput_pts_s"]
        assert (row["Data"], row["Scale"], row["Hardware"]) == (
            rec["data"],
            rec["scale"],
            rec["timing"]["hardware"],
        )


def test_tables_i_ii_iv_v_equal_results(run_dir):
    runs = raw_runs(run_dir)
    rs = load_results(run_dir)
    t1 = table_i(rs).df
    assert set(t1["Dataset"]) == {"holyrood-paradise-sim", "hkairport-amtown-sim"}
    for row in t1.to_dict("records"):
        fit = find(runs, method="cenet-ortho", dataset=row["Dataset"], backend="torch")["fit"]
        assert (row["Training crops"], row["Validation crops"], row["Epochs"]) == (
            fit["train_crops"],
            fit["val_crops"],
            fit["epochs"],
        )
    t2 = table_ii(rs).df
    ours = t2[t2["Source"] == "lzbench"]
    assert len(ours) == 2
    for row in ours.to_dict("records"):
        th = find(runs, method="scherer", dataset=row["Dataset"])["fit"]["thresholds"]
        for key, col in THRESHOLD_COLUMNS.items():
            if key in th:
                assert row[col] == th[key], col
    paper = t2[t2["Source"] != "lzbench"]
    assert paper.set_index("Dataset").loc["Holyrood-Paradise", THRESHOLD_COLUMNS["sigma_max"]] == 0.60
    for row in table_iv(rs).df.to_dict("records"):
        m = find(runs, method="cenet-ortho", dataset=row["Dataset"], backend="torch")["metrics"]
        assert (row["mIoU"], row["LZ IoU"], row["non-LZ IoU"]) == (m["miou"], m["iou_lz"], m["iou_non_lz"])
        assert row["mIoU (paper)"] == paper_numbers()["table_iv"][row["Paper dataset"]]["miou"]
    for row in table_v(rs).df.to_dict("records"):
        m = find(runs, method="cenet-ortho", dataset=row["Dataset"], backend="torch")["metrics"]
        assert row["Accuracy"] == m["accuracy"]


def test_table_vi_merges_timing_only_records(run_dir, timing_file):
    runs, jetson = raw_runs(run_dir), raw_runs(timing_file)
    t = table_vi(load_results([run_dir, timing_file])).df
    ours = t[t["Source"] == "lzbench"]
    assert len(ours) == 2
    for row in ours.to_dict("records"):
        torch = find(runs, method="cenet-ortho", dataset=row["Dataset"], backend="torch")["timing"]
        ort = find(runs, method="cenet-ortho", dataset=row["Dataset"], backend="onnxruntime")["timing"]
        assert row["Unoptimised rate (Hz)"] == torch["rate_hz"] and row["Unoptimised backend"] == "torch"
        assert row["Optimised rate (Hz)"] == ort["rate_hz"] and row["Optimised backend"] == "onnxruntime"
        assert (row["Crop (ms)"], row["Inference (ms)"], row["Runtime (ms)"], row["Throughput (pts/s)"]) == (
            ort["crop_ms"],
            ort["inference_ms"],
            ort["runtime_ms"],
            ort["throughput_pts_s"],
        )
        assert row["Hardware"] == ort["hardware"]
    extra = t[(t["Source"] == "lzbench timing-only") & (t["Dataset"] == "holyrood-paradise-sim")]
    assert len(extra) == 1
    row = extra.iloc[0]
    trt = find(jetson, backend="tensorrt")["timing"]
    assert row["Hardware"] == trt["hardware"] == "NVIDIA Jetson AGX Orin (example)"
    assert row["Optimised rate (Hz)"] == trt["rate_hz"]
    assert row["Unoptimised rate (Hz)"] == find(jetson, backend="torch")["timing"]["rate_hz"]
    # `lzbench time` records time the network alone (no dataset): only their network column is filled
    network_only = t[(t["Source"] == "lzbench timing-only") & (t["Dataset"] == "—")]
    assert len(network_only) == 1
    row = network_only.iloc[0]
    assert row["Network (ms)"] == find(jetson, backend="onnxruntime-cuda")["timing"]["network_ms"]
    assert row["Optimised backend"] == "onnxruntime-cuda" and math.isnan(row["Optimised rate (Hz)"])
    paper = t[t["Source"].str.startswith("paper")].set_index("Dataset")
    assert paper.loc["Holyrood-Paradise", "Optimised rate (Hz)"] == 10.718
    assert math.isnan(paper.loc["Holyrood-Paradise", "Crop (ms)"])  # N/A in the paper


def test_safety_sites_and_materials_equal_results(run_dir):
    runs = raw_runs(run_dir)
    rs = load_results(run_dir)
    for row in table_safety(rs).df.to_dict("records"):
        m = find(runs, method=row["Method"], dataset=row["Dataset"], backend=row["Backend"])["metrics"]
        assert row["Unsafe-LZ rate"] == m["unsafe_lz_rate"] and row["Missed-LZ rate"] == m["missed_lz_rate"]
    sites = table_sites(rs).df
    assert len(sites) == 10
    checked = 0
    for row in sites.to_dict("records"):
        rec = next(r for r in runs if r["method"] == row["Method"] and r["dataset"] == row["Dataset"])
        for vehicle, s in rec["sites"].items():
            assert same(row[f"{vehicle} unsafe site"], s["unsafe_site_rate"])
            assert same(row[f"{vehicle} site found"], s["site_found_rate"])
            assert same(row[f"{vehicle} offset (m)"], s["site_offset_m"])
            checked += 1
    assert checked >= 20
    mats = table_materials(rs).df
    assert {"water", "vegetation", "flat roof"} <= set(mats["Material"])
    for row in mats.to_dict("records"):
        for method in ("scherer", "cenet-ortho", "fidnet"):
            rec = next(r for r in runs if r["method"] == method and r["dataset"] == row["Dataset"])
            assert same(row[method], rec["metrics"]["per_material"].get(row["Material"], {}).get("accuracy"))


def test_paper_vs_lzbench_labels_both_sides(run_dir):
    runs = raw_runs(run_dir)
    t = table_paper_vs_lzbench(load_results(run_dir))
    df = t.df
    # our holyrood and hkairport stand-ins, 5 methods each; Lighthouse-Bell412 was not run
    assert set(df["Paper dataset"]) == {"Holyrood-Paradise", "HKairport-AMtown"}
    assert len(df) == 10
    paper = {(e["method"], e["dataset"]): e for e in paper_numbers()["table_iii"]}
    for row in df.to_dict("records"):
        p = paper[(row["Method"], row["Paper dataset"])]
        assert (row["mIoU (paper)"], row["Accuracy (paper)"], row["Throughput pts/s (paper)"]) == (
            p["miou"],
            p["accuracy"],
            p["throughput_pts_s"],
        )
        rec = find(runs, method=row["Method"], dataset=row["Our dataset"], backend=row["lzbench backend"])
        assert row["mIoU (lzbench)"] == rec["metrics"]["miou"]
        assert row["lzbench data"] == "synthetic" and row["lzbench scale"] == "smoke"
    assert "real data" in t.caption and "Compute Canada" in t.caption


@pytest.mark.skipif(not PAPER_TEXT.exists(), reason="the paper's text is not on this machine")
def test_paper_numbers_match_the_papers_text():
    """paper_numbers.json was typed by hand: check Tables III-VI against the paper's text."""
    text = PAPER_TEXT.read_text()
    pn = paper_numbers()
    for e in pn["table_iii"]:
        numbers = (e["correct"], e["miou"], e["accuracy"], e["throughput_pts_s"])
        line = e["dataset"] + "\t" + "\t".join(f"{v:.{d}f}" for v, d in zip(numbers, (1, 3, 3, 1)))
        assert line in text, line
    for d, v in pn["table_iv"].items():
        assert f"{d}\t{v['miou']:.3f}\t{v['iou_lz']:.3f}\t{v['iou_non_lz']:.3f}" in text
    for d, v in pn["table_v"].items():
        assert f"{d}\t{v['accuracy']:.3f}" in text
    for d, v in pn["table_vi"].items():
        crop = "N/A" if v["crop_ms"] is None else f"{v['crop_ms']:g}"
        line = (
            f"{d}\t{crop}\t{v['inference_ms']:g}\t{v['runtime_ms']:g}\t{v['throughput_pts_s']:.1f}\t"
            f"{v['unoptimised_rate_hz']:.1f}\t{v['optimised_rate_hz']:g}"
        )
        assert line in text, line
    for d, v in pn["table_ii"].items():
        if d in pn["datasets"]:
            rule2 = round(v["sigma_max"] * 100)
            assert f"{d}\t>{v['n_min']}\t<{rule2}\tTrue\t<{v['rho_max']:g}\t<{v['theta_max_deg']:g}" in text


# ---- the written report ----------------------------------------------------------------------


@pytest.mark.slow
def test_report_writes_tables_figures_and_pages(run_dir, timing_file, tmp_path):
    out = tmp_path / "report"
    result = build_report([run_dir, timing_file], out, crops=[1])
    kinds = {f.section for f in result.figures}
    assert kinds == {"radar", "pareto", "qualitative"}
    # one radar per dataset; one Pareto plot; one qualitative figure per dataset and input kind for crop 1
    assert sum(f.section == "radar" for f in result.figures) == 2
    assert sum(f.section == "pareto" for f in result.figures) == 1
    assert sum(f.section == "qualitative" for f in result.figures) == 4
    for f in result.figures:
        data = f.path.read_bytes()
        assert len(data) > 5000 and data[:8] == b"\x89PNG\r\n\x1a\n", f.path
    for fmt in ("csv", "md", "tex", "html"):
        for t in result.tables:
            p = out / "tables" / f"{t.key}.{fmt}"
            assert p.stat().st_size > 0, p
    md = (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    for text in (md, page):
        assert "smoke" in text and "synthetic" in text and "0000000example" in text
        assert "Example CPU (2 cores)" in text and "NVIDIA Jetson AGX Orin (example)" in text
    # md links the PNGs; html embeds every figure and links none
    for f in result.figures:
        assert f"figures/{f.path.name}" in md
    assert page.count("data:image/png;base64,") == len(result.figures)
    assert 'src="figures/' not in page
    # rounded numbers in the text formats come from the same records
    runs = raw_runs(run_dir)
    rec = find(runs, method="cenet-ortho", dataset="hkairport-amtown-sim", backend="torch")
    row = next(line for line in md.splitlines() if line.startswith("| Projection-Based | cenet-ortho | hkairport"))
    assert f"| {rec['metrics']['miou']:.3f} | {rec['metrics']['accuracy']:.3f} |" in row
    tex = (out / "tables" / "table3_comparison.tex").read_text()
    assert f"{rec['metrics']['miou']:.3f}" in tex and r"\toprule" in tex


def test_csv_tables_keep_full_precision(run_dir, tmp_path):
    out = tmp_path / "r"
    build_report([run_dir], out, formats="csv", figures=False)
    runs = raw_runs(run_dir)
    df = pd.read_csv(out / "tables" / "table3_comparison.csv")
    assert len(df) == 10
    for row in df.to_dict("records"):
        m = find(runs, method=row["Method"], dataset=row["Dataset"], backend=row["Backend"])["metrics"]
        assert row["mIoU"] == pytest.approx(m["miou"], rel=1e-15)
        assert row["Accuracy"] == pytest.approx(m["accuracy"], rel=1e-15)
    assert not (out / "report.md").exists()  # only the formats asked for


def test_merging_results_files(tmp_path):
    a = write_example_run(tmp_path / "a", datasets=("holyrood-paradise-sim",), crops=1, points=1500)
    b = write_example_run(
        tmp_path / "b", datasets=("lighthouse-bell412-sim",), crops=1, points=1500, hardware="Other CPU"
    )
    rs = load_results([a, b])
    assert len(rs.records) == len(raw_runs(a)) + len(raw_runs(b))
    assert rs.values("hardware") == ["Example CPU (2 cores)", "Other CPU"]
    df = table_iii(rs).df
    assert set(df["Dataset"]) == {"holyrood-paradise-sim", "lighthouse-bell412-sim"}
    # eval/predictions paths resolve against each record's own run folder
    assert all(r.path("eval").is_dir() for r in rs.benchmark)
    # a measurement in two files: an error naming both, never one copy picked silently
    again = write_example_run(tmp_path / "c", datasets=("holyrood-paradise-sim",), crops=1, points=1500)
    with pytest.raises(DataError, match="is in both") as err:
        load_results([a, again])
    assert str(a.resolve()) in err.value.problem and err.value.path == str(again.resolve())
    with pytest.raises(DataError, match="given twice"):
        load_results([a, a])
    assert len(all_tables(rs)) == 12


def test_report_refuses_to_overwrite_another_runs_report(tmp_path):
    a = write_example_run(tmp_path / "a", datasets=("holyrood-paradise-sim",), crops=1, points=1500).parent
    b = write_example_run(tmp_path / "b", datasets=("holyrood-paradise-sim",), crops=1, points=1500).parent
    build_report([a], formats="md", figures=False)
    first = (a / "report.md").read_text()
    build_report([a], formats="md", figures=False)  # its own folder again: fine
    with pytest.raises(OutputExistsError):
        build_report([b], a, formats="md", figures=False)
    assert (a / "report.md").read_text() == first
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "report.md").write_text("someone else's")
    with pytest.raises(OutputExistsError):
        build_report([a], tmp_path / "other", formats="md", figures=False)
    build_report([b], a, formats="md", figures=False, force=True)
    assert str(b / "results.json") in (a / "report.md").read_text()


@pytest.mark.parametrize(
    "content, problem",
    [
        (None, "not found"),
        ("{not json", "not valid JSON"),
        ('{"schema": "other/2", "runs": []}', "schema"),
        ('{"schema": "lzbench-results/1"}', "'runs'"),
        (
            '{"schema": "lzbench-results/1", "runs": [{"method": "m", "backend": "torch", "dataset": "d", '
            '"data": "synthetic", "scale": "smoke", "metrics": {"accuracy": 0.9}}]}',
            "no 'miou'",
        ),
        (
            '{"schema": "lzbench-results/1", "runs": [{"method": "m", "backend": "torch", "dataset": "d", '
            '"data": "synthetic", "scale": "smoke", "metrics": {"miou": "high", "accuracy": 0.9}}]}',
            "not a number",
        ),
        (
            '{"schema": "lzbench-results/1", "runs": [{"method": "m", "backend": "torch", "dataset": "d", '
            '"data": "imaginary", "scale": "smoke", "metrics": {"miou": 0.9, "accuracy": 0.9}}]}',
            "data is",
        ),
        ('{"schema": "lzbench-results/1", "runs": [{"method": "m", "backend": "torch"}]}', "neither"),
    ],
)
def test_bad_results_raise_data_error_naming_the_file(tmp_path, content, problem):
    path = tmp_path / "results.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(DataError) as err:
        load_results(path)
    assert err.value.path == str(path)
    assert problem in err.value.problem


def test_cli_report(tmp_path, capsys):
    run = write_example_run(tmp_path / "run", datasets=("holyrood-paradise-sim",), crops=1, points=1500).parent
    assert main(["report", str(run), "--format", "md,html", "--no-figures"]) == 0
    assert (run / "report.md").exists() and (run / "report.html").exists()
    assert re.search(r"data synthetic; scale smoke", capsys.readouterr().out)
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "results.json not found" in capsys.readouterr().err
    assert main(["report", str(run), "--format", "pdf"]) == 2


def test_failed_cells_and_parity_failures_are_reported(tmp_path):
    path = write_example_run(tmp_path / "run", datasets=("holyrood-paradise-sim",), crops=1, points=1500)
    doc = json.loads(path.read_text())
    ort = next(r for r in doc["runs"] if r["backend"] == "onnxruntime")
    ort["status"] = "parity-failed"
    doc["failures"] = [
        {
            "method": "cenet-ortho",
            "dataset": "holyrood-paradise-sim",
            "backend": "tensorrt",
            "error": "ImportError: no tensorrt",
        }
    ]
    path.write_text(json.dumps(doc))
    build_report([path], formats="md", figures=False)
    md = (path.parent / "report.md").read_text()
    assert "FAILED cenet-ortho/holyrood-paradise-sim/tensorrt: ImportError: no tensorrt" in md
    assert "cenet-ortho/holyrood-paradise-sim/onnxruntime: parity check against torch failed" in md


def test_missing_eval_or_predictions_leave_figures_out_with_a_note(tmp_path):
    import shutil

    path = write_example_run(tmp_path / "run", datasets=("holyrood-paradise-sim",), crops=1, points=1500)
    run = path.parent
    shutil.rmtree(run / "eval" / "holyrood-paradise-sim" / "raw-scan")
    shutil.rmtree(run / "predictions" / "convpoint")
    result = build_report([run], formats="md")
    qual = [f for f in result.figures if f.section == "qualitative"]
    assert [f.path.name for f in qual] == ["qualitative_holyrood-paradise-sim_smoke_map-crop_00_000000.png"]
    md = (run / "report.md").read_text()
    assert "raw-scan: no evaluated clouds on disk" in md
    assert "convpoint/holyrood-paradise-sim/torch: no prediction file" in md
