"""PLY and PCD point files, with their dtypes and custom per-point attributes (intensity, labels).

Intensity is taken from the first attribute named `intensity`, `reflectivity`, `remission`,
`scalar_intensity` (CloudCompare) or `i` (case-insensitive), or the one given. Labels from `label`,
`labels`, `class`, `classification`, `semantic`, `scalar_label` or the one given, or from a text
file with one integer per line (ConvPoint-ROS's `<name>_labels.txt`). Label ids are read as:

- `internal`: 0 unlabeled, 1 LZ, 2 non-LZ;
- `semantickitti`: the on-disk ids 0 / 44 / 70 (through the label schema);
- `binary`: ConvPoint's 0 unlandable / 1 landable;
- `asprs`: ASPRS class codes (a LAS file exported to PLY/PCD): kept as `materials`, no labels; the
  importer then applies the ASPRS rule of lzbench.io.las, as for LAS;
- `auto` (default): `semantickitti` if the values lie in {0, 44, 70} and use 44 or 70, `internal`
  if they lie in {0, 1, 2}; any other set of values is an error, since guessing which of 0/1 means
  "landable" would silently invert the ground truth (`binary` must be asked for).

Reading never invents data: the header is checked against the body and any mismatch is a DataError
naming the file. x, y and z must be declared (a 2-D file is refused, not given z = 0); the body must
hold exactly the points the header declares (fewer: truncated; more: data the header does not
describe); every row must have the declared number of values, integers must be whole numbers in
their type's range, and NaN/inf coordinates or intensities are an error (or, with nan="drop",
skipped). Binary PLY is read by `plyfile` (memory-mapped); ASCII PLY and ASCII/binary PCD by numpy
after lzbench's own header checks (plyfile's ASCII reader is a Python loop, ~40 us a point); only
binary_compressed PCD (LZF) goes through open3d, after its declared sizes are checked. open3d alone
reported a truncated or short file by a warning and filled the missing points from uninitialised
memory, and gave a PLY without z made-up heights. Writing uses open3d's tensor IO.
"""

from __future__ import annotations

import io
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.labels import LabelSchema
from lzbench.types import LZ, NON_LZ, PointCloud

INTENSITY_FIELDS = ("intensity", "reflectivity", "remission", "scalar_intensity", "i")
LABEL_FIELDS = ("label", "labels", "class", "classification", "semantic", "scalar_label")
LABEL_IDS = ("auto", "internal", "semantickitti", "binary", "asprs")
FORMATS = {".ply": "ply", ".pcd": "pcd"}

# float32 keeps ~1 mm up to 1e4 m; beyond that coordinates are shifted to a local origin
FLOAT32_SAFE_M = 1.0e4


def _o3d():
    try:
        import open3d as o3d
    except ImportError as exc:  # e.g. a missing system library (libusb-1.0) behind open3d's import
        raise DataError(None, f"open3d is needed for PLY/PCD files and cannot be imported: {exc}") from exc
    return o3d


def _format(path: Path) -> str:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise DataError(path, f"unknown point-file suffix {path.suffix!r}; expected .ply or .pcd")
    return fmt


# ---- PLY ---------------------------------------------------------------------------------------------
# PLY scalar types -> numpy kinds (the spec's names and the sized aliases most writers use)
_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
# what may follow the last line of a text body; not str.strip()'s whitespace, which includes control
# characters (\x1c-\x1f) that numpy's parser would not skip elsewhere in the file
_BLANK = " \t\r\n"
# a header larger than this is not a point file's (it would be megabytes of comments)
_HEADER_MAX = 1 << 20


@dataclass
class _PlyElement:
    name: str
    count: int
    scalars: list[tuple[str, str]] = field(default_factory=list)  # (name, numpy kind), in file order
    lists: list[tuple[str, str]] = field(default_factory=list)  # (name, numpy kind of the length)
    order: list[str] = field(default_factory=list)  # every property name, in file order

    def min_row_bytes(self) -> int:
        """Bytes of one binary row, lists counted as empty (their length field only)."""
        return sum(np.dtype(k).itemsize for _, k in self.scalars) + sum(np.dtype(k).itemsize for _, k in self.lists)


def _read_head(path: Path) -> bytes:
    with open(path, "rb") as f:
        return f.read(_HEADER_MAX)


def _ply_header(path: Path, head: bytes) -> tuple[str, int, list[_PlyElement]]:
    """(format, header length in bytes, elements) of a PLY header, checked line by line."""
    if not head.startswith(b"ply"):
        raise DataError(path, "not a PLY file (no 'ply' magic)")
    nl = b"\r\n" if head[3:5] == b"\r\n" else head[3:4]
    if nl not in (b"\n", b"\r", b"\r\n"):
        raise DataError(path, "not a PLY file (unexpected characters after 'ply')")
    end = head.find(nl + b"end_header" + nl)
    if end < 0:
        raise DataError(path, f"no end_header line in the first {_HEADER_MAX} bytes: truncated or not a PLY file")
    header_len = end + 2 * len(nl) + len(b"end_header")
    try:
        text = head[: end + len(nl)].decode("ascii")
    except UnicodeDecodeError:
        raise DataError(path, "PLY header is not ASCII text") from None
    fmt: str | None = None
    elements: list[_PlyElement] = []
    for number, line in enumerate(text.split(nl.decode())[1:], start=2):
        parts = line.split()
        bad = DataError(path, f"PLY header line {number}: cannot parse {line.strip()[:60]!r}")
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            if len(parts) != 3 or parts[1] not in _PLY_FORMATS or fmt is not None:
                raise bad
            fmt = parts[1]
        elif parts[0] == "element":
            if len(parts) != 3 or not parts[2].isdigit():
                raise bad
            if any(e.name == parts[1] for e in elements):
                raise DataError(path, f"PLY header declares element {parts[1]!r} twice")
            elements.append(_PlyElement(parts[1], int(parts[2])))
        elif parts[0] == "property" and elements:
            element = elements[-1]
            if len(parts) == 3 and parts[1] in _PLY_TYPES:
                element.scalars.append((parts[2], _PLY_TYPES[parts[1]]))
            elif len(parts) == 5 and parts[1] == "list" and parts[2] in _PLY_TYPES and parts[3] in _PLY_TYPES:
                if _PLY_TYPES[parts[2]][0] == "f":
                    raise bad
                element.lists.append((parts[4], _PLY_TYPES[parts[2]]))
            else:
                raise bad
            if parts[-1] in element.order:
                raise DataError(path, f"PLY element {element.name!r} declares property {parts[-1]!r} twice")
            element.order.append(parts[-1])
        else:
            raise bad
    if fmt is None:
        raise DataError(path, "PLY header has no format line")
    return fmt, header_len, elements


def _vertex(path: Path, elements: list[_PlyElement]) -> tuple[int, _PlyElement]:
    for i, element in enumerate(elements):
        if element.name == "vertex":
            names = [n for n, _ in element.scalars]
            missing = [axis for axis in "xyz" if axis not in names]
            if missing:
                has = ", ".join(element.order) or "no properties"
                raise DataError(path, f"PLY vertex element has no {'/'.join(missing)} property (it has {has})")
            return i, element
    raise DataError(path, "PLY header has no vertex element")


def _ply_ascii(path: Path, header_len: int, elements: list[_PlyElement]) -> dict[str, np.ndarray]:
    """The vertex element of an ASCII PLY, parsed by numpy's C reader (plyfile's ASCII reader is a
    Python loop, ~40 us a point). Every element row is one line, so the body must hold exactly the
    rows the header declares: fewer is a truncated file, more is data the header does not describe."""
    with open(path, "rb") as f:
        f.seek(header_len)
        body = f.read()
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError as exc:
        raise DataError(path, f"ASCII PLY body has a non-ASCII byte at offset {header_len + exc.start}") from None
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    _check_final_newline(path, text)
    text = text.rstrip(_BLANK)  # trailing blank lines and spaces are harmless
    rows = text.count("\n") + 1 if text else 0
    declared = sum(e.count for e in elements)
    index, vertex = _vertex(path, elements)
    if rows != declared:
        what = "truncated?" if rows < declared else "more data than the header declares"
        raise DataError(
            path, f"the header declares {declared} rows ({vertex.count} vertices), the body holds {rows} lines: {what}"
        )
    if vertex.lists:
        raise DataError(path, f"PLY vertex element has list properties ({', '.join(n for n, _ in vertex.lists)})")
    skip = sum(e.count for e in elements[:index])
    start = 0
    if skip:
        newlines = np.flatnonzero(np.frombuffer(text.encode("ascii"), np.uint8) == ord("\n"))
        start = int(newlines[skip - 1]) + 1
    columns = len(vertex.scalars)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty element is reported below, not as a warning
            values = np.loadtxt(
                io.StringIO(text[start:]), dtype=np.float64, ndmin=2, max_rows=vertex.count, comments=None
            )
    except ValueError as exc:
        raise DataError(path, f"malformed vertex data: {_loadtxt_problem(exc)}") from None
    if values.shape != (vertex.count, columns):
        raise DataError(path, f"vertex rows hold {values.shape[1]} numbers, the header declares {columns} properties")
    return _typed_columns(path, values, vertex.scalars, first_line=skip + 1)


def _check_final_newline(path: Path, text: str) -> None:
    """A text body cut inside its last number still parses, as a different number: only a final
    newline tells a complete last line from a truncated one."""
    stripped = text.rstrip(_BLANK)
    if stripped and "\n" not in text[len(stripped) :] and "\r" not in text[len(stripped) :]:
        raise DataError(path, "the last line has no newline: truncated? (add one if the file is complete)")


def _loadtxt_problem(exc: ValueError) -> str:
    # numpy's advice to pass `usecols` is for its caller, not for whoever wrote the file
    return str(exc).split("; use `usecols`")[0] + " (rows counted from the first data line)"


def _typed_columns(
    path: Path, values: np.ndarray, fields: list[tuple[str, str]], first_line: int
) -> dict[str, np.ndarray]:
    """Text columns (parsed as float64) cast to their declared types; integers must be whole and in range.
    first_line: the number of the first row among the data lines, for messages."""
    out: dict[str, np.ndarray] = {}
    for j, (name, kind) in enumerate(fields):
        col = values[:, j]
        dtype = np.dtype(kind)
        if dtype.kind in "iu":
            info = np.iinfo(dtype)
            with np.errstate(invalid="ignore"):
                bad = ~np.isfinite(col) | (col != np.round(col)) | (col < info.min) | (col > info.max)
            if bad.any():
                row = int(np.flatnonzero(bad)[0])
                raise DataError(
                    path, f"data line {first_line + row}: {name} = {float(col[row]):g} is not a whole {dtype} number"
                )
            out[name] = col.astype(dtype)
        else:
            with np.errstate(over="ignore"):  # out-of-range float32 values become inf, caught as NaN/inf later
                out[name] = col.astype(dtype)
    return out


def _ply_binary(path: Path, header_len: int, elements: list[_PlyElement]) -> dict[str, np.ndarray]:
    """The vertex element of a binary PLY, read by plyfile (memory-mapped where it can)."""
    import plyfile

    size = path.stat().st_size
    _, vertex = _vertex(path, elements)
    needed = header_len + sum(e.count * e.min_row_bytes() for e in elements)
    if size < needed:
        raise DataError(path, f"truncated: {size} bytes, the header's {vertex.count} vertices need at least {needed}")
    with open(path, "rb") as f:
        try:
            ply = plyfile.PlyData.read(f)
        except (plyfile.PlyParseError, ValueError, OverflowError) as exc:
            raise DataError(path, f"malformed PLY: {exc}") from None
        end = f.tell()
        # copies: the memory map would keep the file open and the arrays tied to it
        data = {name: np.array(ply["vertex"].data[name]) for name, _ in vertex.scalars}
    if end != size:
        raise DataError(path, f"{size - end} bytes after the {vertex.count} vertices the header declares")
    return data


def _read_ply(path: Path) -> dict[str, np.ndarray]:
    fmt, header_len, elements = _ply_header(path, _read_head(path))
    if fmt == "ascii":
        return _ply_ascii(path, header_len, elements)
    return _ply_binary(path, header_len, elements)


# ---- PCD ---------------------------------------------------------------------------------------------
_PCD_KINDS = {("F", 4): "f4", ("F", 8): "f8"} | {(t, s): f"{t.lower()}{s}" for t in ("I", "U") for s in (1, 2, 4, 8)}


def _pcd_header(path: Path, head: bytes) -> tuple[dict[str, list[str]], int]:
    """(keyword -> values, header length in bytes); the header ends with the DATA line."""
    match = re.search(rb"^DATA[ \t]+(\S+)[ \t]*(\r\n|\n|\r)", head, re.MULTILINE)
    if match is None:
        raise DataError(path, "not a PCD file (no DATA line in the header)")
    try:
        text = head[: match.end()].decode("ascii")
    except UnicodeDecodeError:
        raise DataError(path, "PCD header is not ASCII text") from None
    keys: dict[str, list[str]] = {}
    for line in text.splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        key = parts[0].upper()
        if key in keys:
            raise DataError(path, f"PCD header repeats {key}")
        keys[key] = parts[1:]
    return keys, match.end()


def _pcd_int(path: Path, keys: dict[str, list[str]], key: str) -> int | None:
    values = keys.get(key)
    if values is None:
        return None
    if len(values) != 1 or not values[0].isdigit():
        raise DataError(path, f"PCD header: {key} {' '.join(values)!r} is not a whole number")
    return int(values[0])


def _pcd_layout(path: Path, keys: dict[str, list[str]]) -> tuple[int, list[tuple[str, str, int]]]:
    """(points, [(field, numpy kind, count)]) after checking the header's lines agree."""
    names = keys.get("FIELDS")
    if not names:
        raise DataError(path, "PCD header has no FIELDS")
    sizes, types = keys.get("SIZE", []), keys.get("TYPE", [])
    counts = keys.get("COUNT", ["1"] * len(names))
    if not len(names) == len(sizes) == len(types) == len(counts):
        raise DataError(
            path,
            f"PCD header: {len(names)} FIELDS, {len(sizes)} SIZE, {len(types)} TYPE, {len(counts)} COUNT entries",
        )
    layout: list[tuple[str, str, int]] = []
    seen: set[str] = set()
    for i, (name, size, kind, count) in enumerate(zip(names, sizes, types, counts)):
        if not (size.isdigit() and count.isdigit() and int(count) >= 1) or (kind, int(size)) not in _PCD_KINDS:
            raise DataError(path, f"PCD header: field {name!r} has TYPE {kind} SIZE {size} COUNT {count}")
        if name == "_":  # PCL's padding bytes: kept for the layout, never read
            name = f"_pad{i}"
        elif name in seen:
            raise DataError(path, f"PCD header declares field {name!r} twice")
        seen.add(name)
        layout.append((name, _PCD_KINDS[(kind, int(size))], int(count)))
    missing = [axis for axis in "xyz" if axis not in seen or dict((n, c) for n, _, c in layout)[axis] != 1]
    if missing:
        raise DataError(path, f"PCD has no single-valued {'/'.join(missing)} field (FIELDS {' '.join(names)})")
    width, height, points = (_pcd_int(path, keys, k) for k in ("WIDTH", "HEIGHT", "POINTS"))
    if points is None:
        if width is None or height is None:
            raise DataError(path, "PCD header has neither POINTS nor WIDTH and HEIGHT")
        points = width * height
    elif width is not None and height is not None and width * height != points:
        raise DataError(path, f"PCD header: WIDTH {width} x HEIGHT {height} is not POINTS {points}")
    return points, layout


def _read_pcd(path: Path) -> dict[str, np.ndarray]:
    keys, header_len = _pcd_header(path, _read_head(path))
    points, layout = _pcd_layout(path, keys)
    data = keys["DATA"][0].lower()
    dtype = np.dtype([(name, "<" + kind, (count,) if count > 1 else ()) for name, kind, count in layout])
    size = path.stat().st_size
    body_len = size - header_len
    if data == "binary":
        expected = points * dtype.itemsize
        if body_len != expected:
            what = "truncated" if body_len < expected else "more data than the header declares"
            raise DataError(
                path, f"{what}: {body_len} data bytes, the header's {points} points of {dtype.itemsize} need {expected}"
            )
        with open(path, "rb") as f:
            f.seek(header_len)
            rows = np.fromfile(f, dtype=dtype, count=points)
        out = {name: rows[name] for name, _, _ in layout}
    elif data == "ascii":
        with open(path, "rb") as f:
            f.seek(header_len)
            body = f.read()
        try:
            text = body.decode("ascii")
        except UnicodeDecodeError as exc:
            raise DataError(path, f"ASCII PCD data has a non-ASCII byte at offset {header_len + exc.start}") from None
        columns = sum(count for _, _, count in layout)
        _check_final_newline(path, text)
        if not text.strip(_BLANK):
            raise DataError(path, f"no data: the header declares {points} points")
        try:
            values = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2, comments=None)
        except ValueError as exc:
            raise DataError(path, f"malformed ASCII data: {_loadtxt_problem(exc)}") from None
        if values.shape[0] != points:
            what = "truncated?" if values.shape[0] < points else "more data than the header declares"
            raise DataError(path, f"{values.shape[0]} data lines, the header declares {points} points: {what}")
        if values.shape[1] != columns:
            raise DataError(path, f"data lines hold {values.shape[1]} numbers, the header declares {columns}")
        flat = [(name if count == 1 else f"{name}[{k}]", kind) for name, kind, count in layout for k in range(count)]
        typed = _typed_columns(path, values, flat, first_line=1)
        out = {
            name: np.stack([typed[f"{name}[{k}]"] for k in range(count)], axis=1) if count > 1 else typed[name]
            for name, _, count in layout
        }
    elif data == "binary_compressed":
        out = _pcd_compressed(path, header_len, body_len, points, dtype, layout)
    else:
        raise DataError(path, f"PCD DATA {data!r}: expected ascii, binary or binary_compressed")
    return {name: values for name, values in out.items() if not name.startswith("_pad")}


def _pcd_compressed(
    path: Path, header_len: int, body_len: int, points: int, dtype: np.dtype, layout: list[tuple[str, str, int]]
) -> dict[str, np.ndarray]:
    """binary_compressed (LZF): the sizes the body declares are checked, then open3d decompresses it."""
    with open(path, "rb") as f:
        f.seek(header_len)
        head = f.read(8)
    if len(head) != 8:
        raise DataError(path, "truncated: no compressed-size fields after the header")
    sizes = np.frombuffer(head, "<u4")
    compressed, uncompressed = int(sizes[0]), int(sizes[1])
    if uncompressed != points * dtype.itemsize:
        raise DataError(
            path,
            f"compressed data unpacks to {uncompressed} bytes, the header's {points} points need "
            f"{points * dtype.itemsize}",
        )
    if body_len != 8 + compressed:
        what = "truncated" if body_len < 8 + compressed else "more data than the header declares"
        raise DataError(path, f"{what}: {body_len - 8} compressed bytes, the file says {compressed}")
    o3d = _o3d()
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        pcd = o3d.t.io.read_point_cloud(str(path))
    attrs = {k: pcd.point[k].numpy() for k in pcd.point}
    positions = attrs.pop("positions", np.zeros((0, 3)))
    if len(positions) != points:
        raise DataError(path, f"corrupt compressed data: open3d unpacked {len(positions)} of {points} points")
    out = {"x": positions[:, 0], "y": positions[:, 1], "z": positions[:, 2]}
    for name, _, count in layout:
        if name in attrs and name not in out:
            out[name] = attrs[name].reshape(points, -1)[:, 0] if count == 1 else attrs[name].reshape(points, count)
    return out


def _pick(names: Sequence[str], wanted: str | None, candidates: Sequence[str], what: str, path: Path) -> str | None:
    lower = {n.lower(): n for n in names}
    if wanted:
        if wanted.lower() not in lower:
            raise DataError(path, f"no {what} field {wanted!r}; the file has {', '.join(sorted(names))}")
        return lower[wanted.lower()]
    return next((lower[c] for c in candidates if c in lower), None)


def convert_label_ids(
    raw: np.ndarray, label_ids: str = "auto", source: str | Path | None = None, schema: LabelSchema | None = None
) -> np.ndarray:
    """Label values as stored in a file -> internal uint8 0/1/2 (see the module doc)."""
    if label_ids not in LABEL_IDS:
        raise DataError(source, f"label_ids {label_ids!r}: expected one of {', '.join(LABEL_IDS)}")
    raw = np.asarray(raw).ravel()
    if raw.dtype.kind == "f":
        if not np.isfinite(raw).all() or (raw != np.round(raw)).any():
            raise DataError(source, "labels are not whole numbers")
    if (raw < 0).any():
        raise DataError(source, f"negative label ids, e.g. {int(raw[raw < 0][0])}")
    raw = raw.astype(np.int64)
    values = set(np.unique(raw).tolist())
    if label_ids == "auto":
        if values <= {0, 44, 70} and values & {44, 70}:
            label_ids = "semantickitti"
        elif values <= {0, 1, 2}:
            label_ids = "internal"
        else:
            raise DataError(
                source,
                f"label values {sorted(values)[:8]} are neither internal (0/1/2) nor "
                "SemanticKITTI (0/44/70); say which with label_ids ('binary' for 0/1)",
            )
    if label_ids == "asprs":
        if (raw > 255).any():
            raise DataError(source, f"ASPRS class codes are 0..255, got {int(raw.max())}")
        return raw.astype(np.uint8)
    if label_ids == "semantickitti":
        return (schema or LabelSchema.default()).to_internal(raw.astype(np.uint32), source=source)
    if label_ids == "internal":
        if not values <= {0, 1, 2}:
            raise DataError(source, f"label values {sorted(values)[:8]} are not internal ids 0/1/2")
        return raw.astype(np.uint8)
    if not values <= {0, 1}:
        raise DataError(source, f"label values {sorted(values)[:8]} are not binary 0/1")
    return np.where(raw == 1, LZ, NON_LZ).astype(np.uint8)


def read_labels_txt(path: str | Path, n_points: int) -> np.ndarray:
    """One integer per line (ConvPoint-ROS style); the count must match the cloud."""
    path = Path(path)
    try:
        values = np.loadtxt(path, dtype=np.int64, ndmin=1)
    except (OSError, ValueError) as exc:
        raise DataError(path, f"cannot read labels: {exc}") from exc
    if len(values) != n_points:
        raise DataError(path, f"{len(values)} labels for a cloud of {n_points} points")
    return values


def read_point_file(
    path: str | Path,
    intensity_field: str | None = None,
    label_field: str | None = None,
    label_ids: str = "auto",
    labels_txt: str | Path | None = None,
    intensity_max: float | None = None,
    nan: str = "error",
    origin: np.ndarray | Sequence[float] | None = None,
    info: dict[str, Any] | None = None,
) -> PointCloud:
    """Read a PLY or PCD file into a float32 PointCloud in a local frame (world = xyz + origin).

    intensity_max: divide intensity by this; None picks 1 for values already in [0, 1], 255 for
    values up to 255 (8-bit reflectivity), else 65535. nan: "error" (DataError naming the first bad
    point) or "drop" (organised clouds mark missing returns with NaN). origin: None keeps
    coordinates when they fit float32 (|x|, |y| < 1e4 m), else uses floor(min x), floor(min y), 0.
    info, a dict, receives the intensity field read ("intensity_field", None without one) and the
    divisor used ("intensity_divisor"), so a caller can map the values to another scale.
    """
    path = Path(path)
    _format(path)
    if not path.is_file():
        raise DataError(path, "no such file")
    if nan not in ("error", "drop"):
        raise DataError(path, f"nan={nan!r}: expected 'error' or 'drop'")
    try:
        attrs = _read_ply(path) if path.suffix.lower() == ".ply" else _read_pcd(path)
    except MemoryError:
        raise DataError(path, "the header declares more data than fits in memory") from None
    xyz = np.column_stack([np.asarray(attrs.pop(axis), np.float64) for axis in "xyz"])
    if len(xyz) == 0:
        raise DataError(path, "no points")
    kw: dict[str, np.ndarray] = {}
    i_name = _pick(list(attrs), intensity_field, INTENSITY_FIELDS, "intensity", path)
    bad_intensity = np.zeros(len(xyz), bool)
    if i_name is not None:
        inten = np.asarray(attrs[i_name], np.float64).reshape(len(xyz), -1)[:, 0]
        bad_intensity = ~np.isfinite(inten)
        scale = intensity_max
        if scale is None:
            top = float(inten[~bad_intensity].max(initial=0.0))
            scale = 1.0 if top <= 1.0 else 255.0 if top <= 255.0 else 65535.0
        kw["intensity"] = np.clip(inten / scale, 0.0, 1.0).astype(np.float32)
        if info is not None:
            info.update(intensity_field=i_name, intensity_divisor=float(scale))
    elif info is not None:
        info.update(intensity_field=None, intensity_divisor=None)
    target = "materials" if label_ids == "asprs" else "labels"
    if labels_txt is not None:
        kw[target] = convert_label_ids(read_labels_txt(labels_txt, len(xyz)), label_ids, labels_txt)
    else:
        l_name = _pick(list(attrs), label_field, LABEL_FIELDS, "label", path)
        if l_name is not None:
            kw[target] = convert_label_ids(attrs[l_name].reshape(len(xyz), -1)[:, 0], label_ids, path)
        elif label_ids == "asprs":
            raise DataError(path, f"label_ids 'asprs' but no class field; the file has {', '.join(attrs)}")
    bad_xyz = ~np.isfinite(xyz).all(axis=1)
    bad = bad_xyz | bad_intensity
    if bad.any():
        if nan == "error":
            what, which = ("coordinates", bad_xyz) if bad_xyz.any() else ("intensity", bad_intensity)
            raise DataError(
                path,
                f"{int(which.sum())} points have NaN/inf {what} (first at index "
                f"{int(np.flatnonzero(which)[0])}); use nan='drop' to skip them",
            )
        keep = ~bad
        xyz = xyz[keep]
        kw = {k: v[keep] for k, v in kw.items()}
        if len(xyz) == 0:
            raise DataError(path, "no points left after dropping NaN/inf points")
    if origin is None:
        far = np.abs(xyz[:, :2]).max() >= FLOAT32_SAFE_M
        org = np.array([np.floor(xyz[:, 0].min()), np.floor(xyz[:, 1].min()), 0.0]) if far else np.zeros(3)
    else:
        org = np.asarray(origin, np.float64).reshape(3)
    with np.errstate(over="ignore"):
        local = (xyz - org).astype(np.float32)
    if not np.isfinite(local).all():  # float64 coordinates beyond float32's range, even after the shift
        raise DataError(path, "coordinates span more than float32 holds (over 3e38 m from the local origin)")
    return PointCloud(xyz=local, origin=org, **kw)


def write_point_file(
    path: str | Path, cloud: PointCloud, world: bool = False, ascii: bool = False, label_ids: str = "internal"
) -> None:
    """Write xyz (plus intensity and labels, as `label` int32) to a PLY or PCD file, atomically.

    world=True writes xyz + origin in float64; otherwise the local float32 coordinates.
    label_ids: "internal" (0/1/2) or "semantickitti" (0/44/70).
    """
    from lzbench.fsutil import atomic_path

    path = Path(path)
    _format(path)
    o3d = _o3d()
    pcd = o3d.t.geometry.PointCloud()
    xyz = cloud.xyz.astype(np.float64) + cloud.origin if world else np.asarray(cloud.xyz, np.float32)
    pcd.point.positions = o3d.core.Tensor(np.ascontiguousarray(xyz))
    if cloud.intensity is not None:
        pcd.point.intensity = o3d.core.Tensor(np.asarray(cloud.intensity, np.float32).reshape(-1, 1))
    if cloud.labels is not None:
        if label_ids == "semantickitti":
            lab = LabelSchema.default().to_disk(cloud.labels).astype(np.int32)
        elif label_ids == "internal":
            lab = np.asarray(cloud.labels, np.int32)
        else:
            raise DataError(path, f"label_ids {label_ids!r}: expected 'internal' or 'semantickitti'")
        pcd.point.label = o3d.core.Tensor(lab.reshape(-1, 1))
    with atomic_path(path) as tmp:
        # open3d chooses the format from the suffix
        real_tmp = tmp.with_name(tmp.name + path.suffix)
        try:
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                ok = o3d.t.io.write_point_cloud(str(real_tmp), pcd, write_ascii=ascii)
            if not ok:
                raise DataError(path, "open3d could not write the file")
            real_tmp.replace(tmp)
        finally:
            if real_tmp.exists():
                real_tmp.unlink()


def write_ply_predictions(
    path: str | Path,
    xyz_world: np.ndarray,
    labels: np.ndarray,
    scores: np.ndarray,
    rgb: np.ndarray,
    intensity: np.ndarray | None = None,
) -> None:
    """Binary PLY of predictions, atomically: float64 x y z (world), uchar red green blue (`rgb`,
    (N, 3) uint8: the label colours), uchar lz_label, float lz_score and float intensity if given.

    CloudCompare shows the colours and offers lz_label / lz_score as scalar fields; float64
    coordinates keep survey (UTM/Lambert) positions exact.
    """
    import plyfile

    from lzbench.fsutil import atomic_path

    path = Path(path)
    n = len(xyz_world)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    fields += [("lz_label", "u1"), ("lz_score", "<f4")] + ([("intensity", "<f4")] if intensity is not None else [])
    rows = np.empty(n, dtype=fields)
    xyz = np.asarray(xyz_world, np.float64)
    rows["x"], rows["y"], rows["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    colours = np.asarray(rgb, np.uint8).reshape(n, 3)
    rows["red"], rows["green"], rows["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    rows["lz_label"] = np.asarray(labels, np.uint8)
    rows["lz_score"] = np.asarray(scores, np.float32)
    if intensity is not None:
        rows["intensity"] = np.asarray(intensity, np.float32)
    element = plyfile.PlyElement.describe(rows, "vertex")
    with atomic_path(path) as tmp:
        plyfile.PlyData([element], text=False, byte_order="<").write(str(tmp))
