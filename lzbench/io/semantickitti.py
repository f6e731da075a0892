"""SemanticKITTI layout: sequences/NN/{velodyne/*.bin, labels/*.label, predictions/*.label, poses.txt}.

lzbench adds optional per-point folders beside velodyne/: `times/*.bin` (float64 seconds from the
scan start), `rings/*.bin` (uint16 ring or line id) and `materials/*.bin` (uint8 material id).

A tree's labels.yaml (`write_label_config`) is both lzbench's label schema and a data config that
semantic-kitti-api's evaluate_semantics.py and visualize.py read (`-dc` / `-c`): the schema's maps
plus `split:` (train / valid / test sequence lists), which evaluate_semantics.py needs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import yaml

from lzbench.errors import DataError
from lzbench.fsutil import write_bytes, write_text
from lzbench.labels import LabelSchema
from lzbench.types import Frame, PointCloud

LABEL_CONFIG = "labels.yaml"
# semantic-kitti-api's split names; lzbench's "val" is its "valid"
SPLIT_NAMES = {"train": "train", "val": "valid", "valid": "valid", "test": "test"}

EXTRA_FIELDS = {"times": ("time", np.float64), "rings": ("ring", np.uint16), "materials": ("materials", np.uint8)}


def read_bin(path: str | Path, mmap: bool = True, validate: bool = True) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity; memory-mapped unless `mmap=False`.

    validate: raise DataError if a coordinate or an intensity is NaN/inf (intensity is a network
    input: a NaN there surfaces as a NaN training loss that names no file)."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise DataError(path, f"cannot read scan: {exc.strerror}") from exc
    if size % 16:
        raise DataError(path, f"size {size} bytes is not a multiple of 16 (float32 x, y, z, intensity): truncated?")
    if size == 0:
        return np.zeros((0, 4), np.float32)
    data = (
        np.memmap(path, dtype=np.float32, mode="r").reshape(-1, 4)
        if mmap
        else np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    )
    if validate:
        finite = np.isfinite(data)
        if not finite[:, :3].all():
            bad = ~finite[:, :3].all(axis=1)
            raise DataError(
                path,
                f"{int(bad.sum())} points have NaN/inf coordinates (first at index {int(np.flatnonzero(bad)[0])})",
            )
        if not finite[:, 3].all():
            bad = ~finite[:, 3]
            raise DataError(
                path, f"{int(bad.sum())} points have NaN/inf intensity (first at index {int(np.flatnonzero(bad)[0])})"
            )
    return data


def write_bin(path: str | Path, xyz: np.ndarray, intensity: np.ndarray | None = None) -> None:
    arr = np.zeros((len(xyz), 4), np.float32)
    arr[:, :3] = xyz
    if intensity is not None:
        arr[:, 3] = intensity
    write_bytes(path, arr.tobytes())


def read_label(path: str | Path, n_points: int | None = None, schema: LabelSchema | None = None) -> np.ndarray:
    """Internal labels (uint8 0/1/2) from a uint32 .label file (semantic id in the low 16 bits)."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise DataError(path, f"cannot read labels: {exc.strerror}") from exc
    if size % 4:
        raise DataError(path, f"size {size} bytes is not a multiple of 4 (uint32 labels): truncated?")
    raw = np.fromfile(path, dtype=np.uint32)
    if n_points is not None and len(raw) != n_points:
        raise DataError(path, f"{len(raw)} labels for a scan of {n_points} points")
    return (schema or LabelSchema.default()).to_internal(raw, source=path)


def write_label(path: str | Path, internal: np.ndarray, schema: LabelSchema | None = None) -> None:
    write_bytes(path, (schema or LabelSchema.default()).to_disk(internal).astype(np.uint32).tobytes())


def read_extra(path: str | Path, dtype, n_points: int) -> np.ndarray:
    path = Path(path)
    item = np.dtype(dtype).itemsize
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise DataError(path, f"cannot read: {exc.strerror}") from exc
    if size != n_points * item:
        raise DataError(path, f"{size // item} entries ({size} bytes) for a scan of {n_points} points")
    return np.fromfile(path, dtype=dtype)


def read_poses(path: str | Path) -> np.ndarray:
    """(M, 4, 4) float64 sensor-to-world poses from KITTI's 12 numbers per line."""
    path = Path(path)
    if not path.exists():
        raise DataError(path, "poses.txt is missing; poses are needed to build a map")
    try:
        text = path.read_bytes().decode("ascii")
    except UnicodeDecodeError as exc:
        raise DataError(path, f"not a text file of numbers (byte {exc.start} is not ASCII)") from exc
    rows = []
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            vals = [float(v) for v in line.split()]
        except ValueError as exc:
            raise DataError(path, f"line {i}: not a number ({exc})") from exc
        if len(vals) != 12:
            raise DataError(path, f"line {i}: {len(vals)} numbers, a KITTI pose has 12")
        rows.append(vals)
    tail = text[len(text.rstrip(" \t\r\n")) :]
    if text.strip(" \t\r\n") and "\n" not in tail and "\r" not in tail:
        # a file cut inside its last number still parses, as a different pose
        raise DataError(path, "the last line has no newline: truncated? (add one if the file is complete)")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if rows:
        poses[:, :3, :] = np.asarray(rows).reshape(-1, 3, 4)
    if not np.isfinite(poses).all():
        raise DataError(path, "poses contain NaN/inf")
    return poses


def write_poses(path: str | Path, poses: np.ndarray) -> None:
    lines = [" ".join(f"{v:.9e}" for v in p[:3, :].ravel()) for p in np.asarray(poses)]
    write_text(path, "\n".join(lines) + ("\n" if lines else ""))


class SequenceDir:
    """One `sequences/NN` folder: scans listed by sorted file name, as the reference parsers do."""

    def __init__(self, path: str | Path, schema: LabelSchema | None = None):
        self.path = Path(path)
        self.name = self.path.name
        self.schema = schema or LabelSchema.default()
        if not (self.path / "velodyne").is_dir():
            raise DataError(self.path, "no velodyne/ folder: not a SemanticKITTI sequence")
        self.scans = sorted((self.path / "velodyne").glob("*.bin"))

    def __len__(self) -> int:
        return len(self.scans)

    def poses(self) -> np.ndarray:
        poses = read_poses(self.path / "poses.txt")
        if len(poses) != len(self.scans):
            raise DataError(self.path / "poses.txt", f"{len(poses)} poses for {len(self.scans)} scans")
        return poses

    def cloud(self, i: int, labels: bool = True) -> PointCloud:
        scan = self.scans[i]
        data = read_bin(scan)
        n = len(data)
        kw = {}
        label_path = self.path / "labels" / (scan.stem + ".label")
        if labels and label_path.exists():
            kw["labels"] = read_label(label_path, n, self.schema)
        for folder, (field, dtype) in EXTRA_FIELDS.items():
            p = self.path / folder / scan.name
            if p.exists():
                kw[field] = read_extra(p, dtype, n)
        return PointCloud(xyz=np.asarray(data[:, :3]), intensity=np.asarray(data[:, 3]), **kw)

    def frames(self, labels: bool = True, need_poses: bool = True):
        poses = self.poses() if need_poses else np.tile(np.eye(4), (len(self.scans), 1, 1))
        for i in range(len(self.scans)):
            yield Frame(
                cloud=self.cloud(i, labels),
                pose=poses[i],
                index=i,
                sequence=self.name,
                end_pose=poses[i + 1] if i + 1 < len(poses) else None,
            )


def write_frame(
    seq_dir: str | Path, index: int, cloud: PointCloud, schema: LabelSchema | None = None, labels_folder: str = "labels"
) -> None:
    """Write one scan (and whichever per-point fields it has) under `seq_dir`."""
    seq_dir = Path(seq_dir)
    stem = f"{index:06d}"
    write_bin(seq_dir / "velodyne" / f"{stem}.bin", cloud.xyz, cloud.intensity)
    if cloud.labels is not None:
        write_label(seq_dir / labels_folder / f"{stem}.label", cloud.labels, schema)
    for folder, (field, dtype) in EXTRA_FIELDS.items():
        value = getattr(cloud, field)
        if value is not None:
            write_bytes(seq_dir / folder / f"{stem}.bin", np.asarray(value, dtype=dtype).tobytes())


def write_predictions(seq_dir: str | Path, index: int, labels: np.ndarray, schema: LabelSchema | None = None) -> None:
    write_label(Path(seq_dir) / "predictions" / f"{index:06d}.label", labels, schema)


def _split_entry(name: object) -> int | str:
    # semantic-kitti-api formats a sequence as '{0:02d}'.format(int(s)): digits are written as the
    # numbers its own config holds; other names stay strings (that tool cannot read them anyway)
    text = str(name)
    return int(text) if text.isdigit() else text


def label_config_split(split: Mapping[str, Sequence[object]] | None) -> dict[str, list[int | str]]:
    """`split:` as semantic-kitti-api's config has it: train, valid and test lists, always all three."""
    out: dict[str, list[int | str]] = {"train": [], "valid": [], "test": []}
    for key, seqs in (split or {}).items():
        if key not in SPLIT_NAMES:
            raise ValueError(f"unknown split {key!r}; known: {', '.join(SPLIT_NAMES)}")
        out[SPLIT_NAMES[key]] = [_split_entry(s) for s in seqs]
    return out


def write_label_config(
    folder: str | Path, schema: LabelSchema | None = None, split: Mapping[str, Sequence[object]] | None = None
) -> Path:
    """Write FOLDER/labels.yaml: the schema (labels, color_map, learning maps) plus `split:`.

    `split` maps lzbench's split names (train, val; test and valid are accepted too) to sequence
    names. LabelSchema.from_yaml ignores the `split:` key, so the file stays lzbench's schema file.
    """
    data = yaml.safe_load((schema or LabelSchema.default()).to_yaml())
    data["split"] = label_config_split(split)
    path = Path(folder) / LABEL_CONFIG
    write_text(path, yaml.safe_dump(data, sort_keys=False))
    return path
