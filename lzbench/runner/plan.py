"""What a run computes: its cells (method x dataset x seed x backend), their order, shards and names."""

from __future__ import annotations

import fnmatch
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from lzbench.errors import LzbenchError, UnknownNameError
from lzbench.mixture import SEPARATOR, is_mixture, mixture_parts
from lzbench.results import NO_NETWORK, cell_sort_key

DEFAULT_DATASETS = ("holyrood-paradise-sim", "lighthouse-bell412-sim", "hkairport-amtown-sim")


@dataclass(frozen=True, order=True)
class Cell:
    method: str
    dataset: str
    backend: str
    seed: int = 0
    train: str = ""  # the training dataset when it is not `dataset` (`run --train-on`), else ""

    @property
    def key(self) -> tuple[str, str, str, int, str]:
        """The cell's identity, as `lzbench.results.cell_key` gives it for a record."""
        return (self.method, self.dataset, self.backend, self.seed, self.train)

    @property
    def train_dataset(self) -> str:
        return self.train or self.dataset

    @property
    def files_name(self) -> str:
        """The dataset part of the cell's file paths (a cross-dataset cell's names both)."""
        from lzbench.results import RunFolder

        return RunFolder.cross_name(self.dataset, self.train)

    @property
    def group(self) -> tuple[str, str, int]:
        """The cells that share one fit (and one checkpoint): every backend and evaluation dataset
        of a method, training dataset and seed."""
        return (self.method, self.train_dataset, self.seed)

    def __str__(self) -> str:
        on = f" (trained on {self.train})" if self.train else ""
        return f"{self.method} / {self.dataset}{on} / {self.backend} / seed {self.seed}"


def plan_cells(
    methods: Sequence[str],
    datasets: Sequence[str],
    backends: Sequence[str],
    uses_backends: Callable[[str], bool],
    seeds: Sequence[int] = (0,),
    train_on: Sequence[str] | None = None,
) -> list[Cell]:
    """Every (method, dataset, seed, backend) cell, in canonical order; a method that uses no
    backend gets one cell per seed. `train_on`: every cell once per training dataset (a training
    dataset equal to the evaluated one is the plain cell)."""
    cells = set()
    for m in methods:
        for d in datasets:
            for t in train_on or [d]:
                for s in seeds:
                    for b in backends if uses_backends(m) else [NO_NETWORK]:
                        cells.add(Cell(m, d, b, int(s), "" if t == d else t))
    return sorted(cells, key=lambda c: cell_sort_key(*c.key))


def parse_shard(text: str) -> tuple[int, int]:
    """'i/n' with 0 <= i < n (SLURM: --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT)."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m or int(m.group(2)) < 1 or int(m.group(1)) >= int(m.group(2)):
        raise LzbenchError(f"bad shard {text!r}: expected i/n with 0 <= i < n, e.g. 0/4")
    return int(m.group(1)), int(m.group(2))


def shard_cells(cells: Sequence[Cell], index: int, count: int) -> list[Cell]:
    """A deterministic share: (method, dataset, seed) groups dealt round-robin in canonical order.

    Sharding by group, not by cell, keeps a method's training and all its backends on one shard,
    so no two shards train the same checkpoint (a seed is its own checkpoint). With one seed the
    groups, and so the shares, are those of the (method, dataset) groups before seeds.
    """
    groups = sorted({c.group for c in cells})
    mine = {g for i, g in enumerate(groups) if i % count == index}
    return [c for c in cells if c.group in mine]


def resolve_names(kind: str, requested: Iterable[str] | None, known: list[str], default: Sequence[str]) -> list[str]:
    """Comma lists / globs -> names, in the order asked; an unmatched name raises UnknownNameError."""
    out: list[str] = []
    for item in requested or default:
        for part in [p.strip() for p in str(item).split(",") if p.strip()]:
            base = part.partition(":")[0] if kind == "dataset" else part
            if kind == "dataset" and is_mixture(part, known):  # A+B (lzbench.mixture): each part by its exact name
                for piece in mixture_parts(part, known):
                    if piece.partition(":")[0] not in known:
                        raise UnknownNameError(kind, piece, known)
                matched = [SEPARATOR.join(mixture_parts(part, known))]  # "A + B" is "A+B"
            elif kind == "dataset" and ":" in part:
                matched = [part] if base in known else []
            else:
                matched = [n for n in known if fnmatch.fnmatchcase(n, part)]
            if not matched:
                raise UnknownNameError(kind, part, known)
            out.extend(n for n in matched if n not in out)
    return out
