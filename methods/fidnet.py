"""FiDNet on the 16 x 2048 spherical image of raw scans (docs/reference.md §3), our own code.

The image is the dataset sensor's (`lzbench.pipeline.spherical.sensor_settings`): the VLP-16's
16 x 2048, the Livox Avia's 96 x 88 cone, or the ALS scanner's 8 x 1280 nadir image (one row per
scan line); its size is fixed at every scale.

Which FiDNet. Two exist (docs/reference.md §3): the original IROS'21 repository (8 input channels with
surface normals, 1x1 stem/head convs with bias, logits) and CENet's ``pipeline: "fid"`` port
(5 channels range, x, y, z, intensity, normalised as CENet's; 1x1 ``BasicConv2d`` stem and head
without bias; optional auxiliary heads). We build **CENet's 5-channel "fid" variant** with nc = 3
and no auxiliary heads: it is the one the LZ authors' CENet fork can run, the one whose parameter
count the benchmark fixes (6,050,627), and it reads the same 5-channel image as `cenet-spherical`,
so the two raw-scan baselines differ only in their network.

Architecture (reference width, ``width=1``): stem of four 1x1 ``BasicConv2d`` 5 -> 64 -> 128 -> 256
-> 512; ResNet-34 "point" encoder of BasicBlocks [3, 4, 6, 3] at 128 channels, strides 1, 2, 2, 2
(layer1's first block maps 512 -> 128 with a 3x3 conv and a 1x1 projection of the identity); the
fully-interpolation decoding head concatenates the stem output, x_1 and the bilinearly upsampled
(align_corners=True) x_2, x_3, x_4 (512 + 4 * 128 = 1024 channels) and maps them by 1x1
``BasicConv2d`` 1024 -> 512 -> 128 and a 1x1 conv with bias to nc. LeakyReLU throughout (the
activation both FiDNets use). ``width`` scales every channel count by one factor for CPU presets.

Departures, each documented where it happens:

* The reference nets end in a softmax; ours return logits (the shared losses softmax them; the
  loss is the same function). Predictions take the argmax over classes 1..2 only: the class-0
  ("unlabeled", i.e. empty pixel) output is kept for the parameter count and for training, but a
  point is always labelled LZ or non-LZ.
* Training follows the original FiDNet recipe (``recipe="fid"``, default): AdamW, weight decay
  0.005, the reference's manual learning-rate table, weighted CE + 3 x Lovasz, no boundary loss,
  random sign flips of x and y and a random horizontal roll of the image. ``recipe="cenet"`` trains
  it as CENet's fid pipeline would: SGD with warm-up and cosine restarts, CE + Lovasz + boundary.
  The FiD recipe's range-weighted top-15 % pixel CE is not part of the shared trainer's loss; plain
  weighted CE is used (noted as a departure).
* Normalisation statistics: ``norm="kitti"`` (default) uses CENet's SemanticKITTI means/stds, as the
  reference configs do; ``norm="train"`` computes them from the training split. On an ALS dataset
  the runner's options (`FiDNet.options_for_dataset`) take ``norm="train"`` at every scale: KITTI's
  statistics (range 12 +- 12 m, z -1 +- 0.9 m) put an airborne scan at 400-600 m some 30 standard
  deviations out in range and hundreds in z (measured at smoke: the network then predicts LZ
  everywhere, mIoU 0.15); an option given explicitly still wins.
* Back-projection: FiDNet's nearest label assignment (``backproject="nla"``, its default
  ``if_KNN=2``); ``"knn"`` is the RangeNet++ KNN (FiD's ``if_KNN=1``: knn 5, search 5, cutoff 1).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from lzbench.methods.lz_scores import agree, knn_scores, lz_probability, nla_scores
from torch import nn

from lzbench.method import LearnedOptions, Method, MethodOptions, check_training_clouds, evenly_spaced
from lzbench.metrics import ConfusionMatrix
from lzbench.nn.blocks import BasicConv2d, count_params, make_res_layer, scale_channels, upsample_to
from lzbench.pipeline.ortho import KITTI_MEAN, KITTI_STD, channel_stats, normalise
from lzbench.pipeline.spherical import knn_backproject, nla_backproject, project_spherical, sensor_settings
from lzbench.registry import register_method
from lzbench.types import NON_LZ, UNLABELED, PointCloud

N_CLASSES = 3  # unlabeled (empty pixel), LZ, non-LZ: the reference keeps class 0 as an output

# FiD `utils.py` get_lr_manually_1: one value per 2 epochs (26 epochs in all).
FID_LR_TABLE = (0.0004, 0.0008, 0.0012, 0.0016, 0.002, 0.0016, 0.0012, 0.0008, 0.0012, 0.0006, 0.0008, 0.0004, 0.0002)


@dataclass(frozen=True)
class FiDNetOptions(LearnedOptions):
    """FiDNet's options (module docstring); the defaults are the paper's configuration."""

    recipe: Literal["fid", "cenet"] = "fid"
    lr: float | None = None  # None: the recipe's (FiD: the manual table's peak 0.002; CENet: max lr 0.01)
    weight_decay: float | None = None  # None: FiD 0.005, CENet 1e-4
    sensor: Literal["vlp16", "avia", "als"] = "vlp16"  # lzbench.pipeline.spherical.SENSOR_FOV
    norm: Literal["kitti", "train"] = "kitti"
    activation: Literal["hardswish", "leakyrelu", "relu", "silu"] = "leakyrelu"  # lzbench.nn.blocks.ACTIVATIONS
    aux: bool = False
    backproject: Literal["nla", "knn"] = "nla"
    select_on: Literal["point", "pixel"] = "point"  # pixel: the reference's 2-D validation mIoU
    augment: bool = True
    # reference width and 100 epochs (the paper trains every method for the same 100 epochs,
    # Section IV-A), FiD's batch 2, every scan of the split
    width: float = 1.0
    epochs: int = 100
    batch_size: int = 2
    max_train_scans: int | None = None
    max_val_scans: int | None = None
    H: int | None = None  # H .. fov_h: None takes the sensor's value
    W: int | None = None
    fov_up: float | None = None
    fov_down: float | None = None
    fov_h: float | None = None

    def complete(self, method: str) -> FiDNetOptions:
        super().complete(method)
        # the projection is fixed at construction, so the sensor's geometry is part of config()
        # (its image kind follows from `sensor` alone: see FiDNet._project)
        geometry = sensor_settings(self.sensor)
        return replace(self, **{k: v for k, v in geometry.items() if k != "image" and getattr(self, k) is None})


class FiDNetwork(nn.Module):
    """CENet's 5-channel FiDNet (module docstring); forward returns logits (B, nc, H, W).

    With ``aux=True`` and in training mode it returns ``(main, aux_2, aux_3, aux_4)``, the auxiliary
    heads being 1x1 convs on the upsampled x_2..x_4 (CENet's optional heads); at ``width=1``,
    ``in_channels=5``, ``n_classes=3``, ``aux=False`` it has exactly 6,050,627 parameters.
    """

    def __init__(
        self,
        n_classes: int = N_CLASSES,
        in_channels: int = 5,
        width: float = 1.0,
        activation: str = "leakyrelu",
        aux: bool = False,
    ):
        super().__init__()
        c = [scale_channels(n, width) for n in (64, 128, 256, 512)]
        mid = scale_channels(128, width)
        head = scale_channels(512, width)

        def pointwise(i: int, o: int) -> BasicConv2d:
            return BasicConv2d(i, o, kernel_size=1, padding=0, activation=activation)

        self.stem = nn.Sequential(
            pointwise(in_channels, c[0]), pointwise(c[0], c[1]), pointwise(c[1], c[2]), pointwise(c[2], c[3])
        )
        self.layer1 = make_res_layer(c[3], mid, 3, stride=1, activation=activation)
        self.layer2 = make_res_layer(mid, mid, 4, stride=2, activation=activation)
        self.layer3 = make_res_layer(mid, mid, 6, stride=2, activation=activation)
        self.layer4 = make_res_layer(mid, mid, 3, stride=2, activation=activation)
        self.conv_1 = pointwise(c[3] + 4 * mid, head)
        self.conv_2 = pointwise(head, mid)
        self.semantic_output = nn.Conv2d(mid, n_classes, 1)
        self.aux = aux
        if aux:
            self.aux_heads = nn.ModuleList(nn.Conv2d(mid, n_classes, 1) for _ in range(3))

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        size = (int(x.shape[2]), int(x.shape[3]))
        x = self.stem(x)
        x_1 = self.layer1(x)
        x_2 = self.layer2(x_1)
        x_3 = self.layer3(x_2)
        x_4 = self.layer4(x_3)
        ups = [upsample_to(t, size) for t in (x_2, x_3, x_4)]
        out = self.semantic_output(self.conv_2(self.conv_1(torch.cat([x, x_1, *ups], dim=1))))
        if self.aux and self.training:
            return (out, *(h(u) for h, u in zip(self.aux_heads, ups)))
        return out


class FiDLoss(nn.Module):
    """FiDNet's training loss (docs/reference.md §3a): the top 15 % of the per-pixel weighted CE, each
    pixel weighted by mask * range / 100, plus 3 x Lovasz-softmax (class 0 ignored); auxiliary
    heads, when present, get the same loss with weight 1."""

    def __init__(self, class_weights: torch.Tensor, lovasz_weight: float = 3.0, top_fraction: float = 0.15):
        super().__init__()
        self.register_buffer("class_weights", torch.as_tensor(class_weights, dtype=torch.float32))
        self.lovasz_weight, self.top_fraction = float(lovasz_weight), float(top_fraction)

    def forward(
        self, outputs, labels: torch.Tensor, pixel_weights: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float]]:
        from lzbench.nn.losses import lovasz_softmax, topk_weighted_cross_entropy

        heads = [outputs] if isinstance(outputs, torch.Tensor) else list(outputs)
        total = heads[0].new_zeros((), dtype=torch.float32)
        parts = {"ce": 0.0, "lovasz": 0.0}
        for logits in heads:
            ce = topk_weighted_cross_entropy(logits, labels, self.class_weights, pixel_weights, self.top_fraction)
            lov = lovasz_softmax(torch.softmax(logits.float(), dim=1), labels, ignore=UNLABELED)
            total = total + ce + self.lovasz_weight * lov
            parts["ce"] += float(ce.detach())
            parts["lovasz"] += float(lov.detach())
        return total, parts


def pixel_labels(labels: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(H, W) int64 label of each pixel's winning point, 0 where the pixel is empty."""
    lab = np.zeros(idx.shape, np.int64)
    filled = idx >= 0
    lab[filled] = labels[idx[filled]]
    return lab


def argmax_lz(scores: np.ndarray) -> np.ndarray:
    """Per-pixel label in {1, 2} from (nc, H, W) scores: argmax over classes 1..2 only."""
    return (np.argmax(scores[1:3], axis=0) + 1).astype(np.int64)


@register_method("fidnet")
class FiDNet(Method):
    """FiDNet (CENet's 5-channel "fid" variant, nc = 3, no aux heads) on raw-scan range images."""

    input: ClassVar[str] = "raw-scan"
    reference_params: ClassVar[int] = 6_050_627
    learned: ClassVar[bool] = True
    distributed: ClassVar[bool] = True  # trains with lzbench.nn.Trainer
    description: ClassVar[str] = (
        "FiDNet: ResNet-34 point encoder + fully-interpolation decoding on the "
        "16 x 2048 spherical image (the Avia's cone, the ALS nadir image), nearest label assignment back to points"
    )

    Options: ClassVar[type[MethodOptions]] = FiDNetOptions
    # `quick` and `smoke` reduce the width so a run fits 2 CPU cores (one batch-2 step at width 0.125
    # costs ~2 CPU-seconds: every layer before layer2 runs at the full 32,768 pixels); the image stays
    # 16 x 2048 (the network's input is fixed).
    SCALES: ClassVar[dict[str, dict[str, Any]]] = {
        # smoke: 48 steps at a raised rate, so the regression gate sees a net that beats a constant predictor
        "smoke": {
            "width": 0.0625,
            "epochs": 24,
            "batch_size": 2,
            "max_train_scans": 4,
            "max_val_scans": 2,
            "lr": 0.008,
        },
        # CPU preset: every quick raw scan of the split (24), 12 epochs, statistics of the training
        # images (the code's KITTI values scale aerial ranges and heights badly; docs/perf/scale-presets.md)
        "quick": {
            "width": 0.125,
            "epochs": 12,
            "batch_size": 2,
            "max_train_scans": 24,
            "max_val_scans": 4,
            "norm": "train",
            "max_samples": 480,  # the quick training budget (~75 s on 2 cores: docs/perf/training-budget.md)
        },
        "paper": {},  # the defaults
    }
    settings: FiDNetOptions

    @classmethod
    def options_for_dataset(cls, card: dict[str, Any]) -> dict[str, Any]:
        """The image of the dataset's sensor (VLP-16 rings, the Livox Avia cone, the ALS nadir image);
        for the ALS scanner also the training split's statistics (module docstring)."""
        from lzbench.pipeline.spherical import sensor_option

        option = sensor_option(card)
        if option.get("sensor") == "als":
            option["norm"] = "train"
        return option

    def __init__(self, scale: str = "quick", seed: int = 0, device: str = "cpu", **config: Any):
        super().__init__(scale=scale, seed=seed, device=device, **config)
        # Checkpoints have always recorded every resolved option here (init.options), not only those given.
        self.options = self.settings.as_dict()
        o = self.settings
        self.mean = KITTI_MEAN.copy()
        self.std = KITTI_STD.copy()
        torch.manual_seed(self.seed)  # deterministic initial weights
        self.model = FiDNetwork(N_CLASSES, 5, float(o.width), o.activation, bool(o.aux)).to(device)
        self.model.eval()

    # ---- description -------------------------------------------------------------------------
    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.settings.H), int(self.settings.W)

    def network(self) -> nn.Module:
        """The inference network: (1, 5, H, W) normalised image -> (1, 3, H, W) logits (aux off)."""
        return self.model

    def num_params(self) -> int:
        return count_params(self.model)

    # ---- prediction --------------------------------------------------------------------------
    def _project(self, xyz: np.ndarray, intensity: np.ndarray | None):
        o = self.settings
        return project_spherical(
            xyz,
            intensity,
            H=int(o.H),
            W=int(o.W),
            fov_up=float(o.fov_up),
            fov_down=float(o.fov_down),
            fov_h=float(o.fov_h),
            image=sensor_settings(o.sensor)["image"],
        )

    def prepare(self, cloud: PointCloud) -> dict[str, Any]:
        proj = self._project(cloud.xyz, cloud.intensity)
        image = normalise(proj.image, proj.mask, self.mean, self.std).astype(np.float32)
        return {"image": image, "proj": proj}

    def network_inputs(self, inputs: dict[str, Any]) -> tuple[np.ndarray, ...]:
        return (np.ascontiguousarray(inputs["image"][None], dtype=np.float32),)

    @torch.no_grad()
    def forward(self, inputs: dict[str, Any]) -> np.ndarray:
        self.model.eval()
        (image,) = self.network_inputs(inputs)
        return self.model(torch.from_numpy(image).to(self.device)).float().cpu().numpy()

    def finish(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        scores = np.asarray(outputs[0] if isinstance(outputs, (list, tuple)) else outputs)
        if scores.ndim == 4:
            scores = scores[0]
        pred = argmax_lz(scores)
        proj = inputs["proj"]
        if self.settings.backproject == "nla":
            labels = nla_backproject(pred, proj)
        else:  # FiD's if_KNN=1 settings
            labels = knn_backproject(pred, proj, knn=5, search=5, sigma=1.0, cutoff=1.0, fallback="non-lz")
        # NLA can pick up the padding's class 0 next to the image border: such a point gets non-LZ
        # (never "land here" by default).
        labels[labels == UNLABELED] = NON_LZ
        return labels.astype(np.uint8)

    def scores(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        """P(LZ) per point: the score of the pixel its label came from (lzbench.methods.lz_scores)."""
        logits = np.asarray(outputs[0] if isinstance(outputs, (list, tuple)) else outputs)
        logits = logits[0] if logits.ndim == 4 else logits
        labels, proj, prob = self.finish(logits, inputs, cloud), inputs["proj"], lz_probability(logits)
        if self.settings.backproject == "nla":
            return agree(nla_scores(prob, proj), labels)

        def vote(image: np.ndarray) -> np.ndarray:  # finish's KNN settings
            return knn_backproject(image, proj, knn=5, search=5, sigma=1.0, cutoff=1.0, fallback="non-lz")

        return agree(knn_scores(prob, argmax_lz(logits), labels, proj, vote), labels)

    def _predict_pixels(self, model: nn.Module, cloud: PointCloud) -> tuple[np.ndarray, Any]:
        inputs = self.prepare(cloud)
        with torch.no_grad():
            out = model(torch.from_numpy(inputs["image"][None]).to(self.device))
        scores = (out[0] if isinstance(out, (list, tuple)) else out).float().cpu().numpy()[0]
        return self.finish(scores, inputs, cloud), inputs

    # ---- training ----------------------------------------------------------------------------
    def _train_config(self, steps_per_epoch: int | None = None):
        from lzbench.nn.budget import budget_epochs
        from lzbench.nn.trainer import TrainConfig

        o = self.settings
        epochs = int(o.epochs)
        if o.max_samples is not None and steps_per_epoch:
            # the budget sets the run's epochs (lzbench.nn.budget), and the schedules span those
            epochs = budget_epochs(int(o.max_samples), steps_per_epoch, int(o.batch_size))
        if o.recipe == "fid":
            # AdamW (wd 0.005) with FiD's manual table (peak 0.002), stretched from its 26 epochs
            # over the run; the loss is `fid_loss` (handed to the trainer as loss_fn).
            return TrainConfig(
                epochs=epochs,
                batch_size=int(o.batch_size),
                lr=float(o.lr if o.lr is not None else max(FID_LR_TABLE)),
                optimizer="adamw",
                weight_decay=float(o.weight_decay if o.weight_decay is not None else 0.005),
                schedule="fidnet-manual",
                cycle_epochs=float(epochs),
                lovasz_weight=3.0,
                boundary_weight=0.0,
                select_on=o.select_on,
                seed=self.seed,
                device=self.device,
            )
        # CENet's fid pipeline: SGD, warm-up 1 epoch 1e-4 -> 1e-2, cosine over half the run (LZ: 50 of
        # 100 epochs), CE + Lovasz (1.5 with aux heads) + boundary loss.
        return TrainConfig(
            epochs=epochs,
            batch_size=int(o.batch_size),
            lr=float(o.lr if o.lr is not None else 0.01),
            optimizer="sgd",
            weight_decay=float(o.weight_decay if o.weight_decay is not None else 1e-4),
            schedule="warmup-cosine",
            cycle_epochs=max(1.0, epochs / 2),
            warmup_epochs=1.0 if epochs > 1 else 0.0,
            lovasz_weight=1.5 if o.aux else 1.0,
            boundary_weight=1.0,
            select_on=o.select_on,
            seed=self.seed,
            device=self.device,
        )

    def _training_image(self, cloud: PointCloud, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One augmented, normalised (5, H, W) image, its (H, W) pixel labels and FiD's pixel
        weights mask * range / 100."""
        xyz = cloud.xyz.astype(np.float32, copy=True)
        roll = 0
        if self.settings.augment:
            # FiD: random sign flips of y and x (p 0.5 each), then a roll of the image columns at a
            # random split in [100, W - 100] (a yaw rotation in image space). Only a 360-degree
            # image can roll: the columns of a cone or a swath have edges (the ALS image's 1280
            # columns would otherwise wrap the swath's edges into its middle).
            if rng.random() < 0.5:
                xyz[:, 1] *= -1
            if rng.random() < 0.5:
                xyz[:, 0] *= -1
            w = self.image_size[1]
            if w > 200 and float(self.settings.fov_h) >= 360 and rng.random() < 0.5:
                roll = int(rng.integers(100, w - 100))
        proj = self._project(xyz, cloud.intensity)
        image = normalise(proj.image, proj.mask, self.mean, self.std).astype(np.float32)
        labels = pixel_labels(cloud.labels.astype(np.int64), proj.idx)
        weight = (proj.mask * np.maximum(proj.image[0], 0) / 100.0).astype(np.float32)
        if roll:
            image, labels, weight = (
                np.roll(image, roll, axis=2),
                np.roll(labels, roll, axis=1),
                np.roll(weight, roll, axis=1),
            )
        return image, labels, weight

    def fit(
        self,
        train: Sequence[PointCloud],
        val: Sequence[PointCloud],
        *,
        progress: bool = True,
        workdir: Path | None = None,
    ) -> dict[str, Any]:
        from lzbench.nn.losses import class_frequencies, class_weights
        from lzbench.nn.trainer import Trainer

        train = _limit(_labelled(train, "training"), self.settings.max_train_scans)
        val = _limit(_labelled(val, "validation"), self.settings.max_val_scans)
        start = time.perf_counter()
        if self.settings.norm == "train":
            self.mean, self.std = channel_stats(self._project(c.xyz, c.intensity) for c in train)
        weights = class_weights(class_frequencies([c.labels for c in train], N_CLASSES))
        batch = int(self.settings.batch_size)
        n_batches = max(1, len(train) // batch)  # drop_last, as the reference loaders

        def make_batches(epoch: int) -> Iterator[tuple[torch.Tensor, ...]]:
            rng = np.random.default_rng([self.seed, epoch])
            order = rng.permutation(len(train))
            for b in range(n_batches):
                items = [self._training_image(train[i], rng) for i in order[b * batch : (b + 1) * batch]]
                yield tuple(torch.from_numpy(np.stack([it[j] for it in items])) for j in range(3))

        def validate(model: nn.Module) -> dict[str, float]:
            was_training = model.training
            model.eval()
            points, pixels = ConfusionMatrix(), ConfusionMatrix()
            for cloud in val:
                labels, inputs = self._predict_pixels(model, cloud)
                points.update(labels, cloud.labels)
                proj = inputs["proj"]
                gt_pix = pixel_labels(cloud.labels.astype(np.int64), proj.idx)
                pixels.update(labels[proj.idx[proj.mask]], gt_pix[proj.mask])
            model.train(was_training)
            p = points.compute()
            return {"miou": p["miou"], "pixel_miou": pixels.compute()["miou"], "accuracy": p["accuracy"]}

        config = self._train_config(n_batches)
        config.steps_per_epoch = n_batches
        config.max_samples = self.settings.max_samples
        config.keep = self.settings.keep or "best"
        config.max_steps = self.settings.max_steps  # the report then says cut_short and the steps
        config.micro_batch = self.settings.micro_batch  # gradient accumulation (LearnedOptions)
        torch.manual_seed(self.seed)
        if self.settings.recipe == "fid":
            loss_fn = FiDLoss(weights)
        else:
            from lzbench.nn.losses import SegmentationLoss

            shared = SegmentationLoss(
                weights, UNLABELED, config.lovasz_weight, config.boundary_weight, config.aux_weights
            )

            def loss_fn(outputs, labels, pixel_weights):  # the pixel weights are FiD's only
                return shared(outputs, labels)

        trainer = Trainer(self.model, config, class_weights=weights, ignore_index=UNLABELED, loss_fn=loss_fn)
        checkpoint = None if workdir is None else Path(workdir) / "fidnet-train.pt"
        report = trainer.fit(make_batches, validate, checkpoint=checkpoint, progress=progress)
        self.model.eval()
        self.history = report.get("history", [])
        return {
            "epochs": int(report.get("epochs", config.epochs)),
            "first_loss": float(self.history[0]["loss"]) if self.history else float("nan"),
            "seconds": float(time.perf_counter() - start),
            "best_val_miou": float(report["best_val_miou"])
            if report.get("best_val_miou") is not None
            else float("nan"),
            "train_samples": len(train),
            "val_samples": len(val),
            "width": float(self.settings.width),
            "params": self.num_params(),
            "recipe": self.settings.recipe,
            **{
                k: v
                for k, v in report.items()
                if isinstance(v, int | float | str) and k not in ("epochs", "seconds", "best_val_miou")
            },
            **{k: report[k] for k in ("budget", "learning_curve", "converged", "plateau_rule") if k in report},
        }

    # ---- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "config": self.config(),
            "model": self.model.state_dict(),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.mean = np.asarray(state["mean"], np.float32)
        self.std = np.asarray(state["std"], np.float32)
        self.model.eval()


def _labelled(clouds: Sequence[PointCloud], what: str) -> list[PointCloud]:
    return check_training_clouds(clouds, f"{what} scan")


_limit = evenly_spaced


__all__ = ["FID_LR_TABLE", "FiDLoss", "FiDNet", "FiDNetOptions", "FiDNetwork", "argmax_lz", "pixel_labels"]
