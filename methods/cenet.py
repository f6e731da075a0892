"""CENet, the network of the paper's LZ detection module, in its two registrations.

`cenet-ortho` (input "map-crop") is the paper's method (LZDM): CENet on the 300 x 300 orthographic
image of a map crop (Algorithm 2, `lzbench.pipeline.ortho`), pixel labels brought back to every point.
`cenet-spherical` (input "raw-scan") is the original CENet baseline: the same network on the
16 x 2048 spherical range image of a raw scan (`lzbench.pipeline.spherical`), RangeNet++ KNN
back-projection.

The network is CENet's "ResNet_34" (docs/reference.md §1.4, our own code): a 3-conv stem (5 -> 64 -> 128 ->
128), four ResNet-34 stages of 128 channels ([3, 4, 6, 3] BasicBlocks, strides 1, 2, 2, 2), the three
deeper stages bilinearly upsampled (align_corners=True) to full size and concatenated with the stem
and stage 1 (640 channels), two 3x3 BasicConv2d (640 -> 256 -> 128) and a 1x1 classifier; three
auxiliary 1x1 heads on the upsampled stages 2-4 during training. Every activation is Hardswish, as in
the trained LZ model. With 3 outputs (unlabeled, LZ, non-LZ) and the auxiliary heads it has exactly
6,773,196 parameters. It returns logits (the reference ends in a softmax; the losses apply it).

Where the paper and the code differ, both are options (defaults follow the paper's stated intent):
- `winner`: "highest" (paper: the point closest to the airborne sensor, i.e. the highest) or
  "nearest" (code: smallest range from the origin) or "lowest"; `ortho_scale` (the projection's
  `scale`, renamed because `scale` names the benchmark scale) "minmax" (paper eqs. 2-3 and code:
  x and y scaled independently to the crop) or "metric" with `pixel_m` (one pixel size on both
  axes: the paper's "each pixel captures 0.11 m^2" holds for every crop, partial in-flight crops
  included); `size` the image edge (300); see `lzbench.pipeline.ortho`. The paper scale uses
  minmax; the CPU quick preset uses metric 0.78 m pixels (`SCALES`, docs/perf/scale-presets.md).
- `backproject` (ortho): "pixel" (paper: each point takes its pixel's label) or "knn" (the code
  runs its KNN post-processing on the orthographic range image too).
- `height_ref` (ortho, not in the paper): "map" (z from the map's lowest point, the paper's frame),
  "ground" or "terrain" (z above the crop's local ground, `lzbench.pipeline.heights`).
- `normalisation`: "train" (statistics of the training split's images; our default, since the code's
  values are SemanticKITTI's ground-vehicle statistics) or "kitti" (the code) or "aerial" (the set
  left commented out in the released config).
- `argmax`: "lz-nonlz" (default: the better of LZ / non-LZ, so every point gets a usable label) or
  "all" (the code's argmax over all three outputs, which can emit 0 = unlabeled).
- `fallback` (KNN): "non-lz" (safe default) or "lz" (the code's accidental fallback).
- `select_on`: "point" (validation mIoU on points) or "pixel" (the reference's 2-D mIoU).
- `lovasz_weight` 1.5 and `boundary_weight` 1.0, `aux_weights` (1, 1, 1): the reference's loss.
Training follows docs/reference.md §1.3-1.6 (augmentation, SGD + warm-up + cosine restarts per iteration,
class weights 1 / (frequency + 0.001) from the training split's point labels); see `lzbench.nn`.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import chain
from pathlib import Path
from typing import Any, ClassVar, Literal, cast

import numpy as np
import torch
from lzbench.methods.lz_scores import agree, knn_scores, lz_probability, own_pixel
from torch import nn

from lzbench.errors import DataError
from lzbench.method import LearnedOptions, Method, MethodOptions
from lzbench.metrics import ConfusionMatrix
from lzbench.nn.augment import AugmentConfig, augment_cloud
from lzbench.nn.blocks import BasicConv2d, count_params, make_res_layer, scale_channels, upsample_to
from lzbench.nn.losses import class_frequencies, class_weights
from lzbench.nn.trainer import TrainConfig, Trainer, resolve_device
from lzbench.registry import register_method
from lzbench.types import LZ, NON_LZ, UNLABELED, PointCloud

NUM_CLASSES = 3  # unlabeled, LZ, non-LZ: the reference keeps an output for the ignored class
IN_CHANNELS = 5  # range, x, y, z, intensity
STATE_FORMAT = "lzbench-cenet/1"
KEEP_VAL_POINTS = 20_000_000  # validation inputs are kept between epochs up to this many points
_QUICK_RECIPE = {"optimizer": "adamw", "lr": 0.003, "ortho_scale": "metric"}  # won the quick sweeps (scale-presets.md)
STEP_REPORT = ("cut_short", "max_steps", "step_seconds", "estimated_seconds", "stopped_at_plateau", "budget")  # trainer
STEP_REPORT += ("learning_curve", "converged", "plateau_rule", "keep", "kept_epoch", "kept_val_miou")  # nn.budget, keep


# ---- the network ------------------------------------------------------------------------------------
class CENetNetwork(nn.Module):
    """CENet "ResNet_34" (module docstring). `width` scales every channel count (1.0 = reference)."""

    def __init__(
        self,
        in_channels: int = IN_CHANNELS,
        num_classes: int = NUM_CLASSES,
        width: float = 1.0,
        aux_heads: bool = True,
        activation: str = "hardswish",
    ):
        super().__init__()
        c64, c128, c256 = (scale_channels(c, width) for c in (64, 128, 256))
        self.width, self.num_classes = float(width), num_classes
        self.conv1 = BasicConv2d(in_channels, c64, 3, 1, activation)
        self.conv2 = BasicConv2d(c64, c128, 3, 1, activation)
        self.conv3 = BasicConv2d(c128, c128, 3, 1, activation)
        self.layer1 = make_res_layer(c128, c128, 3, 1, activation)
        self.layer2 = make_res_layer(c128, c128, 4, 2, activation)
        self.layer3 = make_res_layer(c128, c128, 6, 2, activation)
        self.layer4 = make_res_layer(c128, c128, 3, 2, activation)
        self.conv_1 = BasicConv2d(5 * c128, c256, 3, 1, activation)
        self.conv_2 = BasicConv2d(c256, c128, 3, 1, activation)
        self.semantic_output = nn.Conv2d(c128, num_classes, 1)
        self.aux_heads = nn.ModuleList([nn.Conv2d(c128, num_classes, 1) for _ in range(3)]) if aux_heads else None

    def forward(self, x: torch.Tensor):
        """Logits (B, C, H, W); in training mode with auxiliary heads (main, aux2, aux3, aux4)."""
        x = self.conv3(self.conv2(self.conv1(x)))
        x1 = self.layer1(x)
        x2 = self.layer2(x1)
        x3 = self.layer3(x2)
        x4 = self.layer4(x3)
        size = x.shape[-2:]
        ups = [upsample_to(f, size) for f in (x2, x3, x4)]
        out = self.semantic_output(self.conv_2(self.conv_1(torch.cat([x, x1, *ups], dim=1))))
        if self.training and self.aux_heads is not None:
            return (out, *(head(u) for head, u in zip(self.aux_heads, ups)))
        return out

    def without_aux(self) -> CENetNetwork:
        """A copy in eval mode with the auxiliary heads removed (for export and backends)."""
        net = copy.deepcopy(self)
        net.aux_heads = None
        return net.eval()


# ---- shared method code ---------------------------------------------------------------------------
# Named choices of the shared building blocks, checked when a method is built rather than when it
# first trains or projects (tests/test_method_options.py keeps them equal to their sources).
Activation = Literal["hardswish", "leakyrelu", "relu", "silu"]  # lzbench.nn.blocks.ACTIVATIONS
Fallback = Literal["non-lz", "lz", "unlabeled"]  # lzbench.pipeline.spherical.FALLBACKS
Sensor = Literal["vlp16", "avia", "als"]  # lzbench.pipeline.spherical.SENSOR_FOV


@dataclass(frozen=True)
class CENetOptions(LearnedOptions):
    """Options of both registrations (module docstring); the defaults are the paper's configuration."""

    width: float = 1.0
    activation: Activation = "hardswish"
    aux_heads: bool = True
    epochs: int = 100
    batch_size: int = 6
    lr: float = 0.01
    min_lr: float = 1e-4
    warmup_epochs: float = 1.0
    cycle_epochs: float | None = 50  # None: one cosine cycle over the whole run
    momentum: float = 0.9
    weight_decay: float = 1e-4
    optimizer: Literal["sgd", "adamw"] = "sgd"
    lovasz_weight: float = 1.5
    boundary_weight: float = 1.0
    aux_weights: tuple[float, ...] = (1.0, 1.0, 1.0)
    prob_clamp: float | None = None
    select_on: Literal["point", "pixel"] = "point"
    amp: bool = True
    augment: bool | dict[str, Any] | None = True  # a dict: AugmentConfig fields; False / None: off
    drop_last: bool = True
    resume: bool = True
    workers: int = 0
    normalisation: Literal["train", "kitti", "aerial"] = "train"
    argmax: Literal["lz-nonlz", "all"] = "lz-nonlz"
    knn: int = 7
    search: int = 7
    sigma: float = 1.0
    cutoff: float = 2.0
    fallback: Fallback = "non-lz"


@dataclass(frozen=True)
class CENetOrthoOptions(CENetOptions):
    size: int = 300
    winner: Literal["highest", "nearest", "lowest"] = "highest"
    ortho_scale: Literal["minmax", "metric"] = "minmax"
    pixel_m: float | None = None
    drop_index0: bool = False
    backproject: Literal["pixel", "knn"] = "pixel"
    height_ref: Literal["map", "ground", "terrain"] = "map"  # lzbench.pipeline.heights.HEIGHT_REFS


@dataclass(frozen=True)
class CENetSphericalOptions(CENetOptions):
    sensor: Sensor = "vlp16"
    H: int | None = None  # H .. fov_h: None takes the sensor's value
    W: int | None = None
    fov_up: float | None = None
    fov_down: float | None = None
    fov_h: float | None = None
    backproject: Literal["knn", "pixel"] = "knn"
    W_div: int = 1


class _CENetMethod(Method):
    """Everything both registrations share; subclasses define the projection and back-projection."""

    learned: ClassVar[bool] = True
    distributed: ClassVar[bool] = True  # trains with lzbench.nn.Trainer
    reference_params: ClassVar[int] = 6_773_196
    settings: CENetOptions

    def __init__(self, scale: str = "quick", seed: int = 0, device: str = "cpu", **config: Any):
        super().__init__(scale=scale, seed=seed, device=device, **config)
        s = self.settings
        self.torch_device = resolve_device(device)
        with torch.random.fork_rng(devices=[]):  # the initial weights depend on the seed only
            torch.manual_seed(self.seed)
            self.model = CENetNetwork(IN_CHANNELS, NUM_CLASSES, float(s.width), bool(s.aux_heads), s.activation)
        self.model.to(self.torch_device).eval()
        self.mean, self.std = self._fixed_stats()
        self.fitted = False
        self._deploy: nn.Module | None = None

    # ---- description ------------------------------------------------------------------------------
    def num_params(self) -> int:
        """Parameters of the whole network, auxiliary heads included (as `reference_params`)."""
        return count_params(self.model)

    # ---- projection hooks -------------------------------------------------------------------------
    def project(self, cloud: PointCloud):  # pragma: no cover - defined by subclasses
        raise NotImplementedError

    def backproject(self, pixel_labels: np.ndarray, proj, cloud: PointCloud) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover

    def _fixed_stats(self) -> tuple[np.ndarray, np.ndarray]:
        from lzbench.pipeline.ortho import AERIAL_MEAN, AERIAL_STD, KITTI_MEAN, KITTI_STD

        if self.settings.normalisation == "aerial":
            return AERIAL_MEAN.copy(), AERIAL_STD.copy()
        return KITTI_MEAN.copy(), KITTI_STD.copy()  # "train" before fit() has seen the training split

    def _normalised(self, proj) -> np.ndarray:
        from lzbench.pipeline.ortho import normalise

        return normalise(proj.image, proj.mask, self.mean, self.std).astype(np.float32, copy=False)

    # ---- prediction -------------------------------------------------------------------------------
    def prepare(self, cloud: PointCloud) -> dict[str, Any]:
        proj = self.project(cloud)
        return {"image": self._normalised(proj), "proj": proj}

    @torch.no_grad()
    def forward(self, inputs: dict[str, Any]) -> np.ndarray:
        self.model.eval()
        x = torch.from_numpy(np.ascontiguousarray(inputs["image"][None])).to(self.torch_device)
        return self.model(x)[0].float().cpu().numpy()

    def pixel_labels(self, logits: np.ndarray) -> np.ndarray:
        """(H, W) uint8 from (C, H, W) logits: argmax over LZ / non-LZ, or over all outputs."""
        if self.settings.argmax == "all":
            return logits.argmax(axis=0).astype(np.uint8)
        # argmax over the two planes (ties and a NaN in the LZ plane go to LZ, a NaN only in the
        # non-LZ plane to non-LZ, as argmax does) without its strided reduction: 10x faster
        lz, non = logits[LZ], logits[NON_LZ]
        return np.where((non > lz) | (np.isnan(non) & ~np.isnan(lz)), NON_LZ, LZ).astype(np.uint8)

    def finish(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        logits = _as_logits(outputs)
        labels = self.backproject(self.pixel_labels(logits), inputs["proj"], cloud)
        if self.settings.argmax != "all":  # points outside a metric image: the safe answer
            labels[labels == UNLABELED] = NON_LZ
        return labels.astype(np.uint8, copy=False)

    def scores(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        """P(LZ) per point through the labels' back-projection (lzbench.methods.lz_scores)."""
        logits = _as_logits(outputs)
        labels, proj, prob = self.finish(logits, inputs, cloud), inputs["proj"], lz_probability(logits)
        if cast(Any, self.settings).backproject == "pixel":
            return agree(own_pixel(prob, proj), labels)
        vote = functools.partial(self.backproject, proj=proj, cloud=cloud)
        return agree(knn_scores(prob, self.pixel_labels(logits), labels, proj, vote), labels)

    # ---- deployment -------------------------------------------------------------------------------
    def network(self) -> nn.Module:
        if self._deploy is None:
            self._deploy = self.model.without_aux()
        return self._deploy

    def network_inputs(self, inputs: dict[str, Any]) -> tuple[np.ndarray, ...]:
        return (np.ascontiguousarray(inputs["image"][None], dtype=np.float32),)

    # ---- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "format": STATE_FORMAT,
            "config": self.config(),
            "fitted": self.fitted,
            "mean": np.asarray(self.mean, np.float32).tolist(),
            "std": np.asarray(self.std, np.float32).tolist(),
            "model": {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            found = state.get("format") if isinstance(state, dict) else type(state).__name__
            raise DataError(None, f"not a {self.name} state (format {found!r})")
        try:
            self.model.load_state_dict(state["model"])
        except RuntimeError as exc:
            theirs = state.get("config", {}).get("width")
            raise DataError(
                None,
                f"{self.name} state does not fit this network (state width {theirs}, "
                # torch's first line only says "Error(s) in loading"; the second names the tensor
                f"this {self.settings.width}): {' '.join(line.strip() for line in str(exc).splitlines()[:2])}",
            ) from exc
        self.mean = np.asarray(state["mean"], np.float32)
        self.std = np.asarray(state["std"], np.float32)
        self.fitted = bool(state.get("fitted", True))
        self.model.to(self.torch_device).eval()
        self._deploy = None

    # ---- training ---------------------------------------------------------------------------------
    def _label_image(self, proj, labels: np.ndarray) -> np.ndarray:
        out = np.zeros(proj.mask.shape, np.int64)  # empty pixels: 0, ignored by NLL and Lovasz
        out[proj.mask] = labels[proj.idx[proj.mask]]
        return out

    def _sample(
        self, cloud: PointCloud, rng: np.random.Generator | None, aug: AugmentConfig | None
    ) -> tuple[np.ndarray, np.ndarray]:
        if rng is not None and aug is not None:
            cloud = augment_cloud(cloud, rng, aug)
        proj = self.project(cloud)
        return self._normalised(proj), self._label_image(proj, cloud.labels)

    def _augment_config(self) -> AugmentConfig | None:
        a = self.settings.augment
        if a is False or a is None:
            return None
        return AugmentConfig(**a) if isinstance(a, dict) else AugmentConfig()

    def fit(
        self,
        train: Sequence[PointCloud],
        val: Sequence[PointCloud],
        *,
        progress: bool = True,
        workdir: Path | None = None,
    ) -> dict[str, Any]:
        """Train on labelled clouds (map crops or raw scans), select on `val`; return a flat report.

        Normalisation statistics ("train") and class weights come from `train`. The trainer's
        checkpoint goes to `workdir` when given (kept); otherwise, with `resume=True`, to the cache
        under a key of the settings and a fingerprint of the data, deleted once training finishes,
        so an interrupted run picks up where it stopped and a finished one leaves nothing behind.
        """
        t_start = time.perf_counter()
        # indexed, never copied into a list: a streamed split (lzbench.pipeline.cropcache) loads one
        # crop at a time, so at most a batch of clouds is alive (tests/test_step_limit.py)
        train, val = _indexable(train), _indexable(val)
        if not len(train):
            raise DataError(None, f"{self.name}: no training clouds")
        for i, c in enumerate(chain(train, val)):
            if c.labels is None:
                raise DataError(None, f"{self.name}: training/validation cloud {i} has no labels")
        s = self.settings
        self._deploy = None

        aug = self._augment_config()
        # with augmentation every epoch projects anew, so the statistics pass streams (one projection
        # alive at a time: 480 kept paper-scale projections are ~3 GB, docs/perf/paper-scale.md)
        train_proj = [self.project(c) for c in train] if aug is None else None
        if s.normalisation == "train":
            from lzbench.pipeline.ortho import channel_stats

            self.mean, self.std = channel_stats(train_proj or (self.project(c) for c in train))
        freq = class_frequencies(c.labels for c in train)
        weights = class_weights(freq)
        fixed = (
            None
            if aug is not None
            else [(self._normalised(p), self._label_image(p, c.labels)) for p, c in zip(train_proj or [], train)]
        )
        del train_proj
        batches = _EpochBatches(self, train, fixed, aug, int(s.batch_size), bool(s.drop_last), int(s.workers))
        # small splits keep their validation inputs; a big one (paper scale) projects them per epoch
        keep_val = sum(len(c) for c in val) <= KEEP_VAL_POINTS
        val_inputs = [self.prepare(c) for c in val] if keep_val else []
        val_pixel_labels = [self._label_image(inp["proj"], c.labels) for inp, c in zip(val_inputs, val)]

        def validate(model: nn.Module) -> dict[str, float]:
            point, pixel = ConfusionMatrix("strict"), ConfusionMatrix("reference")
            bs = int(s.batch_size)
            for start in range(0, len(val), bs):
                clouds = [val[k] for k in range(start, min(start + bs, len(val)))]
                chunk = val_inputs[start : start + bs] if keep_val else [self.prepare(c) for c in clouds]
                labels_2d = (
                    val_pixel_labels[start : start + bs]
                    if keep_val
                    else [self._label_image(inp["proj"], c.labels) for inp, c in zip(chunk, clouds)]
                )
                x = torch.from_numpy(np.stack([inp["image"] for inp in chunk])).to(self.torch_device)
                logits = model(x).float().cpu().numpy()
                for j, inp in enumerate(chunk):
                    k = start + j
                    # the reference's 2-D metric: argmax over all outputs, ioueval's dropping of 0
                    pixel.update(logits[j].argmax(axis=0), labels_2d[j])
                    point.update(self.finish(logits[j], inp, val[k]), val[k].labels)
            p, q = point.compute(), pixel.compute()
            return {
                "miou": p["miou"],
                "accuracy": p["accuracy"],
                "iou_lz": p["iou_lz"],
                "iou_non_lz": p["iou_non_lz"],
                "pixel_miou": q["miou"],
            }

        cfg = TrainConfig(
            epochs=int(s.epochs),
            batch_size=int(s.batch_size),
            lr=float(s.lr),
            optimizer=s.optimizer,
            momentum=float(s.momentum),
            weight_decay=float(s.weight_decay),
            warmup_epochs=float(s.warmup_epochs),
            lovasz_weight=float(s.lovasz_weight),
            boundary_weight=float(s.boundary_weight),
            aux_weights=tuple(s.aux_weights),
            select_on=s.select_on,
            amp=bool(s.amp),
            seed=self.seed,
            device=str(self.torch_device),
            min_lr=float(s.min_lr),
            cycle_epochs=s.cycle_epochs,
            prob_clamp=s.prob_clamp,
            max_steps=s.max_steps,
            micro_batch=s.micro_batch,
            max_samples=s.max_samples,
            keep=s.keep or "best",
        )
        trainer = Trainer(self.model, cfg, weights, ignore_index=UNLABELED)
        checkpoint, temporary = None, False
        if workdir is not None:
            checkpoint = Path(workdir) / f"{self.name}-trainer.pt"
        elif s.resume:
            # keyed by the settings and the data, so an interrupted run resumes and no other does
            checkpoint, temporary = self._resume_path(train, val), True
        result = trainer.fit(batches, validate if val else None, checkpoint=checkpoint, progress=progress)
        if temporary and checkpoint is not None:
            checkpoint.unlink(missing_ok=True)  # finished: the caller keeps state_dict(), not this
        self.model.eval()
        self.fitted = True
        self._deploy = None
        self.train_history = result["history"]  # per epoch: loss, lr, val metrics (not in the flat report)
        return {
            "epochs": result["epochs"],
            "seconds": time.perf_counter() - t_start,
            "train_seconds": result["seconds"],
            "best_val_miou": result["best_val_miou"],
            "best_val_pixel_miou": result["best_val_pixel_miou"],
            "best_epoch": result["best_epoch"],
            "select_on": result["select_on"],
            "final_loss": result["final_loss"],
            "first_loss": result["history"][0]["loss"] if result["history"] else None,
            "train_samples": len(train),
            "val_samples": len(val),
            "width": float(s.width),
            "params": self.num_params(),
            "steps": result["steps"],
            "device": result["device"],
            "amp": result["amp"],
            "resumed_from": result["resumed_from"],
            "world_size": result["world_size"],
            "class_weights": [round(float(w), 4) for w in weights],
            "normalisation": s.normalisation,
            **{k: result[k] for k in STEP_REPORT},
        }

    def _resume_path(self, train: Sequence[PointCloud], val: Sequence[PointCloud]) -> Path:
        from lzbench.fsutil import cache_dir

        h = hashlib.sha256(json.dumps(self.config(), sort_keys=True, default=str).encode())
        for c in chain(train, val):  # a cheap fingerprint of the data: sizes, sums, label counts
            h.update(np.array([len(c), *c.xyz.astype(np.float64).sum(axis=0), *c.origin]).tobytes())
            h.update(np.bincount(c.labels, minlength=3).astype(np.int64).tobytes())
        h.update(f"{len(train)}/{len(val)}".encode())
        return cache_dir() / "checkpoints" / "resume" / f"{self.name}-{h.hexdigest()[:16]}.pt"


class _EpochBatches:
    """The training batches of one epoch, built lazily (sized, so the trainer knows the step count).

    The order comes from numpy's generator seeded with (seed, epoch) and each sample's augmentation
    from one seeded with (seed, epoch, position), so an epoch is the same whether or not the run was
    interrupted before it, and whether its samples are built in order or by `workers` threads
    (projection is numpy, which releases the GIL for most of its work). With workers, the next
    batch is built while the network trains on the current one.
    """

    def __init__(
        self,
        method: _CENetMethod,
        clouds: Sequence[PointCloud],
        fixed: list[tuple[np.ndarray, np.ndarray]] | None,
        aug: AugmentConfig | None,
        batch_size: int,
        drop_last: bool,
        workers: int = 0,
    ):
        self.method, self.clouds, self.fixed, self.aug = method, clouds, fixed, aug
        self.batch_size, self.workers = batch_size, max(0, int(workers))
        n = len(clouds)
        # drop_last as the reference, but never down to zero batches on a tiny split
        self.n_batches = max(1, n // batch_size) if drop_last else -(-n // batch_size)
        self.epoch = 0

    def __call__(self, epoch: int) -> _EpochBatches:
        self.epoch = epoch
        return self

    def __len__(self) -> int:
        return self.n_batches

    def _positions(self, b: int) -> range:
        return range(b * self.batch_size, min((b + 1) * self.batch_size, len(self.clouds)))

    def _sample(self, order: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray]:
        if self.fixed is not None:
            return self.fixed[order[p]]
        rng = np.random.default_rng([self.method.seed, self.epoch, p])
        return self.method._sample(self.clouds[order[p]], rng, self.aug)

    @staticmethod
    def _stack(samples: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor]:
        return (
            torch.from_numpy(np.stack([s[0] for s in samples])),
            torch.from_numpy(np.stack([s[1] for s in samples])),
        )

    def __iter__(self) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        return self._batches(range(self.n_batches))

    def shard(self, rank: int, world_size: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """Only the batches of one DDP rank (positions rank, rank + world, ...), built alone."""
        return self._batches(range(rank, self.n_batches, world_size))

    def _batches(self, which: range) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        order = np.random.default_rng([self.method.seed, self.epoch]).permutation(len(self.clouds))
        if not self.workers or self.fixed is not None:
            for b in which:
                yield self._stack([self._sample(order, p) for p in self._positions(b)])
            return
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(self.workers) as pool:

            def submit(b: int) -> list:
                return [pool.submit(self._sample, order, p) for p in self._positions(b)]

            todo = list(which)
            pending = submit(todo[0]) if todo else []
            for i, _ in enumerate(todo):
                samples = [f.result() for f in pending]
                if i + 1 < len(todo):
                    pending = submit(todo[i + 1])  # built while the network trains on this batch
                yield self._stack(samples)


def _indexable(clouds: Sequence[PointCloud] | Any) -> Sequence[PointCloud]:
    return clouds if isinstance(clouds, Sequence) else list(clouds)


def _as_logits(outputs: Any) -> np.ndarray:
    """(C, H, W) float array from what forward() or a backend returned: (C,H,W), (1,C,H,W), a list."""
    if isinstance(outputs, list | tuple):
        outputs = outputs[0]
    if isinstance(outputs, torch.Tensor):
        outputs = outputs.detach().float().cpu().numpy()
    logits = np.asarray(outputs)
    if logits.ndim == 4 and logits.shape[0] == 1:
        logits = logits[0]
    if logits.ndim != 3 or logits.shape[0] != NUM_CLASSES:
        raise DataError(None, f"expected logits of shape ({NUM_CLASSES}, H, W), got {logits.shape}")
    return logits


# ---- the two registrations --------------------------------------------------------------------------
@register_method("cenet-ortho")
class CENetOrtho(_CENetMethod):
    """CENet on the orthographic image of map crops: the paper's LZ detection module (LZDM)."""

    input: ClassVar[str] = "map-crop"
    description: ClassVar[str] = (
        "CENet (ResNet-34, Hardswish, 3 aux heads) on the 300x300 orthographic "
        "image of 100 m map crops; the paper's method"
    )
    Options: ClassVar[type[MethodOptions]] = CENetOrthoOptions
    settings: CENetOrthoOptions
    SCALES: ClassVar[dict[str, dict[str, Any]]] = {
        # seconds: a narrow net on small images (tests, CI), with quick's recipe: the gate needs a net that learns
        "smoke": {"width": 0.125, "size": 64, "epochs": 16, "batch_size": 2, "cycle_epochs": None, **_QUICK_RECIPE}
        | {"pixel_m": 100.0 / 64},
        # minutes on 2 CPU cores: a narrow net on a smaller image. AdamW and metric pixels (the
        # in-flight validation crops are partial, which min-max would stretch) won the quick sweeps:
        # docs/perf/scale-presets.md. Paper scale keeps min-max, as the paper and its code.
        "quick": {"width": 0.125, "size": 128, "epochs": 12, "batch_size": 4, "cycle_epochs": None, **_QUICK_RECIPE}
        | {"warmup_epochs": 1.0, "pixel_m": 100.0 / 128, "max_samples": 576},  # ~75 s: training-budget.md
        # the defaults are the paper's (docs/reference.md §1.6: full width, 300 x 300, 100 epochs,
        # batch 6, two cosine cycles); a GPU run also builds its batches on 6 threads
        "paper": {"workers": 6},
    }

    def project(self, cloud: PointCloud):
        from lzbench.pipeline.heights import relative_xyz
        from lzbench.pipeline.ortho import project_ortho

        s = self.settings
        return project_ortho(
            relative_xyz(cloud.xyz, s.height_ref),  # "map": cloud.xyz itself
            cloud.intensity,
            size=int(s.size),
            winner=s.winner,
            scale=s.ortho_scale,
            pixel_m=s.pixel_m,
            drop_index0=bool(s.drop_index0),
        )

    def backproject(self, pixel_labels: np.ndarray, proj, cloud: PointCloud) -> np.ndarray:
        from lzbench.pipeline.ortho import backproject_ortho
        from lzbench.pipeline.spherical import knn_backproject

        s = self.settings
        if s.backproject == "pixel":
            return backproject_ortho(pixel_labels, proj).astype(np.uint8, copy=False)
        return knn_backproject(
            pixel_labels,
            proj,
            knn=int(s.knn),
            search=int(s.search),
            sigma=float(s.sigma),
            cutoff=float(s.cutoff),
            fallback=s.fallback,
        )


@register_method("cenet-spherical")
class CENetSpherical(_CENetMethod):
    """CENet on the spherical range image of raw scans (the original CENet, as a baseline)."""

    input: ClassVar[str] = "raw-scan"
    description: ClassVar[str] = (
        "CENet (ResNet-34, Hardswish, 3 aux heads) on the 16x2048 spherical "
        "range image of raw scans (the Avia's cone, the ALS nadir image), KNN back-projection"
    )
    Options: ClassVar[type[MethodOptions]] = CENetSphericalOptions
    settings: CENetSphericalOptions
    # CPU presets narrow images of 512+ columns (W_div: VLP-16 2048, ALS 1280 -> 640 quick, 160 smoke);
    # the Livox Avia's 88 columns stay. The defaults are the paper's (as cenet-ortho).
    SCALES: ClassVar[dict[str, dict[str, Any]]] = {
        "smoke": {"width": 0.125, "W_div": 8, "epochs": 16, "batch_size": 2, "cycle_epochs": None}
        | {"optimizer": "adamw", "lr": 0.003},
        "quick": {"width": 0.125, "W_div": 2, "epochs": 12, "batch_size": 4, "cycle_epochs": None, "max_samples": 864},
        "paper": {"workers": 6},
    }

    @classmethod
    def options_for_dataset(cls, card: dict[str, Any]) -> dict[str, Any]:
        """The image of the dataset's sensor (VLP-16 rings, the Livox Avia cone, the ALS nadir image)."""
        from lzbench.pipeline.spherical import sensor_option

        option = sensor_option(card)
        if option.get("sensor") == "als":  # x = 0 in a nadir scan: no z-rotation or x shift (docs/reference.md)
            option["augment"] = {"p_rotate": 0.0, "translate_x": [0.0, 0.0]}
        return option

    def _projection_kwargs(self) -> dict[str, Any]:
        from lzbench.pipeline.spherical import sensor_settings

        s = self.settings
        kw = sensor_settings(s.sensor)
        if kw["W"] >= 512:
            kw["W"] //= int(s.W_div)
        for k in ("H", "W", "fov_up", "fov_down", "fov_h"):
            if getattr(s, k) is not None:
                kw[k] = getattr(s, k)
        return kw

    def project(self, cloud: PointCloud):
        from lzbench.pipeline.spherical import project_spherical

        return project_spherical(cloud.xyz, cloud.intensity, **self._projection_kwargs())

    def backproject(self, pixel_labels: np.ndarray, proj, cloud: PointCloud) -> np.ndarray:
        from lzbench.pipeline.spherical import knn_backproject

        s = self.settings
        if s.backproject == "pixel":
            return pixel_labels[proj.py, proj.px].astype(np.uint8)
        return knn_backproject(
            pixel_labels,
            proj,
            knn=int(s.knn),
            search=int(s.search),
            sigma=float(s.sigma),
            cutoff=float(s.cutoff),
            fallback=s.fallback,
        )


__all__ = ["CENetNetwork", "CENetOrtho", "CENetSpherical", "LZ", "NON_LZ"]
