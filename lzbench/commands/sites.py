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
    if not src.exists():
        raise DataError(src, "no such file or folder")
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
        if not label.exists():
            raise DataError(label, "no such file (given with --labels)")
    else:
        candidates = [src.parent.parent / d / f"{src.stem}.label" for d in ("predictions", "labels")]
        label = next((c for c in candidates if c.exists()), None)
        if label is None:
            raise DataError(src, "no labels beside the scan (../predictions, ../labels); give --labels")
    return [(src.stem, src, label)]


def _draw(path: Path, xyz: Any, labels: Any, sites: list, title: str, vehicle: str) -> Path:
    """Top-down view in the report's colours (lzbench.report.style): points coloured by label from
    the label YAML's color_map, the sites as outlined circles with their rank, metre axes."""
    import numpy as np
    from matplotlib.patches import Patch

    from lzbench.report.figures import top_down
    from lzbench.report.style import (
        DEFAULT_DPI,
        NO_POINTS,
        FigureOutput,
        Palette,
        draw_site_markers,
        pyplot,
        site_handles,
    )

    plt = pyplot()
    pal = Palette.of()
    width, height = (float(v) for v in np.ptp(xyz[:, :2], axis=0))
    aspect = float(np.clip(height / max(width, 1e-9), 0.3, 3.0))
    fig, ax = plt.subplots(
        figsize=(6.5, 6.5 * aspect + 1.0) if aspect <= 1 else (6.5 / aspect + 1.0, 6.5), layout="constrained"
    )
    # the report's top-down raster (highest point per pixel), so both draw the same picture
    td = top_down(xyz)
    ax.set_facecolor(NO_POINTS)
    ax.imshow(td.colours(pal.label_rgb(labels)), origin="lower", extent=td.extent, interpolation="nearest")
    ax.set_xlim(td.extent[0], td.extent[0] + width)
    ax.set_ylim(td.extent[2], td.extent[2] + height)
    # no ground truth here: a site is drawn as chosen (unchecked), not as safe or unsafe
    kinds = draw_site_markers(ax, sites, [s.safe for s in sites])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    handles = [
        Patch(color=pal.lz, label="LZ"),
        Patch(color=pal.non_lz, label="non-LZ"),
        Patch(color=pal.unlabelled, label="unlabelled"),
        *site_handles(kinds, vehicle),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    # PATH.png: a name without the suffix gets it (the figure line printed names the file written)
    return FigureOutput(("png",), DEFAULT_DPI).save(fig, path)[0]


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
            out = _draw(
                out,
                xyz,
                labels,
                sites,
                f"{scan.name}: {len(sites)} site(s) for {vehicle.name} (clear {vehicle.clear_m:.1f} m)",
                vehicle.name,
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
