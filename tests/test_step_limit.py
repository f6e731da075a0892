"""`max_steps`, the cost estimate and streamed fitting (issue 18: the paper configuration must run)."""

from __future__ import annotations

import gc
import weakref
from collections.abc import Sequence

import numpy as np
import pytest
import torch

from lzbench.errors import OptionError
from lzbench.nn.losses import class_weights
from lzbench.nn.trainer import TrainConfig, Trainer, estimate_line
from lzbench.registry import create_method
from lzbench.runner.fit import BuiltMethod, FitRunner
from lzbench.scales import get_scale
from lzbench.types import PointCloud
from tests.test_cenet import TINY, crop_scene
from tests.test_nn import _make_batches, _PixelNet, _problem, _validate


def _trainer(log, **kw) -> Trainer:
    torch.manual_seed(0)
    settings = {"epochs": 3, "batch_size": 4, "lr": 0.05, "boundary_weight": 0.0, "seed": 3}
    return Trainer(_PixelNet(), TrainConfig(**{**settings, **kw}), class_weights([0.0, 0.5, 0.5]), log=log)


def test_max_steps_stops_mid_epoch_and_says_so():
    x, labels = _problem(n=16)  # 4 batches an epoch, 12 steps in all
    logged: list[str] = []
    report = _trainer(logged.append, max_steps=5).fit(_make_batches(x, labels), _validate(x, labels), progress=False)
    assert report["steps"] == 5 and report["cut_short"] is True and report["max_steps"] == 5
    hist = report["history"]
    assert [h["epoch"] for h in hist] == [0, 1] and hist[-1]["cut_short"] and "val_miou" not in hist[-1]
    assert "val_miou" in hist[0]  # the whole first epoch was validated as usual
    assert any("stopped after 5 steps" in line for line in logged)


def test_a_cut_run_is_the_start_of_the_full_one():
    x, labels = _problem(n=16)
    full = _trainer(lambda m: None, epochs=1)
    full.fit(_make_batches(x, labels), None, progress=False)
    cut = _trainer(lambda m: None, epochs=1, max_steps=4)  # the limit falls on the end of the run
    report = cut.fit(_make_batches(x, labels), None, progress=False)
    assert report["cut_short"] is False and report["steps"] == 4
    for a, b in zip(full.model.state_dict().values(), cut.model.state_dict().values()):
        assert torch.equal(a, b)


def test_the_estimate_is_logged_before_training_goes_on():
    x, labels = _problem(n=16)
    logged: list[str] = []
    seen_at: list[int] = []
    make = _make_batches(x, labels)

    def batches(epoch):  # notes how many lines were logged when each batch was asked for
        for b in make(epoch):
            seen_at.append(len(logged))
            yield b

    trainer = _trainer(logged.append, epochs=2)
    trainer.config.steps_per_epoch = 4
    report = trainer.fit(batches, None, progress=False)
    estimates = [line for line in logged if line.startswith("train: estimated")]
    assert len(estimates) == 1 and "8 steps (2 epochs)" in estimates[0] and "on cpu" in estimates[0]
    assert seen_at[2] == 0 and seen_at[3] == 1  # logged after step 3, before step 4
    assert report["estimated_seconds"] == pytest.approx(8 * report["step_seconds"])


def test_a_long_cpu_estimate_says_it_is_gpu_work():
    short = estimate_line(100, 1.0, torch.device("cpu"), 1)
    assert "GPU work" not in short and "1 min 40 s" in short
    long = estimate_line(48_000, 1.0, torch.device("cpu"), 100)
    assert "13 h 20 min" in long and "GPU work" in long and "--device cuda" in long and "torchrun" in long
    assert "GPU work" not in estimate_line(48_000, 1.0, torch.device("cuda"), 100)


def test_channels_last_trains_on_cpu_too():
    x, labels = _problem(n=8)
    report = _trainer(lambda m: None, epochs=1, channels_last=True).fit(_make_batches(x, labels), None, progress=False)
    assert report["channels_last"] is True and report["steps"] == 2
    assert _trainer(lambda m: None, epochs=1).channels_last is False  # CPU default: off


def test_micro_batches_accumulate_the_whole_batch_gradient():
    x, labels = _problem(n=6)
    per_sample_mean = lambda out, y: torch.nn.functional.cross_entropy(out, y)  # noqa: E731  # equal shares

    def one_step(micro: int | None) -> list[torch.Tensor]:
        torch.manual_seed(0)
        cfg = TrainConfig(epochs=1, batch_size=6, lr=0.1, micro_batch=micro)
        t = Trainer(_PixelNet(), cfg, torch.ones(3), loss_fn=per_sample_mean)
        loss, _ = t.train_step(x, labels)
        assert np.isfinite(loss)
        return [p.detach().clone() for p in t.model.parameters()]

    whole, sliced, odd = one_step(None), one_step(2), one_step(4)  # 3 x 2, and 4 + 2 (shares 4/6, 2/6)
    for a, b, c in zip(whole, sliced, odd):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(a, c, rtol=1e-5, atol=1e-6)
    assert all(torch.equal(a, b) for a, b in zip(whole, one_step(6)))  # >= the batch: as before
    with pytest.raises(ValueError, match="micro_batch"):
        TrainConfig(epochs=1, batch_size=6, lr=0.1, micro_batch=0)


@pytest.mark.parametrize("name", ["cenet-ortho", "cenet-spherical", "fidnet", "convpoint"])
def test_every_learned_method_takes_max_steps(name):
    m = create_method(name, scale="smoke", max_steps=2)
    assert m.settings.max_steps == 2 and m.config()["max_steps"] == 2
    assert "max_steps" not in create_method(name, scale="smoke").config()  # full runs keep their keys
    with pytest.raises(OptionError, match="max_steps"):
        create_method(name, scale="smoke", max_steps=0)


def test_micro_batch_is_a_method_option():
    assert create_method("cenet-ortho", scale="smoke", micro_batch=2).config()["micro_batch"] == 2
    assert "micro_batch" not in create_method("cenet-ortho", scale="smoke").config()  # keys kept
    with pytest.raises(OptionError, match="micro_batch"):
        create_method("cenet-ortho", scale="smoke", micro_batch=0)
    with pytest.raises(OptionError, match="'micro_batch' is not supported"):
        create_method("convpoint", scale="smoke", micro_batch=2)


class CountingClouds(Sequence[PointCloud]):
    """Clouds made on access; counts how many are alive at once (the most, over the run)."""

    def __init__(self, clouds: list[PointCloud]):
        self.clouds, self.live, self.most = clouds, 0, 0

    def __len__(self) -> int:
        return len(self.clouds)

    def _gone(self) -> None:
        self.live -= 1

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            raise AssertionError("sliced: a list of clouds would be made")
        c = self.clouds[i]
        out = PointCloud(c.xyz.copy(), intensity=c.intensity.copy(), labels=c.labels.copy(), origin=c.origin)
        self.live += 1
        self.most = max(self.most, self.live)
        weakref.finalize(out, self._gone)
        return out


def test_cenet_fits_a_streamed_split_one_batch_at_a_time():
    train = CountingClouds([crop_scene(i) for i in range(8)])
    val = CountingClouds([crop_scene(100 + i) for i in range(3)])
    m = create_method("cenet-ortho", scale="smoke", **{**TINY, "augment": True}, epochs=2, max_steps=3)
    report = m.fit(train, val, progress=False)
    gc.collect()
    assert report["steps"] == 3 and report["cut_short"] is True
    assert train.most <= TINY["batch_size"] + 1 and val.most <= TINY["batch_size"] + 1
    assert train.live == 0 and val.live == 0


def test_convpoint_fits_a_streamed_split_one_crop_at_a_time():
    from tests.test_convpoint import rough_and_flat_crop

    def crop(seed: int) -> PointCloud:
        c = rough_and_flat_crop(seed)
        return c.with_fields(intensity=np.zeros(len(c), np.float32))

    train = CountingClouds([crop(i) for i in range(6)])
    val = CountingClouds([crop(100 + i) for i in range(3)])
    m = create_method("convpoint", scale="smoke", seed=0, max_steps=2)
    report = m.fit(train, val, progress=False)
    gc.collect()
    assert report["steps"] == 2 and report["cut_short"] is True and report["train_samples"] == 6
    assert train.most <= 2 and val.most == 0  # the crop drawn from, and the one before it
    assert train.live == 0


def test_fit_runner_records_the_cut_in_the_fit_report(tmp_path):
    m = create_method("cenet-ortho", scale="smoke", **TINY, max_steps=2)
    built = BuiltMethod(m, {"name": "toy"}, get_scale("smoke"), 0, "k" * 20)
    clouds = [crop_scene(i) for i in range(6)]
    fit = FitRunner(tmp_path, progress=False).run(built, clouds, clouds[:2])
    assert fit["cut_short"] is True and fit["steps"] == 2 and fit["step_seconds"] > 0
    assert np.isfinite(fit["final_loss"])
