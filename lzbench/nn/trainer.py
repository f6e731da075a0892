"""One trainer for the projection networks (CENet, FiDNet) and any model that maps a batch to logits.

What it does, after CENet's `modules/trainer.py` (docs/reference.md §1.5-1.6), written anew:
- loss: `SegmentationLoss` (weighted NLL + Lovasz + boundary loss, on the main and auxiliary heads),
  or any `loss_fn(outputs, labels, *extras)` handed in;
- optimiser SGD (momentum, weight decay on all parameters) or AdamW; the learning rate is set every
  iteration from a schedule that is a pure function of the global step (warm-up + cosine restarts,
  FiDNet's manual table, or constant), so resuming continues the exact same curve;
- mixed precision (autocast float16 + GradScaler) on CUDA only; CPU by default, "auto" picks CUDA
  when present;
- after every epoch the model is validated and the best state kept. Selection is on point-level
  validation mIoU (`select_on="point"`, key "miou" of what `validate` returns); the reference selects
  on pixel-level mIoU of the 2-D projection (`select_on="pixel"`, key "pixel_miou");
- a checkpoint (model, optimiser, scaler, best state, history, config, seed) is written atomically
  after every epoch; `fit` with the same checkpoint path resumes after the last finished epoch;
- determinism: torch's RNG is seeded with seed + epoch at the start of every epoch and
  `make_batches(epoch)` must derive its own randomness from the epoch number, so a resumed run
  reproduces an uninterrupted one;
- several processes under `torchrun` (DistributedDataParallel, `lzbench.nn.distributed`): each rank
  trains on its share of every epoch's batches, rank 0 validates and writes the checkpoint;
- cost before commitment: after the first `ESTIMATE_AFTER` steps the trainer logs the estimated wall
  time of the whole fit (steps x measured time per step, batch building included, validation not);
  above `GPU_WORK_HOURS` on a CPU the line says it is GPU work and names the flags;
- `max_steps`: stop after that many optimiser steps (the schedule is still the full run's, so a cut
  run is exactly the start of the full one); the partial epoch is not validated and no resume
  checkpoint is written for it; the report says `cut_short`;
- on CUDA (or when asked): channels-last memory format for 4-D inputs and the model, and batches
  copied from pinned memory, asynchronously;
- `max_samples`: the training budget in samples (steps x batch, lzbench.nn.budget), rounded down to
  whole epochs (at least one): the run's epochs become that many, so the schedule spans the budget.
  With `stop_at_plateau` (off by default: on the noisy held-out curves of quick scale the rule fires
  early, e.g. cenet-ortho on lighthouse-bell412-sim after 72 of 144 steps; under keep="best" that kept
  the same weights, and under keep="last" it would cut the fit short, docs/perf/training-budget.md),
  training stops after an epoch once half the budget is spent and the held-out
  learning curve has plateaued (lzbench.nn.budget.PLATEAU_RULE). The report carries the budget, the
  learning curve (held-out mIoU against steps, samples and training seconds, validation excluded) and
  `converged`;
- `micro_batch`: gradient accumulation. Each batch is run as slices of at most that many samples,
  each slice's loss scaled by its share of the batch and back-propagated before the next slice runs,
  so only one slice's activations are alive (CENet at paper scale: ~2.5 GiB per sample in fp32, a
  batch of 6 as 3 x 2 fits 8 GB). One optimiser step per batch, as before. The gradient equals the
  whole batch's for a loss that is a mean over samples; it is not exact (1) for BatchNorm, which
  normalises each slice with its own statistics (and updates its running statistics once per
  slice), and (2) for losses that are not per-sample means (Lovasz over the batch, a weighted NLL
  whose weight sum varies between slices). None (or >= the batch size): the whole batch at once,
  bit-identical to before.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from lzbench.errors import DataError, TrainingDivergedError
from lzbench.fsutil import atomic_path
from lzbench.nn.distributed import DistContext, shard_batches, steps_per_rank
from lzbench.nn.losses import SegmentationLoss
from lzbench.nn.schedulers import ConstantSchedule, FidnetManualSchedule, WarmupCosineRestarts, set_lr

CHECKPOINT_FORMAT = "lzbench-trainer/1"
OPTIMIZERS = ("sgd", "adamw")
SCHEDULES = ("warmup-cosine", "fidnet-manual", "constant")
SELECT_ON = {"point": "miou", "pixel": "pixel_miou"}
# settings that may differ between an interrupted run and its resumption (a step limit only says
# where to stop on the same curve; the memory format and pinning do not change what is computed)
_RESUME_FREE = ("device", "amp", "max_steps", "channels_last", "pin_memory", "micro_batch")
ESTIMATE_AFTER = 3  # steps timed before the estimate of the whole fit is logged (the first is warm-up)
GPU_WORK_HOURS = 3.0  # a CPU estimate above this says the run is GPU work


@dataclass
class TrainConfig:
    epochs: int
    batch_size: int
    lr: float  # peak rate: max_lr of warm-up + cosine; FiDNet's table is scaled so its peak is lr
    optimizer: str = "sgd"  # or "adamw"
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_epochs: float = 1.0
    lovasz_weight: float = 1.0  # CENet with auxiliary heads uses 1.5
    boundary_weight: float = 1.0
    aux_weights: tuple = (1.0, 1.0, 1.0)
    select_on: str = "point"  # or "pixel" (the reference)
    amp: bool = True  # CUDA only
    seed: int = 0
    device: str = "cpu"  # "cpu", "cuda", "cuda:N" or "auto"
    # ---- beyond the contract's fields (all with defaults) ----
    min_lr: float = 1e-4  # base rate of warm-up + cosine (the reference's min_lr)
    cycle_epochs: float | None = None  # cosine cycle length; None: one cycle over the run (LZ: 50 of 100);
    #                                    for fidnet-manual: the epochs its 26-epoch table is stretched to
    t_mult: int = 1
    gamma: float = 1.0
    schedule: str = "warmup-cosine"  # or "fidnet-manual", "constant"
    prob_clamp: float | None = None  # 1e-8: the reference's log(softmax.clamp(1e-8))
    grad_clip: float | None = None
    steps_per_epoch: int | None = None  # only needed when make_batches returns an unsized iterable
    betas: tuple = field(default=(0.9, 0.999))  # AdamW
    max_steps: int | None = None  # stop after this many optimiser steps (module docstring)
    channels_last: bool | None = None  # None: on CUDA only
    pin_memory: bool | None = None  # None: on CUDA only (pinning needs CUDA)
    micro_batch: int | None = None  # gradient accumulation over slices of this size (module docstring)
    max_samples: int | None = None  # training budget in samples, rounded to whole epochs (module docstring)
    stop_at_plateau: bool = False  # with max_samples: stop once past half the budget on a plateau (opt-in)
    keep: str = "best"  # "best": the best-scoring epoch's state; "last": the final state (no selection)

    def __post_init__(self) -> None:
        if self.keep not in ("best", "last"):
            raise ValueError(f"unknown keep {self.keep!r}; known: best, last")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"unknown optimizer {self.optimizer!r}; known: {', '.join(OPTIMIZERS)}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"unknown schedule {self.schedule!r}; known: {', '.join(SCHEDULES)}")
        if self.select_on not in SELECT_ON:
            raise ValueError(f"unknown select_on {self.select_on!r}; known: {', '.join(SELECT_ON)}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch_size must be positive")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1 (or None), got {self.max_steps}")
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError(f"max_samples must be at least 1 (or None), got {self.max_samples}")
        if self.micro_batch is not None and self.micro_batch < 1:
            raise ValueError(f"micro_batch must be at least 1 (or None), got {self.micro_batch}")
        self.aux_weights = tuple(self.aux_weights)
        self.betas = tuple(self.betas)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def resolve_device(name: str) -> torch.device:
    """ "auto" -> CUDA when present, else CPU; anything else as torch.device understands it."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


LossFn = Callable[..., Tensor | tuple[Tensor, dict[str, float]]]


def log_line(message: str) -> None:
    """The trainers' log: stderr, above a progress bar rather than through it."""
    from lzbench.progress import progress_write

    progress_write(message)


def format_duration(seconds: float) -> str:
    """ "2 h 05 min", "4 min 10 s", "12.3 s"."""
    if seconds >= 3600:
        h, m = divmod(int(round(seconds / 60)), 60)
        return f"{h} h {m:02d} min"
    if seconds >= 60:
        m, sec = divmod(int(round(seconds)), 60)
        return f"{m} min {sec:02d} s"
    return f"{seconds:.1f} s"


def estimate_line(total_steps: int, step_seconds: float, device: torch.device, epochs: int) -> str:
    """The cost of a fit in words, with the advice to move it to a GPU when a CPU would take hours."""
    total = total_steps * step_seconds
    line = (
        f"train: estimated {total_steps:,} steps ({epochs} epochs) x {step_seconds:.3g} s/step "
        f"= {format_duration(total)} on {device.type} (validation not included)"
    )
    if device.type == "cpu" and total > GPU_WORK_HOURS * 3600:
        line += (
            f"; over {GPU_WORK_HOURS:g} h on a CPU, this is GPU work: add --device cuda on a GPU node, "
            "or use several GPUs with torchrun --standalone --nproc-per-node=N -m lzbench train ... "
            "--device cuda (docs/running.md); --set max_steps=N stops early for a smoke run"
        )
    return line


class Trainer:
    def __init__(
        self,
        model: nn.Module,
        config: TrainConfig,
        class_weights: Tensor,
        ignore_index: int = 0,
        *,
        loss_fn: LossFn | None = None,
        dist: DistContext | None = None,
        log: Callable[[str], None] | None = None,
    ):
        self.config = config
        self.log = log or log_line
        self.dist = dist if dist is not None else DistContext.from_env()
        self.device = self.dist.device_for(resolve_device(config.device))
        self.dist.setup(self.device)
        self.channels_last = bool(
            config.channels_last if config.channels_last is not None else self.device.type == "cuda"
        )
        self.pin_memory = bool(
            (config.pin_memory if config.pin_memory is not None else self.device.type == "cuda")
            and torch.cuda.is_available()
        )
        self.model = model.to(self.device)
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self.train_model = self.dist.wrap(self.model, self.device)  # DDP under torchrun, else the model
        self.ignore_index = ignore_index
        self.class_weights = torch.as_tensor(class_weights, dtype=torch.float32)
        self.loss_fn: LossFn = loss_fn or SegmentationLoss(
            self.class_weights,
            ignore_index,
            config.lovasz_weight,
            config.boundary_weight,
            config.aux_weights,
            config.prob_clamp,
        ).to(self.device)
        self.use_amp = bool(config.amp and self.device.type == "cuda")
        self.optimizer = self._make_optimizer()
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)
        self.history: list[dict[str, Any]] = []
        self.epochs = config.epochs  # max_samples may lower it once the epoch length is known

    def _apply_budget(self, steps_per_epoch: int) -> None:
        """The run's epochs from the budget (module docstring); without one, config.epochs."""
        from lzbench.nn.budget import budget_epochs

        cfg = self.config
        if cfg.max_samples is not None:
            self.epochs = budget_epochs(cfg.max_samples, steps_per_epoch, cfg.batch_size)

    # ---- pieces ---------------------------------------------------------------------------------
    def _make_optimizer(self) -> torch.optim.Optimizer:
        cfg = self.config
        params = [p for p in self.model.parameters() if p.requires_grad]
        if cfg.optimizer == "sgd":
            return torch.optim.SGD(params, lr=cfg.min_lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
        return torch.optim.AdamW(params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay)

    def make_schedule(self, steps_per_epoch: int):
        cfg = self.config
        if cfg.schedule == "constant":
            return ConstantSchedule(cfg.lr)
        if cfg.schedule == "fidnet-manual":
            # the table spans 26 epochs; cycle_epochs, when set, stretches it over that many instead
            stretch = int(round(cfg.cycle_epochs)) if cfg.cycle_epochs else None
            sched = FidnetManualSchedule(steps_per_epoch, stretch_to_epochs=stretch)
            scale = cfg.lr / max(FidnetManualSchedule.TABLE)

            class _Scaled:  # the table's shape with its peak at cfg.lr (0.002 reproduces the reference)
                def lr_at(self, step: int) -> float:
                    return scale * sched.lr_at(step)

            return _Scaled()
        cycle_epochs = cfg.cycle_epochs or self.epochs
        cycle_steps = max(1, int(round(cycle_epochs * steps_per_epoch)))
        warmup_steps = min(int(round(cfg.warmup_epochs * steps_per_epoch)), cycle_steps - 1)
        return WarmupCosineRestarts(cfg.min_lr, cfg.lr, warmup_steps, cycle_steps, cfg.t_mult, cfg.gamma)

    def _to_device(self, x: Any) -> Any:
        if not isinstance(x, Tensor):
            return x
        if self.pin_memory and x.device.type == "cpu":
            x = x.pin_memory()  # so the copy below runs asynchronously
        x = x.to(self.device, non_blocking=True)
        if self.channels_last and x.dim() == 4 and x.is_floating_point():
            x = x.contiguous(memory_format=torch.channels_last)
        return x

    def _loss(self, outputs: Any, labels: Tensor, extras: Sequence[Any]) -> tuple[Tensor, dict[str, float]]:
        result = self.loss_fn(outputs, labels, *extras)
        return result if isinstance(result, tuple) else (result, {})

    def train_step(self, inputs: Tensor, labels: Tensor, *extras: Any) -> tuple[float, dict[str, float]]:
        """One optimiser step on one batch (the learning rate is set by the caller), accumulated over
        slices of `micro_batch` samples when that is below the batch size (module docstring)."""
        self.optimizer.zero_grad(set_to_none=True)
        n, m = int(inputs.shape[0]), self.config.micro_batch
        if m is None or m >= n:
            with torch.autocast(self.device.type, dtype=torch.float16, enabled=self.use_amp):
                outputs = self.train_model(inputs)
            loss, parts = self._loss(outputs, labels, extras)
            if not torch.isfinite(loss):
                raise self._diverged(float(loss.detach()))
            self.scaler.scale(loss).backward()
            value = float(loss.detach())
        else:
            value, parts = 0.0, {}
            for s in range(0, n, m):
                sl, share = slice(s, s + m), (min(n, s + m) - s) / n
                part_extras = [_slice_batch(e, sl, n) for e in extras]
                with torch.autocast(self.device.type, dtype=torch.float16, enabled=self.use_amp):
                    outputs = self.train_model(inputs[sl])
                loss, sub = self._loss(outputs, labels[sl], part_extras)
                if not torch.isfinite(loss):
                    raise self._diverged(float(loss.detach()))
                self.scaler.scale(loss * share).backward()  # frees this slice's activations
                value += float(loss.detach()) * share
                for k, v in sub.items():
                    parts[k] = parts.get(k, 0.0) + v * share
                del outputs, loss
        if self.config.grad_clip:
            self.scaler.unscale_(self.optimizer)
            nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        return value, parts

    def _diverged(self, loss: float) -> TrainingDivergedError:
        """The error for a NaN/inf loss. The datasets' clouds are checked finite (coordinates and
        intensity) before training, so the cause is the optimisation, not a file: say what to change."""
        lr = self.optimizer.param_groups[0]["lr"] if self.optimizer.param_groups else self.config.lr
        return TrainingDivergedError(
            f"training of {type(self.model).__name__} diverged: the loss is {loss} at learning rate {lr:.3g} "
            f"(peak {self.config.lr:g}); the input clouds passed the NaN/inf checks, so the optimisation "
            f"blew up: lower the learning rate, e.g. lzbench train METHOD --set lr={self.config.lr / 10:g}"
        )

    # ---- checkpoints ----------------------------------------------------------------------------
    def _comparable_config(self) -> dict[str, Any]:
        return {k: v for k, v in self.config.as_dict().items() if k not in _RESUME_FREE}

    def save_checkpoint(self, path: Path, state: dict[str, Any]) -> None:
        with atomic_path(path) as tmp:
            torch.save(state, tmp)

    def load_checkpoint(self, path: Path) -> dict[str, Any] | None:
        path = Path(path)
        if not path.exists():
            return None
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # a truncated or foreign file
            raise DataError(path, f"cannot read trainer checkpoint: {exc}") from exc
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise DataError(path, "not an lzbench trainer checkpoint")
        theirs = {k: v for k, v in state["config"].items() if k not in _RESUME_FREE}
        ours = _jsonable(self._comparable_config())
        if _jsonable(theirs) != ours:
            diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
            raise DataError(
                path,
                f"checkpoint was written with other training settings ({', '.join(diff)}); delete it to start afresh",
            )
        if int(state.get("world_size", 1)) != self.dist.world_size:
            raise DataError(
                path,
                f"checkpoint was written by {state.get('world_size', 1)} processes, this run "
                f"has {self.dist.world_size}: resume with the same number",
            )
        return state

    # ---- the loop -------------------------------------------------------------------------------
    def fit(
        self,
        make_batches: Callable[[int], Iterable[tuple[Tensor, ...]]],
        validate: Callable[[nn.Module], dict] | None,
        checkpoint: Path | None = None,
        progress: bool = True,
    ) -> dict[str, Any]:
        """Train for config.epochs; leave the best state in the model; return a report.

        make_batches(epoch) yields (inputs, labels, *extras) batches (extras go to loss_fn);
        validate(model) (model in eval mode) returns {"miou": point-level, "pixel_miou": ..., ...}.
        """
        from lzbench.progress import progress_bar

        cfg = self.config
        key = SELECT_ON[cfg.select_on]
        start_epoch, step, seconds = 0, 0, 0.0
        best_score, best_epoch, best_state = -math.inf, -1, None
        world, rank = self.dist.world_size, self.dist.rank
        steps_per_epoch = cfg.steps_per_epoch
        if steps_per_epoch is not None and world > 1:
            steps_per_epoch = steps_per_rank(steps_per_epoch, world)
        resumed_from = None
        state = self.load_checkpoint(checkpoint) if checkpoint is not None else None
        if state is not None:
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            if self.use_amp and state.get("scaler"):
                self.scaler.load_state_dict(state["scaler"])
            start_epoch, step, seconds = state["epoch"] + 1, state["step"], state["seconds"]
            best_score, best_epoch = state["best_score"], state["best_epoch"]
            best_state, steps_per_epoch = state["best_state"], state["steps_per_epoch"]
            self.history = list(state["history"])
            resumed_from = start_epoch

        if steps_per_epoch is not None:
            self._apply_budget(steps_per_epoch)
        schedule = None if steps_per_epoch is None else self.make_schedule(steps_per_epoch)
        total = None if steps_per_epoch is None else self.epochs * steps_per_epoch
        bar = progress_bar(
            total=total, initial=step, enabled=progress and self.dist.is_main, desc="train", unit="step", leave=False
        )
        last_loss = math.nan
        cut_short, step_seconds, estimated = False, None, None
        run_steps = 0  # steps taken by this call (not counting a resumed run's earlier ones)
        step_times: list[float] = []
        stopped_at_plateau = False
        train_seconds = float(self.history[-1].get("train_seconds", 0.0)) if self.history else 0.0
        try:
            epoch = start_epoch - 1
            while epoch + 1 < self.epochs:  # self.epochs is known once the first epoch's length is
                epoch += 1
                if cfg.max_steps is not None and step >= cfg.max_steps:
                    cut_short = True
                    break
                t0 = time.perf_counter()
                bar.set_description(f"train epoch {epoch + 1}/{self.epochs}")
                torch.manual_seed(cfg.seed + epoch)
                batches = make_batches(epoch)
                if steps_per_epoch is None:
                    if not hasattr(batches, "__len__"):
                        batches = list(batches)
                    steps_per_epoch = max(1, len(batches))  # type: ignore[arg-type]
                    if world > 1:
                        steps_per_epoch = steps_per_rank(steps_per_epoch, world)
                    self._apply_budget(steps_per_epoch)
                    schedule = self.make_schedule(steps_per_epoch)
                    bar.total = self.epochs * steps_per_epoch
                    bar.refresh()
                batches = shard_batches(batches, rank, world, steps_per_epoch)
                self.model.train()
                losses: list[float] = []
                parts_sum: dict[str, float] = {}
                assert schedule is not None  # made from steps_per_epoch by now
                t_step = time.perf_counter()
                for batch in batches:
                    inputs, labels, *extras = (self._to_device(b) for b in batch)
                    lr = schedule.lr_at(step)
                    set_lr(self.optimizer, lr)
                    loss, parts = self.train_step(inputs, labels, *extras)
                    losses.append(loss)
                    for k, v in parts.items():
                        parts_sum[k] = parts_sum.get(k, 0.0) + v
                    step += 1
                    run_steps += 1
                    now = time.perf_counter()
                    step_times.append(now - t_step)  # batch building included: what the fit will cost
                    t_step = now
                    limit_hit = cfg.max_steps is not None and step >= cfg.max_steps
                    if estimated is None and (len(step_times) >= ESTIMATE_AFTER or limit_hit):
                        # the first step pays for lazy initialisation: time the later ones when there are
                        timed = step_times[1:] or step_times
                        step_seconds = sum(timed) / len(timed)
                        total_steps = self.epochs * steps_per_epoch
                        estimated = total_steps * step_seconds
                        if self.dist.is_main:
                            self.log(estimate_line(total_steps, step_seconds, self.device, self.epochs))
                    bar.update(1)
                    bar.set_postfix(
                        epoch=epoch,
                        loss=f"{loss:.3f}",
                        lr=f"{lr:.2e}",
                        val_miou=f"{best_score:.3f}" if best_epoch >= 0 else "-",
                    )
                    if limit_hit:
                        break
                if not losses:
                    raise DataError(None, f"epoch {epoch} had no training batches")
                last_loss = self.dist.mean(sum(losses) / len(losses))
                record: dict[str, Any] = {
                    "epoch": epoch,
                    "loss": last_loss,
                    "lr": lr,
                    **{k: v / len(losses) for k, v in parts_sum.items()},
                }
                if cfg.max_steps is not None and step >= cfg.max_steps and len(losses) < steps_per_epoch:
                    # a partial epoch: not validated, no resume checkpoint (module docstring)
                    cut_short = True
                    seconds += time.perf_counter() - t0
                    self.history.append({**record, "seconds": seconds, "cut_short": True, "steps": step})
                    if self.dist.is_main:
                        self.log(f"train: stopped after {step} steps (max_steps={cfg.max_steps}), in epoch {epoch + 1}")
                    break
                train_seconds += time.perf_counter() - t0  # the learning curve's x: training only
                record.update(steps=step, samples=step * cfg.batch_size, train_seconds=train_seconds)
                if validate is not None:
                    metrics = None
                    if self.dist.is_main:  # one rank validates; all select the same best epoch
                        self.model.eval()
                        with torch.no_grad():
                            metrics = validate(self.model)
                        self.model.train()
                    metrics = self.dist.broadcast(metrics)
                    record.update({f"val_{k}": float(v) for k, v in metrics.items() if isinstance(v, int | float)})
                    score = float(metrics[key])
                else:
                    score = -last_loss  # nothing to validate on: keep the lowest training loss
                if score > best_score:
                    best_score, best_epoch = score, epoch
                    best_state = {k: v.detach().to("cpu", copy=True) for k, v in self.model.state_dict().items()}
                seconds += time.perf_counter() - t0
                record["seconds"] = seconds
                self.history.append(record)
                bar.set_postfix(epoch=epoch, loss=f"{last_loss:.3f}", val_miou=f"{best_score:.3f}")
                if checkpoint is not None and self.dist.is_main:
                    self.save_checkpoint(
                        Path(checkpoint),
                        {
                            "format": CHECKPOINT_FORMAT,
                            "config": _jsonable(cfg.as_dict()),
                            "seed": cfg.seed,
                            "world_size": world,
                            "epoch": epoch,
                            "step": step,
                            "seconds": seconds,
                            "steps_per_epoch": steps_per_epoch,
                            "model": self.model.state_dict(),
                            "optimizer": self.optimizer.state_dict(),
                            "scaler": self.scaler.state_dict() if self.use_amp else None,
                            "best_score": best_score,
                            "best_epoch": best_epoch,
                            "best_state": best_state,
                            "history": self.history,
                        },
                    )
                self.dist.barrier()  # no rank runs ahead of the checkpoint it may have to resume from
                if (
                    cfg.stop_at_plateau
                    and validate is not None
                    and learning_curve(self.history).may_stop_early(step * cfg.batch_size, cfg.max_samples)
                ):
                    stopped_at_plateau = True
                    if self.dist.is_main:
                        self.log(f"train: held-out mIoU plateaued after {step} steps (epoch {epoch + 1}): stopping")
                    break
        finally:
            bar.close()

        if best_state is not None and cfg.keep == "best":
            self.model.load_state_dict(best_state)
        self.model.eval()
        best = next((h for h in self.history if h["epoch"] == best_epoch), {})
        # the epoch whose weights the model now holds: under keep="last" not the best one
        kept = best if cfg.keep == "best" else (self.history[-1] if self.history else {})
        from lzbench.nn.budget import fit_summary

        return {
            **fit_summary(learning_curve(self.history), step, cfg.batch_size, cfg.max_samples),
            "stopped_at_plateau": stopped_at_plateau,
            "epochs": self.epochs,
            "steps": step,
            "steps_per_epoch": steps_per_epoch,
            "seconds": seconds,
            "best_epoch": best_epoch,
            "keep": cfg.keep,
            "kept_epoch": kept.get("epoch", best_epoch),
            "kept_val_miou": kept.get("val_miou"),
            "select_on": cfg.select_on,
            "best_score": best_score,
            "best_val_miou": best.get("val_miou"),
            "best_val_pixel_miou": best.get("val_pixel_miou"),
            "final_loss": self.history[-1]["loss"] if self.history else last_loss,
            "resumed_from": resumed_from,
            "device": str(self.device),
            "amp": self.use_amp,
            "world_size": world,
            "cut_short": cut_short,
            "max_steps": cfg.max_steps,
            "step_seconds": step_seconds,
            "estimated_seconds": estimated,
            "channels_last": self.channels_last,
            "history": copy.deepcopy(self.history),
        }


def learning_curve(history: Sequence[dict[str, Any]]):
    """The held-out learning curve of a trainer's history (validated epochs only)."""
    from lzbench.nn.budget import LearningCurve

    curve = LearningCurve()
    for h in history:
        if "val_miou" in h and "steps" in h:
            curve.add(h["steps"], h["samples"], h.get("train_seconds", h["seconds"]), h["val_miou"])
    return curve


def _jsonable(obj: Any) -> Any:
    """Tuples as lists, so configs compare equal after a torch.save round trip."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return obj


def _slice_batch(x: Any, sl: slice, n: int) -> Any:
    """A per-sample extra (its first dimension the batch's n) sliced with the batch; others as they are."""
    if isinstance(x, Tensor) and x.dim() > 0 and x.shape[0] == n:
        return x[sl]
    return x
