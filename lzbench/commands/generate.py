"""Generate a synthetic preset's SemanticKITTI tree (scans, labels, poses, materials, dataset.json).

Example: lzbench generate holyrood-paradise-sim --scale smoke --seed 0 --out data/hp-smoke
then:    lzbench run --datasets holyrood-paradise-sim:data/hp-smoke --scale smoke --methods cenet-ortho
(PRESET:DIR runs on that folder; a plain PRESET generates into the cache, one folder per scale and
seed, and `run` names that folder). `run --scale` must be the scale DIR was generated at.
The same preset, scale and seed give byte-identical files, all but generation-timing.json (the
elapsed time). An existing DIR is replaced only with
--force. --preview also draws preview.png (intensity, materials, LZ labels of sequence 00).
"""

from __future__ import annotations

import argparse

from lzbench.cliargs import non_negative_int, positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lzbench.scales import SCALES

    p.add_argument(
        "preset",
        help="holyrood-paradise-sim, lighthouse-bell412-sim, hkairport-amtown-sim, als-survey-sim, "
        "or any of them with -dr (domain-randomised; docs/synthetic-world.md)",
    )
    p.add_argument(
        "--sensor",
        choices=["vlp16", "avia", "als"],
        default=None,
        help="generate the preset with another sensor (lzbench.sim.presets.with_sensor; dataset.json records "
        "sensor_swap; docs/sweeps.md)",
    )
    p.add_argument("--scale", default="quick", choices=list(SCALES), help="size (default quick)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, help="output folder (the dataset root)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument(
        "--pose-noise",
        action="store_true",
        help="write poses with SLAM-like drift and jitter (scans are simulated with the true ones)",
    )
    p.add_argument("--preview", action="store_true", help="also write preview.png")
    p.add_argument("--scans", type=positive_int, default=None, help="scans per sequence, >= 1 (default: the scale's)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    # the old name of --no-progress, kept so scripts keep working; hidden from --help
    p.add_argument("--quiet", action="store_true", dest="quiet", help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    from lzbench.errors import OutputExistsError
    from lzbench.sim.generate import TIMING_FILE, generate, get_preset

    get_preset(args.preset)  # unknown names fail before anything is written
    if args.quiet:
        print("lzbench generate: --quiet is deprecated, use --no-progress", file=sys.stderr)
    out = Path(args.out)
    if out.exists() and not args.force:
        raise OutputExistsError(f"{out} exists; use --force to replace it")
    root = generate(
        args.preset,
        args.scale,
        args.seed,
        out,
        force=args.force,
        progress=not (args.no_progress or args.quiet),
        pose_noise=args.pose_noise,
        preview=args.preview,
        scans=args.scans,
        sensor=args.sensor,
    )
    info = json.loads((root / "dataset.json").read_text())
    secs = json.loads((root / TIMING_FILE).read_text())["seconds"]
    print(
        f"{root}: {len(info['sequences'])} sequences, {info['points']:,} points, "
        f"{info['lz_share']:.1%} LZ, {secs:.1f} s"
    )
    for name, seq in info["sequences"].items():
        print(
            f"  {name} {seq['split']:5s} {seq['part']:11s} {seq['scans']:5d} scans "
            f"{seq['points']:>10,} points "
            f"{seq['lz_share']:.1%} LZ"
        )
    # the link to `run`: PRESET:DIR reads this folder (a plain PRESET would generate again, into the cache)
    print(f"run on it: lzbench run --datasets {args.preset}:{root} --scale {args.scale} --out runs/NAME")
    return 0
