"""PLY and PCD point files through open3d's tensor IO (`open3d.t.io`), which keeps dtypes and custom
per-point attributes (intensity, labels), unlike the legacy reader.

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

open3d reports a missing, unparsable or truncated file by a warning and an empty (or partially
filled) cloud; this module checks the header's point count against what was read, and for binary
PLY against the file size, and raises DataError instead.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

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


def _ply_expected(path: Path) -> tuple[int, int | None]:
    """(vertex count, expected file size or None) from a PLY header: the size is known only for
    binary files whose vertex element is the last element and has no list properties."""
    sizes = {
        "char": 1,
        "uchar": 1,
        "int8": 1,
        "uint8": 1,
        "short": 2,
        "ushort": 2,
        "int16": 2,
        "uint16": 2,
        "int": 4,
        "uint": 4,
        "int32": 4,
        "uint32": 4,
        "float": 4,
        "float32": 4,
        "double": 8,
        "float64": 8,
    }
    with open(path, "rb") as f:
        head = f.read(65536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise DataError(path, "not a PLY file (no 'ply' magic or no end_header)")
    header_len = head.index(b"\n", end) + 1
    lines = head[:end].decode("ascii", "replace").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format")), "ascii")
    elements: list[list] = []
    for ln in lines:
        parts = ln.split()
        if parts[:1] == ["element"] and len(parts) == 3:
            elements.append([parts[1], int(parts[2]), 0, False])
        elif parts[:1] == ["property"] and elements:
            if parts[1] == "list":
                elements[-1][3] = True
            else:
                elements[-1][2] += sizes.get(parts[1], 0)
    vertex = next((e for e in elements if e[0] == "vertex"), None)
    if vertex is None:
        raise DataError(path, "PLY header has no vertex element")
    if fmt == "ascii" or vertex is not elements[-1] or vertex[3]:
        return vertex[1], None
    before = sum(e[1] * e[2] for e in elements[:-1])
    if any(e[3] for e in elements[:-1]):
        return vertex[1], None
    return vertex[1], header_len + before + vertex[1] * vertex[2]


def _pcd_points(path: Path) -> int:
    with open(path, "rb") as f:
        head = f.read(4096).decode("ascii", "replace")
    m = re.search(r"^POINTS\s+(\d+)", head, re.MULTILINE)
    if not m:
        m_w, m_h = re.search(r"^WIDTH\s+(\d+)", head, re.M), re.search(r"^HEIGHT\s+(\d+)", head, re.M)
        if not (m_w and m_h):
            raise DataError(path, "not a PCD file (no POINTS or WIDTH/HEIGHT in the header)")
        return int(m_w.group(1)) * int(m_h.group(1))
    return int(m.group(1))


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
) -> PointCloud:
    """Read a PLY or PCD file into a float32 PointCloud in a local frame (world = xyz + origin).

    intensity_max: divide intensity by this; None picks 1 for values already in [0, 1], 255 for
    values up to 255 (8-bit reflectivity), else 65535. nan: "error" (DataError naming the first bad
    point) or "drop" (organised clouds mark missing returns with NaN). origin: None keeps
    coordinates when they fit float32 (|x|, |y| < 1e4 m), else uses floor(min x), floor(min y), 0.
    """
    path = Path(path)
    _format(path)
    if not path.is_file():
        raise DataError(path, "no such file")
    if nan not in ("error", "drop"):
        raise DataError(path, f"nan={nan!r}: expected 'error' or 'drop'")
    o3d = _o3d()
    if path.suffix.lower() == ".ply":
        expected, size = _ply_expected(path)
        if size is not None and path.stat().st_size < size:
            raise DataError(path, f"truncated: {path.stat().st_size} bytes, the header's {expected} points need {size}")
    else:
        expected = _pcd_points(path)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        pcd = o3d.t.io.read_point_cloud(str(path))
    attrs = {k: pcd.point[k].numpy() for k in pcd.point}
    if "positions" not in attrs:
        raise DataError(path, "unreadable or truncated: open3d read no points" if expected else "no points")
    xyz = np.asarray(attrs.pop("positions"), np.float64)
    if len(xyz) != expected:
        raise DataError(path, f"read {len(xyz)} points, the header says {expected}: truncated?")
    if len(xyz) == 0:
        raise DataError(path, "no points")
    kw: dict[str, np.ndarray] = {}
    i_name = _pick(list(attrs), intensity_field, INTENSITY_FIELDS, "intensity", path)
    if i_name is not None:
        inten = np.asarray(attrs[i_name], np.float64).reshape(len(xyz), -1)[:, 0]
        scale = intensity_max
        if scale is None:
            top = float(np.nanmax(inten)) if len(inten) else 0.0
            scale = 1.0 if top <= 1.0 else 255.0 if top <= 255.0 else 65535.0
        kw["intensity"] = np.clip(inten / scale, 0.0, 1.0).astype(np.float32)
    target = "materials" if label_ids == "asprs" else "labels"
    if labels_txt is not None:
        kw[target] = convert_label_ids(read_labels_txt(labels_txt, len(xyz)), label_ids, labels_txt)
    else:
        l_name = _pick(list(attrs), label_field, LABEL_FIELDS, "label", path)
        if l_name is not None:
            kw[target] = convert_label_ids(attrs[l_name].reshape(len(xyz), -1)[:, 0], label_ids, path)
        elif label_ids == "asprs":
            raise DataError(path, f"label_ids 'asprs' but no class field; the file has {', '.join(attrs)}")
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        if nan == "error":
            raise DataError(
                path,
                f"{int(bad.sum())} points have NaN/inf coordinates (first at index "
                f"{int(np.flatnonzero(bad)[0])}); use nan='drop' to skip them",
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
    return PointCloud(xyz=(xyz - org).astype(np.float32), origin=org, **kw)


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
