"""Paper-ready report output: seeds pooled as mean ± std, integer counts in CSV, LaTeX tables that
fit a column, the hardware summary, per-stage timings, the Pareto plot, one colour scheme from the
label YAML, material names, and figure formats."""

from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from lzbench.cli import main
from lzbench.errors import DataError
from lzbench.labels import LabelSchema
from lzbench.report import build_report, load_results
from lzbench.report.example import MATERIALS, write_example_run
from lzbench.report.pareto import Point, pareto_front, pareto_groups
from lzbench.report.render import LATEX_MAX_COLUMNS, csv_table, latex_table, markdown_table
from lzbench.report.style import (
    NO_POINTS,
    FigureOutput,
    Palette,
    error_classes,
    material_colours,
    material_names,
    nice_length,
)
from lzbench.report.tables import all_tables, table_iii, table_stages, table_timing
from lzbench.results import write_results
from lzbench.types import LZ, NON_LZ, UNLABELED


@pytest.fixture(scope="module")
def one_seed(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("one")
    write_example_run(out, datasets=("holyrood-paradise-sim",), crops=1, points=1500)
    return out


def with_second_seed(src: Path, dest: Path) -> dict:
    """A copy of a run's results.json where every record has a seed-1 twin, mIoU 0.02 lower and
    network 2 ms slower."""
    doc = json.loads((src / "results.json").read_text())
    twins = []
    for r in doc["runs"]:
        t = copy.deepcopy(r)
        t["seed"] = 1
        t["metrics"]["miou"] = r["metrics"]["miou"] - 0.02
        t["timing"]["network_ms"] = r["timing"]["network_ms"] + 2.0
        twins.append(t)
    doc["runs"] += twins
    dest.mkdir(parents=True, exist_ok=True)
    write_results(dest / "results.json", doc)
    return doc


# ---- tables ----------------------------------------------------------------------------------


def test_seeds_are_pooled_as_mean_and_sample_std(one_seed, tmp_path):
    doc = with_second_seed(one_seed, tmp_path / "two")
    single = table_iii(load_results([one_seed]))
    t = table_iii(load_results([tmp_path / "two"]))
    assert len(t.df) == len(single.df)  # one row per cell, not one per seed
    assert "Seeds" not in single.df.columns and single.spread is None  # one seed: as before
    assert (t.df["Seeds"] == 2).all()
    row = t.df[(t.df["Method"] == "cenet-ortho")].iloc[0]
    seed0 = next(r for r in doc["runs"] if r["method"] == "cenet-ortho" and r["backend"] == "torch")
    assert row["mIoU"] == pytest.approx(seed0["metrics"]["miou"] - 0.01, abs=1e-12)
    i = t.df.index[t.df["Method"] == "cenet-ortho"][0]
    assert t.spread is not None
    assert t.spread.loc[i, "mIoU"] == pytest.approx(0.02 / math.sqrt(2), abs=1e-12)
    assert t.spread.loc[i, "Accuracy"] == 0.0  # the same in both seeds
    assert math.isnan(t.spread.loc[i, "Seeds"])
    md = markdown_table(t)
    assert f"{row['mIoU']:.3f} ± {0.02 / math.sqrt(2):.3f}" in md
    assert "mean ± the sample standard deviation" in t.caption
    csv = csv_table(t)
    assert "mIoU (std)" in csv.splitlines()[0] and "Method (std)" not in csv.splitlines()[0]
    timing = table_timing(load_results([tmp_path / "two"]))
    r = timing.df[(timing.df["Method"] == "cenet-ortho") & (timing.df["Backend"] == "torch")].iloc[0]
    assert r["Network (ms)"] == pytest.approx(seed0["timing"]["network_ms"] + 1.0)


def test_csv_prints_counts_as_integers(one_seed):
    rs = load_results([one_seed])
    runs = json.loads((one_seed / "results.json").read_text())["runs"]
    text = csv_table(table_iii(rs))
    correct = next(r for r in runs if r["method"] == "cenet-ortho" and r["backend"] == "torch")["metrics"]["correct"]
    assert f",{correct}," in text and f",{correct}.0," not in text
    header = text.splitlines()[0].split(",")
    points = header.index("Points")
    assert all(re.fullmatch(r"\d+", line.split(",")[points]) for line in text.splitlines()[1:])


def test_latex_tables_fit_a_column(one_seed):
    rs = load_results([one_seed])
    for t in all_tables(rs):
        tex = latex_table(t)
        specs = re.findall(r"\\begin\{tabular\}\{@\{\}([lr]+)@\{\}\}", tex)
        assert specs and all(len(s) <= LATEX_MAX_COLUMNS for s in specs), t.key
        headers = [line for line in tex.splitlines() if line.endswith(r"\\") and "toprule" not in line]
        assert headers
    t3 = table_iii(rs)
    tex = latex_table(t3)
    parts = tex.count(r"\begin{table}")
    assert parts > 1 and r"\label{tab:table3_comparison-a}" in tex
    # columns with one value in every row move to the caption
    assert "All rows: Dataset: holyrood-paradise-sim; Data: synthetic; Scale: smoke" in tex
    # every column is in some part, the key columns in all of them
    shown = set()
    for block in tex.split(r"\begin{table}")[1:]:
        head = block.split(r"\midrule")[0].splitlines()[-1]
        cols = [c.strip().removesuffix(r"\\").strip() for c in head.split(" & ")]
        assert cols[:2] == ["Method", "Backend"]
        shown |= set(cols)
    assert {"Category", "Input", "mIoU", "Accuracy", "Throughput (pts/s)", "Correct (TP+TN)"} <= shown


def test_hardware_line_uses_the_recorded_summary(one_seed, tmp_path):
    doc = json.loads((one_seed / "results.json").read_text())
    summary = "Intel Xeon Platinum 8480+ (2 cores, 2 threads; AVX-512, AMX-BF16), 24 GiB, no GPU"
    doc["env"]["hardware"] = {"cpu_model": "Intel Xeon Platinum 8480+", "cores": 2, "summary": summary}
    (tmp_path / "hw").mkdir()
    write_results(tmp_path / "hw" / "results.json", doc)
    out = build_report([tmp_path / "hw"], tmp_path / "rep", ["md"], figures=False)
    assert f"**Hardware:** {summary}" in (out.out_dir / "report.md").read_text()
    assert set(table_iii(out.results).df["Hardware"]) == {summary}
    # without the summary: the old fields
    assert set(table_iii(load_results([one_seed])).df["Hardware"]) == {"Example CPU (2 cores)"}


def test_stage_table_copies_each_records_timing(one_seed, tmp_path):
    rs = load_results([one_seed])
    t = table_stages(rs)
    runs = json.loads((one_seed / "results.json").read_text())["runs"]
    assert len(t.df) == len(runs)
    assert "Sites (ms)" not in t.df.columns  # no record timed its sites
    for row in t.df.to_dict("records"):
        tim = next(r for r in runs if (r["method"], r["backend"]) == (row["Method"], row["Backend"]))["timing"]
        for key, col in (
            ("crop_ms", "Crop (ms)"),
            ("network_ms", "Network (ms)"),
            ("end_to_end_ms", "End-to-end (ms)"),
        ):
            assert row[col] == pytest.approx(tim[key], rel=1e-15)
    doc = json.loads((one_seed / "results.json").read_text())
    doc["runs"][0]["timing"]["sites_ms"] = 4.25
    (tmp_path / "s").mkdir()
    write_results(tmp_path / "s" / "results.json", doc)
    t = table_stages(load_results([tmp_path / "s"]))
    assert "Sites (ms)" in t.df.columns and 4.25 in set(t.df["Sites (ms)"])


# ---- Pareto ----------------------------------------------------------------------------------


def test_pareto_front_keeps_only_undominated_points():
    def p(m, b, miou, tp):
        return Point(m, b, miou, math.nan, tp, math.nan, 1)

    pts = [p("a", "torch", 0.90, 1e6), p("b", "torch", 0.80, 1e7), p("c", "torch", 0.70, 5e6), p("d", "ort", 0.95, 1e5)]
    front = pareto_front(pts)
    assert [q.method for q in front] == ["d", "a", "b"]  # c: b is faster and better
    assert pareto_front([pts[0]]) == [pts[0]]


def test_pareto_groups_one_point_per_method_and_backend(one_seed):
    rs = load_results([one_seed])
    groups = pareto_groups(rs)
    assert list(groups) == [("holyrood-paradise-sim", "smoke")]
    pts = groups[("holyrood-paradise-sim", "smoke")]
    assert {(q.method, q.backend) for q in pts} == {(r.method, r.backend) for r in rs.benchmark}


# ---- colours, names ----------------------------------------------------------------------------


def test_one_colour_scheme_from_the_label_yaml():
    schema = LabelSchema.default()
    pal = Palette.of(schema)
    for internal, disk in ((UNLABELED, 0), (LZ, 44), (NON_LZ, 70)):
        b, g, r = schema.color_map[disk]
        assert pal.labels[internal] == pytest.approx((r / 255, g / 255, b / 255))
    colours = [*pal.labels.values(), NO_POINTS, *(c for k, c in pal.errors.items() if k != "ignored")]
    for i, a in enumerate(colours):
        for c in colours[i + 1 :]:
            assert np.linalg.norm(np.subtract(a, c)) > 0.25, (a, c)  # no two near-identical greys
    assert pal.errors["ignored"] == pal.unlabelled  # "not scored" is the unlabelled colour


def test_error_classes_on_known_labels():
    gt = np.array([LZ, LZ, NON_LZ, NON_LZ, UNLABELED, LZ])
    pred = np.array([LZ, NON_LZ, LZ, NON_LZ, LZ, UNLABELED])
    masks = error_classes(pred, gt)
    assert {k: np.flatnonzero(v).tolist() for k, v in masks.items()} == {
        "correct": [0, 3],
        "unsafe": [2],
        "missed": [1],
        "unpredicted": [5],
        "ignored": [4],
    }
    rgb = Palette.of().error_rgb(pred, gt)
    assert rgb[2] == pytest.approx(Palette.of().errors["unsafe"])


def test_material_names_and_stable_colours(one_seed, tmp_path):
    eval_dir = one_seed / "eval" / "holyrood-paradise-sim" / "map-crop"
    assert material_names([eval_dir]) == MATERIALS  # the labels.yaml beside the clouds
    card = tmp_path / "card"
    card.mkdir()
    (card / "dataset.json").write_text(json.dumps({"materials": {"3": {"name": "asphalt"}, "22": "tree"}}))
    assert material_names([card]) == {3: "asphalt", 22: "tree"}
    assert material_names([tmp_path / "none"], synthetic=True)[22] == "tree"  # the simulator's table
    assert material_names([tmp_path / "none"]) == {}
    known = {1: "a", 2: "b", 3: "c"}
    assert material_colours([3], known)[3] == material_colours([1, 2, 3], known)[3]
    schema = LabelSchema.from_yaml(eval_dir / "labels.yaml")
    again = tmp_path / "labels.yaml"
    again.write_text(schema.to_yaml())
    assert LabelSchema.from_yaml(again).materials == MATERIALS
    bad = tmp_path / "bad.yaml"
    bad.write_text(schema.to_yaml().replace("materials:\n  1: grass", "materials:\n  x: grass"))
    with pytest.raises(DataError, match="not an integer"):
        LabelSchema.from_yaml(bad)


def test_scale_bar_lengths_are_round():
    assert [nice_length(s) for s in (90.0, 115.0, 4.0, 1000.0)] == [10.0, 20.0, 0.5, 200.0]


# ---- figure formats ----------------------------------------------------------------------------


def test_figure_output_options():
    assert FigureOutput.parse("svg,png").formats == ("png", "svg")  # pages embed the PNG
    assert FigureOutput.parse("pdf", 300).dpi == 300
    with pytest.raises(DataError, match="unknown figure format"):
        FigureOutput.parse("png,tiff")
    with pytest.raises(DataError, match="--dpi"):
        FigureOutput.parse("png", 5)


@pytest.mark.slow
def test_report_writes_every_figure_format(one_seed, tmp_path, capsys):
    out = build_report([one_seed], tmp_path / "r", ["md", "html"], crops=[0], fig_formats="pdf,svg,png", dpi=80)
    assert {f.section for f in out.figures} == {"radar", "pareto", "qualitative"}
    md = (out.out_dir / "report.md").read_text()
    for f in out.figures:
        assert [p.suffix for p in f.paths] == [".png", ".pdf", ".svg"]
        assert f.paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f.paths[1].read_bytes()[:5] == b"%PDF-"
        assert b"<svg" in f.paths[2].read_bytes()[:2000]
        assert f"figures/{f.path.name}" in md and f"(figures/{f.paths[1].name})" in md
    small = out.figures[0].path
    import matplotlib.image as mpimg

    h80 = mpimg.imread(small).shape[0]
    again = build_report([one_seed], tmp_path / "r2", ["md"], crops=[0], fig_formats="png", dpi=160)
    assert mpimg.imread(again.figures[0].path).shape[0] == pytest.approx(2 * h80, rel=0.05)
    assert main(["report", str(one_seed), "--out", str(tmp_path / "r3"), "--fig-format", "gif"]) == 2
    assert "unknown figure format" in capsys.readouterr().err


def test_backends_are_labelled_with_what_they_really_ran(one_seed, tmp_path):
    """cpu-bf16 on a CPU without bf16 arithmetic, or ort-int8 with no int8 layer left, say so."""
    doc = json.loads((one_seed / "results.json").read_text())
    first, second = doc["runs"][0], doc["runs"][1]
    first["backend_info"] = {**(first.get("backend_info") or {}), "native_bf16": False}
    second["backend_info"] = {**(second.get("backend_info") or {}), "fp32_fallback": True}
    (tmp_path / "b").mkdir()
    write_results(tmp_path / "b" / "results.json", doc)
    rs = load_results([tmp_path / "b"])
    for table in (table_stages(rs), table_timing(rs)):
        labels = set(table.df["Backend"])
        assert f"{first['backend']} (bf16 emulated)" in labels
        assert f"{second['backend']} (fp32: no int8 layer)" in labels
    plain = set(table_timing(load_results([one_seed])).df["Backend"])
    assert not any("(" in b for b in plain)  # records that ran what they are named keep the name
