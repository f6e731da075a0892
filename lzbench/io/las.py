"""LAS/LAZ reading and writing (laspy with lazrs): chunked reads, CRS records, prediction dimensions.

Reading is chunked (`laspy.open(...).chunk_iterator`), so a large file is decompressed piece by piece
into compact arrays (float32 local x, y, z, intensity, class: 17 bytes per point) rather than into
laspy's full record with every dimension. Coordinates are shifted to a local origin before the cast
to float32: UTM/Lambert coordinates (7e5, 6e6 m) would keep only ~0.5 m in float32. The float64
origin is `PointCloud.origin` (world = local + origin) and the importer records it in dataset.json.

The ASPRS-class rule that turns the classes into landing-zone ground truth is `lzbench.io.asprs`.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.types import PointCloud

# LAS intensity is "normalised to a 16-bit unsigned value" (LAS 1.4 spec), so 65535 maps it to [0, 1].
LAS_INTENSITY_MAX = 65535.0

# what laspy and lazrs raise on a corrupt file: struct.error from a header whose version field promises
# more fields than the file holds, OverflowError from absurd sizes (found by tests/test_fuzz_readers.py)
_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    RuntimeError,
    EOFError,
    struct.error,
    OverflowError,
)


# ---- reading -----------------------------------------------------------------------------------------
# LASzip codes repeated or regular points in under 1 bit each (0.1-0.14 bit measured on a grid and on
# identical points), so a LAZ file's size bounds its point count only loosely: arrays start at this
# many points per compressed byte and grow while reading.
_LAZ_POINTS_PER_BYTE = 64


def _capacity(path: Path, header: Any, n: int, chunk_size: int) -> int:
    """How many points to allocate for a file whose header says `n`: all of them when the file is
    big enough to hold them (a LAS file must be; DataError otherwise), else a bound from its size."""
    data_bytes = max(0, path.stat().st_size - int(header.offset_to_point_data))
    if path.suffix.lower() != ".laz" and not getattr(header, "are_points_compressed", False):
        record = int(header.point_format.size)
        if n * record > data_bytes:
            raise DataError(
                path,
                f"truncated: the header's {n} points of {record} bytes need {n * record} bytes of point "
                f"data, the file has {data_bytes}",
            )
        return n
    return min(n, max(chunk_size, _LAZ_POINTS_PER_BYTE * data_bytes))


def _grown(a: np.ndarray, cap: int) -> np.ndarray:
    out = np.empty((cap, *a.shape[1:]), a.dtype)
    out[: len(a)] = a
    return out


# The public header block fields laspy trusts when it reads the VLRs (LAS 1.0-1.4, all little endian).
_HEADER_SIZE_AT, _POINT_OFFSET_AT, _VLR_COUNT_AT, _VLR_HEADER_BYTES = 94, 96, 100, 54


def _check_vlr_count(path: Path) -> None:
    """A corrupted VLR count makes laspy build billions of records (unbounded memory): refuse it first.

    Every VLR has a 54-byte header and lies between the public header block and the point data.
    """
    import struct

    try:
        with open(path, "rb") as f:
            head = f.read(_VLR_COUNT_AT + 4)
    except FileNotFoundError as exc:
        raise DataError(path, "no such file") from exc
    if len(head) < _VLR_COUNT_AT + 4 or head[:4] != b"LASF":
        return  # not a LAS header: laspy's own error names the problem
    header_size, point_offset, vlrs = struct.unpack_from("<HII", head, _HEADER_SIZE_AT)
    room = min(point_offset, path.stat().st_size) - header_size
    if vlrs * _VLR_HEADER_BYTES > max(room, 0):
        raise DataError(
            path,
            f"corrupt LAS header: {vlrs:,} variable-length records cannot fit in the {max(room, 0):,} bytes "
            "between the header and the point data",
        )


def _open(path: Path):
    import laspy

    _check_vlr_count(path)
    try:
        return laspy.open(str(path))
    except FileNotFoundError as exc:
        raise DataError(path, "no such file") from exc
    except (laspy.errors.LaspyException, *_READ_ERRORS) as exc:
        raise DataError(path, f"not a readable LAS/LAZ file: {exc}") from exc


def las_info(path: str | Path) -> dict[str, Any]:
    """Header facts: version, point format, point count, scales, offsets, extent (float64 mins/maxs)."""
    path = Path(path)
    with _open(path) as f:
        h = f.header
        return {
            "file": str(path),
            "version": str(h.version),
            "point_format": int(h.point_format.id),
            "point_count": int(h.point_count),
            "scales": np.asarray(h.scales, float).tolist(),
            "offsets": np.asarray(h.offsets, float).tolist(),
            "mins": np.asarray(h.mins, float).tolist(),
            "maxs": np.asarray(h.maxs, float).tolist(),
            "compressed": path.suffix.lower() == ".laz",
        }


def default_origin(paths: Sequence[str | Path]) -> np.ndarray:
    """floor(min x), floor(min y) over the files' headers, and z 0 (heights stay absolute: they fit
    float32 to well under a millimetre, and users read them as altitudes)."""
    mins = np.min([las_info(p)["mins"] for p in paths], axis=0)
    return np.array([np.floor(mins[0]), np.floor(mins[1]), 0.0])


# GPS-time gap that separates two passes of the aircraft (points of one pass are microseconds apart)
LINE_GAP_S = 10.0


def flight_lines(key: np.ndarray, by_time: bool = True, gap_s: float = LINE_GAP_S) -> np.ndarray:
    """(N,) int64 flight-line ids 0, 1, ...: by GPS time (a new line after a gap over `gap_s`
    seconds), or (`by_time=False`) by the point source id, the LAS field meant for it."""
    key = np.asarray(key, np.float64)
    if not len(key):
        return np.zeros(0, np.int64)
    if not by_time:
        return np.unique(key, return_inverse=True)[1].astype(np.int64).ravel()
    order = np.argsort(key, kind="stable")
    ids = np.empty(len(key), np.int64)
    ids[order] = np.concatenate([[0], np.cumsum(np.diff(key[order]) > gap_s)])
    return ids


def read_las(
    paths: str | Path | Sequence[str | Path],
    chunk_size: int = 2_000_000,
    origin: np.ndarray | Sequence[float] | None = None,
    intensity_max: float = LAS_INTENSITY_MAX,
    drop_withheld: bool = True,
    withheld_out: list[np.ndarray] | None = None,
    lines_out: list[np.ndarray] | None = None,
) -> PointCloud:
    """Read one or more LAS/LAZ files into one float32 cloud in a shared local frame.

    Returns a PointCloud with xyz (float32, world = xyz + origin), intensity (float32, `intensity /
    intensity_max` clipped to [0, 1]), materials (uint8 ASPRS class) and origin (float64). Points
    flagged withheld ("should not be used", LAS spec) are dropped unless `drop_withheld=False`.
    `withheld_out`, a list, receives each file's (N,) withheld flags as read (`lzbench predict`
    keeps every point but gives the withheld ones to no method, without decoding the file twice).
    `lines_out`, a list, receives each file's (N,) int64 flight-line ids of the kept points
    (`flight_lines`: GPS-time passes, else point source ids), for per-line intensity scaling.
    Raises DataError on an unreadable, truncated or empty file.
    """
    import laspy

    files = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not files:
        raise DataError(None, "no LAS/LAZ file given")
    if chunk_size < 1:
        raise DataError(None, f"chunk_size must be positive, got {chunk_size}")
    org = default_origin(files) if origin is None else np.asarray(origin, np.float64).reshape(3)
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    want_lines = lines_out is not None
    for path in files:
        with _open(path) as f:
            h = f.header
            n = int(h.point_count)
            # arrays for what the file can hold, not what a (corrupt) header claims: grown if need be
            cap = _capacity(path, h, n, chunk_size)
            xyz = np.empty((cap, 3), np.float32)
            inten = np.empty(cap, np.float32)
            cls = np.empty(cap, np.uint8)
            keep = np.ones(cap, bool)
            dims = set(h.point_format.dimension_names)
            line_dim = "gps_time" if "gps_time" in dims else "point_source_id"
            line_key = np.empty(cap if want_lines else 0, np.float64)
            # offset - origin first, in float64: the int * scale part is then small and exact enough
            shift = np.asarray(h.offsets, np.float64) - org
            scale = np.asarray(h.scales, np.float64)
            at = 0
            try:
                for chunk in f.chunk_iterator(chunk_size):
                    m = len(chunk)
                    if at + m > n:
                        raise DataError(path, f"more points than the header's {n}")
                    if at + m > cap:
                        cap = min(n, max(2 * cap, at + m))
                        xyz, inten, cls, keep = (_grown(a, cap) for a in (xyz, inten, cls, keep))
                        if want_lines:
                            line_key = _grown(line_key, cap)
                    sl = slice(at, at + m)
                    # a corrupt scale or offset can overflow float32: inf, refused by validate() below
                    with np.errstate(over="ignore", invalid="ignore"):
                        for axis, name in enumerate(("X", "Y", "Z")):
                            xyz[sl, axis] = np.asarray(chunk[name], np.float64) * scale[axis] + shift[axis]
                    inten[sl] = np.asarray(chunk["intensity"], np.float32)
                    cls[sl] = np.asarray(chunk["classification"], np.uint8)
                    if want_lines:
                        line_key[sl] = np.asarray(chunk[line_dim], np.float64)
                    if drop_withheld or withheld_out is not None:
                        keep[sl] = ~np.asarray(chunk["withheld"], bool)
                    at += m
            except DataError:
                raise
            except (laspy.errors.LaspyException, *_READ_ERRORS) as exc:
                raise DataError(path, f"corrupt or truncated after {at} of {n} points: {exc}") from exc
            if at != n:
                raise DataError(path, f"truncated: {at} points read, the header says {n}")
        if withheld_out is not None:
            withheld_out.append(~keep[:at])
        if drop_withheld and not keep.all():
            xyz, inten, cls = xyz[keep], inten[keep], cls[keep]
            line_key = line_key[keep] if want_lines else line_key
        if lines_out is not None:
            lines_out.append(flight_lines(line_key, by_time=line_dim == "gps_time"))
        parts.append((xyz, inten, cls))
    total = sum(len(p[0]) for p in parts)
    if total == 0:
        raise DataError(files[0] if len(files) == 1 else None, "no points (after dropping withheld points)")
    xyz = np.concatenate([p[0] for p in parts]) if len(parts) > 1 else parts[0][0]
    inten = np.concatenate([p[1] for p in parts]) if len(parts) > 1 else parts[0][1]
    cls = np.concatenate([p[2] for p in parts]) if len(parts) > 1 else parts[0][2]
    np.clip(inten / np.float32(intensity_max), 0.0, 1.0, out=inten)
    cloud = PointCloud(xyz=xyz, intensity=inten, materials=cls, origin=org)
    return cloud.validate(str(files[0]) if len(files) == 1 else None)


def write_las(
    path: str | Path,
    xyz_world: np.ndarray,
    classification: np.ndarray | None = None,
    intensity: np.ndarray | None = None,
    scale: float = 0.01,
    point_format: int = 3,
    gps_time: np.ndarray | None = None,
) -> None:
    """Write a LAS/LAZ file (LAZ when the suffix is .laz), atomically; for tests and fixtures."""
    import laspy

    from lzbench.fsutil import atomic_path

    path = Path(path)
    xyz_world = np.asarray(xyz_world, np.float64)
    header = laspy.LasHeader(point_format=point_format, version="1.2" if point_format <= 5 else "1.4")
    header.scales = np.array([scale] * 3)
    header.offsets = np.floor(xyz_world.min(axis=0)) if len(xyz_world) else np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz_world[:, 0], xyz_world[:, 1], xyz_world[:, 2]
    if classification is not None:
        las.classification = np.asarray(classification, np.uint8)
    if intensity is not None:
        las.intensity = np.asarray(intensity, np.uint16)
    if gps_time is not None:
        las.gps_time = np.asarray(gps_time, np.float64)
    with atomic_path(path) as tmp:
        # laspy picks the LAZ writer from the suffix, so write to a temp name that keeps it
        real_tmp = tmp.with_name(tmp.name + path.suffix)
        try:
            las.write(str(real_tmp))
            real_tmp.replace(tmp)
        finally:
            if real_tmp.exists():
                real_tmp.unlink()


# ---- tiling ------------------------------------------------------------------------------------------
@dataclass
class Tile:
    """One square of a map: points in the tile frame (origin at the tile centre, z unchanged)."""

    ij: tuple[int, int]
    cloud: PointCloud
    pose: np.ndarray  # (4, 4) tile frame -> dataset local frame: a translation to the tile centre


def split_tiles(cloud: PointCloud, tile_size: float = 100.0, min_points: int = 1) -> list[Tile]:
    """Cut a (local-frame) cloud into `tile_size` squares anchored at the local origin.

    Tiles are ordered boustrophedon (row by row in y, alternating x direction) so consecutive poses
    are neighbours, as a survey flight's would be; Algorithm 1's "pose k - lag" then lies nearby.
    `tile_size <= 0` gives one tile holding everything, with its frame at the cloud's xy centre.
    Tiles with fewer than `min_points` points are skipped.
    """
    xyz = cloud.xyz
    if len(xyz) == 0:
        return []
    if tile_size <= 0:
        centre = np.zeros(3)
        centre[:2] = np.round((xyz[:, :2].min(axis=0).astype(np.float64) + xyz[:, :2].max(axis=0)) / 2, 3)
        return [_make_tile((0, 0), cloud, np.arange(len(xyz)), centre)] if len(xyz) >= min_points else []
    from lzbench.pipeline.grids import check_span

    # Tiles are numbered sparsely (np.unique on the keys), so memory is O(N) whatever the extent; the
    # span check keeps the tile coordinates and the key (j - j_lo) * ni + (i - i_lo) inside int64.
    scaled = xyz[:, :2].astype(np.float64) / tile_size
    for axis, name in ((0, "x"), (1, "y")):
        col = scaled[:, axis]
        check_span(
            min(float(col.min()), 0.0) * tile_size,
            max(float(col.max()), 0.0) * tile_size,
            tile_size,
            name,
            what="tiles",
        )
    ij = np.floor(scaled).astype(np.int64)
    del scaled
    i_lo, j_lo = ij.min(axis=0)
    ni, nj = ij.max(axis=0) - (i_lo, j_lo) + 1
    key = (ij[:, 1] - j_lo) * ni + (ij[:, 0] - i_lo)  # row (y) major
    order = np.argsort(key, kind="stable")
    keys, starts, counts = np.unique(key[order], return_index=True, return_counts=True)
    tiles = []
    for k, s, c in zip(keys.tolist(), starts.tolist(), counts.tolist()):
        if c < min_points:
            continue
        i, j = k % ni + i_lo, k // ni + j_lo
        centre = np.array([(i + 0.5) * tile_size, (j + 0.5) * tile_size, 0.0])
        tiles.append(_make_tile((int(i), int(j)), cloud, order[s : s + c], centre))
    # boustrophedon: even rows left to right, odd rows right to left
    tiles.sort(key=lambda t: (t.ij[1], t.ij[0] if (t.ij[1] - j_lo) % 2 == 0 else -t.ij[0]))
    return tiles


def _make_tile(ij: tuple[int, int], cloud: PointCloud, index: np.ndarray, centre: np.ndarray) -> Tile:
    sub = cloud.subset(np.sort(index))
    sub.xyz = (sub.xyz.astype(np.float64) - centre).astype(np.float32)
    sub.origin = cloud.origin + centre
    pose = np.eye(4)
    pose[:3, 3] = centre
    return Tile(ij=ij, cloud=sub, pose=pose)


# ---- predictions: CRS, withheld flags, and a copy of the input with lz_label / lz_score -------------
# GeoTIFF keys of the LAS GeoKeyDirectory that name a CRS by EPSG code (projected first)
_GEOKEY_PROJECTED, _GEOKEY_GEOGRAPHIC = 3072, 2048
_EPSG_AT_END = re.compile(r'(?:AUTHORITY|ID)\[\s*"EPSG"\s*,\s*"?(\d+)"?\s*\]\s*\]\s*$')
# LAS extra-bytes descriptions hold at most 32 bytes
PREDICTION_DIMS = (
    ("lz_label", "uint8", "0 unlabeled, 1 LZ, 2 non-LZ"),
    ("lz_score", "float32", "LZ score 0..1, NaN: not scored"),
)


@dataclass(frozen=True)
class LasCrs:
    """The CRS a LAS file declares: its EPSG code when one is named, and the WKT when it has one."""

    epsg: int | None = None
    wkt: str | None = None
    name: str | None = None

    def urn(self) -> str | None:
        """The OGC URN GeoJSON's (2008) "crs" member and QGIS read, e.g. urn:ogc:def:crs:EPSG::2154."""
        return None if self.epsg is None else f"urn:ogc:def:crs:EPSG::{self.epsg}"


def crs_from_text(text: str) -> LasCrs:
    """A CRS given by the user: 'EPSG:2154' (or a bare code '2154')."""
    found = re.fullmatch(r"\s*(?:EPSG:)?(\d+)\s*", text, flags=re.IGNORECASE)
    if not found:
        raise DataError(None, f"--crs {text!r}: expected EPSG:CODE, e.g. EPSG:2154")
    return LasCrs(epsg=int(found.group(1)))


def las_crs(path: str | Path) -> LasCrs | None:
    """The file's CRS from its WKT VLR (the outermost EPSG id) or GeoKeyDirectory; None if it has none.

    Read without pyproj: only the EPSG code and the WKT text are needed to write them out again.
    """
    path = Path(path)
    with _open(path) as f:
        vlrs = list(f.header.vlrs) + list(f.header.evlrs or [])
    wkt = next((str(v.string) for v in vlrs if type(v).__name__ == "WktCoordinateSystemVlr"), None)
    if wkt:
        text = wkt.strip().rstrip("\x00").strip()
        found = _EPSG_AT_END.search(text)
        name = re.match(r'\s*\w+\[\s*"([^"]*)"', text)
        return LasCrs(int(found.group(1)) if found else None, text, name.group(1) if name else None)
    for v in vlrs:
        keys = getattr(v, "geo_keys", None)
        if type(v).__name__ != "GeoKeyDirectoryVlr" or not keys:
            continue
        by_id = {int(k.id): k for k in keys}
        for key_id in (_GEOKEY_PROJECTED, _GEOKEY_GEOGRAPHIC):
            k = by_id.get(key_id)
            if k is not None and int(k.tiff_tag_location) == 0 and 0 < int(k.value_offset) < 32767:
                return LasCrs(epsg=int(k.value_offset))
    return None


def write_las_predictions(
    src: str | Path, dst: str | Path, labels: np.ndarray, scores: np.ndarray, chunk_size: int = 2_000_000
) -> None:
    """Copy LAS/LAZ `src` to `dst` point by point, adding extra dimensions lz_label and lz_score.

    Every dimension, the header's scales and offsets, the version, the point format and every VLR
    (the CRS among them) are kept; laspy writes the extra bytes description (ExtraBytesVlr). A file
    that already holds the two dimensions (a previous prediction) has them overwritten. Written in
    chunks (memory: one chunk), atomically; LAZ when `dst` ends in .laz.
    """
    import copy

    import laspy

    from lzbench.fsutil import atomic_path

    src, dst = Path(src), Path(dst)
    labels = np.asarray(labels, np.uint8)
    scores = np.asarray(scores, np.float32)
    with _open(src) as reader:
        n = int(reader.header.point_count)
        if len(labels) != n or len(scores) != n:
            raise DataError(src, f"{len(labels)} labels and {len(scores)} scores for {n} points")
        header = copy.deepcopy(reader.header)
        have = set(header.point_format.extra_dimension_names)
        new = [laspy.ExtraBytesParams(name, kind, description=doc) for name, kind, doc in PREDICTION_DIMS]
        header.add_extra_dims([p for p in new if p.name not in have])
        with atomic_path(dst) as tmp:
            real_tmp = tmp.with_name(tmp.name + dst.suffix)  # laspy picks LAZ from the suffix
            try:
                with laspy.open(str(real_tmp), mode="w", header=header, do_compress=dst.suffix.lower() == ".laz") as w:
                    at = 0
                    for chunk in reader.chunk_iterator(chunk_size):
                        m = len(chunk)
                        rec = laspy.ScaleAwarePointRecord.zeros(m, header=header)
                        for name in chunk.point_format.dimension_names:
                            rec[name] = chunk[name]
                        rec["lz_label"] = labels[at : at + m]
                        rec["lz_score"] = scores[at : at + m]
                        w.write_points(rec)
                        at += m
                if at != n:
                    raise DataError(src, f"truncated: {at} points read, the header says {n}")
                real_tmp.replace(tmp)
            except (laspy.errors.LaspyException, *_READ_ERRORS) as exc:
                raise DataError(src, f"cannot copy it with predictions to {dst}: {exc}") from exc
            finally:
                if real_tmp.exists():
                    real_tmp.unlink()
