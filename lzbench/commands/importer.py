"""Import real data (LAS/LAZ, PLY/PCD, ROS bags) into a SemanticKITTI-layout dataset.

  lzbench import las tile1.laz tile2.laz --out data/suburb     classified airborne LiDAR
  lzbench import las tile.laz --out data/suburb --val-fraction 0.3   ... with a spatial train/val split
  lzbench import pcd Holyrood_original.pcd --out data/holyrood    a pre-built map (labels kept)
  lzbench import bag lighthouse.bag --out data/mun-frl --cloud-topic /velodyne_points --pose-topic /odom

Each format is a sub-command with its own options: `lzbench import las --help` lists the LAS ones.

Written (DIR/): sequences/NN/{velodyne,labels,materials,times,rings}/, poses.txt; dataset.json (kind
"real", sources, origin, label rule, intensity scale (--intensity: docs/interop.md), counts); labels.yaml.

LAS/LAZ and PLY/PCD clouds are maps: cut into --tile-size squares (100 m; 0 = one scan holding
everything), boustrophedon like a survey; each tile is one "scan" relative to its centre, its pose a
translation to it (world = local + dataset.json's origin). LAS ground truth: the ASPRS-class rule
(lzbench.io.asprs): ground AND the shared landing-zone definition (lzbench.pipeline.lzrule) -> LZ;
water, buildings, tall vegetation, structures, unclassified -> non-LZ; noise ignored. Bag scans stay
in the sensor frame with interpolated poses (lzbench.io.rosbag), unlabelled (`lzbench prelabel`).

Honest splits (maps): --val-fraction F puts whole blocks of --val-block x --val-block tiles into a
validation sequence (--val-sequence, default the next number: 00 -> 01) and the rest into the
training sequence (--sequence), with scikit-learn's GroupShuffleSplit seeded by --val-seed, and
records train/val in dataset.json. Neighbouring tiles look alike, so a split of single tiles would
score a method on near-copies of its training data (lzbench.pipeline.tilesplit). A 50 m survey
tile is one 100 m tile, which no split can cut: without --tile-size, --val-fraction halves the tile
edge (down to 12.5 m) until the map holds at least 4 blocks, and dataset.json records the size used.
Without --val-fraction, name the splits with --splits; one sequence in both train and val is warned about.

DIR is never overwritten without --force; a failed import leaves nothing behind (built in a hidden
sibling, renamed at the end). --append adds one sequence to an existing DIR.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.cliargs import finite_float, non_negative_float, non_negative_int, positive_float, positive_int
from lzbench.errors import DataError, OutputExistsError
from lzbench.pipeline.intensity import INTENSITY_MODES
from lzbench.types import LZ, NON_LZ

FORMATS = ("las", "laz", "ply", "pcd", "bag")


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.replace(" ", "").split(",") if v)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated class codes, got {text!r}") from exc


def _sequence(text: str) -> str:
    from lzbench.dataset import sequence_name

    try:
        return sequence_name(text)  # a folder under sequences/, never a path
    except DataError as exc:
        raise argparse.ArgumentTypeError(exc.problem) from None


def _splits(text: str) -> tuple[str, list[str]]:
    name, _, seqs = text.partition("=")
    if name not in ("train", "val") or not seqs:
        raise argparse.ArgumentTypeError(f"expected train=00,02 or val=01, got {text!r}")
    return name, list(dict.fromkeys(_sequence(s) for s in seqs.split(",") if s))


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number between 0 and 1, got {text!r}") from None
    if not 0.0 < value < 1.0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"expected a number strictly between 0 and 1, got {text!r}")
    return value


# Below this share of LZ among the labelled points, LZ metrics rest on a handful of points
LOW_LZ_SHARE = 0.01


FORMAT_HELP = {
    "las": "classified airborne LiDAR tiles (.las/.laz); several tiles make one map",
    "laz": "the same as las",
    "ply": "one pre-built map as PLY (labels kept from a point attribute or a text file)",
    "pcd": "one pre-built map as PCD (labels kept from a point attribute or a text file)",
    "bag": "one ROS1 .bag or ROS2 bag folder: scans with interpolated poses, no labels",
}
MAP_FORMATS = ("las", "laz", "ply", "pcd")


def add_arguments(p: argparse.ArgumentParser) -> None:
    # one sub-command per format, so `import las --help` lists the LAS options only
    sub = p.add_subparsers(dest="format", metavar="FORMAT", required=True)
    for fmt in FORMATS:
        sp = sub.add_parser(
            fmt,
            help=FORMAT_HELP[fmt],
            description=f"lzbench import {fmt}: {FORMAT_HELP[fmt]}. See `lzbench import --help` for what is written.",
        )
        # also accepted after the format (the top-level parser reads it before the command name)
        sp.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help="show the full traceback of an error"
        )
        _add_common(sp, fmt)
        if fmt in MAP_FORMATS:
            _add_map_options(sp)
        if fmt in ("las", "laz"):
            _add_asprs_rule(sp, "LAS/LAZ ASPRS label rule")
            g = sp.add_argument_group("LAS/LAZ reading")
            g.add_argument("--chunk-size", type=positive_int, default=2_000_000, help="points per LAZ read chunk")
            g.add_argument("--keep-withheld", action="store_true", help="keep points flagged withheld")
        elif fmt in ("ply", "pcd"):
            _add_pointfile_options(sp)
            _add_asprs_rule(sp, "ASPRS label rule (with --label-ids asprs)")
        else:
            _add_bag_options(sp)


def _add_common(p: argparse.ArgumentParser, fmt: str) -> None:
    what = {
        "las": "LAS/LAZ tile(s); several make one map",
        "laz": "LAS/LAZ tile(s); several make one map",
        "ply": "one PLY file",
        "pcd": "one PCD file",
        "bag": "one ROS1 .bag or ROS2 bag folder",
    }[fmt]
    p.add_argument("inputs", nargs="+", metavar="INPUT", help=f"input: {what}")
    p.add_argument("--out", required=True, type=Path, help="dataset folder to create")
    p.add_argument("--force", action="store_true", help="replace DIR (or, with --append, the sequence)")
    p.add_argument("--append", action="store_true", help="add a sequence to an existing dataset DIR")
    p.add_argument(
        "--sequence", type=_sequence, default="00", help="sequence name: letters, digits, _ and - (default 00)"
    )
    p.add_argument(
        "--splits",
        type=_splits,
        action="append",
        default=[],
        metavar="SPLIT=SEQS",
        help="record a split in dataset.json, e.g. --splits train=00 --splits val=01 "
        "(readers default to train 00 / val 01)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    modes = "intensity onto lzbench's common scale, docs/interop.md (auto: by the source; raw: the old scale)"
    p.add_argument("--intensity", choices=INTENSITY_MODES, default="auto", help=modes)


def _add_map_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("maps: tiles")
    g.add_argument(
        "--tile-size",
        type=non_negative_float,
        default=None,
        help="tile edge in metres; 0 = one scan (default 100; with --val-fraction, halved down to 12.5 m "
        "until the map holds at least 4 split blocks)",
    )
    g.add_argument("--min-tile-points", type=positive_int, default=1, help="skip tiles with fewer points (1)")
    g.add_argument(
        "--origin",
        type=finite_float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="local origin (float64 world coordinates); default floor(min x), floor(min y), 0 "
        "(PLY/PCD: 0, 0, 0 when coordinates are under 1e4 m)",
    )
    g.add_argument(
        "--intensity-max",
        type=positive_float,
        default=None,
        help="nominal intensity maximum, --intensity raw's divisor (LAS 65535; PLY/PCD auto: 1, 255, 65535)",
    )
    g = p.add_argument_group("maps: spatial train/val split")
    g.add_argument(
        "--val-fraction",
        type=_fraction,
        default=None,
        metavar="F",
        help="put this share of the tile blocks into a val sequence, the rest into the train one (0 < F < 1)",
    )
    g.add_argument(
        "--val-block",
        type=positive_int,
        default=None,
        help="block edge in tiles (default: 2 if that gives at least 4 blocks, else 1)",
    )
    g.add_argument("--val-seed", type=non_negative_int, default=0, help="seed of the block draw (0)")
    g.add_argument(
        "--val-sequence", type=_sequence, default=None, help="val sequence name (default: --sequence + 1, 00 -> 01)"
    )


def _add_asprs_rule(p: argparse.ArgumentParser, title: str) -> None:
    g = p.add_argument_group(title)
    g.add_argument("--landable-classes", type=_ints, default=(2,), help="LZ candidates (2; add 11 for road surface)")
    g.add_argument(
        "--geometry",
        choices=("window", "prelabel"),
        default="window",
        help="window: the synthetic ground truth's rule (3 m plane fit, 1.5 m clearance; lzbench.pipeline.lzrule); "
        "prelabel: the paper's 3 m patches",
    )
    g.add_argument("--vegetation-classes", type=_ints, default=(3, 4, 5), help="vegetation (3,4,5)")
    g.add_argument(
        "--low-vegetation",
        type=non_negative_float,
        default=0.3,
        help="vegetation lower than this above ground counts as a candidate (0.3 m; 0 = never)",
    )
    g.add_argument(
        "--ignore-classes", type=_ints, default=(7, 18), help="ignored, label 0 (7,18 noise; IGN LiDAR HD: add 65,66)"
    )
    g.add_argument(
        "--unknown",
        choices=("non-lz", "ignore"),
        default="non-lz",
        help="candidate points in empty/sparse patches (non-lz)",
    )
    g.add_argument("--no-labels", action="store_true", help="write no labels (skip the rule)")


def _add_pointfile_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("PLY/PCD fields")
    g.add_argument("--intensity-field", help="intensity attribute (default: intensity, reflectivity, ...)")
    g.add_argument("--label-field", help="label attribute (default: label, labels, class, ...)")
    g.add_argument(
        "--label-ids",
        choices=("auto", "internal", "semantickitti", "binary", "asprs"),
        default="auto",
        help="how labels are coded: 0/1/2, 0/44/70, 0 unlandable / 1 landable, "
        "or ASPRS classes (then the ASPRS label rule applies) (auto)",
    )
    g.add_argument("--labels-txt", type=Path, help="labels from a text file, one per line (ConvPoint-ROS)")
    g.add_argument("--nan", choices=("error", "drop"), default="error", help="NaN points: error or drop (error)")


def _add_bag_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS bags")
    g.add_argument(
        "--cloud-topic",
        help="PointCloud2 or Livox CustomMsg topic (default: /velodyne_points, /livox/lidar, or the only cloud topic)",
    )
    g.add_argument("--pose-topic", help="Odometry / PoseStamped topic (default: the only one; 'none' = identity poses)")
    g.add_argument("--every", type=positive_int, default=1, help="keep every N-th scan (1)")
    g.add_argument("--max-frames", type=positive_int, help="stop after this many scans")
    g.add_argument("--min-range", type=non_negative_float, default=0.0, help="drop points this close to the sensor (0)")
    g.add_argument(
        "--pose-tolerance",
        type=non_negative_float,
        default=0.05,
        help="seconds a scan may lie outside the pose time range (0.05)",
    )
    g.add_argument(
        "--extrinsic",
        type=finite_float,
        nargs=6,
        metavar=("X", "Y", "Z", "ROLL", "PITCH", "YAW"),
        help="LiDAR pose in the odometry body frame (metres, degrees)",
    )
    g.add_argument("--intensity-max", type=positive_float, help="nominal intensity maximum, --intensity raw's (255)")
    g.add_argument("--nan", choices=("error", "drop"), default="drop", help="NaN points: error or drop (drop)")


def extrinsic_matrix(values: list[float] | None) -> np.ndarray | None:
    if values is None:
        return None
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xyz", values[3:], degrees=True).as_matrix()
    m[:3, 3] = values[:3]
    return m


def _label_counts(labels: np.ndarray | None) -> dict[str, Any]:
    if labels is None:
        return {}
    counts = np.bincount(labels, minlength=3)
    known = int(counts[LZ] + counts[NON_LZ])
    return {
        "labels": {"unlabeled": int(counts[0]), "lz": int(counts[LZ]), "non_lz": int(counts[NON_LZ])},
        "lz_share": (float(counts[LZ]) / known) if known else None,
    }


def _write_tiles(seq_dir: Path, tiles: list, schema, progress: bool = False) -> np.ndarray:
    from lzbench.io.semantickitti import write_frame, write_poses
    from lzbench.progress import progress_bar

    bar = progress_bar(tiles, enabled=progress, total=len(tiles), desc=f"write {seq_dir.name}", unit="tile")
    for i, tile in enumerate(bar):
        write_frame(seq_dir, i, tile.cloud, schema)
    poses = np.array([t.pose for t in tiles])
    write_poses(seq_dir / "poses.txt", poses)
    return poses


def val_sequence_name(train: str) -> str:
    """The default val sequence beside `train`: the next number (00 -> 01), else NAME-val."""
    return f"{int(train) + 1:02d}" if train.isdigit() else f"{train}-val"


DEFAULT_TILE_M = 100.0
MIN_AUTO_TILE_M = 12.5
MIN_SPLIT_BLOCKS = 4  # fewer, and a spatial split is one block against the rest


def _map_tiles(args: argparse.Namespace, cloud) -> list:
    """The map's tiles; sets args.tile_size and args.val_block to what was used (dataset.json records them).

    Most published airborne tiles are 50 m squares: one 100 m tile, which no spatial split can cut.
    With --val-fraction and no --tile-size, the tile edge is halved (down to 12.5 m) until the map
    holds MIN_SPLIT_BLOCKS blocks; --val-block defaults to 2 tiles if that leaves enough blocks, else 1."""
    from lzbench.io.las import split_tiles
    from lzbench.pipeline.tilesplit import tile_blocks

    splitting = getattr(args, "val_fraction", None) is not None
    auto_size = args.tile_size is None
    size = DEFAULT_TILE_M if auto_size else float(args.tile_size)
    while True:
        tiles = split_tiles(cloud, size, args.min_tile_points)
        if not tiles:
            raise DataError(args.inputs[0], f"no tile has {args.min_tile_points} points or more")
        if not splitting:
            break
        ij = np.array([t.ij for t in tiles]).reshape(-1, 2)
        blocks = {b: int(tile_blocks(ij, b).max()) + 1 for b in (2, 1)}
        if args.val_block is not None or blocks[2] >= MIN_SPLIT_BLOCKS or blocks[1] >= MIN_SPLIT_BLOCKS:
            break
        if not auto_size or size / 2 < MIN_AUTO_TILE_M:
            break
        size /= 2
    if splitting and args.val_block is None:
        args.val_block = 2 if blocks[2] >= MIN_SPLIT_BLOCKS else 1
    args.tile_size = size
    return tiles


def _write_map(args: argparse.Namespace, seq_dir: Path, tiles: list, schema) -> dict[str, Any]:
    """Write the tiles as one sequence, or (--val-fraction) as a train and a val sequence side by side.

    Returns what dataset.json records of the split ({} without one); tiles keep their survey order."""
    progress = not args.no_progress
    if getattr(args, "val_fraction", None) is None:
        _write_tiles(seq_dir, tiles, schema, progress)
        return {}
    from lzbench.pipeline.tilesplit import split_tiles_spatially

    split = split_tiles_spatially(
        np.array([t.ij for t in tiles]).reshape(-1, 2), args.val_fraction, args.val_block, args.val_seed, args.inputs[0]
    )
    val_name = args.val_sequence or val_sequence_name(args.sequence)
    per_sequence = {}
    for name, index in ((args.sequence, split.train), (val_name, split.val)):
        part = [tiles[i] for i in index]
        _write_tiles(seq_dir.parent / name, part, schema, progress)
        labels = [t.cloud.labels for t in part if t.cloud.labels is not None]
        per_sequence[name] = {
            "frames": len(part),
            "points": int(sum(len(t.cloud) for t in part)),
            **_label_counts(np.concatenate(labels) if labels else None),
        }
    return {
        "val_split": split.describe(args.val_fraction, args.val_block, args.val_seed),
        "split_sequences": {"train": args.sequence, "val": val_name},
        "per_sequence": per_sequence,
    }


def _asprs_rule(args: argparse.Namespace):
    from lzbench.io.asprs import AsprsLabelRule

    return AsprsLabelRule(
        landable_classes=args.landable_classes,
        geometry=args.geometry,
        vegetation_classes=args.vegetation_classes,
        low_vegetation_m=args.low_vegetation,
        ignore_classes=args.ignore_classes,
        unknown=args.unknown,
    )


def _materials(classes: np.ndarray | None, rule, source: Path) -> tuple[dict[str, dict], dict[str, int]]:
    from lzbench.io.asprs import asprs_name

    if classes is None:
        raise DataError(source, "no ASPRS classification to build the material legend from")

    codes, counts = np.unique(classes, return_counts=True)
    legend = {str(int(c)): {"name": asprs_name(int(c)), "landable": int(c) in rule.landable_classes} for c in codes}
    return legend, {str(int(c)): int(n) for c, n in zip(codes, counts)}


def import_las(args: argparse.Namespace, seq_dir: Path, schema) -> dict[str, Any]:
    from lzbench.io.las import LAS_INTENSITY_MAX, read_las
    from lzbench.pipeline.intensity import map_cloud_intensity, source_name

    rule = _asprs_rule(args)
    nominal = args.intensity_max or LAS_INTENSITY_MAX
    lines: list[np.ndarray] = []
    cloud = read_las(
        args.inputs,
        chunk_size=args.chunk_size,
        origin=args.origin,
        intensity_max=nominal,
        drop_withheld=not args.keep_withheld,
        lines_out=lines,
    )
    source = source_name("las", nominal, args.intensity_max)
    intensity = map_cloud_intensity(cloud, nominal, mode=args.intensity, source=source, lines=lines)
    if not args.no_labels:
        cloud.labels = rule.apply(cloud.xyz, cloud.materials, source=args.inputs[0])
    tiles = _map_tiles(args, cloud)
    split = _write_map(args, seq_dir, tiles, schema)
    materials, classes = _materials(cloud.materials, rule, args.inputs[0])
    return {
        "origin": cloud.origin,
        "frames": len(tiles),
        "points": len(cloud),
        "tile_size": args.tile_size,
        "poses": "tile centres",
        "classes": classes,
        "label_rule": {"rule": "none"} if args.no_labels else rule.to_dict(),
        "intensity": intensity,
        "materials": materials,
        **_label_counts(cloud.labels),
        **split,
    }


def import_pointfile(args: argparse.Namespace, seq_dir: Path, schema) -> dict[str, Any]:
    from lzbench.io.pointfiles import read_point_file
    from lzbench.pipeline.intensity import clipped_warning, map_cloud_intensity, source_name

    read_info: dict[str, Any] = {}
    cloud = read_point_file(
        args.inputs[0],
        intensity_field=args.intensity_field,
        label_field=args.label_field,
        label_ids=args.label_ids,
        labels_txt=args.labels_txt,
        intensity_max=args.intensity_max,
        nan=args.nan or "error",
        origin=args.origin,
        info=read_info,
    )
    extra: dict[str, Any] = {}
    divisor = float(read_info.get("intensity_divisor") or 1.0)
    source = source_name(args.format, divisor, args.intensity_max)
    mapped = map_cloud_intensity(cloud, divisor, mode=args.intensity, source=source)
    extra["intensity"] = {"field": read_info.get("intensity_field"), **mapped}
    if warning := clipped_warning(mapped, args.inputs[0]):
        _warn(warning)
    if args.label_ids == "asprs":  # ASPRS classes in the file: the LAS rule makes the labels
        asprs = _asprs_rule(args)
        if not args.no_labels:
            cloud.labels = asprs.apply(cloud.xyz, cloud.materials, source=args.inputs[0])
        extra["materials"], extra["classes"] = _materials(cloud.materials, asprs, args.inputs[0])
        rule = asprs.to_dict() if not args.no_labels else {"rule": "none"}
    elif cloud.labels is not None and not args.no_labels:
        rule = {
            "rule": "file-labels",
            "label_ids": args.label_ids,
            "source": str(args.labels_txt) if args.labels_txt else "point attribute",
        }
    else:
        cloud.labels, rule = None, {"rule": "none"}
    tiles = _map_tiles(args, cloud)
    split = _write_map(args, seq_dir, tiles, schema)
    return {
        "origin": cloud.origin,
        "frames": len(tiles),
        "points": len(cloud),
        "tile_size": args.tile_size,
        "poses": "tile centres",
        "label_rule": rule,
        **extra,
        **_label_counts(cloud.labels),
        **split,
    }


def import_bag(args: argparse.Namespace, seq_dir: Path, schema) -> dict[str, Any]:
    from lzbench.io.rosbag import BagScans
    from lzbench.io.semantickitti import write_frame, write_poses
    from lzbench.pipeline.intensity import clipped_warning, source_name, stream_intensity

    nominal = args.intensity_max or 255.0
    scans = BagScans(
        Path(args.inputs[0]),
        cloud_topic=args.cloud_topic,
        pose_topic=args.pose_topic,
        every=args.every,
        max_frames=args.max_frames,
        intensity_max=1.0,  # raw values: mapped below onto the common scale
        clip_intensity=False,
        min_range=args.min_range,
        nan=args.nan or "drop",
        pose_tolerance_s=args.pose_tolerance,
        extrinsic=extrinsic_matrix(args.extrinsic),
        sequence=args.sequence,
    )
    from lzbench.progress import progress_bar

    source = source_name("livox" if "CustomMsg" in scans.cloud_type else "pointcloud2", 255.0, args.intensity_max)
    raws = lambda: (f.cloud.intensity for f in scans.frames() if f.cloud.intensity is not None)  # noqa: E731
    stream = stream_intensity(args.intensity, source, nominal, raws)  # percentile: reads the bag twice
    poses, stamps = [], []
    for frame in progress_bar(scans.frames(), enabled=not args.no_progress, desc="import scans", unit="scan"):
        if frame.cloud.intensity is not None:
            frame.cloud.intensity = stream.map(frame.cloud.intensity)
        write_frame(seq_dir, frame.index, frame.cloud, schema)
        poses.append(frame.pose)
        stamps.append(frame.stamp)
    write_poses(seq_dir / "poses.txt", np.array(poses))
    from lzbench.fsutil import write_text

    write_text(seq_dir / "times.txt", "".join(f"{t:.9f}\n" for t in stamps))
    if scans.stats["poses"] == "identity":
        _warn(f"{args.inputs[0]} has no pose topic; poses are identity (estimate them by registration before mapping)")
    sensor = "livox-avia" if "CustomMsg" in scans.cloud_type else "velodyne"
    intensity = stream.record()
    if warning := clipped_warning(intensity, args.inputs[0]):
        _warn(warning)
    return {
        "intensity": intensity,
        "origin": np.zeros(3),
        "frames": scans.stats["frames"],
        "points": scans.stats["points"],
        "poses": scans.stats["poses"],
        "stats": scans.stats,
        "sensor": sensor,
        "topics": scans.topics,
        "label_rule": {"rule": "none"},
    }


def _dataset_json(args: argparse.Namespace, seq_info: dict[str, Any], existing: dict[str, Any] | None):
    import lzbench
    from lzbench.pipeline.intensity import dataset_intensity

    info = dict(existing or {})
    seqs = dict(info.get("sequences", {}))
    source = [str(Path(p).resolve()) for p in args.inputs]
    common = {k: v for k, v in seq_info.items() if k not in _NOT_PER_SEQUENCE}
    per_sequence = seq_info.get("per_sequence") or {args.sequence: {}}
    for name, counts in per_sequence.items():
        # a split map: each sequence has its own counts (a value the whole map had is dropped)
        own = {k: v for k, v in common.items() if not counts or k not in ("labels", "lz_share")}
        seqs[name] = {"format": args.format, "source": source, **own, **counts}
        if "split_sequences" in seq_info:
            seqs[name]["split"] = "train" if name == seq_info["split_sequences"]["train"] else "val"
    info.update(
        {
            "kind": "real",
            "created_by": "lzbench import",
            "lzbench": getattr(lzbench, "__version__", "0"),
            "format": args.format,
            "source": source,
            "origin": seq_info["origin"],
            "label_rule": seq_info["label_rule"],
            "sequences": seqs,
        }
    )
    if "sensor" in seq_info:
        info["sensor"] = seq_info["sensor"]
    if "intensity" in seq_info:  # each sequence's own record is in its entry; a dataset imported before
        earlier = {"scale": "raw", "mode": "raw"} if (existing or {}).get("sequences") else None  # records: raw
        info["intensity"] = dataset_intensity(info.get("intensity", earlier), seq_info["intensity"])
    if seq_info.get("materials"):
        merged = dict(info.get("materials", {}))
        merged.update(seq_info["materials"])
        info["materials"] = dict(sorted(merged.items(), key=lambda kv: int(kv[0])))
    if args.splits:
        splits = dict(info.get("splits", {}))
        for name, seq_list in args.splits:
            splits[name] = seq_list
        info["splits"] = splits
    if "split_sequences" in seq_info:
        info["splits"] = {k: [v] for k, v in seq_info["split_sequences"].items()}
        info["val_split"] = seq_info["val_split"]
    return info


# what dataset.json keeps once, at the top level, rather than in each sequence's entry
_NOT_PER_SEQUENCE = ("materials", "per_sequence", "split_sequences", "val_split")


def _label_config_split(card: dict[str, Any]) -> dict[str, list[str]]:
    """The split labels.yaml records: the card's, else what the readers default to (train 00, val 01)."""
    splits = card.get("splits") or {}
    return {"train": list(splits.get("train", ["00"])), "val": list(splits.get("val", ["01"]))}


def _check_splits(args: argparse.Namespace) -> None:
    """One --splits per split name: a second one would silently replace the first."""
    names = [name for name, _ in args.splits]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise DataError(None, f"--splits {twice[0]}=... given twice; list its sequences once, comma-separated")


def _warn(message: str) -> None:
    print(f"lzbench import: warning: {message}", file=sys.stderr)


def _warn_about(out: Path, info: dict[str, Any], dataset: dict[str, Any]) -> None:
    """What makes the imported dataset a poor benchmark, said once at import rather than hidden in metrics."""
    share, counts = info.get("lz_share"), info.get("labels") or {}
    known = int(counts.get("lz", 0)) + int(counts.get("non_lz", 0))
    if counts and share is None:
        _warn(f"{out}: no point is labelled LZ or non-LZ; the metrics of this sequence are undefined")
    elif share is not None and share < LOW_LZ_SHARE:
        _warn(
            f"{out}: only {share:.2%} of the labelled points are LZ ({counts.get('lz', 0):,} of {known:,}, "
            f"below {LOW_LZ_SHARE:.0%}): LZ IoU, recall and missed-LZ rate rest on very few points"
        )
    if (dataset.get("intensity") or {}).get("scale") == "mixed":
        _warn(f"{out}: its sequences hold intensity on different scales: import them with the same --intensity")
    splits = dataset.get("splits") or {}
    both = sorted(set(splits.get("train", [])) & set(splits.get("val", [])))
    if both:
        _warn(
            f"{out}: sequence(s) {', '.join(both)} are in both train and val: a method is scored on its training data"
        )
    present = set(dataset.get("sequences", {}))
    missing = sorted({s for seqs in splits.values() for s in seqs} - present)
    if missing:
        _warn(
            f"{out}: the splits name sequence(s) {', '.join(missing)} that {out} does not hold yet "
            "(add them with --append --sequence NAME)"
        )


def run(args: argparse.Namespace) -> int:
    from lzbench.fsutil import atomic_dir, write_json
    from lzbench.io.semantickitti import write_label_config
    from lzbench.labels import LabelSchema

    fmt = "las" if args.format == "laz" else args.format
    args.format = fmt
    if fmt != "las" and len(args.inputs) != 1:
        raise DataError(None, f"{fmt} import takes one INPUT, got {len(args.inputs)}")
    for p in args.inputs:
        if not Path(p).exists():
            raise DataError(p, "no such file or folder")
    _check_splits(args)
    if getattr(args, "val_fraction", None) is not None:
        if args.append:
            raise DataError(args.out, "--val-fraction writes a new dataset (a train and a val sequence), not --append")
        if args.splits:
            raise DataError(None, "--val-fraction makes the train/val split itself; drop --splits")
        if args.tile_size is not None and args.tile_size <= 0:
            raise DataError(args.inputs[0], "--val-fraction splits tiles: it needs --tile-size > 0")
        if (args.val_sequence or val_sequence_name(args.sequence)) == args.sequence:
            raise DataError(None, f"--val-sequence must differ from --sequence ({args.sequence})")
    out: Path = args.out
    schema = LabelSchema.default()
    importer = {"las": import_las, "ply": import_pointfile, "pcd": import_pointfile, "bag": import_bag}[fmt]
    seq = args.sequence
    if args.append:
        if not (out / "dataset.json").is_file():
            raise DataError(out, "--append needs an existing dataset (no dataset.json)")
        import json

        existing = json.loads((out / "dataset.json").read_text())
        final = out / "sequences" / seq
        if final.exists() and not args.force:
            raise OutputExistsError(f"{final} exists; use --force to replace it")
        with atomic_dir(final, replace=args.force) as tmp:
            info = importer(args, tmp, schema)
        card = _dataset_json(args, info, existing)
        write_json(out / "dataset.json", card)
        write_label_config(out, schema, _label_config_split(card))
    else:
        if out.exists() and not args.force:
            raise OutputExistsError(f"{out} exists; use --force to replace it")
        with atomic_dir(out, replace=args.force) as tmp:
            info = importer(args, tmp / "sequences" / seq, schema)
            card = _dataset_json(args, info, {"name": out.name})
            write_json(tmp / "dataset.json", card)
            write_label_config(tmp, schema, _label_config_split(card))
    per_sequence = info.get("per_sequence") or {seq: info}
    for name, counts in per_sequence.items():
        _warn_about(out, counts, card if name == seq else {})
    for name, counts in per_sequence.items():
        share = counts.get("lz_share")
        scans = f"{counts['frames']} scan" + ("" if counts["frames"] == 1 else "s")
        role = f" ({card['sequences'][name]['split']})" if "split" in card["sequences"].get(name, {}) else ""
        print(
            f"imported {counts['points']:,} points as {scans} into {out}/sequences/{name}{role}"
            + (f" (LZ share {share:.3f})" if share is not None else "")
        )
    return 0
