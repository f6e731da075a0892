"""An on-disk cache of map crops, so paper-scale training and evaluation run in bounded memory.

At `--scale paper` a split holds 480 training (or 120 validation) crops of at least 200,000 points:
about 4 GB of float32 points and fields, before any per-crop copy. Holding them all, with the maps
they were cut from, is what OOM-killed the first paper-scale run (docs/perf/paper-scale.md).
`lzbench.pipeline.splits.map_crops` therefore writes a paper-scale split here once, one crop at a
time, and hands back a `CachedCrops`: a lazy `Sequence[Crop]` whose items are memory-mapped, so a
crop's pages are read (and counted as resident) only while a method touches them, and the kernel may
drop them again afterwards.

Layout, under ``cache_dir()/crops/<dataset>-<scale>-<split>-<key>/``::

    manifest.json           format, key material, per crop: points, fields, centre, origin, pose,
                            sequence, crop_ms, and the byte size of every file
    000000.xyz.npy          (N, 3) float32, local frame
    000000.intensity.npy    (N,) float32 (and labels / materials uint8, as the map has them)
    ...

The key is a hash of the dataset card (and its folder), the split, the scale preset's crop settings,
the seed (training crops only) and `FORMAT`, so another dataset, scale or seed never reads a stale
split. The folder is written through `lzbench.fsutil.atomic_dir` (a hidden sibling renamed into
place), so a reader sees a whole split or none. On open every file's size is checked against the
manifest; a missing or truncated file or an unreadable manifest makes `open_or_build` log it and
build the split again. A file whose header is damaged is refused when loaded, with a DataError naming
it and saying to delete the folder.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.fsutil import atomic_dir, cache_dir, write_json
from lzbench.lazyseq import LazySequence
from lzbench.types import Crop, PointCloud

FORMAT = "lzbench-crops/1"
FIELDS = ("intensity", "labels", "materials")
CACHE_REF = "crop_cache_ref"  # attribute of a cached cloud: (folder, index)


def cache_key(material: dict[str, Any]) -> str:
    blob = json.dumps({"format": FORMAT, **material}, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


def split_dir(name: str, scale: str, split: str, material: dict[str, Any], root: Path | None = None) -> Path:
    """The cache folder of one split (module docstring)."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
    return (root if root is not None else cache_dir() / "crops") / f"{safe}-{scale}-{split}-{cache_key(material)}"


def _file(folder: Path, i: int, what: str) -> Path:
    return folder / f"{i:06d}.{what}.npy"


def write_crops(folder: Path, crops: Iterable[Crop], material: dict[str, Any], replace: bool = False) -> int:
    """Write `crops` (consumed one at a time, never held) into `folder` atomically; return the count."""
    entries: list[dict[str, Any]] = []
    with atomic_dir(folder, replace=replace) as tmp:
        for i, crop in enumerate(crops):
            c = crop.cloud
            arrays: dict[str, np.ndarray] = {"xyz": np.ascontiguousarray(c.xyz, np.float32)}
            for f in FIELDS:
                v = getattr(c, f)
                if v is not None:
                    arrays[f] = np.ascontiguousarray(v)
            sizes = {}
            for what, arr in arrays.items():
                path = _file(tmp, i, what)
                np.save(path, arr, allow_pickle=False)
                sizes[what] = path.stat().st_size
            entries.append(
                {
                    "points": len(c),
                    "files": sizes,
                    "origin": np.asarray(c.origin, np.float64).tolist(),
                    "centre": np.asarray(crop.centre, np.float64).tolist(),
                    "size": [float(s) for s in crop.size],
                    "pose": None if crop.pose is None else np.asarray(crop.pose, np.float64).tolist(),
                    "sequence": crop.sequence,
                    "crop_ms": float(crop.crop_ms),
                }
            )
        write_json(tmp / "manifest.json", {"format": FORMAT, "key": material, "crops": entries})
    return len(entries)


class CachedCrops(LazySequence[Crop]):
    """The crops of one cached split, loaded lazily and memory-mapped (module docstring).

    Indexing returns a new `Crop` whose arrays map the files read-only: nothing is read until a
    method touches the points, and nothing is kept by this object between calls.
    """

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        manifest = self.folder / "manifest.json"
        try:
            info = json.loads(manifest.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DataError(manifest, f"unreadable crop-cache manifest: {exc}") from exc
        if not isinstance(info, dict) or info.get("format") != FORMAT or not isinstance(info.get("crops"), list):
            raise DataError(manifest, f"not a {FORMAT} crop-cache manifest")
        self.entries: list[dict[str, Any]] = info["crops"]
        self.material: dict[str, Any] = info.get("key", {})

    def check(self) -> None:
        """Raise DataError naming the first missing or truncated file (sizes only: no data is read)."""
        for i, e in enumerate(self.entries):
            for what, size in e["files"].items():
                path = _file(self.folder, i, what)
                try:
                    actual = path.stat().st_size
                except OSError as exc:
                    raise DataError(path, "crop-cache file is missing") from exc
                if actual != size:
                    raise DataError(path, f"crop-cache file has {actual} bytes, the manifest says {size} (truncated?)")

    def __len__(self) -> int:
        return len(self.entries)

    def item(self, i: int) -> Crop:
        e = self.entries[i]
        arrays = {what: self._load(i, what, e["points"]) for what in e["files"]}
        cloud = PointCloud(arrays.pop("xyz"), origin=np.asarray(e["origin"], np.float64), **arrays)
        setattr(cloud, CACHE_REF, (str(self.folder), i))  # so `lazy_clouds` can map it afresh later
        pose = None if e["pose"] is None else np.asarray(e["pose"], np.float64)
        return Crop(
            cloud=cloud,
            centre=np.asarray(e["centre"], np.float64),
            size=(float(e["size"][0]), float(e["size"][1])),
            pose=pose,
            index=i,
            sequence=str(e["sequence"]),
            crop_ms=float(e["crop_ms"]),
        )

    def _load(self, i: int, what: str, points: int) -> np.ndarray:
        path = _file(self.folder, i, what)
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DataError(
                path, f"damaged crop-cache file ({exc}); delete {self.folder} and run again to rebuild it"
            ) from exc
        if len(arr) != points:
            raise DataError(
                path, f"crop-cache file holds {len(arr)} points, not {points}; delete {self.folder} to rebuild it"
            )
        return arr


def open_or_build(
    folder: Path,
    material: dict[str, Any],
    build: Callable[[], Iterable[Crop]],
    log: Callable[[str], None] | None = None,
) -> CachedCrops:
    """The cached split in `folder`, built with `build()` (an iterable of crops) if absent or damaged."""
    if folder.exists():
        try:
            cached = CachedCrops(folder)
            if cached.material != json.loads(json.dumps(material, default=str)):
                raise DataError(folder / "manifest.json", "belongs to other crop settings")
            cached.check()
            return cached
        except DataError as exc:
            if log is not None:
                log(f"crop cache unusable ({exc}): building it again")
    try:
        write_crops(folder, build(), material, replace=folder.exists())
    except FileExistsError:  # another process (a torchrun rank) finished the same split first
        pass
    cached = CachedCrops(folder)
    cached.check()
    return cached


class LazyClouds(LazySequence[PointCloud]):
    """Cached clouds by reference: each access maps the crop's files afresh, and drops them after.

    A list of memory-mapped clouds keeps every mapping alive, and every page a pass over the data
    touches (normalisation statistics, fingerprints) then stays in the process's resident set, even
    though the data are on disk: 480 paper-scale crops are ~10 GB. Through this view a pass holds one
    crop's pages at a time.
    """

    def __init__(self, refs: Sequence[tuple[str, int]]):
        self.refs = list(refs)
        self._splits: dict[str, CachedCrops] = {}

    def __len__(self) -> int:
        return len(self.refs)

    def item(self, i: int) -> PointCloud:
        folder, k = self.refs[i]
        if folder not in self._splits:
            self._splits[folder] = CachedCrops(Path(folder))
        return self._splits[folder][k].cloud


def lazy_clouds(clouds: Sequence[PointCloud]) -> Sequence[PointCloud]:
    """`clouds` as a `LazyClouds` view when every one came from the crop cache, else unchanged."""
    refs = [getattr(c, CACHE_REF, None) for c in clouds]
    if not refs or any(r is None for r in refs):
        return clouds
    return LazyClouds([r for r in refs if r is not None])
