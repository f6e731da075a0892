"""One training run of the shared Trainer for tests/test_distributed.py.

    torchrun --standalone --nproc_per_node=2 tests/helpers/ddp_worker.py OUT   # DDP, batch 2 per rank
    python tests/helpers/ddp_worker.py OUT --reference                       # 1 process, batch 4

Both see the same samples in the same steps: rank r of the DDP run takes batches r, r + 2, ...,
and the reference concatenates batches 2k and 2k + 1 into its step k. With a mean loss and no
BatchNorm, DDP's averaged gradient equals the reference's, so the weights must match.
Writes OUT/rank{R}.pt (final weights, the fit report) and the trainer's checkpoint OUT/ckpt.pt.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from lzbench.nn.trainer import TrainConfig, Trainer

N_BATCHES, BATCH = 6, 2


def sample_batch(epoch: int, b: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1000 * epoch + b)
    x = torch.randn(BATCH, 2, 8, 8, generator=g)
    y = (x[:, 0] > x[:, 1]).long() + 1  # a learnable rule, classes 1 and 2
    return x, y


class EpochBatches:
    """Sized and shardable, like the CENet batches (only a rank's own batches are built)."""

    def __init__(self, epoch: int):
        self.epoch = epoch

    def __len__(self) -> int:
        return N_BATCHES

    def __iter__(self):
        return (sample_batch(self.epoch, b) for b in range(N_BATCHES))

    def shard(self, rank: int, world: int):
        return (sample_batch(self.epoch, b) for b in range(rank, N_BATCHES, world))


def reference_batches(epoch: int):
    pairs = [(sample_batch(epoch, b), sample_batch(epoch, b + 1)) for b in range(0, N_BATCHES, 2)]
    return [(torch.cat([a[0], b[0]]), torch.cat([a[1], b[1]])) for a, b in pairs]


def main() -> None:
    out = Path(sys.argv[1])
    reference = "--reference" in sys.argv
    torch.manual_seed(0)
    model = nn.Sequential(nn.Conv2d(2, 4, 3, padding=1), nn.ReLU(), nn.Conv2d(4, 3, 1))
    cfg = TrainConfig(
        epochs=3,
        batch_size=BATCH * (2 if reference else 1),
        lr=0.2,
        optimizer="sgd",
        weight_decay=0.0,
        schedule="constant",
        seed=0,
    )

    def loss_fn(outputs, labels):
        return F.cross_entropy(outputs, labels)

    val_x, val_y = sample_batch(99, 0)

    def validate(m: nn.Module) -> dict[str, float]:
        acc = float((m(val_x).argmax(1) == val_y).float().mean())
        return {"miou": acc}

    trainer = Trainer(model, cfg, torch.ones(3), loss_fn=loss_fn)
    make = reference_batches if reference else EpochBatches
    report = trainer.fit(make, validate, checkpoint=None if reference else out / "ckpt.pt", progress=False)
    rank = trainer.dist.rank
    final = {k: v.clone() for k, v in model.state_dict().items()}
    torch.save(
        {"report": {k: v for k, v in report.items() if k != "history"}, "history": report["history"], "weights": final},
        out / f"{'reference' if reference else f'rank{rank}'}.pt",
    )


if __name__ == "__main__":
    main()
