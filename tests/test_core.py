"""Core: metrics, labels, SemanticKITTI IO, registry, data model and the CLI's bad-input errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from lzbench import DataError, PointCloud, UnknownNameError
from lzbench.io import semantickitti as sk
from lzbench.labels import LabelSchema
from lzbench.metrics import ConfusionMatrix
from lzbench.registry import create_dataset, create_method, list_methods


# ---- metrics -----------------------------------------------------------------------------------
def test_confusion_matrix_known_counts():
    gt = np.array([1, 1, 1, 1, 2, 2, 2, 2, 0, 0])
    pred = np.array([1, 1, 1, 2, 2, 2, 1, 2, 1, 2])
    m = ConfusionMatrix()
    m.update(pred, gt)
    r = m.compute()
    # LZ: tp 3, fn 1, fp 1 -> 3/5; non-LZ: tp 3, fn 1, fp 1 -> 3/5
    assert r["iou_lz"] == pytest.approx(0.6)
    assert r["iou_non_lz"] == pytest.approx(0.6)
    assert r["miou"] == pytest.approx(0.6)
    assert r["correct"] == 6 and r["points"] == 8
    assert r["accuracy"] == pytest.approx(0.75)
    assert r["unsafe_lz_rate"] == pytest.approx(1 / 4)  # one non-LZ among 4 predicted LZ (gt != 0)
    assert r["missed_lz_rate"] == pytest.approx(1 / 4)


def test_streaming_equals_one_shot():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 3, 1000)
    pred = rng.integers(0, 3, 1000)
    one = ConfusionMatrix()
    one.update(pred, gt)
    many = ConfusionMatrix()
    for a, b in zip(np.array_split(pred, 7), np.array_split(gt, 7)):
        many.update(a, b)
    assert one.compute()["miou"] == many.compute()["miou"]
    assert many.frames == 7


def test_strict_and_reference_modes_differ_on_unlabeled_predictions():
    gt = np.array([1, 1, 2, 2])
    pred = np.array([1, 0, 2, 0])  # two points predicted "unlabeled"
    strict, ref = ConfusionMatrix("strict"), ConfusionMatrix("reference")
    strict.update(pred, gt)
    ref.update(pred, gt)
    s, r = strict.compute(), ref.compute()
    assert s["accuracy"] == pytest.approx(0.5) and s["miou"] == pytest.approx(0.5)
    # the reference ioueval drops pred == 0 from every count: a flattering 1.0
    assert r["accuracy"] == pytest.approx(1.0) and r["miou"] == pytest.approx(1.0)


def test_per_material_accuracy():
    m = ConfusionMatrix()
    m.update(np.array([1, 1, 2, 2]), np.array([2, 2, 2, 1]), materials=np.array([5, 5, 7, 7]))
    r = m.compute({5: "water", 7: "grass"})
    assert r["per_material"]["water"] == {"points": 2, "accuracy": 0.0}
    assert r["per_material"]["grass"]["accuracy"] == pytest.approx(0.5)


def test_metric_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="predictions"):
        ConfusionMatrix().update(np.array([1, 2]), np.array([1]))


# ---- labels ------------------------------------------------------------------------------------
def test_label_schema_round_trip():
    s = LabelSchema.default()
    raw = np.array([0, 44, 70, 44 | (7 << 16)], dtype=np.uint32)  # instance bits are masked off
    internal = s.to_internal(raw)
    assert internal.tolist() == [0, 1, 2, 1]
    assert s.to_disk(internal).tolist() == [0, 44, 70, 44]
    assert s.ignore_ids == [0]


def test_label_schema_unknown_id(tmp_path):
    with pytest.raises(DataError, match=r"\[45\]"):
        LabelSchema.default().to_internal(np.array([44, 45]), source=tmp_path / "x.label")


# ---- SemanticKITTI IO --------------------------------------------------------------------------
def _cloud(n=100, seed=0):
    rng = np.random.default_rng(seed)
    return PointCloud(
        xyz=rng.normal(size=(n, 3)).astype(np.float32),
        intensity=rng.random(n).astype(np.float32),
        labels=rng.integers(1, 3, n).astype(np.uint8),
        materials=rng.integers(0, 9, n).astype(np.uint8),
        time=np.linspace(0, 0.1, n),
        ring=(np.arange(n) % 16).astype(np.uint16),
    )


def test_sequence_round_trip(tmp_path):
    seq = tmp_path / "sequences" / "00"
    clouds = [_cloud(50, 0), _cloud(70, 1)]
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, 3] = [600000.123, 5000000.456, 30.0]  # UTM-sized: float64 keeps centimetres
    for i, c in enumerate(clouds):
        sk.write_frame(seq, i, c)
    sk.write_poses(seq / "poses.txt", poses)
    frames = list(sk.SequenceDir(seq).frames())
    assert len(frames) == 2
    np.testing.assert_allclose(frames[1].pose, poses[1], atol=1e-3)
    for f, c in zip(frames, clouds):
        np.testing.assert_array_equal(f.cloud.xyz, c.xyz)
        np.testing.assert_array_equal(f.cloud.labels, c.labels)
        np.testing.assert_array_equal(f.cloud.materials, c.materials)
        np.testing.assert_array_equal(f.cloud.ring, c.ring)
        np.testing.assert_array_equal(f.cloud.time, c.time)


def test_truncated_bin(tmp_path):
    p = tmp_path / "000000.bin"
    p.write_bytes(b"\0" * 20)
    with pytest.raises(DataError, match="not a multiple of 16") as e:
        sk.read_bin(p)
    assert str(p) in str(e.value)


def test_label_count_mismatch(tmp_path):
    p = tmp_path / "000000.label"
    sk.write_label(p, np.ones(5, np.uint8))
    with pytest.raises(DataError, match="5 labels for a scan of 6 points"):
        sk.read_label(p, 6)


def test_nan_points_rejected(tmp_path):
    p = tmp_path / "000000.bin"
    xyz = np.zeros((4, 3), np.float32)
    xyz[2, 1] = np.nan
    sk.write_bin(p, xyz)
    with pytest.raises(DataError, match="NaN/inf"):
        sk.read_bin(p)
    with pytest.raises(DataError, match="NaN/inf"):
        PointCloud(xyz=xyz).validate("cloud")


def test_missing_poses(tmp_path):
    seq = tmp_path / "00"
    sk.write_frame(seq, 0, _cloud(10))
    with pytest.raises(DataError, match="poses.txt is missing"):
        list(sk.SequenceDir(seq).frames())


def test_bad_pose_line(tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(DataError, match="line 1: 11 numbers"):
        sk.read_poses(p)


def test_per_point_field_length_checked():
    with pytest.raises(DataError, match="labels has 3 entries for 4 points"):
        PointCloud(xyz=np.zeros((4, 3)), labels=np.zeros(3, np.uint8))


# ---- registry ----------------------------------------------------------------------------------
def test_unknown_method_lists_known():
    with pytest.raises(UnknownNameError) as e:
        create_method("no-such-method")
    for name in list_methods():
        assert name in str(e.value)


def test_unknown_dataset():
    with pytest.raises(UnknownNameError, match="unknown dataset 'nope'"):
        create_dataset("nope")


def test_method_names_of_the_paper_are_registered():
    names = set(list_methods())
    expected = {"scherer", "convpoint", "fidnet", "cenet-spherical", "cenet-ortho"}
    assert expected <= names, f"missing: {expected - names}"
    assert set(list_methods("cenet-*")) == {"cenet-spherical", "cenet-ortho"}


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "lzbench.cli", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_cli_methods_json():
    r = _cli("methods", "--json")
    assert r.returncode == 0, r.stderr
    records = {m["name"]: m for m in json.loads(r.stdout)}
    assert records["cenet-ortho"]["input"] == "map-crop"
    assert records["fidnet"]["input"] == "raw-scan"
    assert records["cenet-ortho"]["params"] == 6_773_196
    assert records["fidnet"]["params"] == 6_050_627
    assert records["convpoint"]["params"] == 2_328_754
    assert records["scherer"]["params"] == 0


@pytest.mark.slow
def test_cli_unknown_name_is_one_line_and_nonzero():
    r = _cli("run", "--methods", "nope", "--scale", "smoke", "--out", "/tmp/lzbench-never-written")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "unknown method 'nope'" in r.stderr
