"""Learning-rate schedules as pure functions of the global iteration (so resuming is exact).

`WarmupCosineRestarts` is CENet's `CosineAnnealingWarmUpRestarts` (docs/reference.md §1.6), stepped every
iteration: within each cycle of `cycle_steps` iterations the rate rises linearly from `base_lr` to
`max_lr` over `warmup_steps`, then follows a half cosine back to `base_lr`; the next cycle is
`t_mult` times as long and its peak is `gamma` times lower. The LZ configuration is base 1e-4,
peak 1e-2, warm-up 1 epoch, cycle 50 epochs, t_mult 1, gamma 1 (two identical cycles in 100 epochs).

`FidnetManualSchedule` is FiDNet's `get_lr_manually_1(epoch // 2)` (docs/reference.md §3a), used with AdamW:
a fixed table of rates, each held for two epochs; `stretch_to_epochs` maps the 26-epoch table onto
a shorter or longer run (our option; the reference has none).
"""

from __future__ import annotations

import math

from torch.optim import Optimizer


class WarmupCosineRestarts:
    def __init__(
        self, base_lr: float, max_lr: float, warmup_steps: int, cycle_steps: int, t_mult: int = 1, gamma: float = 1.0
    ):
        if cycle_steps < 1 or warmup_steps < 0 or warmup_steps >= cycle_steps:
            raise ValueError(f"need 0 <= warmup_steps ({warmup_steps}) < cycle_steps ({cycle_steps})")
        if t_mult < 1:
            raise ValueError(f"t_mult must be >= 1, got {t_mult}")
        self.base_lr, self.max_lr = float(base_lr), float(max_lr)
        self.warmup_steps, self.cycle_steps = int(warmup_steps), int(cycle_steps)
        self.t_mult, self.gamma = int(t_mult), float(gamma)

    def _cycle(self, step: int) -> tuple[int, int, int]:
        """(cycle index, step within the cycle, cycle length) of global `step`."""
        if self.t_mult == 1:
            return step // self.cycle_steps, step % self.cycle_steps, self.cycle_steps
        cycle, start, length = 0, 0, self.cycle_steps
        while step >= start + length:  # cycles grow geometrically, so this runs O(log step) times
            start += length
            length *= self.t_mult
            cycle += 1
        return cycle, step - start, length

    def lr_at(self, step: int) -> float:
        cycle, t, length = self._cycle(int(step))
        peak = self.max_lr * self.gamma**cycle
        if t < self.warmup_steps:
            return self.base_lr + (peak - self.base_lr) * t / self.warmup_steps
        phase = (t - self.warmup_steps) / (length - self.warmup_steps)
        return self.base_lr + (peak - self.base_lr) * (1.0 + math.cos(math.pi * phase)) / 2.0


class FidnetManualSchedule:
    TABLE = (0.0004, 0.0008, 0.0012, 0.0016, 0.002, 0.0016, 0.0012, 0.0008, 0.0012, 0.0006, 0.0008, 0.0004, 0.0002)
    EPOCHS_PER_VALUE = 2

    def __init__(self, steps_per_epoch: int, stretch_to_epochs: int | None = None):
        self.steps_per_epoch = max(1, int(steps_per_epoch))
        self.reference_epochs = len(self.TABLE) * self.EPOCHS_PER_VALUE
        self.stretch_to_epochs = stretch_to_epochs

    def lr_at(self, step: int) -> float:
        epoch = int(step) // self.steps_per_epoch  # the reference sets the rate once per epoch
        if self.stretch_to_epochs:
            epoch = int(epoch * self.reference_epochs / self.stretch_to_epochs)
        return self.TABLE[min(epoch // self.EPOCHS_PER_VALUE, len(self.TABLE) - 1)]


class ConstantSchedule:
    def __init__(self, lr: float):
        self.lr = float(lr)

    def lr_at(self, step: int) -> float:
        return self.lr


def set_lr(optimizer: Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr
