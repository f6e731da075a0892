"""FiDNet: exact architecture, ONNX export, prediction stages and a short training run on a
hand-made raw scan whose answer is known (ground below the sensor is LZ, a surrounding wall is not)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lzbench.methods.fidnet import FiDLoss, FiDNet, FiDNetwork, argmax_lz, pixel_labels

from lzbench.errors import DataError, OptionError
from lzbench.registry import create_method, get_method_class
from lzbench.types import LZ, NON_LZ, PointCloud

torch.set_num_threads(1)


def ring_scan(seed: int, azimuths: int = 1024, height: float = 5.0, wall: float = 30.0) -> PointCloud:
    """A VLP-16-like scan (16 rows, +-15 deg) of flat ground `height` m below the sensor (LZ) and a
    cylindrical wall of radius `wall` m around it (non-LZ): rays hit whichever comes first."""
    rng = np.random.default_rng(seed)
    elev = np.radians(np.linspace(-14.5, 14.5, 16))
    az = rng.uniform(-np.pi, np.pi) + np.linspace(0, 2 * np.pi, azimuths, endpoint=False)
    e, a = np.meshgrid(elev, az, indexing="ij")
    e, a = e.ravel(), a.ravel()
    t_wall = wall / np.cos(e)
    t_ground = np.where(e < 0, height / np.maximum(-np.sin(e), 1e-9), np.inf)
    ground = t_ground < t_wall
    t = np.minimum(t_ground, t_wall) * (1 + rng.normal(0, 0.002, len(e)))
    xyz = np.stack([t * np.cos(e) * np.cos(a), t * np.cos(e) * np.sin(a), t * np.sin(e)], axis=1)
    labels = np.where(ground, LZ, NON_LZ).astype(np.uint8)
    intensity = rng.uniform(0, 1, len(e)).astype(np.float32)
    return PointCloud(xyz.astype(np.float32), intensity=intensity, labels=labels)


def test_reference_parameter_counts():
    # CENet's 5-channel "fid" net, nc = 3, no aux heads: the count the benchmark fixes (docs/reference.md §3b)
    assert sum(p.numel() for p in FiDNetwork().parameters()) == 6_050_627
    assert sum(p.numel() for p in FiDNetwork(n_classes=20).parameters()) == 6_052_820
    assert FiDNet.reference_params == 6_050_627
    assert get_method_class("fidnet") is FiDNet and FiDNet.input == "raw-scan"


def test_width_scales_channels_and_keeps_the_output_shape():
    small = FiDNetwork(width=0.125)
    n_small = sum(p.numel() for p in small.parameters())
    assert 6_050_627 / 80 < n_small < 6_050_627 / 40  # conv weights scale with width^2
    out = small.eval()(torch.zeros(1, 5, 16, 64))
    assert out.shape == (1, 3, 16, 64)
    aux = FiDNetwork(width=0.125, aux=True).train()(torch.zeros(2, 5, 16, 64))
    assert len(aux) == 4 and all(o.shape == (2, 3, 16, 64) for o in aux)


def test_options_take_the_sensor_geometry_unless_given():
    vlp = FiDNet(scale="smoke")
    assert vlp.image_size == (16, 2048) and vlp.config()["fov_h"] == 360.0
    avia = FiDNet(scale="smoke", sensor="avia", W=100)
    assert avia.image_size == (96, 100) and avia.settings.fov_up == 38.6
    assert FiDNet(scale="quick").settings.norm == "train" and FiDNet(scale="paper").settings.norm == "kitti"
    with pytest.raises(OptionError, match="fidnet: option 'sensor' cannot be 'hdl64'; allowed: 'vlp16', 'avia'"):
        FiDNet(scale="smoke", sensor="hdl64")
    with pytest.raises(OptionError, match="fidnet: option 'epochs' must be an int, got 1.5"):
        FiDNet(scale="smoke", epochs=1.5)


def test_same_seed_same_weights_other_seed_other_weights():
    a, b, c = (FiDNet(scale="smoke", seed=s) for s in (3, 3, 4))
    wa, wb, wc = (next(m.network().parameters()).detach() for m in (a, b, c))
    assert torch.equal(wa, wb) and not torch.equal(wa, wc)


def test_onnx_export_matches_torch(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    method = FiDNet(scale="smoke", seed=0)
    net = method.network().eval()
    cloud = ring_scan(0, azimuths=512)
    (image,) = method.network_inputs(method.prepare(cloud))
    assert image.shape == (1, 5, 16, 2048)
    path = tmp_path / "fidnet.onnx"
    torch.onnx.export(
        net,
        (torch.from_numpy(image),),
        str(path),
        opset_version=17,
        dynamo=False,
        input_names=["image"],
        output_names=["logits"],
    )
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"image": image})[0]
    want = method.forward(method.prepare(cloud))
    assert got.shape == (1, 3, 16, 2048)
    np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-4)


def test_finish_never_outputs_unlabeled_and_follows_the_scores():
    method = FiDNet(scale="smoke")
    cloud = ring_scan(1, azimuths=256)
    inputs = method.prepare(cloud)
    scores = np.zeros((1, 3, 16, 2048), np.float32)
    scores[0, 0] = 10.0  # class 0 ("empty pixel") dominates everywhere: still a real label comes out
    scores[0, 1] = 1.0
    assert set(np.unique(method.finish(scores, inputs, cloud))) == {LZ}
    scores[0, 2] = 2.0
    assert set(np.unique(method.finish(scores, inputs, cloud))) == {NON_LZ}
    assert argmax_lz(np.array([[[9.0]], [[1.0]], [[0.5]]])).item() == LZ


def test_pixel_labels_take_the_winning_points_label():
    idx = np.array([[0, -1], [2, 1]])
    assert pixel_labels(np.array([1, 2, 2]), idx).tolist() == [[1, 0], [2, 2]]


def test_fid_loss_ignores_unlabeled_pixels():
    loss = FiDLoss(torch.tensor([0.0, 1.0, 1.0]))
    logits = torch.randn(1, 3, 4, 4)
    labels = torch.zeros(1, 4, 4, dtype=torch.long)
    total, _ = loss(logits, labels, torch.ones(1, 4, 4))
    assert float(total) == 0.0
    labels[0, 0, 0] = 1
    assert float(loss(logits, labels, torch.ones(1, 4, 4))[0]) > 0


def test_fit_rejects_unlabelled_scans():
    method = FiDNet(scale="smoke")
    cloud = ring_scan(0, azimuths=64)
    with pytest.raises(DataError):
        method.fit([cloud.with_fields(labels=None)], [cloud], progress=False)


@pytest.mark.slow
def test_short_training_learns_the_scene_and_is_deterministic():
    train = [ring_scan(s) for s in range(4)]
    val = [ring_scan(10)]
    runs = []
    for _ in range(2):
        method = create_method("fidnet", scale="smoke", seed=0, epochs=6, batch_size=2, lr=0.01)
        report = method.fit(train, val, progress=False)
        runs.append((method, report))
    (method, report), (_, again) = runs
    assert report["final_loss"] < 0.7 * report["first_loss"]
    assert report["best_val_miou"] > 0.8  # chance (a constant label) gives at most ~0.4
    assert report["best_val_miou"] == again["best_val_miou"]
    assert report["params"] == method.num_params() and report["train_samples"] == 4
    pred = method.predict(val[0])
    assert pred.dtype == np.uint8 and set(np.unique(pred)) <= {LZ, NON_LZ}
    assert (pred == val[0].labels).mean() > 0.9
