"""Predict landing zones on your own point cloud: one label and one LZ score per input point.

INPUT is a .las/.laz or .ply/.pcd map, a SemanticKITTI sequence folder (velodyne/ + poses.txt) or
a ROS bag. The model is --checkpoint FILE, or --method M --trained-on DATASET [--scale S --seed N]:
the checkpoint `lzbench run` caches for that cell (`lzbench checkpoints` lists them), fitted now if
missing. It runs run's pipeline: map, crops (Algorithm 1 along the trajectory of scans; crop-size
tiles over a map), predict, then stitch (overlap rule: --overlap-rule mean | nearest). Outputs in
OUT/: NAME.laz (every input point and field, plus lz_label and lz_score), NAME.ply (label colours),
NAME.label (SemanticKITTI), NAME.sites.geojson (--sites: landing sites in the input's CRS) and
NAME.predict.json (what ran, counts, timings). Existing outputs are kept unless --force.
Details: docs/predict.md.

examples:
  lzbench predict tile.laz --method cenet-ortho --trained-on holyrood-paradise-sim --scale quick \\
      --out P --format las,geojson --sites m600
  lzbench predict tile.laz --method scherer --out P --format las,ply
  lzbench predict scan.ply --checkpoint ~/.cache/lzbench/checkpoints/cenet-ortho-KEY.pt --out P --crs EPSG:2154
  lzbench predict data/sequences/00 --method cenet-spherical --trained-on holyrood-paradise-sim \\
      --out P --format label
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lzbench.cliargs import non_negative_float, non_negative_int, positive_float, positive_int


def _formats(text: str) -> list[str]:
    from lzbench.predict import FORMATS

    out = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in out if f not in FORMATS]
    if bad or not out:
        raise argparse.ArgumentTypeError(f"{text!r}: formats are a comma list of {', '.join(FORMATS)}")
    return list(dict.fromkeys(out))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", type=Path, metavar="INPUT", help="LAS/LAZ, PLY/PCD, sequence folder or bag")
    p.add_argument("--out", type=Path, required=True, help="folder for the outputs (created)")
    g = p.add_argument_group("model (either --checkpoint, or --method with --trained-on)")
    g.add_argument("--method", help="method name (lzbench methods)")
    g.add_argument("--trained-on", help="dataset the checkpoint was fitted on, as `lzbench run --datasets` names it")
    g.add_argument("--scale", default="quick", help="scale of that fit: smoke | quick | paper (default quick)")
    g.add_argument("--seed", type=non_negative_int, default=0, help="seed of that fit (default 0)")
    g.add_argument("--checkpoint", type=Path, help="a checkpoint file (lzbench checkpoints lists the cached ones)")
    g.add_argument("--device", default="cpu", help="cpu | cuda (default cpu)")
    g = p.add_argument_group("pipeline")
    g.add_argument(
        "--overlap-rule",
        choices=("mean", "nearest"),
        default="mean",
        help="a point in several crops: mean of their scores, or the crop whose centre is nearest (mean)",
    )
    g.add_argument(
        "--tile-coverage",
        type=positive_int,
        default=1,
        help="maps: tiles per axis holding a point (1: a partition; 2: half-tile stride, 4 votes a point)",
    )
    g.add_argument(
        "--crop-every", type=positive_int, default=10, help="scans: an Algorithm-1 crop every N-th pose (10)"
    )
    g.add_argument("--tiles", action="store_true", help="scans: tile the map instead of Algorithm-1 crops")
    g = p.add_argument_group("outputs")
    g.add_argument("--format", dest="formats", type=_formats, default=None, help="comma list of las,ply,label,geojson")
    g.add_argument("--sites", metavar="VEHICLE", help="choose landing sites for m600 | m300 | bell412 | spec | FILE")
    g.add_argument("--k", type=positive_int, default=5, help="how many sites (5)")
    g.add_argument("--cell", type=positive_float, default=0.5, help="site grid cell in metres (0.5)")
    g.add_argument("--crs", help="declare the input's CRS as EPSG:CODE (PLY/PCD, or LAS without one)")
    g.add_argument("--force", action="store_true", help="overwrite existing outputs")
    g.add_argument("--json", action="store_true", help="print the summaries as JSON")
    g.add_argument("--no-progress", action="store_true", help="no progress bars")
    g = p.add_argument_group("PLY/PCD and ROS bags")
    g.add_argument("--intensity-field", help="PLY/PCD intensity attribute (default: intensity, reflectivity, ...)")
    g.add_argument(
        "--intensity",
        default="auto",
        choices=["auto", "percentile", "reflectivity", "unit", "raw"],
        help="map LAS/PLY/PCD intensity onto the common scale as `lzbench import` does (docs/interop.md; "
        "default auto); raw: value / the format's maximum, as before",
    )
    g.add_argument("--cloud-topic", help="bag: PointCloud2 or Livox topic (default: the only cloud topic)")
    g.add_argument("--pose-topic", help="bag: Odometry / PoseStamped topic (default: the only one)")
    g.add_argument("--scan-every", type=positive_int, default=1, help="scans: keep every N-th scan (1)")
    g.add_argument("--max-frames", type=positive_int, help="scans: stop after this many")
    g.add_argument("--min-range", type=non_negative_float, default=0.0, help="bag: drop points this close (0 m)")
    g.add_argument("--pose-tolerance", type=non_negative_float, default=0.05, help="bag: seconds off the poses (0.05)")


def _log(message: str) -> None:
    from lzbench.progress import progress_write

    progress_write(message)


def run(args: argparse.Namespace) -> int:
    import json
    import time

    from lzbench.errors import DataError, OutputExistsError
    from lzbench.io.las import crs_from_text
    from lzbench.predict import (
        ReadOptions,
        find_sites,
        input_kind,
        output_paths,
        predict_scene,
        read_input,
        resolve_model,
        summary_record,
        write_outputs,
    )
    from lzbench.vehicles import get_vehicle

    progress = not args.no_progress
    formats = args.formats or (["las", "geojson"] if args.sites else ["las"])
    if "geojson" in formats and not args.sites:
        raise DataError(None, "--format geojson writes landing sites: name the vehicle with --sites VEHICLE")
    vehicle = get_vehicle(args.sites) if args.sites else None
    kinds = [input_kind(p) for p in args.inputs]  # every input checked before any model is fitted
    stems = [p.stem if k in ("las", "points") or p.is_file() else p.name for p, k in zip(args.inputs, kinds)]
    if len(set(stems)) < len(stems):
        dup = next(s for s in stems if stems.count(s) > 1)
        raise DataError(None, f"two inputs would both write {dup}.*: predict them into separate --out folders")
    opts = ReadOptions(
        intensity_field=args.intensity_field,
        intensity=args.intensity,
        cloud_topic=args.cloud_topic,
        pose_topic=args.pose_topic,
        scan_every=args.scan_every,
        max_frames=args.max_frames,
        min_range=args.min_range,
        pose_tolerance=args.pose_tolerance,
        crs=crs_from_text(args.crs) if args.crs else None,
    )
    model = resolve_model(
        args.method, args.trained_on, args.scale, args.seed, args.checkpoint, args.device, progress, _log
    )
    say = _log if args.json else print  # --json keeps stdout for the JSON alone
    say(f"method: {model.method.name} ({model.source}), crop size {model.scale.crop_size_m:g} m")
    if model.data is not None:
        say(f"data: {model.data}")
    if model.checkpoint is not None:
        say(f"checkpoint: {model.checkpoint}")
    records = []
    for path in args.inputs:
        scene = read_input(path, opts)
        paths = output_paths(scene, args.out, formats)
        inputs = {Path(path).resolve()}
        clash = [p for p in paths.values() if p.resolve() in inputs]
        if clash:
            raise DataError(clash[0], "an output would replace its own input: choose another --out")
        existing = [str(p) for p in paths.values() if p.exists()]
        if existing and not args.force:
            raise OutputExistsError(f"{', '.join(existing)} exist(s); use --force to overwrite")
        pred = predict_scene(
            scene,
            model.method,
            model.scale.crop_size_m,
            args.overlap_rule,
            args.tile_coverage,
            args.crop_every,
            args.tiles,
            progress,
        )
        if vehicle is not None:
            t0 = time.perf_counter()
            pred.sites = find_sites(scene, pred, vehicle, args.k, args.cell)
            pred.timings_ms["sites"] = (time.perf_counter() - t0) * 1e3
        summary = summary_record(scene, pred, model, args.overlap_rule, args.tile_coverage)
        summary["outputs"] = {k: str(v) for k, v in paths.items()}
        summary["timings_ms"]["write"] = write_outputs(scene, pred, paths, summary)
        records.append(summary)
        if not args.json:
            _print(summary)
    if args.json:
        json.dump(records if len(records) > 1 else records[0], sys.stdout, indent=2, default=str)
        print()
    return 0


def _print(rec: dict) -> None:
    c = rec["labels"]
    crs = rec["crs"]
    where = f"EPSG:{crs['epsg']}" if crs and crs.get("epsg") else "CRS unknown"
    print(
        f"{rec['input']}: {rec['points']:,} points ({where}), {rec['crops']} crop(s) ({rec['mode']}) -> "
        f"LZ {c['LZ']:,}, non-LZ {c['non-LZ']:,}, unlabeled {c['unlabeled']:,}"
    )
    t = rec["timings_ms"]
    print("  timings (ms): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()))
    for s in rec["sites"]:
        print(
            f"  site #{s['rank']}: x {s['centre'][0]:.2f}  y {s['centre'][1]:.2f}  radius {s['radius']:.1f} m  "
            f"clearance {s['clearance_m']:.1f} m  slope {s['slope_deg']:.1f} deg"
        )
    if rec["sites"] == [] and "geojson" in rec["outputs"]:
        print("  no landing site: no disc of the clear area is all LZ and flat enough")
    for fmt, p in rec["outputs"].items():
        print(f"  {fmt}: {p}")
