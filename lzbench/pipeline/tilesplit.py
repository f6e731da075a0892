"""A spatial train/val split of map tiles, for `lzbench import --val-fraction`.

Neighbouring tiles of one survey look alike (same field, same roof, the same tree cut in two by a
tile edge), so a random split of tiles scores a method on near-copies of its training data. The
split here is by blocks: the tiles are grouped into squares of `block` x `block` tiles and whole
blocks go to val (scikit-learn's `GroupShuffleSplit`, seeded), so no tile, and no block, is on both
sides, and val lies at least one block edge away from most training tiles.

`val_fraction` is the share of blocks (not of tiles or points) that go to val, rounded up, as
GroupShuffleSplit does; at least one block stays in train.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lzbench.errors import DataError


@dataclass(frozen=True)
class TileSplit:
    train: np.ndarray  # indices of the training tiles, in their original (survey) order
    val: np.ndarray  # indices of the validation tiles, in their original order
    groups: np.ndarray  # (n_tiles,) block id of each tile

    def describe(self, val_fraction: float, block: int, seed: int) -> dict[str, object]:
        """What dataset.json records: enough to redo the split."""
        return {
            "method": "GroupShuffleSplit over blocks of tiles",
            "val_fraction": float(val_fraction),
            "block_tiles": int(block),
            "seed": int(seed),
            "blocks": int(self.groups.max()) + 1 if len(self.groups) else 0,
            "train_blocks": int(len(np.unique(self.groups[self.train]))),
            "val_blocks": int(len(np.unique(self.groups[self.val]))),
            "train_tiles": int(len(self.train)),
            "val_tiles": int(len(self.val)),
        }


def tile_blocks(ij: np.ndarray, block: int) -> np.ndarray:
    """Block id (0..n_blocks-1) of each tile from its integer tile coordinates `ij` (n, 2)."""
    ij = np.asarray(ij, dtype=np.int64).reshape(-1, 2)
    if block < 1:
        raise ValueError(f"block must be >= 1 tile, got {block}")
    cells = np.floor_divide(ij - ij.min(axis=0, initial=0), block) if len(ij) else ij
    _, groups = np.unique(cells, axis=0, return_inverse=True)
    return np.asarray(groups, dtype=np.int64).ravel()


def split_tiles_spatially(
    ij: np.ndarray, val_fraction: float, block: int = 2, seed: int = 0, source: str | None = None
) -> TileSplit:
    """Train and val tile indices; whole blocks of `block` x `block` tiles go to one side."""
    from sklearn.model_selection import GroupShuffleSplit

    if not 0.0 < val_fraction < 1.0:
        raise DataError(source, f"--val-fraction must lie strictly between 0 and 1, got {val_fraction}")
    groups = tile_blocks(ij, block)
    n_blocks = int(groups.max()) + 1 if len(groups) else 0
    if n_blocks < 2:
        raise DataError(
            source,
            f"the map has {len(groups)} tile(s) in {n_blocks} block(s) of {block} x {block} tiles: "
            "a spatial split needs at least 2 blocks (use a smaller --tile-size or --val-block)",
        )
    splitter = GroupShuffleSplit(n_splits=1, test_size=val_fraction, random_state=seed)
    try:
        train, val = next(splitter.split(np.zeros(len(groups)), groups=groups))
    except ValueError as exc:  # e.g. a fraction that leaves no block for training
        raise DataError(source, f"cannot split {n_blocks} blocks with --val-fraction {val_fraction}: {exc}") from None
    return TileSplit(train=np.sort(train), val=np.sort(val), groups=groups)
