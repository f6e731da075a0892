"""CENet (cenet-ortho, cenet-spherical): exact architecture, export, training on hand-made scenes."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from lzbench.methods.cenet import CENetNetwork, CENetOrtho, CENetSpherical

from lzbench.errors import DataError, OptionError
from lzbench.metrics import ConfusionMatrix
from lzbench.registry import create_method, get_method_class
from lzbench.types import LZ, NON_LZ, PointCloud

torch.set_num_threads(1)

# small and fast: a narrow network on small images, no augmentation unless a test asks
TINY = {"width": 0.125, "size": 32, "batch_size": 2, "augment": False}


# ---- hand-made scenes -----------------------------------------------------------------------------------
def crop_scene(seed: int, n: int = 4000, extent: float = 40.0) -> PointCloud:
    """Flat ground (z ~ 0, LZ) with 2-4 boxes 3-6 m tall (their roofs, non-LZ), seen from above."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-extent / 2, extent / 2, (n, 2))
    z = rng.normal(0.0, 0.03, n)
    labels = np.full(n, LZ, np.uint8)
    for _ in range(rng.integers(2, 5)):
        lo = rng.uniform(-extent / 2, extent / 2 - 10, 2)
        size = rng.uniform(5, 10, 2)
        inside = np.all((xy >= lo) & (xy <= lo + size), axis=1)
        z[inside] = rng.uniform(3, 6)
        labels[inside] = NON_LZ
    xyz = np.column_stack([xy, z]).astype(np.float32)
    intensity = np.where(labels == LZ, 0.3, 0.6) + rng.normal(0, 0.05, n)
    return PointCloud(xyz, intensity=intensity.clip(0, 1).astype(np.float32), labels=labels)


def scan_scene(seed: int, rows: int = 16, cols: int = 256) -> PointCloud:
    """A VLP-16-like scan: rays below the horizon hit the ground 2 m down (LZ), the others a wall."""
    rng = np.random.default_rng(seed)
    pitch = np.radians(np.linspace(-15, 15, rows))[:, None] + rng.normal(0, 1e-3, (rows, cols))
    yaw = np.linspace(-np.pi, np.pi, cols, endpoint=False)[None, :] + rng.normal(0, 1e-3, (rows, cols))
    wall = rng.uniform(8, 15)
    down = pitch < -np.radians(3)
    r = np.where(down, 2.0 / np.sin(np.abs(pitch) + 1e-9), wall / np.cos(pitch))
    xyz = np.stack([r * np.cos(pitch) * np.cos(yaw), r * np.cos(pitch) * np.sin(yaw), r * np.sin(pitch)], -1)
    labels = np.where(down, LZ, NON_LZ).astype(np.uint8).ravel()
    return PointCloud(
        xyz.reshape(-1, 3).astype(np.float32), intensity=np.full(rows * cols, 0.5, np.float32), labels=labels
    )


def point_miou(method, clouds) -> float:
    cm = ConfusionMatrix()
    for c in clouds:
        cm.update(method.predict(c), c.labels)
    return cm.compute()["miou"]


# ---- architecture ---------------------------------------------------------------------------------------
def test_exact_parameter_count_at_reference_width():
    for name in ("cenet-ortho", "cenet-spherical"):
        cls = get_method_class(name)
        assert cls.reference_params == 6_773_196
        m = create_method(name, scale="paper")
        assert m.settings.width == 1.0
        assert m.num_params() == 6_773_196  # 3 outputs including unlabeled, three auxiliary heads
    assert sum(p.numel() for p in CENetNetwork(aux_heads=False).parameters()) == 6_772_035
    assert sum(p.numel() for p in CENetNetwork(num_classes=20).parameters()) == 6_781_968  # KITTI CENet


def test_width_shrinks_the_network():
    counts = [CENetOrtho(scale="smoke", width=w).num_params() for w in (1.0, 0.5, 0.25)]
    assert counts[0] == 6_773_196 and counts[0] > counts[1] > counts[2]


def test_train_mode_returns_aux_heads_and_activations_are_hardswish():
    net = CENetNetwork(width=0.125).train()
    out = net(torch.randn(2, 5, 24, 40))
    assert isinstance(out, tuple) and len(out) == 4
    assert all(o.shape == (2, 3, 24, 40) for o in out)
    acts = {type(m).__name__ for m in net.modules() if not list(m.children()) and not m._parameters}
    assert acts == {"Hardswish"}
    assert net.eval()(torch.randn(1, 5, 24, 40)).shape == (1, 3, 24, 40)


def test_network_is_eval_without_aux_and_exports_to_onnx(tmp_path):
    import onnx
    import onnxruntime as ort

    m = CENetOrtho(scale="smoke", **TINY)
    net = m.network()
    assert not net.training and net.aux_heads is None
    inputs = m.prepare(crop_scene(0))
    (x,) = m.network_inputs(inputs)
    assert x.shape == (1, 5, 32, 32) and x.dtype == np.float32
    with torch.no_grad():
        expected = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(expected[0], m.forward(inputs), rtol=1e-5, atol=1e-5)
    path = tmp_path / "cenet.onnx"
    torch.onnx.export(
        net,
        (torch.from_numpy(x),),
        str(path),
        opset_version=17,
        dynamo=False,
        input_names=["image"],
        output_names=["logits"],
    )
    onnx.checker.check_model(onnx.load(str(path)), full_check=True)
    got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"image": x})
    np.testing.assert_allclose(got[0], expected, rtol=1e-3, atol=1e-4)
    # a backend's output (a list holding (1, C, H, W)) finishes like forward()'s
    cloud = crop_scene(0)
    np.testing.assert_array_equal(m.finish(got, inputs, cloud), m.finish(m.forward(inputs), inputs, cloud))


# ---- prediction -----------------------------------------------------------------------------------------
def test_predict_labels_every_point_with_lz_or_non_lz():
    cloud = crop_scene(1)
    m = CENetOrtho(scale="smoke", **TINY)
    pred = m.predict(cloud)
    assert pred.shape == (len(cloud),) and pred.dtype == np.uint8
    assert set(np.unique(pred)) <= {LZ, NON_LZ}


def test_argmax_all_can_emit_unlabeled_as_the_code_does():
    cloud = crop_scene(1)
    for argmax, expected in (("all", {0}), ("lz-nonlz", {LZ})):
        m = CENetOrtho(scale="smoke", argmax=argmax, **TINY)
        with torch.no_grad():  # make the unlabeled output win everywhere, LZ second
            m.model.semantic_output.weight.zero_()
            m.model.semantic_output.bias.copy_(torch.tensor([5.0, 1.0, 0.0]))
        assert set(np.unique(m.predict(cloud))) == expected


def test_ortho_options_pass_through_to_the_projection():
    cloud = crop_scene(2)
    highest = CENetOrtho(scale="smoke", **TINY).prepare(cloud)["proj"]
    lowest = CENetOrtho(scale="smoke", winner="lowest", **TINY).prepare(cloud)["proj"]
    won_high, won_low = cloud.xyz[highest.idx[highest.mask], 2], cloud.xyz[lowest.idx[lowest.mask], 2]
    assert won_high.sum() > won_low.sum()
    metric = CENetOrtho(scale="smoke", ortho_scale="metric", pixel_m=1.5, **TINY).prepare(cloud)["proj"]
    assert metric.pixel_m == (1.5, 1.5) and highest.pixel_m != (1.5, 1.5)
    m = CENetOrtho(scale="smoke", backproject="knn", **TINY)
    assert set(np.unique(m.predict(cloud))) <= {LZ, NON_LZ}
    kitti = CENetOrtho(scale="smoke", normalisation="kitti", **TINY)
    np.testing.assert_allclose(kitti.mean[0], 11.71279, rtol=1e-6)
    with pytest.raises(OptionError, match="cenet-ortho: option 'windth' is unknown; known options: .*width"):
        CENetOrtho(scale="smoke", windth=0.5)
    with pytest.raises(OptionError, match="'normalisation' cannot be 'imagenet'; allowed: 'train', 'kitti', 'aerial'"):
        CENetOrtho(scale="smoke", normalisation="imagenet")
    with pytest.raises(OptionError, match="'backproject' cannot be 'nla'; allowed: 'knn', 'pixel'"):
        CENetSpherical(scale="smoke", backproject="nla")  # FiDNet's, not CENet's


# ---- training -------------------------------------------------------------------------------------------
def _fit_ortho(seed: int = 0, epochs: int = 6, **kw):
    train = [crop_scene(s) for s in range(6)]
    val = [crop_scene(100 + s) for s in range(2)]
    m = CENetOrtho(scale="smoke", seed=seed, epochs=epochs, lr=0.02, **{**TINY, **kw})
    return m, m.fit(train, val, progress=False), val


@pytest.mark.slow
def test_short_training_drives_the_loss_down_and_beats_chance():
    m, report, val = _fit_ortho(epochs=8)
    assert report["epochs"] == 8 and report["train_samples"] == 6 and report["val_samples"] == 2
    assert report["width"] == 0.125 and report["params"] == m.num_params()
    assert 0 <= report["best_epoch"] < 8 and report["seconds"] > 0
    assert report["final_loss"] < report["first_loss"]
    # chance (random labels) gives mIoU about 1/3 here; a trained net separates roofs from ground
    assert report["best_val_miou"] > 0.7
    assert point_miou(m, val) == pytest.approx(report["best_val_miou"], abs=1e-9)


@pytest.mark.slow
def test_training_is_deterministic_under_a_seed():
    a, _, _ = _fit_ortho(seed=5, epochs=2, augment=True)
    b, _, _ = _fit_ortho(seed=5, epochs=2, augment=True, workers=2)  # threads build the same samples
    c, _, _ = _fit_ortho(seed=6, epochs=2, augment=True)
    sa, sb, sc = a.state_dict()["model"], b.state_dict()["model"], c.state_dict()["model"]
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


@pytest.mark.slow
def test_state_dict_round_trip_gives_identical_predictions():
    m, _, val = _fit_ortho(epochs=2)
    buf = io.BytesIO()
    torch.save(m.state_dict(), buf)
    buf.seek(0)
    fresh = CENetOrtho(scale="smoke", seed=99, **TINY)
    fresh.load_state_dict(torch.load(buf, weights_only=True))
    np.testing.assert_array_equal(fresh.mean, m.mean)
    for cloud in val:
        np.testing.assert_array_equal(fresh.predict(cloud), m.predict(cloud))
    wrong_width = CENetOrtho(scale="smoke", **{**TINY, "width": 0.25})
    with pytest.raises(DataError, match="width"):
        wrong_width.load_state_dict(m.state_dict())
    with pytest.raises(DataError):
        fresh.load_state_dict({"format": "something-else"})


def test_fit_resumes_from_its_checkpoint(tmp_path):
    train = [crop_scene(s) for s in range(4)]
    val = [crop_scene(100)]
    a = CENetOrtho(scale="smoke", epochs=2, **TINY)
    a.fit(train, val, progress=False, workdir=tmp_path)
    assert (tmp_path / "cenet-ortho-trainer.pt").exists()
    b = CENetOrtho(scale="smoke", epochs=2, **TINY)
    report = b.fit(train, val, progress=False, workdir=tmp_path)  # finished run: nothing to redo
    assert report["resumed_from"] == 2
    sa, sb = a.state_dict()["model"], b.state_dict()["model"]
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_fit_rejects_unlabelled_clouds():
    cloud = crop_scene(0)
    m = CENetOrtho(scale="smoke", **TINY)
    with pytest.raises(DataError, match="labels"):
        m.fit([cloud.with_fields(labels=None)], [], progress=False)
    with pytest.raises(DataError):
        m.fit([], [], progress=False)


@pytest.mark.slow
def test_spherical_trains_on_raw_scans_with_knn_back_projection():
    train = [scan_scene(s) for s in range(4)]
    val = [scan_scene(100 + s) for s in range(2)]
    m = CENetSpherical(scale="smoke", width=0.125, W=256, batch_size=2, epochs=6, lr=0.02, augment=False)
    assert m.input == "raw-scan"
    x = m.network_inputs(m.prepare(val[0]))[0]
    assert x.shape == (1, 5, 16, 256)
    report = m.fit(train, val, progress=False)
    assert report["best_val_miou"] > 0.7
    pred = m.predict(val[0])
    assert set(np.unique(pred)) <= {LZ, NON_LZ} and len(pred) == len(val[0])


def test_scale_configs():
    for cls in (CENetOrtho, CENetSpherical):
        assert set(cls.SCALES) == {"smoke", "quick", "paper"}
        paper = cls(scale="paper").settings
        assert (paper.width, paper.epochs, paper.batch_size) == (1.0, 100, 6)
        assert (paper.lr, paper.min_lr, paper.cycle_epochs) == (0.01, 1e-4, 50)
        assert paper.lovasz_weight == 1.5 and paper.optimizer == "sgd" and paper.workers == 6
        quick = cls(scale="quick").settings
        assert (quick.width, quick.epochs, quick.batch_size, quick.cycle_epochs) == (0.125, 12, 4, None)
    assert CENetOrtho(scale="paper").settings.size == 300
    assert CENetOrtho(scale="paper").settings.ortho_scale == "minmax"
    quick = CENetOrtho(scale="quick").settings
    assert (quick.optimizer, quick.lr, quick.ortho_scale, quick.pixel_m) == ("adamw", 0.003, "metric", 100.0 / 128)
    s = CENetSpherical(scale="paper")
    assert s._projection_kwargs()["H"] == 16 and s._projection_kwargs()["W"] == 2048
