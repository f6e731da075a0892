"""CLI conventions: --version, --help summaries, one --no-progress, per-format `import` options,
PRESET:PATH datasets, the scale check of generated folders, honest splits of imported maps."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

import lzbench
from lzbench.cli import build_parser, first_sentence, main
from lzbench.errors import DataError
from lzbench.io.semantickitti import read_poses, write_frame, write_poses
from lzbench.types import LZ, NON_LZ, PointCloud

LAZ = Path(__file__).parent / "data" / "ign_lidarhd_77050_627755_suburban.laz"


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _help_of(parser: argparse.ArgumentParser) -> dict[str, str]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {choice.dest: str(choice.help) for choice in action._choices_actions}


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings}


# ---- --version, --help ------------------------------------------------------------------------
def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"lzbench {lzbench.__version__}"


def test_first_sentence_joins_lines_and_keeps_abbreviations():
    doc = "Write the report: tables I-VI and\nfigures, as report.md and figures/*.png.\n\nMore text. And more."
    assert first_sentence(doc) == "Write the report: tables I-VI and figures, as report.md and figures/*.png."
    assert first_sentence("Time a model (e.g. on a Jetson) and write it. Then stop.") == (
        "Time a model (e.g. on a Jetson) and write it."
    )
    assert first_sentence("") == ""


def test_every_command_summary_in_help_is_a_whole_sentence():
    summaries = _help_of(build_parser())
    assert {"report", "import", "prelabel", "generate", "run", "methods"} <= set(summaries)
    for name, text in summaries.items():
        assert text[:1].isupper(), (name, text)
        assert text.endswith((".", ")")), (name, text)  # never cut at a line break
        assert "\n" not in text and "  " not in text, (name, text)
    # report's docstring wraps its first sentence over lines: the summary keeps all of it
    import lzbench.commands.report as report

    first_line = (report.__doc__ or "").strip().splitlines()[0]
    assert summaries["report"].startswith(first_line) and len(summaries["report"]) > len(first_line)
    assert summaries["report"].endswith(".")


# ---- one --no-progress ------------------------------------------------------------------------
def test_no_progress_is_the_one_option_of_every_command_with_bars():
    commands = _subparsers(build_parser())
    with_bars = ["generate", "train", "run", "prelabel"]
    for name in with_bars:
        assert "--no-progress" in _options(commands[name]), name
    for fmt, sub in _subparsers(commands["import"]).items():
        assert "--no-progress" in _options(sub), fmt
    assert "--quiet" not in commands["generate"].format_help()  # the old name is hidden


def test_generate_quiet_still_parses_as_a_deprecated_alias():
    args = build_parser().parse_args(["generate", "holyrood-paradise-sim", "--out", "x", "--quiet"])
    assert args.quiet and not args.no_progress


def test_progress_bars_stay_off_when_stderr_is_not_a_terminal(monkeypatch):
    from lzbench.progress import progress_bar, progress_enabled

    monkeypatch.delenv("LZBENCH_PROGRESS", raising=False)
    assert not progress_enabled(True)  # pytest captures stderr: not a terminal
    assert progress_bar(range(3), enabled=True).disable
    monkeypatch.setenv("LZBENCH_PROGRESS", "1")
    assert progress_enabled(True) and not progress_enabled(False)


# ---- import: one sub-command per format ----------------------------------------------------------
def test_import_las_help_lists_las_options_only(capsys):
    with pytest.raises(SystemExit):
        main(["import", "las", "--help"])
    text = capsys.readouterr().out
    for option in ("--tile-size", "--landable-classes", "--chunk-size", "--val-fraction", "--no-progress"):
        assert option in text
    for option in ("--cloud-topic", "--pose-topic", "--extrinsic", "--label-field", "--labels-txt"):
        assert option not in text


def test_import_bag_help_lists_bag_options_only(capsys):
    with pytest.raises(SystemExit):
        main(["import", "bag", "--help"])
    text = capsys.readouterr().out
    assert "--cloud-topic" in text and "--nan" in text
    for option in ("--tile-size", "--landable-classes", "--chunk-size", "--val-fraction"):
        assert option not in text


def test_import_rejects_an_option_of_another_format(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["import", "las", str(LAZ), "--out", "x", "--cloud-topic", "/points"])
    assert exc.value.code == 2
    assert "--cloud-topic" in capsys.readouterr().err


def test_import_missing_input_says_no_such_file(tmp_path, capsys):
    assert main(["import", "las", str(tmp_path / "absent.laz"), "--out", str(tmp_path / "o")]) == 2
    assert "absent.laz: no such file" in capsys.readouterr().err
    assert main(["prelabel", str(tmp_path / "absent.bin"), "--out", str(tmp_path / "p")]) == 2
    assert "absent.bin: no such file" in capsys.readouterr().err


# ---- honest splits ----------------------------------------------------------------------------------
def test_spatial_split_keeps_whole_blocks_on_one_side():
    from lzbench.pipeline.tilesplit import split_tiles_spatially, tile_blocks

    ij = np.array([(i, j) for j in range(6) for i in range(6)])  # 6 x 6 tiles -> 3 x 3 blocks of 2 x 2
    groups = tile_blocks(ij, 2)
    assert len(np.unique(groups)) == 9 and np.bincount(groups).tolist() == [4] * 9
    split = split_tiles_spatially(ij, 0.3, block=2, seed=0)
    assert len(split.train) + len(split.val) == 36 and not set(split.train) & set(split.val)
    assert len(split.val) == 3 * 4  # ceil(0.3 * 9) blocks of 4 tiles
    assert not set(groups[split.train]) & set(groups[split.val])
    again = split_tiles_spatially(ij, 0.3, block=2, seed=0)
    assert again.val.tolist() == split.val.tolist()  # seeded
    with pytest.raises(DataError, match="at least 2 blocks"):
        split_tiles_spatially(ij[:1], 0.3)


def test_import_val_fraction_splits_tiles_spatially(tmp_path, capsys):
    out = tmp_path / "d"
    argv = ["import", "las", str(LAZ), "--out", str(out), "--tile-size", "10", "--val-fraction", "0.3"]
    assert main([*argv, "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "sequences/00 (train)" in printed and "sequences/01 (val)" in printed
    card = json.loads((out / "dataset.json").read_text())
    assert card["splits"] == {"train": ["00"], "val": ["01"]}
    assert card["val_split"]["val_fraction"] == 0.3 and card["val_split"]["block_tiles"] == 2
    centres = {s: read_poses(out / "sequences" / s / "poses.txt")[:, :2, 3] for s in ("00", "01")}
    tiles = {s: {tuple(np.floor(c / 10).astype(int)) for c in centres[s]} for s in centres}
    assert tiles["00"] and tiles["01"] and not tiles["00"] & tiles["01"]  # no tile in both
    every = np.array(sorted(tiles["00"] | tiles["01"]))
    low = every.min(axis=0)
    blocks = {s: {tuple((np.array(t) - low) // 2) for t in tiles[s]} for s in tiles}
    assert not blocks["00"] & blocks["01"]  # nor a block
    n = {s: card["sequences"][s]["points"] for s in ("00", "01")}
    assert n["00"] + n["01"] == 84_524  # every point of the tile, once
    assert card["sequences"]["01"]["split"] == "val"
    assert (out / "labels.yaml").read_text().count("valid:\n  - 1") == 1


def test_import_val_fraction_refuses_append_and_splits(tmp_path, capsys):
    base = ["import", "las", str(LAZ), "--out", str(tmp_path / "d"), "--val-fraction", "0.3"]
    assert main([*base, "--splits", "train=00"]) == 2
    assert "drop --splits" in capsys.readouterr().err
    assert main([*base, "--tile-size", "0"]) == 2
    assert "--tile-size > 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*base[:-1], "1.5"])


def test_import_warns_when_train_and_val_share_a_sequence(tmp_path, capsys):
    argv = ["import", "las", str(LAZ), "--out", str(tmp_path / "d"), "--tile-size", "0"]
    assert main([*argv, "--splits", "train=00", "--splits", "val=00"]) == 0
    assert "00 are in both train and val" in capsys.readouterr().err


# ---- generated folders: PRESET:PATH and the scale check ---------------------------------------------
def _fake_generated_tree(root: Path, scale: str) -> Path:
    """A folder shaped like `lzbench generate`'s (no simulation: the reader only needs the layout)."""
    from lzbench.sim.generate import GENERATOR_VERSION

    rng = np.random.default_rng(0)
    for seq in ("00", "01"):
        xyz = rng.uniform(-5, 5, (50, 3)).astype(np.float32)
        labels = np.where(xyz[:, 0] > 0, LZ, NON_LZ).astype(np.uint8)
        write_frame(root / "sequences" / seq, 0, PointCloud(xyz, np.ones(50, np.float32), labels=labels))
        write_poses(root / "sequences" / seq / "poses.txt", np.eye(4)[None])
    card = {"scale": scale, "seed": 0, "generator_version": GENERATOR_VERSION, "kind": "synthetic"}
    card["splits"] = {"train": ["00"], "val": ["01"]}
    (root / "dataset.json").write_text(json.dumps(card))
    return root


def test_preset_with_a_path_reads_that_folder(tmp_path):
    from lzbench.registry import create_dataset

    root = _fake_generated_tree(tmp_path / "hp", "smoke")
    before = (root / "dataset.json").stat().st_mtime_ns
    ds = create_dataset(f"holyrood-paradise-sim:{root}", scale="smoke")
    assert ds.ensure_ready(progress=False) == root
    assert (root / "dataset.json").stat().st_mtime_ns == before  # used, not generated again
    assert [len(f.cloud) for f in ds.frames("val")] == [50]
    assert ds.card()["scale"] == "smoke"


def test_a_scale_mismatch_is_an_error_naming_both(tmp_path, capsys):
    from lzbench.registry import create_dataset

    root = _fake_generated_tree(tmp_path / "hp", "smoke")
    with pytest.raises(DataError, match=r"generated at scale 'smoke' but --scale is 'quick'"):
        create_dataset(f"holyrood-paradise-sim:{root}", scale="quick").card()
    argv = ["run", "--methods", "scherer", "--datasets", f"holyrood-paradise-sim:{root}", "--no-progress"]
    assert main([*argv, "--scale", "quick", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "'smoke'" in err and "'quick'" in err and str(root / "dataset.json") in err


def test_imported_data_has_no_scale_to_mismatch(tmp_path):
    from lzbench.registry import create_dataset

    root = _fake_generated_tree(tmp_path / "real", "smoke")
    card = json.loads((root / "dataset.json").read_text())
    del card["scale"]
    (root / "dataset.json").write_text(json.dumps(card))
    for scale in ("smoke", "quick", "paper"):
        assert create_dataset(f"semantickitti:{root}", scale=scale).card()["scale"] == scale


@pytest.mark.slow
def test_generate_prints_the_run_line_for_its_folder(tmp_path, capsys):
    out = tmp_path / "am"
    argv = ["generate", "hkairport-amtown-sim", "--scale", "smoke", "--scans", "1", "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert f"lzbench run --datasets hkairport-amtown-sim:{out} --scale smoke" in printed
    card = json.loads((out / "dataset.json").read_text())
    assert card["scale"] == "smoke"
    assert "split:" in (out / "labels.yaml").read_text()


def test_val_fraction_on_a_50m_survey_tile_shrinks_the_tiles(tmp_path: Path) -> None:
    """A 50 m tile is one 100 m tile: --val-fraction without --tile-size halves the edge until it can split."""
    import json

    import laspy
    import numpy as np

    rng = np.random.default_rng(0)
    n = 4000
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array([500000.0, 6000000.0, 0.0])
    las = laspy.LasData(header)
    las.x = 500000.0 + rng.uniform(0, 50, n)
    las.y = 6000000.0 + rng.uniform(0, 50, n)
    las.z = rng.uniform(0, 0.05, n)
    las.classification = np.full(n, 2, np.uint8)
    tile = tmp_path / "tile.las"
    las.write(tile)
    out = tmp_path / "D"
    assert main(["import", "las", str(tile), "--out", str(out), "--val-fraction", "0.3", "--no-progress"]) == 0
    card = json.loads((out / "dataset.json").read_text())
    text = json.dumps(card)
    assert '"tile_size": 25.0' in text  # 100 -> 50 -> 25 m: at least 4 tiles, each a block of its own
    train = sorted((out / "sequences" / "00" / "velodyne").glob("*.bin"))
    val = sorted((out / "sequences" / "01" / "velodyne").glob("*.bin"))
    assert len(train) >= 1 and len(val) >= 1 and len(train) + len(val) >= 4
    points = sum(f.stat().st_size for f in train + val) // 16  # x, y, z, intensity float32
    assert points == n  # every point in exactly one of the two sequences
