"""Data-parallel training under `torchrun` (DistributedDataParallel), for the shared `Trainer`.

`torchrun --nproc_per_node=N -m lzbench train ...` starts N processes and gives each RANK,
WORLD_SIZE, LOCAL_RANK and a rendezvous address in its environment. `DistContext.from_env()` reads
them; `setup()` joins the process group (NCCL on CUDA, Gloo on CPU) and, on CUDA, pins each process
to the GPU of its LOCAL_RANK. Without those variables the context is a single process and nothing
here does anything, so every code path is the same one with world size 1.

What the trainer does with it (docs/running.md, "Training on several GPUs"):
- each rank takes every world-th batch of an epoch (`shard_batches`); an epoch has
  floor(batches / world) steps on every rank, so the ranks never wait on a missing step;
- DDP averages the gradients, so one step sees world x batch_size samples (batch_size is per
  process, as in the reference trainers) and the learning rate is not rescaled;
- rank 0 alone validates, keeps the progress bar and writes checkpoints; it sends the validation
  metrics to the other ranks, so all of them select the same best epoch.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @classmethod
    def from_env(cls) -> DistContext:
        """What torchrun (or SLURM via torchrun) put in the environment; single process otherwise."""
        try:
            world = int(os.environ.get("WORLD_SIZE", "1"))
            rank = int(os.environ.get("RANK", "0"))
            local = int(os.environ.get("LOCAL_RANK", str(rank)))
        except ValueError as exc:
            raise ValueError(f"RANK / WORLD_SIZE / LOCAL_RANK must be integers: {exc}") from exc
        if world < 1 or not 0 <= rank < world:
            raise ValueError(f"bad torchrun environment: RANK={rank} WORLD_SIZE={world}")
        return cls(rank, world, local)

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def device_for(self, device: torch.device) -> torch.device:
        """On CUDA each process uses the GPU of its local rank; CPU stays CPU."""
        if self.distributed and device.type == "cuda" and device.index is None:
            return torch.device("cuda", self.local_rank)
        return device

    def setup(self, device: torch.device) -> None:
        """Join the process group (once per process); a no-op for a single process."""
        if not self.distributed:
            return
        import torch.distributed as dist

        if not dist.is_initialized():
            if device.type == "cuda":
                torch.cuda.set_device(device)
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if dist.get_world_size() != self.world_size:
            raise RuntimeError(f"process group has {dist.get_world_size()} ranks, environment says {self.world_size}")

    def wrap(self, model: nn.Module, device: torch.device) -> nn.Module:
        """The model DDP trains (the module itself for one process)."""
        if not self.distributed:
            return model
        from torch.nn.parallel import DistributedDataParallel

        ids = [device.index] if device.type == "cuda" else None
        return DistributedDataParallel(model, device_ids=ids)

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's `obj` on every rank (validation metrics, the resume state)."""
        if not self.distributed:
            return obj
        import torch.distributed as dist

        box = [obj if self.is_main else None]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def mean(self, value: float) -> float:
        """The mean of `value` over the ranks (the epoch's training loss in the history)."""
        if not self.distributed:
            return value
        import torch.distributed as dist

        t = torch.tensor([float(value)], dtype=torch.float64)
        dist.all_reduce(t)  # Gloo reduces CPU tensors; NCCL would need it on the GPU
        return float(t.item()) / self.world_size

    def barrier(self) -> None:
        if self.distributed:
            import torch.distributed as dist

            dist.barrier()


def steps_per_rank(n_batches: int, world_size: int) -> int:
    """Steps of one epoch on each rank: the batches that fill a whole round of all ranks."""
    if n_batches < world_size:
        raise ValueError(
            f"an epoch has {n_batches} batches, fewer than the {world_size} processes: "
            "use fewer processes, a smaller batch_size or more training data"
        )
    return n_batches // world_size


def shard_batches(batches: Iterable, rank: int, world_size: int, steps: int) -> Iterator:
    """This rank's batches: positions rank, rank + world, ... (`steps` of them).

    An iterable with a `shard(rank, world_size)` method builds only its own batches; any other is
    walked and the other ranks' batches skipped (a generator then still builds them).
    """
    if world_size == 1:
        return iter(batches)
    shard = getattr(batches, "shard", None)
    own = shard(rank, world_size) if callable(shard) else itertools.islice(batches, rank, None, world_size)
    return itertools.islice(own, steps)
