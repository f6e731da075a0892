"""Choose landing sites for a vehicle from a labelled cloud; print them and draw them.

INPUT is a scan (.bin) with its labels or predictions (.label), or a SemanticKITTI sequence folder
(sequences/NN with velodyne/ and labels/ or predictions/). Without --labels, a scan's labels are
looked for beside it: ../predictions/STEM.label, then ../labels/STEM.label. For a folder, --labels
may name the folder of .label files (default: predictions/ if present, else labels/).

--vehicle takes a built-in profile (m600, m300, bell412), a spec 'name=heli,length=12,slope=6'
or a YAML file (see lzbench.vehicles). Sites are in the cloud's own x/y frame, best first.

Examples:
  lzbench sites out/eval/holyrood-paradise-sim/map-crop/sequences/00 --vehicle m600 --k 3
  lzbench sites scan.bin --labels pred.label --vehicle bell412 --out sites.png --json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from lzbench.cliargs import non_negative_int, positive_float, positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", type=Path, help="a .bin scan or a SemanticKITTI sequence folder")
    p.add_argument("--vehicle", required=True, help="m600 | m300 | bell412 | name=..,length=..,slope=.. | FILE.yaml")
    p.add_argument("--labels", type=Path, default=None, help="a .label file (scan) or a folder of them (sequence)")
    p.add_argument("--k", type=positive_int, default=5, help="how many distinct sites (default 5)")
    p.add_argument("--cell", type=positive_float, default=0.5, help="grid cell size in metres (default 0.5)")
    p.add_argument(
        "--position",
        default=None,
        help="'X,Y' of the vehicle, to prefer nearer sites (default: the centre of the data)",
    )
    p.add_argument("--scan", type=non_negative_int, default=None, help="for a folder: only this scan index")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="PNG of the top-down view with the sites (a folder: one per scan, OUT-NNNNNN.png)",
    )
    p.add_argument("--json", action="store_true", help="print JSON records instead of a table")


def _scan_inputs(args: argparse.Namespace) -> list[tuple[str, Path, Path]]:
    """(name, scan.bin, labels.label) triples to process."""
    from lzbench.errors import DataError

    src: Path = args.input
    if src.is_dir():
        velodyne = src / "velodyne"
        if not velodyne.is_dir():
            raise DataError(src, "no velodyne/ folder: not a SemanticKITTI sequence (or give a .bin)")
        if args.labels is not None:
            label_dir = args.labels
        else:
            label_dir = next((src / d for d in ("predictions", "labels") if (src / d).is_dir()), None)
            if label_dir is None:
                raise DataError(src, "no predictions/ or labels/ folder; name one with --labels")
        scans = sorted(velodyne.glob("*.bin"))
        if not scans:
            raise DataError(velodyne, "holds no .bin scans")
        if args.scan is not None:
            scans = [s for s in scans if s.stem.isdigit() and int(s.stem) == args.scan]
            if not scans:
                raise DataError(velodyne, f"has no scan {args.scan:06d}.bin")
        return [(s.stem, s, label_dir / f"{s.stem}.label") for s in scans]
    if src.suffix != ".bin":
        raise DataError(src, "INPUT must be a .bin scan or a sequence folder")
    if args.labels is not None:
        label = args.labels / f"{src.stem}.label" if args.labels.is_dir() else args.labels
    else:
        candidates = [src.parent.parent / d / f"{src.stem}.label" for d in ("predictions", "labels")]
        label = next((c for c in candidates if c.exists()), None)
        if label is None:
            raise DataError(src, "no labels beside the scan (../predictions, ../labels); give --labels")
    return [(src.stem, src, label)]


def _draw(path: Path, xyz: Any, labels: Any, sites: list, lg: Any, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from lzbench.fsutil import atomic_path
    from lzbench.sites import draw_sites

    fig, ax = plt.subplots(figsize=(6.5, 6.5), dpi=120)
    colours = np.array([[0.6, 0.6, 0.6], [0.25, 0.65, 0.3], [0.8, 0.3, 0.25]])
    step = max(1, len(xyz) // 200_000)  # a figure needs no more points than pixels
    ax.scatter(xyz[::step, 0], xyz[::step, 1], c=colours[labels[::step]], s=0.3, linewidths=0, rasterized=True)
    draw_sites(ax, sites, lg)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from lzbench.errors import DataError
    from lzbench.io.semantickitti import read_bin, read_label
    from lzbench.sites import label_grid, sites_from_grid
    from lzbench.vehicles import get_vehicle

    vehicle = get_vehicle(args.vehicle)
    position = None
    if args.position:
        try:
            position = [float(v) for v in args.position.split(",")]
        except ValueError as exc:
            raise DataError(None, f"--position {args.position!r}: expected X,Y") from exc
        if len(position) != 2:
            raise DataError(None, f"--position {args.position!r}: expected X,Y")
    if args.k < 1:
        raise DataError(None, f"--k must be at least 1, got {args.k}")
    inputs = _scan_inputs(args)
    records: list[dict[str, Any]] = []
    for name, scan, label_path in inputs:
        data = read_bin(scan)
        if len(data) == 0:
            raise DataError(scan, "empty scan: no landing sites to find")
        xyz = np.asarray(data[:, :3], dtype=np.float64)
        labels = read_label(label_path, len(xyz))
        lg = label_grid(xyz, labels, cell=args.cell, source=str(label_path))
        sites = sites_from_grid(lg, vehicle, k=args.k, position=position)
        records.append(
            {
                "scan": str(scan),
                "labels": str(label_path),
                "vehicle": vehicle.as_dict(),
                "sites": [s.as_dict() for s in sites],
            }
        )
        if args.out is not None:
            out = args.out if len(inputs) == 1 else args.out.with_name(f"{args.out.stem}-{name}.png")
            _draw(
                out,
                xyz,
                labels,
                sites,
                None,
                f"{scan.name}: {len(sites)} site(s) for {vehicle.name} (clear {vehicle.clear_m:.1f} m)",
            )
            records[-1]["figure"] = str(out)
    if args.json:
        json.dump(records if len(records) > 1 else records[0], sys.stdout, indent=2)
        print()
        return 0
    print(
        f"vehicle {vehicle.name}: length {vehicle.length_m:g} m, clear area {vehicle.clear_m:.2f} m "
        f"(radius {vehicle.clear_radius_m:.2f} m), max slope {vehicle.max_slope_deg:g} deg"
    )
    for rec in records:
        print(f"{rec['scan']}  ({len(rec['sites'])} site(s))")
        if not rec["sites"]:
            print("  no site: no disc of the clear area is all landing zone and flat enough")
        for s in rec["sites"]:
            print(
                f"  #{s['rank']}  x {s['centre'][0]:9.2f}  y {s['centre'][1]:9.2f}"
                f"  clearance {s['clearance_m']:6.2f} m  slope {s['slope_deg']:5.2f} deg"
                f"  distance {s['distance_m']:7.2f} m  area {s['area_m2']:8.1f} m2"
            )
        if "figure" in rec:
            print(f"  figure: {rec['figure']}")
    return 0
