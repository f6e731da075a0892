"""Checkpoint files that load without pickle: tensors plus JSON metadata.

A checkpoint is `torch.save({"format": FORMAT, "meta": JSON text, "tensors": {id: Tensor},
"sha256": hex})`, so `torch.load(path, weights_only=True)` reads it: that unpickler admits tensors
and plain containers only, and a file that names any other callable (a crafted `__reduce__`, a
numpy array of the old format) is refused before anything runs. A checkpoint exchanged between
users, or planted in a shared cache, therefore cannot execute code when lzbench reads it. The
SHA-256 of the metadata and tensors catches a damaged file (torch checks no CRC on reading).

The blob written (`save_checkpoint`) is a nested structure of JSON types, tensors, numpy arrays and
scalars, tuples and ordered dicts; `read_checkpoint` gives back an equal structure: arrays keep
dtype and shape, tuples stay tuples, a module's `state_dict()` keeps its `_metadata` (the layer
versions `load_state_dict` consults). Whatever JSON cannot say directly is a tagged object
`{"$lz": kind, ...}`; a dict that itself has a "$lz" key, or non-string keys, is stored as items.

lzbench never unpickles: a file of the first format (`lzbench-checkpoint/1`, a full pickle) is
refused, and docs/running.md ("Old checkpoints") says how the owner of a trusted one converts it
(their own `torch.load`, then `save_checkpoint`).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import pickletools
import re
import warnings
import zipfile
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lzbench.errors import DataError
from lzbench.fsutil import atomic_path

if TYPE_CHECKING:
    import torch

FORMAT = "lzbench-checkpoint/2"
LEGACY_FORMAT = "lzbench-checkpoint/1"
TRUST_HINT = (
    "lzbench never unpickles; if you trust its origin, convert it once as docs/running.md "
    "('Old checkpoints') shows, or fit it again"
)
_TAG = "$lz"
_SCAN_LIMIT = 64 << 20  # bytes of pickle stream parsed to explain a refusal
# what a checkpoint must hold, beyond "format", for lzbench to rebuild the method from it
_REQUIRED = {"method": str, "init": dict, "state": object, "fit": dict, "key": str}


class NeedsPickleError(DataError):
    """A checkpoint that only a full unpickle could load: always refused."""


class _Encoder:
    """Turns a blob into JSON-safe metadata plus a flat table of tensors."""

    def __init__(self) -> None:
        self.tensors: dict[str, torch.Tensor] = {}
        self._ids: dict[int, str] = {}  # id(tensor) -> key, so a tensor stored twice loads as one object
        self._alive: list[torch.Tensor] = []  # the tensors of _ids: a freed one's id could be reused

    def tensor(self, t: torch.Tensor) -> str:
        if id(t) in self._ids:
            return self._ids[id(t)]
        key = str(len(self.tensors))
        stored = t.detach().cpu().resolve_conj().resolve_neg()  # lazy flags the byte digest cannot see
        if stored.untyped_storage().nbytes() != stored.numel() * stored.element_size():
            stored = stored.clone()  # a view would save its whole base storage
        self.tensors[key] = stored
        self._ids[id(t)] = key
        self._alive.append(t)
        return key

    def encode(self, obj: Any, where: str) -> Any:
        import torch

        if isinstance(obj, np.generic):  # first: np.float64 and np.str_ are also float and str
            value = obj.item()
            if not isinstance(value, bool | int | float | complex | str) or obj.dtype.hasobject:
                raise TypeError(f"{where}: a numpy {obj.dtype} scalar cannot be saved")
            if isinstance(value, complex):
                value = [value.real, value.imag]
            return {_TAG: "np", "dtype": obj.dtype.str, "v": self.encode(value, where)}
        if obj is None or isinstance(obj, bool | int | str):
            return obj
        if isinstance(obj, float):
            # NaN and inf are not JSON: tagged, so the text stays strict JSON and they come back exactly
            return obj if math.isfinite(obj) else {_TAG: "float", "v": repr(obj)}
        if isinstance(obj, torch.Tensor):
            if obj.layout != torch.strided or obj.is_quantized:
                raise TypeError(f"{where}: only dense tensors can be saved, not {obj.layout} / {obj.dtype}")
            return {_TAG: "tensor", "t": self.tensor(obj)}
        if isinstance(obj, np.ndarray):
            if obj.dtype.hasobject or obj.dtype.fields is not None:
                raise TypeError(f"{where}: a numpy array of dtype {obj.dtype} cannot be saved without pickle")
            native = obj.astype(obj.dtype.newbyteorder("="), copy=False)
            if not native.flags.c_contiguous:  # not np.ascontiguousarray: it turns a 0-d array into 1-d
                native = native.copy(order="C")
            try:
                t = torch.from_numpy(native)
            except TypeError as exc:
                raise TypeError(f"{where}: a numpy array of dtype {obj.dtype} cannot be saved: {exc}") from exc
            return {_TAG: "ndarray", "t": self.tensor(t), "dtype": obj.dtype.str}
        if isinstance(obj, tuple):
            return {_TAG: "tuple", "v": [self.encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]}
        if isinstance(obj, list):
            return [self.encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        if isinstance(obj, dict):
            metadata = getattr(obj, "_metadata", None)
            if type(obj) is OrderedDict or metadata is not None:
                # a module's state_dict: keep the type and the layer versions load_state_dict reads
                tagged: dict[str, Any] = {_TAG: "odict", "items": self._items(obj, where)}
                if metadata is not None:
                    tagged["metadata"] = self.encode(dict(metadata), f"{where}._metadata")
                return tagged
            if type(obj) is dict and all(isinstance(k, str) for k in obj) and _TAG not in obj:
                return {k: self.encode(v, f"{where}.{k}") for k, v in obj.items()}
            if type(obj) is dict:
                return {_TAG: "dict", "items": self._items(obj, where)}
        raise TypeError(
            f"{where}: a {type(obj).__module__}.{type(obj).__qualname__} cannot be saved in a checkpoint "
            "(tensors, numpy arrays and scalars, and JSON types only: state_dict() must convert it)"
        )

    def _items(self, obj: Mapping[Any, Any], where: str) -> list[list[Any]]:
        return [[self.encode(k, f"{where} key"), self.encode(v, f"{where}.{k}")] for k, v in obj.items()]


class _Decoder:
    """The inverse of _Encoder; anything unexpected is a corrupt file (ValueError, turned into DataError)."""

    def __init__(self, tensors: Mapping[str, Any]):
        self.tensors = tensors

    def tensor(self, key: Any) -> torch.Tensor:
        import torch

        t = self.tensors.get(key) if isinstance(key, str) else None
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"metadata refers to tensor {key!r}, which the file does not hold")
        return t

    def decode(self, obj: Any) -> Any:
        if isinstance(obj, list):
            return [self.decode(v) for v in obj]
        if not isinstance(obj, dict):
            return obj
        if _TAG not in obj:
            return {k: self.decode(v) for k, v in obj.items()}
        kind = obj[_TAG]
        if kind == "tensor":
            return self.tensor(obj.get("t"))
        if kind == "ndarray":
            array = self.tensor(obj.get("t")).numpy()
            return array.astype(np.dtype(str(obj.get("dtype"))), copy=False)
        if kind == "float":
            special = float(str(obj.get("v")))  # "nan", "inf", "-inf"
            if math.isfinite(special):
                raise ValueError(f"a tagged float holds the finite {special}")
            return special
        if kind == "np":
            dtype, scalar = np.dtype(str(obj.get("dtype"))), self.decode(obj.get("v"))
            if isinstance(scalar, list):  # complex: [real, imag]
                scalar = complex(*scalar)
            return dtype.type(scalar)
        if kind == "tuple":
            return tuple(self.decode(v) for v in _as_list(obj.get("v")))
        if kind in ("dict", "odict"):
            pairs = [(self.decode(k), self.decode(v)) for k, v in (_pair(p) for p in _as_list(obj.get("items")))]
            if kind == "dict":
                return dict(pairs)
            out: OrderedDict[Any, Any] = OrderedDict(pairs)
            if "metadata" in obj:
                out._metadata = self.decode(obj["metadata"])  # type: ignore[attr-defined]
            return out
        raise ValueError(f"unknown tagged object {kind!r}")


def _as_list(value: Any) -> list[Any]:
    if not isinstance(value, list):
        raise ValueError(f"expected a list, found {type(value).__name__}")
    return value


def _pair(value: Any) -> tuple[Any, Any]:
    if not isinstance(value, list) or len(value) != 2:
        raise ValueError("a dict item is not a [key, value] pair")
    return value[0], value[1]


def save_checkpoint(path: str | Path, blob: Mapping[str, Any]) -> None:
    """Write `blob` (method, init, key, fit, state, ...) atomically as a FORMAT checkpoint.

    Raises TypeError naming the entry when the blob holds something other than tensors, numpy
    arrays or scalars and JSON types (a dataclass, a Path): state_dict() must convert it.
    """
    import torch

    encoder = _Encoder()
    meta = {str(k): encoder.encode(v, str(k)) for k, v in blob.items() if k != "format"}
    text = json.dumps(meta, allow_nan=False, separators=(",", ":"))
    saved = {
        "format": FORMAT,
        "meta": text,
        "tensors": encoder.tensors,
        "sha256": checkpoint_digest(text, encoder.tensors),
    }
    with atomic_path(path) as tmp:
        torch.save(saved, tmp)


def checkpoint_digest(meta: str, tensors: Mapping[str, Any]) -> str:
    """SHA-256 of the metadata and every tensor's dtype, shape and bytes.

    torch's zip reader checks no CRC, so without it a flipped bit in a weight loads silently. It
    detects damage, not tampering: whoever edits a file can recompute it.
    """
    import torch

    h = hashlib.sha256(meta.encode())
    for key in sorted(tensors):
        t = tensors[key]
        h.update(f"\0{key}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy())  # the raw bytes, no copy
    return h.hexdigest()


def load_weights_only(path: str | Path, mmap: bool = False) -> Any:
    """`torch.load(path, weights_only=True)` on CPU; every failure is a DataError naming the file.

    mmap=True maps the tensor data instead of reading it (a listing that needs only the metadata).

    A file whose unpickling needs more than tensors and plain containers is refused (the unpickler
    stops at the first foreign callable, before calling anything), with TRUST_HINT.
    """
    import pickle

    import torch

    path = Path(path)
    if not path.is_file():
        raise DataError(path, "checkpoint not found" if not path.exists() else "checkpoint is not a file")
    if path.stat().st_size == 0:
        raise DataError(path, "checkpoint is empty (0 bytes): an interrupted copy? delete it or copy it again")
    try:
        with warnings.catch_warnings():
            # torch warns about the pickle protocol of foreign files; the refusal below says more
            warnings.simplefilter("ignore", UserWarning)
            # torch maps only its zip format; a bare pickle (foreign, legacy) is read, and refused below
            mapped = mmap and zipfile.is_zipfile(path)
            return torch.load(path, map_location="cpu", weights_only=True, mmap=mapped)
    except pickle.UnpicklingError as exc:
        # the restricted unpickler says "Weights only load failed" both for a foreign callable and for
        # bytes that are no pickle at all; only a parse of the stream (never executed) tells them apart
        text = str(exc)
        named = re.search(r"GLOBAL ([\w.]+)", text)
        callables = [named.group(1)] if named else _pickle_globals(path)
        if "Weights only load failed" not in text or not callables:
            raise DataError(path, f"corrupt or truncated checkpoint ({_first_line(_unpickler_detail(text))})") from exc
        raise NeedsPickleError(path, _needs_pickle(path, callables[0])) from exc
    except Exception as exc:  # noqa: BLE001 - torch raises RuntimeError, EOFError, KeyError... on damaged files
        raise DataError(
            path, f"corrupt or truncated checkpoint ({type(exc).__name__}: {_first_line(str(exc))})"
        ) from exc


def _first_line(text: str) -> str:
    """The gist of a library's error for a one-line message: its first sentence of its first line."""
    line = text.strip().splitlines()[0] if text.strip() else "no detail"
    line = line.split(". ")[0]
    return line if len(line) <= 160 else line[:157] + "..."


def _unpickler_detail(text: str) -> str:
    found = re.search(r"WeightsUnpickler error: \s*(\S[^\n]*)", text)
    return found.group(1) if found else text


def _needs_pickle(path: Path, callable_name: str) -> str:
    origin = f" (it names format {LEGACY_FORMAT}, the pickle format of older lzbench)" if _is_legacy(path) else ""
    return (
        f"checkpoint needs pickle to load{origin}: it calls {callable_name}, and unpickling can run "
        f"arbitrary code, so it was not loaded; {TRUST_HINT}"
    )


def _pickle_bytes(path: Path) -> bytes | None:
    """The pickle stream of a torch zip file (its data.pkl) or of a bare file, if small enough to scan."""
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as archive:
                info = next((i for i in archive.infolist() if i.filename.endswith("data.pkl")), None)
                # the structure only (tensor data are separate records): small, unless hostile
                return archive.read(info) if info is not None and info.file_size < _SCAN_LIMIT else None
        return path.read_bytes() if path.stat().st_size < _SCAN_LIMIT else None
    except (OSError, zipfile.BadZipFile, EOFError):
        return None


def _pickle_globals(path: Path) -> list[str]:
    """The callables (module.name) a pickle stream would import, found by parsing it, never running it.

    The stream may be several pickles in a row (torch's legacy format); parsing stops at the first
    malformed byte, so garbage yields nothing.
    """
    data = _pickle_bytes(path)
    if not data:
        return []
    found: list[str] = []
    strings: list[str] = []  # STACK_GLOBAL takes module and name from the two strings pushed before it
    stream = io.BytesIO(data)
    try:
        while stream.tell() < len(data):
            for op, arg, _ in pickletools.genops(stream):
                if op.name == "GLOBAL" and isinstance(arg, str):
                    found.append(arg.replace(" ", "."))
                elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
                    found.append(f"{strings[-2]}.{strings[-1]}")
                elif isinstance(arg, str):
                    strings.append(arg)
    except (ValueError, EOFError, UnicodeDecodeError):  # what pickletools raises on a malformed stream
        pass
    return found


def _is_legacy(path: Path) -> bool:
    """Whether the pickle inside names the old format; reads bytes, never unpickles."""
    data = _pickle_bytes(path)
    return data is not None and LEGACY_FORMAT.encode() in data


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The blob `save_checkpoint` wrote, with "format"; DataError naming the file if it is not one.

    Never unpickles: a file that needs pickle raises NeedsPickleError.
    """
    import torch

    path = Path(path)
    saved = load_weights_only(path)
    if isinstance(saved, dict) and saved.get("format") == LEGACY_FORMAT:
        # an old file whose state happened to be tensors and containers only: nothing ran, so it is safe
        return _checked(path, saved)
    if not isinstance(saved, dict) or saved.get("format") != FORMAT:
        found = saved.get("format") if isinstance(saved, dict) else type(saved).__name__
        raise DataError(path, f"not an lzbench checkpoint (format {found!r}, expected {FORMAT!r})")
    meta, tensors = saved.get("meta"), saved.get("tensors")
    if not isinstance(meta, str) or not isinstance(tensors, dict):
        raise DataError(path, "corrupt checkpoint: no metadata text or tensor table")
    if not all(isinstance(k, str) and isinstance(t, torch.Tensor) for k, t in tensors.items()):
        raise DataError(path, "corrupt checkpoint: the tensor table holds something other than named tensors")
    try:
        digest = checkpoint_digest(meta, tensors)
    except (RuntimeError, TypeError, ValueError) as exc:  # a tensor whose bytes cannot be viewed: not ours
        raise DataError(path, f"corrupt checkpoint: unreadable tensor ({_first_line(str(exc))})") from exc
    if saved.get("sha256") != digest:
        raise DataError(
            path, "corrupt checkpoint: its content does not match its SHA-256 (damaged in storage or transfer?)"
        )
    try:
        decoded = _Decoder(tensors).decode(json.loads(meta))
    except (ValueError, TypeError, RecursionError) as exc:  # JSONDecodeError is a ValueError; nesting bombs
        raise DataError(path, f"corrupt checkpoint metadata: {exc}") from exc
    if not isinstance(decoded, dict):
        raise DataError(path, "corrupt checkpoint metadata: not an object")
    return _checked(path, {"format": FORMAT, **decoded})


def _checked(path: Path, blob: dict[str, Any]) -> dict[str, Any]:
    for key, kind in _REQUIRED.items():
        if not isinstance(blob.get(key), kind):
            raise DataError(path, f"lzbench checkpoint lacks {key!r} (or it is not a {kind.__name__})")
    init = blob["init"]
    options = init.get("options")
    if isinstance(options, dict) and not all(isinstance(k, str) for k in options):
        raise DataError(path, "lzbench checkpoint's 'init.options' has a key that is not text")
    if not (
        isinstance(init.get("scale"), str)
        and isinstance(init.get("seed"), int)
        and isinstance(init.get("options"), dict)
    ):
        raise DataError(path, "lzbench checkpoint's 'init' needs scale (text), seed (integer) and options (object)")
    return blob


# ---- the catalogue: what a checkpoint says about itself, without its state ----------------------------
_METRIC_HINTS = ("miou", "accuracy", "acc", "score")


def read_checkpoint_meta(path: str | Path) -> dict[str, Any]:
    """A checkpoint's metadata (method, config, init, key, dataset, fit, ...), without its state.

    Never unpickles (weights_only, as `read_checkpoint`) and maps rather than reads the tensors, so
    listing a cache of large networks is fast; the SHA-256 is not checked (that needs every byte:
    `read_checkpoint` checks it when the model is used). DataError naming the file if it is not one.
    """
    path = Path(path)
    saved = load_weights_only(path, mmap=True)
    if isinstance(saved, dict) and saved.get("format") == LEGACY_FORMAT:
        blob = {k: v for k, v in saved.items() if k != "state"}
    elif isinstance(saved, dict) and saved.get("format") == FORMAT and isinstance(saved.get("meta"), str):
        try:
            meta = json.loads(saved["meta"])
            if not isinstance(meta, dict):
                raise ValueError("not an object")
            # decoded without the tensor table: metadata other than the state refers to none
            blob = {"format": FORMAT, **{k: _Decoder({}).decode(v) for k, v in meta.items() if k != "state"}}
        except (ValueError, TypeError, RecursionError) as exc:
            raise DataError(path, f"corrupt checkpoint metadata: {exc}") from exc
    else:
        found = saved.get("format") if isinstance(saved, dict) else type(saved).__name__
        raise DataError(path, f"not an lzbench checkpoint (format {found!r}, expected {FORMAT!r})")
    for key in ("method", "init", "fit", "key"):
        if key not in blob:
            raise DataError(path, f"lzbench checkpoint lacks {key!r}")
    return blob


def catalogue_entry(path: str | Path) -> dict[str, Any]:
    """One row of `lzbench checkpoints`: method, dataset, scale, seed, options, fit metrics, size, path.

    A file that cannot be read gives a row with "error" (the catalogue lists it rather than failing).
    """
    path = Path(path)
    row: dict[str, Any] = {"path": str(path), "size_bytes": path.stat().st_size if path.exists() else 0}
    try:
        meta = read_checkpoint_meta(path)
    except DataError as exc:
        return {**row, "method": None, "error": exc.problem}
    init, fit = meta.get("init") or {}, meta.get("fit") or {}
    config = meta.get("config") or {}
    options = {k: v for k, v in config.items() if k not in ("method", "scale", "seed")} if config else {}
    metrics = {
        k: v
        for k, v in fit.items()
        if isinstance(v, int | float) and not isinstance(v, bool) and any(h in k.lower() for h in _METRIC_HINTS)
    }
    return {
        **row,
        "method": meta.get("method"),
        "dataset": meta.get("dataset"),
        "scale": init.get("scale"),
        "seed": init.get("seed"),
        "key": meta.get("key"),
        "format": meta.get("format"),
        "options": options,
        "given_options": init.get("options") or {},
        "metrics": metrics,
        "fit_seconds": fit.get("seconds"),
        "train_crops": fit.get("train_crops"),
        "val_crops": fit.get("val_crops"),
    }


def list_checkpoints(folder: str | Path) -> list[dict[str, Any]]:
    """`catalogue_entry` of every *.pt directly in `folder` (not its subfolders), sorted by
    method, dataset, scale, seed and path; [] when the folder does not exist."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    rows = [catalogue_entry(p) for p in sorted(folder.glob("*.pt")) if p.is_file()]
    return sorted(
        rows, key=lambda r: tuple(str(r.get(k) or "") for k in ("method", "dataset", "scale", "seed", "path"))
    )


def find_checkpoints(
    rows: list[dict[str, Any]], method: str, dataset: str, scale: str | None = None, seed: int | None = None
) -> list[dict[str, Any]]:
    """The catalogue rows of `method` trained on `dataset` (and at `scale` / `seed` when given)."""
    return [
        r
        for r in rows
        if r.get("method") == method
        and r.get("dataset") == dataset
        and (scale is None or r.get("scale") == scale)
        and (seed is None or r.get("seed") == seed)
    ]
