"""Pre-label landing zones geometrically (Section III-C) and write SemanticKITTI labels for manual correction.

INPUT is a SemanticKITTI sequence folder (velodyne/*.bin with poses.txt) or a single .bin scan.
A sequence is labelled as one map: every scan is moved into the world frame with its pose, the
3 x 3 m patch tests run on the accumulated points (so a patch sees all scans that covered it), and
the labels are split back per scan. --per-scan labels each scan alone, in its own frame.

The output folder is a sequence a point-cloud labelling tool (e.g. SemanticKITTI's point_labeler)
opens directly: velodyne/ (the scans, copied), labels/ (ids 0 unknown, 44 LZ, 70 non-LZ), poses.txt,
calib.txt (identity) and labels.yaml. Existing labels are not overwritten without --force.

Patches with too few points are written as 0 (unknown, to be labelled by hand), never as LZ.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from lzbench.cliargs import finite_float, non_negative_int, positive_float

SUMMARY = {"prelabel": "Pre-label landing zones geometrically (3 x 3 m patches) as SemanticKITTI labels to correct."}

_IDENTITY_CALIB = "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="a SemanticKITTI sequence folder (velodyne/, poses.txt) or one .bin scan")
    p.add_argument("--out", required=True, help="output sequence folder (velodyne/, labels/, poses.txt)")
    p.add_argument("--force", action="store_true", help="overwrite labels already in --out")
    p.add_argument("--per-scan", action="store_true", help="label every scan alone in its own frame")
    p.add_argument("--patch", type=positive_float, default=3.0, help="patch edge in metres (default 3)")
    p.add_argument("--max-std", type=positive_float, default=0.5, help="z standard deviation below this, m (0.5)")
    p.add_argument("--max-dev", type=positive_float, default=6.0, help="max z deviation below this, m (6)")
    p.add_argument("--min-points", type=non_negative_int, default=15, help="a patch needs more points than this (15)")
    p.add_argument("--max-slope", type=positive_float, default=5.0, help="plane slope below this, degrees (5)")
    p.add_argument(
        "--deviation",
        choices=("from-mean", "range"),
        default="from-mean",
        help="max deviation as max |z - mean| (default) or max - min",
    )
    p.add_argument(
        "--origin",
        type=finite_float,
        nargs=2,
        metavar=("X", "Y"),
        default=None,
        help="patch grid origin in the labelling frame (default: the cloud's minimum x, y)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from lzbench.errors import DataError, OutputExistsError
    from lzbench.fsutil import atomic_path, write_text
    from lzbench.io.semantickitti import SequenceDir, read_bin, write_label, write_poses
    from lzbench.labels import LabelSchema
    from lzbench.pipeline.prelabel import prelabel
    from lzbench.progress import progress_bar

    src, out = Path(args.input), Path(args.out)
    if src.is_file():
        if src.suffix != ".bin":
            raise DataError(src, "expected a SemanticKITTI .bin scan or a sequence folder")
        scans = [src]
        poses = np.eye(4)[None]
    elif src.is_dir():
        seq = SequenceDir(src)
        if not seq.scans:
            raise DataError(src / "velodyne", "no .bin scans")
        scans = seq.scans
        if (src / "poses.txt").exists():
            poses = seq.poses()
        elif args.per_scan:
            poses = np.tile(np.eye(4), (len(scans), 1, 1))
        else:
            raise DataError(
                src / "poses.txt",
                "missing; poses are needed to label the sequence as a map "
                "(use --per-scan to label each scan in its own frame)",
            )
    else:
        raise DataError(src, "no such file or folder")

    labels_dir = out / "labels"
    if labels_dir.is_dir() and any(labels_dir.iterdir()) and not args.force:
        raise OutputExistsError(f"{labels_dir} already holds labels; use --force to overwrite them")
    if out.resolve() == (src if src.is_dir() else src.parent).resolve():
        raise DataError(out, "--out must differ from the input folder")

    params = dict(
        patch=args.patch,
        max_std=args.max_std,
        max_dev=args.max_dev,
        min_points=args.min_points,
        max_slope_deg=args.max_slope,
        deviation=args.deviation,
        origin=args.origin,
    )
    bars = not args.no_progress
    clouds = [read_bin(p, mmap=False)[:, :3] for p in progress_bar(scans, enabled=bars, desc="read", unit="scan")]
    if args.per_scan or len(clouds) == 1 and src.is_file():
        per_scan = [
            prelabel(c.astype(np.float64), **params)
            for c in progress_bar(clouds, enabled=bars and len(clouds) > 1, desc="label", unit="scan")
        ]
    else:
        world = np.concatenate([c.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3] for c, pose in zip(clouds, poses)])
        labels = prelabel(world, **params)
        per_scan = np.split(labels, np.cumsum([len(c) for c in clouds])[:-1])

    schema = LabelSchema.default()
    written = progress_bar(zip(scans, per_scan), enabled=bars, total=len(scans), desc="write", unit="scan")
    for i, (scan, labels) in enumerate(written):
        stem = f"{i:06d}"
        target = out / "velodyne" / f"{stem}.bin"
        if not target.exists() or target.resolve() != scan.resolve():
            with atomic_path(target) as tmp:
                shutil.copyfile(scan, tmp)
        write_label(labels_dir / f"{stem}.label", labels, schema)
    write_poses(out / "poses.txt", poses)
    write_text(out / "calib.txt", _IDENTITY_CALIB)
    write_text(out / "labels.yaml", schema.to_yaml())
    total = np.concatenate(per_scan) if per_scan else np.zeros(0, np.uint8)
    counts = np.bincount(total, minlength=3)
    print(
        f"{len(scans)} scan(s), {len(total):,} points: {counts[1]:,} LZ, {counts[2]:,} non-LZ, "
        f"{counts[0]:,} unknown -> {out}"
    )
    return 0
