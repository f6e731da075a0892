"""Interop with semantic-kitti-api: labels.yaml's `split:`, and a run's mIoU / accuracy recomputed
with scikit-learn from the run folder's files, read the way evaluate_semantics.py reads them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from sklearn.metrics import confusion_matrix

from lzbench.io.semantickitti import label_config_split, write_label_config
from lzbench.labels import LabelSchema
from lzbench.metrics import ConfusionMatrix


def _skapi_label_files(root: Path, sequences: list[int | str], folder: str) -> list[Path]:
    """The files evaluate_semantics.py lists: sequences/{int(s):02d}/FOLDER/*.label, sorted."""
    return sorted(p for s in sequences for p in (root / "sequences" / f"{int(s):02d}" / folder).glob("*.label"))


def _skapi_read(path: Path, config: dict) -> np.ndarray:
    """Labels as evaluate_semantics.py reads them: int32, low 16 bits, through learning_map."""
    remap = config["learning_map"]
    lut = np.zeros(max(remap) + 100, dtype=np.int32)
    lut[list(remap)] = list(remap.values())
    return lut[np.fromfile(path, dtype=np.int32) & 0xFFFF]


def _skapi_figures(conf_pred_gt: np.ndarray, ignore: list[int]) -> tuple[float, float]:
    """np_ioueval's mIoU and accuracy from conf[pred, gt] (columns of ignored classes zeroed)."""
    conf = conf_pred_gt.astype(np.float64).copy()
    conf[:, ignore] = 0
    tp = np.diag(conf)
    fp, fn = conf.sum(axis=1) - tp, conf.sum(axis=0) - tp
    include = [c for c in range(len(conf)) if c not in ignore]
    iou = tp[include] / (tp + fp + fn)[include]
    return float(iou.mean()), float(tp.sum() / (tp[include].sum() + fp[include].sum()))


def test_label_config_has_semantic_kitti_split_and_stays_a_schema(tmp_path):
    path = write_label_config(tmp_path, None, {"train": ["00", "02"], "val": ["01"]})
    data = yaml.safe_load(path.read_text())
    assert data["split"] == {"train": [0, 2], "valid": [1], "test": []}
    assert LabelSchema.from_yaml(path) == LabelSchema.default()
    assert label_config_split({"val": ["north"]}) == {"train": [], "valid": ["north"], "test": []}
    with pytest.raises(ValueError, match="unknown split"):
        label_config_split({"holdout": ["00"]})


def test_strict_miou_is_semantic_kitti_apis_and_its_accuracy_leaves_out_unlabelled_predictions():
    rng = np.random.default_rng(3)
    gt = rng.choice([0, 1, 2], 5000, p=[0.05, 0.45, 0.5])
    pred = np.where(rng.random(5000) < 0.7, gt, rng.choice([0, 1, 2], 5000))
    pred[rng.random(5000) < 0.1] = 0  # a method that says "unlabelled" where unsure
    assert ((pred == 0) & (gt != 0)).sum() > 100
    conf = confusion_matrix(pred, gt, labels=[0, 1, 2])  # rows pred, columns gt, as np_ioueval
    sk_miou, sk_acc = _skapi_figures(conf, ignore=[0])
    strict, reference = ConfusionMatrix("strict"), ConfusionMatrix("reference")
    strict.update(pred, gt)
    reference.update(pred, gt)
    s, r = strict.compute(), reference.compute()
    assert s["miou"] == pytest.approx(sk_miou, abs=1e-12)  # mIoU: the same
    labelled, predicted = gt != 0, (gt != 0) & (pred != 0)
    correct = int(((pred == gt) & labelled).sum())
    assert s["accuracy"] == pytest.approx(correct / labelled.sum(), abs=1e-12)
    assert sk_acc == pytest.approx(correct / predicted.sum(), abs=1e-12)  # unlabelled predictions left out
    assert sk_acc > s["accuracy"]
    assert r["accuracy"] == pytest.approx(sk_acc, abs=1e-12)  # reference mode: accuracy as the api's
    assert r["miou"] > s["miou"]  # ... but not its IoU


@pytest.mark.slow
def test_a_runs_miou_and_accuracy_recomputed_from_its_folder(tmp_path):
    from lzbench.cli import main

    run = tmp_path / "run"
    argv = ["run", "--methods", "scherer", "--datasets", "holyrood-paradise-sim", "--scale", "smoke"]
    assert main([*argv, "--out", str(run), "--no-progress"]) == 0
    (record,) = json.loads((run / "results.json").read_text())["runs"]
    eval_dir, pred_dir = run / record["eval"], run / record["predictions"]
    for folder in (eval_dir, pred_dir):
        if not (folder / "labels.yaml").exists():  # runs that predate the copy: what docs/interop.md says to do
            write_label_config(folder, None, {"val": ["00"]})
    config = yaml.safe_load((eval_dir / "labels.yaml").read_text())
    sequences = config["split"]["valid"]
    labels = _skapi_label_files(eval_dir, sequences, "labels")
    preds = _skapi_label_files(pred_dir, sequences, "predictions")
    assert len(labels) == len(preds) > 0
    gt = np.concatenate([_skapi_read(p, config) for p in labels])
    pred = np.concatenate([_skapi_read(p, config) for p in preds])
    conf = confusion_matrix(gt, pred, labels=[0, 1, 2])  # rows gt, columns pred, as lzbench's
    metrics = record["metrics"]
    assert conf.tolist() == metrics["confusion"]
    c = conf.astype(np.float64)
    c[0, :] = 0  # ground truth "unlabelled" never counts
    tp = np.diag(c)[1:]
    union = c.sum(axis=0)[1:] + c.sum(axis=1)[1:] - tp
    assert metrics["miou"] == pytest.approx(float((tp / union).mean()), abs=1e-12)
    assert metrics["accuracy"] == pytest.approx(float(tp.sum() / c[1:, :].sum()), abs=1e-12)
    sk_miou, sk_acc = _skapi_figures(conf.T, ignore=[0])
    assert metrics["miou"] == pytest.approx(sk_miou, abs=1e-12)  # what evaluate_semantics.py prints
    if metrics["predicted_unlabeled"] == 0:
        assert metrics["accuracy"] == pytest.approx(sk_acc, abs=1e-12)
