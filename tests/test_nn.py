"""lzbench.nn: losses against hand computations, schedule values, augmentation, the trainer (resume)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from lzbench.errors import DataError
from lzbench.nn.augment import AugmentConfig, augment_cloud, augment_xyz, drop_points_index
from lzbench.nn.blocks import BasicBlock, BasicConv2d, count_params, make_res_layer, scale_channels
from lzbench.nn.losses import (
    BoundaryLoss,
    SegmentationLoss,
    class_frequencies,
    class_weights,
    lovasz_softmax,
    topk_weighted_cross_entropy,
    weighted_nll,
)
from lzbench.nn.schedulers import FidnetManualSchedule, WarmupCosineRestarts
from lzbench.nn.trainer import TrainConfig, Trainer
from lzbench.types import PointCloud

torch.set_num_threads(1)


# ---- blocks -------------------------------------------------------------------------------------------
def test_block_parameter_counts():
    # conv 3x3 5->64 without bias (2880) + BN (128)
    assert count_params(BasicConv2d(5, 64)) == 2880 + 128
    # two 3x3 128->128 convs + two BNs
    assert count_params(BasicBlock(128, 128)) == 2 * (128 * 128 * 9 + 256)
    # a strided block adds the 1x1 projection + BN
    assert count_params(BasicBlock(128, 128, stride=2)) == 2 * (128 * 128 * 9 + 256) + 128 * 128 + 256
    assert count_params(make_res_layer(128, 128, 3)) == 3 * 2 * (128 * 128 * 9 + 256)
    assert scale_channels(128, 0.25) == 32 and scale_channels(64, 0.01) == 4
    with pytest.raises(ValueError):
        scale_channels(64, 0)


# ---- class weights and cross-entropy ----------------------------------------------------------------
def test_class_weights_reproduce_reference_values():
    # Holyrood-Paradise content 0.0003 / 0.4489 / 0.5508 -> 0 / 2.223 / 1.812 (docs/reference.md §1.5)
    w = class_weights([0.0003, 0.4489, 0.5508])
    assert w[0] == 0.0
    assert w[1].item() == pytest.approx(1 / 0.4499, rel=1e-6)
    assert w[2].item() == pytest.approx(1 / 0.5518, rel=1e-6)
    assert round(w[1].item(), 3) == 2.223 and round(w[2].item(), 3) == 1.812


def test_class_frequencies_counts_points():
    freq = class_frequencies([np.array([0, 1, 1, 2]), np.array([2, 2, 2, 1])])
    np.testing.assert_allclose(freq, [1 / 8, 3 / 8, 4 / 8])
    with pytest.raises(ValueError):
        class_frequencies([np.array([3])])


def test_weighted_nll_by_hand():
    probs = torch.tensor([[0.2, 0.5, 0.3], [0.1, 0.1, 0.8], [0.6, 0.2, 0.2]])
    labels = torch.tensor([1, 2, 0])
    w = torch.tensor([0.0, 2.0, 1.0])
    expected = (2 * -math.log(0.5) + 1 * -math.log(0.8)) / 3.0  # class 0 has weight 0
    assert weighted_nll(probs.log(), labels, w).item() == pytest.approx(expected, rel=1e-6)
    # equals torch's NLLLoss with class weights
    ref = nn.NLLLoss(weight=w)(probs.log(), labels)
    assert weighted_nll(probs.log(), labels, w).item() == pytest.approx(ref.item(), rel=1e-6)
    # all-ignored batch: 0, not NaN
    assert weighted_nll(probs.log(), torch.zeros(3, dtype=torch.long), w).item() == 0.0


def test_topk_cross_entropy_by_hand():
    logits = torch.log(torch.tensor([[0.5, 0.5], [0.9, 0.1], [0.2, 0.8], [0.6, 0.4]]))  # (P, C)
    labels = torch.tensor([0, 1, 1, 0])
    per = -torch.log(torch.tensor([0.5, 0.1, 0.8, 0.6]))
    expected = per.sort(descending=True).values[:2].mean()  # top 50% of 4 pixels
    got = topk_weighted_cross_entropy(logits, labels, torch.ones(2), top_fraction=0.5)
    assert got.item() == pytest.approx(expected.item(), rel=1e-6)


# ---- Lovasz ---------------------------------------------------------------------------------------------
def test_lovasz_softmax_by_hand():
    # 3 pixels, labels 1, 1, 2 (and one ignored pixel that must not matter).
    # class 1: errors .2 .6 .3 -> sorted .6(fg) .3(bg) .2(fg); Jaccard steps .5, 1/6, 1/3 -> 5/12
    # class 2: errors .2 .6 .3 -> sorted .6(bg) .3(fg) .2(bg); Jaccard steps .5, .5, 0 -> 0.45
    probs = torch.tensor([[0.0, 0.8, 0.2], [0.0, 0.4, 0.6], [0.0, 0.3, 0.7], [0.9, 0.05, 0.05]])
    labels = torch.tensor([1, 1, 2, 0])
    p = probs.T.reshape(1, 3, 1, 4)
    lab = labels.reshape(1, 1, 4)
    expected = (5 / 12 + 0.45) / 2
    assert lovasz_softmax(p, lab, ignore=0).item() == pytest.approx(expected, rel=1e-6)
    # a perfect prediction has zero loss
    perfect = torch.nn.functional.one_hot(lab, 3).permute(0, 3, 1, 2).float()
    assert lovasz_softmax(perfect, lab).item() == pytest.approx(0.0, abs=1e-7)
    # nothing but ignored pixels: zero, with a gradient path
    assert lovasz_softmax(p, torch.zeros_like(lab)).item() == 0.0


# ---- boundary loss -------------------------------------------------------------------------------------
def test_boundary_loss_by_hand():
    # 1 x 3 image, labels [0, 1, 1], p0 = [.9, .3, .2]. Boundaries: gt class0 [1,0,0], class1 [0,1,0];
    # pred class0 [.6,.1,0], class1 [0,.6,.1] -> P = 6/7, R = 3/5, BF1 = 12/17 for both -> loss 5/17
    p0 = torch.tensor([0.9, 0.3, 0.2])
    probs = torch.stack([p0, 1 - p0]).reshape(1, 2, 1, 3)
    labels = torch.tensor([[[0, 1, 1]]])
    assert BoundaryLoss()(probs, labels).item() == pytest.approx(5 / 17, rel=1e-5)
    # a prediction equal to the one-hot labels has (almost) no loss
    one_hot = torch.nn.functional.one_hot(labels, 2).permute(0, 3, 1, 2).float()
    assert BoundaryLoss()(one_hot, labels).item() == pytest.approx(0.0, abs=1e-6)


def test_boundary_loss_runs_on_labels_device_and_is_differentiable():
    probs = torch.rand(2, 3, 8, 8, requires_grad=True)
    loss = BoundaryLoss()(torch.softmax(probs, 1), torch.randint(0, 3, (2, 8, 8)))
    loss.backward()
    assert probs.grad is not None and torch.isfinite(probs.grad).all()


def test_segmentation_loss_combines_heads():
    torch.manual_seed(0)
    logits = torch.randn(2, 3, 6, 6)
    labels = torch.randint(0, 3, (2, 6, 6))
    w = torch.tensor([0.0, 1.5, 2.0])
    loss = SegmentationLoss(w, lovasz_weight=1.5)
    single, parts = loss(logits, labels)
    logp = torch.log_softmax(logits, 1)
    probs = logp.exp()
    by_hand = weighted_nll(logp, labels, w) + 1.5 * lovasz_softmax(probs, labels) + BoundaryLoss()(probs, labels)
    assert single.item() == pytest.approx(by_hand.item(), rel=1e-6)
    assert parts["nll"] == pytest.approx(weighted_nll(logp, labels, w).item(), rel=1e-6)
    # aux heads: weight 1 each -> 4 x; weights (0.5, 0, 0) -> 1.5 x
    four, _ = loss((logits, logits, logits, logits), labels)
    assert four.item() == pytest.approx(4 * single.item(), rel=1e-6)
    loss.aux_weights = (0.5, 0.0, 0.0)
    weighted, _ = loss((logits, logits, logits, logits), labels)
    assert weighted.item() == pytest.approx(1.5 * single.item(), rel=1e-6)
    # the reference's clamped log-probabilities agree for ordinary probabilities
    clamped = SegmentationLoss(w, lovasz_weight=1.5, prob_clamp=1e-8)(logits, labels)[0]
    assert clamped.item() == pytest.approx(single.item(), rel=1e-5)


# ---- schedules -----------------------------------------------------------------------------------------
def test_warmup_cosine_matches_the_bell_log():
    # LZ config: 80 iterations / epoch, base 1e-4, peak 1e-2, warm-up 1 epoch, cycle 50 epochs.
    s = WarmupCosineRestarts(1e-4, 1e-2, warmup_steps=80, cycle_steps=4000)
    assert s.lr_at(0) == pytest.approx(1e-4)
    assert s.lr_at(40) == pytest.approx(1e-4 + 0.5 * 0.0099)  # half-way through the warm-up
    assert s.lr_at(80) == pytest.approx(1e-2)  # log: epoch 1 lr 1e-2
    assert s.lr_at(160) == pytest.approx(9.99e-3, abs=5e-6)  # log: epoch 2 9.99e-3
    assert s.lr_at(97 * 80) == pytest.approx(1.91e-4, abs=5e-7)  # log: epoch 97 1.91e-4
    assert s.lr_at(4000) == pytest.approx(1e-4)  # restart at epoch 50
    assert s.lr_at(4000 + 160) == pytest.approx(s.lr_at(160))  # two identical cycles
    # the cosine's midpoint
    assert s.lr_at(80 + 1960) == pytest.approx(1e-4 + 0.5 * 0.0099)


def test_warmup_cosine_t_mult_and_gamma():
    s = WarmupCosineRestarts(0.0, 1.0, warmup_steps=0, cycle_steps=10, t_mult=2, gamma=0.5)
    assert s.lr_at(0) == 1.0 and s.lr_at(10) == 0.5 and s.lr_at(30) == 0.25  # cycles of 10, 20, 40
    assert s.lr_at(20) == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.5)) / 2)
    with pytest.raises(ValueError):
        WarmupCosineRestarts(0.0, 1.0, warmup_steps=10, cycle_steps=10)


def test_fidnet_manual_schedule():
    s = FidnetManualSchedule(steps_per_epoch=10)
    assert s.lr_at(0) == 0.0004 and s.lr_at(19) == 0.0004 and s.lr_at(20) == 0.0008
    assert s.lr_at(8 * 10) == 0.002  # epochs 8-9 hold the peak
    assert s.lr_at(25 * 10) == 0.0002 and s.lr_at(100 * 10) == 0.0002
    stretched = FidnetManualSchedule(steps_per_epoch=10, stretch_to_epochs=13)
    assert stretched.lr_at(4 * 10) == 0.002  # epoch 4 of 13 is epoch 8 of 26


# ---- augmentation --------------------------------------------------------------------------------------
def _cloud(n: int = 500, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    return PointCloud(xyz, intensity=(np.arange(n) / n).astype(np.float32), labels=(np.arange(n) % 3).astype(np.uint8))


def test_augment_single_operations():
    xyz = _cloud().xyz
    only = dict(p_augment=1.0, p_translate=0.0, p_flip=0.0, p_rotate=0.0, drop_max=0.0)
    out, keep = augment_xyz(xyz, np.random.default_rng(1), AugmentConfig(**{**only, "p_flip": 1.0}))
    np.testing.assert_array_equal(out[:, 1], -xyz[:, 1])
    np.testing.assert_array_equal(out[:, [0, 2]], xyz[:, [0, 2]])
    assert len(keep) == len(xyz)
    out, _ = augment_xyz(xyz, np.random.default_rng(2), AugmentConfig(**{**only, "p_rotate": 1.0}))
    np.testing.assert_allclose(np.hypot(out[:, 0], out[:, 1]), np.hypot(xyz[:, 0], xyz[:, 1]), rtol=1e-5)
    np.testing.assert_array_equal(out[:, 2], xyz[:, 2])
    out, _ = augment_xyz(xyz, np.random.default_rng(3), AugmentConfig(**{**only, "p_translate": 1.0}))
    shift = (out.astype(np.float64) - xyz).mean(axis=0)
    np.testing.assert_allclose(out - xyz, np.broadcast_to(shift, xyz.shape), atol=1e-4)
    assert -5 <= shift[0] <= 5 and -3 <= shift[1] <= 3 and -1 <= shift[2] <= 0
    same, keep = augment_xyz(xyz, np.random.default_rng(4), AugmentConfig(p_augment=0.0))
    assert same is xyz and len(keep) == len(xyz)


def test_drop_points_index():
    rng = np.random.default_rng(0)
    exact = drop_points_index(1000, 0.3, rng, with_replacement=False)
    assert len(exact) == 700 and len(np.unique(exact)) == 700
    ref = drop_points_index(1000, 0.3, rng, with_replacement=True)
    assert 700 < len(ref) < 800  # repeats: fewer distinct points go than the fraction says
    assert ref[-1] == 999  # the reference's randint(0, N-1) never drops the last point


def test_augment_cloud_keeps_fields_aligned_and_is_seeded():
    cloud = _cloud(2000)
    cfg = AugmentConfig(p_augment=1.0)
    a = augment_cloud(cloud, np.random.default_rng(7), cfg)
    b = augment_cloud(cloud, np.random.default_rng(7), cfg)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    assert a.xyz.dtype == np.float32 and len(a) < len(cloud)
    original = np.rint(a.intensity * len(cloud)).astype(int)  # intensity carries the point index
    np.testing.assert_array_equal(a.labels, cloud.labels[original])


def test_partial_map_crop_keeps_one_side_of_one_axis():
    cloud = _cloud(4000)
    only = AugmentConfig(p_partial=1.0, partial_keep=(0.4, 0.4), p_augment=0.0)
    sides = set()
    for seed in range(12):
        out = augment_cloud(cloud, np.random.default_rng(seed), only)
        original = np.rint(out.intensity * len(cloud)).astype(int)
        np.testing.assert_array_equal(out.xyz, cloud.xyz[original])  # points kept, not moved
        np.testing.assert_array_equal(out.labels, cloud.labels[original])
        ext = np.ptp(out.xyz[:, :2], axis=0) / np.ptp(cloud.xyz[:, :2], axis=0)
        axis = int(np.argmin(ext))
        assert ext[axis] == pytest.approx(0.4, abs=0.02) and ext[1 - axis] > 0.98
        low = out.xyz[:, axis].min() == cloud.xyz[:, axis].min()
        sides.add((axis, bool(low)))
    assert len(sides) == 4  # both axes, both sides
    # off (the reference's default): the random stream and the result are exactly the reference's
    ref = AugmentConfig(p_augment=1.0)
    a = augment_cloud(cloud, np.random.default_rng(3), ref)
    b = augment_cloud(cloud, np.random.default_rng(3), AugmentConfig(p_augment=1.0, p_partial=0.0))
    np.testing.assert_array_equal(a.xyz, b.xyz)
    both = augment_cloud(cloud, np.random.default_rng(3), AugmentConfig(p_augment=1.0, p_partial=1.0))
    assert len(both) < 0.8 * len(cloud)  # cut, then points dropped as usual


# ---- trainer -------------------------------------------------------------------------------------------
class _PixelNet(nn.Module):
    """A 1x1-conv network: enough to learn a per-pixel rule."""

    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(2, 8, 1), nn.ReLU(), nn.Conv2d(8, 3, 1))

    def forward(self, x):
        return self.body(x)


def _problem(n: int = 8, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 2, 8, 8, generator=g)
    labels = torch.where(x[:, 0] > 0, 1, 2)
    labels[:, 0, 0] = 0  # an ignored pixel
    return x, labels


def _make_batches(x, labels, bs=4):
    def make(epoch: int):
        order = torch.randperm(len(x), generator=torch.Generator().manual_seed(epoch))
        return [(x[order[i : i + bs]], labels[order[i : i + bs]]) for i in range(0, len(x), bs)]

    return make


def _validate(x, labels):
    def validate(model):
        pred = model(x)[:, 1:].argmax(1) + 1
        keep = labels > 0
        ious = [
            ((pred == c) & (labels == c) & keep).sum() / (((pred == c) | (labels == c)) & keep).sum() for c in (1, 2)
        ]
        miou = float(sum(ious) / 2)
        return {"miou": miou, "pixel_miou": miou}

    return validate


def _new_trainer(epochs=4, **kw):
    torch.manual_seed(0)
    settings = {"epochs": epochs, "batch_size": 4, "lr": 0.05, "boundary_weight": 0.0, "seed": 3}
    cfg = TrainConfig(**{**settings, **kw})
    return Trainer(_PixelNet(), cfg, class_weights([0.0, 0.5, 0.5]))


def test_trainer_learns_and_reports():
    x, labels = _problem()
    trainer = _new_trainer(epochs=20)
    report = trainer.fit(_make_batches(x, labels), _validate(x, labels), progress=False)
    losses = [h["loss"] for h in report["history"]]
    assert losses[-1] < 0.5 * losses[0]
    assert report["best_val_miou"] > 0.9
    assert report["steps"] == 40 and report["steps_per_epoch"] == 2
    assert report["device"] == "cpu" and report["amp"] is False
    assert not trainer.model.training  # left in eval mode, holding the best state


def test_trainer_selects_on_point_or_pixel():
    x, labels = _problem()
    scripted = {"point": [0.5, 0.9, 0.7], "pixel": [0.9, 0.5, 0.6]}
    for select_on, best in (("point", 1), ("pixel", 0)):
        trainer = _new_trainer(epochs=3, select_on=select_on)
        snapshots: list[dict] = []

        def validate(model, snapshots=snapshots):
            e = len(snapshots)
            snapshots.append({k: v.clone() for k, v in model.state_dict().items()})
            return {"miou": scripted["point"][e], "pixel_miou": scripted["pixel"][e]}

        report = trainer.fit(_make_batches(x, labels), validate, progress=False)
        assert report["best_epoch"] == best
        for k, v in trainer.model.state_dict().items():
            assert torch.equal(v, snapshots[best][k])


def test_trainer_keeps_the_last_epoch_when_asked():
    x, labels = _problem()
    for keep, kept in (("best", 1), ("last", 2)):
        trainer = _new_trainer(epochs=3, keep=keep)
        snapshots: list[dict] = []

        def validate(model, snapshots=snapshots):
            snapshots.append({k: v.clone() for k, v in model.state_dict().items()})
            return {"miou": [0.5, 0.9, 0.7][len(snapshots) - 1], "pixel_miou": 0.0}

        report = trainer.fit(_make_batches(x, labels), validate, progress=False)
        assert report["best_epoch"] == 1 and report["keep"] == keep  # the curve is the same either way
        # the record says which epoch's weights it holds, and that epoch's held-out score
        assert report["kept_epoch"] == kept and report["kept_val_miou"] == [0.5, 0.9, 0.7][kept]
        for k, v in trainer.model.state_dict().items():
            assert torch.equal(v, snapshots[kept][k])
    with pytest.raises(ValueError, match="keep"):
        TrainConfig(epochs=1, batch_size=1, lr=0.1, keep="first")


def test_trainer_resume_reproduces_an_uninterrupted_run(tmp_path):
    x, labels = _problem()
    full = _new_trainer()
    full.fit(_make_batches(x, labels), _validate(x, labels), progress=False)

    make = _make_batches(x, labels)

    def interrupted(epoch):
        if epoch == 2:
            raise KeyboardInterrupt
        return make(epoch)

    ckpt = tmp_path / "run.pt"
    first = _new_trainer()
    with pytest.raises(KeyboardInterrupt):
        first.fit(interrupted, _validate(x, labels), checkpoint=ckpt, progress=False)
    state = torch.load(ckpt, weights_only=True)
    assert state["epoch"] == 1 and state["seed"] == 3 and state["config"]["lr"] == 0.05

    second = _new_trainer()
    report = second.fit(make, _validate(x, labels), checkpoint=ckpt, progress=False)
    assert report["resumed_from"] == 2 and len(report["history"]) == 4
    for k, v in full.model.state_dict().items():
        assert torch.equal(v, second.model.state_dict()[k]), k

    other = _new_trainer(lr=0.01)  # different settings must not silently continue this run
    with pytest.raises(DataError, match="lr"):
        other.fit(make, _validate(x, labels), checkpoint=ckpt, progress=False)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DataError):
        _new_trainer().fit(make, _validate(x, labels), checkpoint=tmp_path / "junk.pt", progress=False)


def test_trainer_is_deterministic_and_accepts_a_custom_loss():
    x, labels = _problem()
    a, b = _new_trainer(epochs=2), _new_trainer(epochs=2)
    for t in (a, b):
        t.fit(_make_batches(x, labels), None, progress=False)
    for k, v in a.model.state_dict().items():
        assert torch.equal(v, b.model.state_dict()[k])
    calls = []

    def loss_fn(outputs, target, *extras):
        calls.append(len(extras))
        return nn.functional.cross_entropy(outputs, target)

    cfg = TrainConfig(epochs=1, batch_size=4, lr=0.01, optimizer="adamw", schedule="fidnet-manual")
    t = Trainer(_PixelNet(), cfg, torch.ones(3), loss_fn=loss_fn)
    t.fit(lambda e: [(x[:4], labels[:4], torch.ones(4))], None, progress=False)
    assert calls == [1]
    assert t.optimizer.param_groups[0]["lr"] == pytest.approx(0.01 * 0.0004 / 0.002)


def test_train_config_rejects_unknown_names():
    with pytest.raises(ValueError):
        TrainConfig(epochs=1, batch_size=1, lr=0.1, optimizer="adam")
    with pytest.raises(ValueError):
        TrainConfig(epochs=1, batch_size=1, lr=0.1, select_on="voxel")
