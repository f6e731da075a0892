"""What the runner calls: the map crops and the raw scans of a dataset split, per scale preset.

* `map_crops(dataset, "train", scale, seed)`: `scale.train_crops` random training crops
  (`crop.training_crops`, at least `scale.min_crop_points` points each, reproducible by seed), spread
  evenly over the split's sequences, one map per sequence.
* `map_crops(dataset, "val", scale)`: `scale.val_crops` Algorithm-1 crops evenly spaced along the
  validation trajectory, cut in real time as the map grows (`crop.stream_crops`), so a crop holds only
  what was mapped up to its pose, as in flight. Empty crops are skipped.
* `raw_scans(dataset, split, scale)`: at most `scale.max_eval_frames` raw scans of the split (in the
  sensor frame, with their poses), evenly spaced over the split's frames.

Each split's maps are built once per process and kept, with the crops, in a small in-memory cache
keyed by the dataset (class, name, root, scale, seed, splits); `clear_cache()` empties it.
"""

from __future__ import annotations

import numpy as np

from lzbench.dataset import Dataset
from lzbench.pipeline.crop import algorithm1_steps, stream_crops, training_crops
from lzbench.pipeline.mapping import PointMap, build_map
from lzbench.scales import Scale
from lzbench.types import Crop, Frame

LAG = 10  # Algorithm 1's pose lag

_MAPS: dict[tuple, PointMap] = {}
_CROPS: dict[tuple, list[Crop]] = {}


def clear_cache() -> None:
    _MAPS.clear()
    _CROPS.clear()


def _dataset_key(dataset: Dataset) -> tuple:
    root = dataset.ensure_ready()
    splits = getattr(dataset, "_splits", None)
    return (
        type(dataset).__module__,
        type(dataset).__qualname__,
        dataset.name,
        str(root),
        dataset.scale,
        dataset.seed,
        repr(splits),
    )


def split_map(dataset: Dataset, split: str, sequence: str) -> PointMap:
    """The full map of one sequence of a split (built once per process)."""
    key = (_dataset_key(dataset), split, sequence)
    if key not in _MAPS:
        seq = next(s for s in dataset.sequences(split) if s.name == sequence)
        _MAPS[key] = build_map(seq.frames(labels=True), sequence=sequence)
    return _MAPS[key]


def _even_counts(n: int, parts: int) -> list[int]:
    return [n // parts + (1 if i < n % parts else 0) for i in range(parts)]


def map_crops(dataset: Dataset, split: str, scale: Scale, seed: int = 0) -> list[Crop]:
    """Training crops (split "train") or Algorithm-1 crops (any other split); module docstring."""
    key = (
        _dataset_key(dataset),
        split,
        scale.name,
        scale.train_crops,
        scale.val_crops,
        scale.min_crop_points,
        scale.crop_size_m,
        seed if split == "train" else None,
    )
    if key in _CROPS:
        return _CROPS[key]
    seqs = dataset.sequences(split)
    size = (scale.crop_size_m, scale.crop_size_m)
    crops: list[Crop] = []
    if split == "train":
        for j, (seq, n) in enumerate(zip(seqs, _even_counts(scale.train_crops, len(seqs)))):
            pmap = split_map(dataset, split, seq.name)
            crops += training_crops(pmap, n, size=size, min_points=scale.min_crop_points, seed=seed * 1009 + j)
    else:
        steps = [(s, k) for s in range(len(seqs)) for k, _ in algorithm1_steps(len(seqs[s]), LAG)]
        if steps:
            pick = np.unique(np.linspace(0, len(steps) - 1, min(scale.val_crops, len(steps))).round().astype(int))
            wanted = [steps[i] for i in pick]
            for s, seq in enumerate(seqs):
                at = [k for (ws, k) in wanted if ws == s]
                pmap = PointMap(sequence=seq.name)
                if at:
                    # the stream adds every frame, so the map is complete afterwards: keep it
                    crops += [
                        c
                        for c in stream_crops(seq.frames(labels=True), size=size, lag=LAG, at=at, pmap=pmap)
                        if len(c.cloud)
                    ]
                    pmap.compact()
                    _MAPS.setdefault((_dataset_key(dataset), split, seq.name), pmap)
    for i, c in enumerate(crops):
        c.index = i
    _CROPS[key] = crops
    return crops


def raw_scans(dataset: Dataset, split: str, scale: Scale) -> list[Frame]:
    """At most `scale.max_eval_frames` raw scans of the split, evenly spaced, in the sensor frame."""
    seqs = dataset.sequences(split)
    index = [(s, i) for s, seq in enumerate(seqs) for i in range(len(seq))]
    if not index:
        return []
    count = min(scale.max_eval_frames, len(index))
    pick = np.unique(np.linspace(0, len(index) - 1, count).round().astype(int))
    poses: dict[int, np.ndarray] = {}
    frames = []
    for s, i in (index[p] for p in pick):
        seq = seqs[s]
        if s not in poses:
            has_poses = (seq.path / "poses.txt").exists()
            poses[s] = seq.poses() if has_poses else np.tile(np.eye(4), (len(seq), 1, 1))
        p = poses[s]
        frames.append(
            Frame(
                cloud=seq.cloud(i, labels=True),
                pose=p[i],
                index=i,
                sequence=seq.name,
                end_pose=p[i + 1] if i + 1 < len(p) else None,
            )
        )
    return frames
