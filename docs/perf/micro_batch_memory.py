"""Peak RSS of one training step of CENet at paper scale with and without gradient accumulation.

`lzbench.nn.trainer.TrainConfig.micro_batch` (method option `micro_batch`) runs a batch as slices
whose activations are freed before the next slice runs. One process per configuration, as the peak
RSS (`ru_maxrss`) never goes down:

    .venv/bin/python docs/perf/micro_batch_memory.py 6 2   # batch 6 as 3 x 2
    .venv/bin/python docs/perf/micro_batch_memory.py 2     # batch 2 at once

Reference-width cenet-ortho network (paper scale: 300 x 300 x 5 input, auxiliary heads, the
reference loss), random inputs, fp32, CPU. Results: docs/perf/paper-scale.md.
"""

from __future__ import annotations

import resource
import sys
import time

import torch

from lzbench.nn.trainer import TrainConfig, Trainer
from lzbench.registry import create_method


def main() -> None:
    batch = int(sys.argv[1])
    micro = int(sys.argv[2]) if len(sys.argv) > 2 else None
    torch.manual_seed(0)
    method = create_method("cenet-ortho", scale="paper")
    s = method.settings
    cfg = TrainConfig(
        epochs=1, batch_size=batch, lr=float(s.lr), lovasz_weight=float(s.lovasz_weight),
        aux_weights=tuple(s.aux_weights), micro_batch=micro,
    )  # fmt: skip
    trainer = Trainer(method.model, cfg, torch.tensor([0.0, 1.0, 1.0]))
    x, y = torch.randn(batch, 5, 300, 300), torch.randint(0, 3, (batch, 300, 300))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    loss, _ = trainer.train_step(x, y)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        f"batch {batch} micro_batch {micro}: peak RSS {peak / 2**20:.2f} GiB "
        f"(before the step {before / 2**20:.2f}), step {time.perf_counter() - t:.1f} s, loss {loss:.4f}"
    )


if __name__ == "__main__":
    main()
