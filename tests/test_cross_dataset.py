"""Issue 14's command path: import a real classified tile, fit on a synthetic preset, evaluate on the tile.

The whole tile is scored (an imported map has no flight: crop-size tiles partition it), the record
says which dataset the method was trained on and which share of the labelled points it scored, and
a raw-scan method is a skipped cell with its reason.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lzbench.cli import main

TILE = Path(__file__).parent / "data" / "ign_lidarhd_77050_627755_suburban.laz"


@pytest.mark.slow
def test_import_then_train_on_a_preset_and_evaluate_the_whole_tile(tmp_path):
    data, out = tmp_path / "tile", tmp_path / "run"
    assert main(["import", "las", str(TILE), "--out", str(data), "--splits", "val=00", "--no-progress"]) == 0
    argv = [
        "run",
        "--methods",
        "scherer,fidnet",
        "--train-on",
        "holyrood-paradise-sim",
        "--datasets",
        f"semantickitti:{data}",
        "--scale",
        "smoke",
        "--out",
        str(out),
        "--no-progress",
        "--set",
        "fidnet.epochs=1",
    ]
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    (rec,) = [r for r in doc["runs"] if r["dataset"].startswith("semantickitti:")]
    assert rec["method"] == "scherer" and rec["train_dataset"] == "holyrood-paradise-sim"
    assert rec["share_scored"] == pytest.approx(1.0)
    # every labelled point of the tile is scored exactly once
    card = json.loads((data / "dataset.json").read_text())
    labelled = sum(v for k, v in card["sequences"]["00"]["labels"].items() if k != "unlabeled")
    assert rec["metrics"]["points"] == labelled
    conf = np.array(rec["crop_confusion"]).reshape(-1, 3, 3)
    assert conf[:, 1:, :].sum() == labelled
    assert "input_drift" in rec and isinstance(rec["input_drift"]["far"], bool)
    skipped = [s for s in doc.get("skipped", []) if s["method"] == "fidnet"]
    assert skipped and "imported map" in skipped[0]["reason"]
    # the plain cells of the training preset are not part of a --train-on run on other data
    assert all(r["dataset"] != "holyrood-paradise-sim" for r in doc["runs"])
