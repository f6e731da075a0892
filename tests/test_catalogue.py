"""`lzbench checkpoints`: the cached checkpoints listed from their metadata, never unpickled."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np

from lzbench.checkpoints import catalogue_entry, find_checkpoints, list_checkpoints, save_checkpoint
from lzbench.cli import main


def _blob(method: str, dataset: str, seed: int = 0, miou: float = 0.5) -> dict:
    return {
        "method": method,
        "config": {"method": method, "scale": "smoke", "seed": seed, "width": 0.25},
        "init": {"scale": "smoke", "seed": seed, "options": {"width": 0.25}},
        "key": f"k{seed}",
        "dataset": dataset,
        "fit": {"best_val_miou": miou, "seconds": 1.5, "train_crops": 6, "val_crops": 3, "device": "cpu"},
        "state": {"weights": np.arange(1000, dtype=np.float32)},
    }


class _Planted:
    """Unpickling this would run os.system: the catalogue must refuse it, not call it."""

    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def _cache(tmp_path: Path) -> Path:
    folder = tmp_path / "checkpoints"
    save_checkpoint(folder / "cenet-ortho-k0.pt", _blob("cenet-ortho", "holyrood-paradise-sim", 0, 0.8))
    save_checkpoint(folder / "cenet-ortho-k1.pt", _blob("cenet-ortho", "holyrood-paradise-sim", 1, 0.7))
    save_checkpoint(folder / "fidnet-k0.pt", _blob("fidnet", "lighthouse-bell412-sim"))
    (folder / "broken.pt").write_bytes(b"not a checkpoint")
    (folder / "planted.pt").write_bytes(pickle.dumps(_Planted()))
    return folder


def test_the_catalogue_lists_metadata_and_names_unreadable_files(tmp_path):
    folder = _cache(tmp_path)
    rows = list_checkpoints(folder)
    assert len(rows) == 5
    good = [r for r in rows if not r.get("error")]
    assert [(r["method"], r["dataset"], r["seed"]) for r in good] == [
        ("cenet-ortho", "holyrood-paradise-sim", 0),
        ("cenet-ortho", "holyrood-paradise-sim", 1),
        ("fidnet", "lighthouse-bell412-sim", 0),
    ]
    first = good[0]
    assert first["scale"] == "smoke" and first["options"] == {"width": 0.25} and first["key"] == "k0"
    assert first["metrics"] == {"best_val_miou": 0.8} and first["fit_seconds"] == 1.5
    assert first["size_bytes"] == (folder / "cenet-ortho-k0.pt").stat().st_size > 4000
    assert "state" not in first
    bad = {Path(r["path"]).name: r["error"] for r in rows if r.get("error")}
    assert set(bad) == {"broken.pt", "planted.pt"}
    assert "needs pickle" in bad["planted.pt"] and ".system" in bad["planted.pt"]
    assert [r["seed"] for r in find_checkpoints(rows, "cenet-ortho", "holyrood-paradise-sim", "smoke")] == [0, 1]
    assert find_checkpoints(rows, "cenet-ortho", "holyrood-paradise-sim", seed=1)[0]["key"] == "k1"
    assert find_checkpoints(rows, "cenet-ortho", "lighthouse-bell412-sim") == []
    assert list_checkpoints(tmp_path / "none") == []
    assert catalogue_entry(folder / "missing.pt")["error"].startswith("checkpoint not found")


def test_the_command_prints_json_and_a_table_from_the_cache(tmp_path, monkeypatch, capsys):
    _cache(tmp_path)
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path))
    assert main(["checkpoints", "--json", "--method", "cenet-ortho"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["seed"] for r in rows] == [0, 1] and rows[0]["metrics"]["best_val_miou"] == 0.8
    assert main(["checkpoints"]) == 0
    table = capsys.readouterr().out
    assert "5 checkpoint(s)" in table and "best_val_miou 0.800" in table and "UNREADABLE" in table
    assert main(["checkpoints", "--dir", str(tmp_path / "empty")]) == 0
    assert "no checkpoints" in capsys.readouterr().out
