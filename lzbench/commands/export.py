"""Export a fitted method's network to ONNX (fixed input shape, auxiliary heads removed).

Writes MODEL.onnx (checked with onnx.checker), MODEL.onnx.json (method, config, input shapes) and,
with --frames-from, MODEL.inputs.npz: real projected validation frames for `lzbench time` to run
on the target machine. The checkpoint is one `lzbench run` cached (its path is in results.json,
runs[].fit.checkpoint). Checkpoints load without pickle, so a file from elsewhere cannot run code;
one that needs pickle (written by lzbench before checkpoint format 2, or crafted) is refused
(docs/running.md, "Old checkpoints").

example:
  lzbench export cenet-ortho --checkpoint ~/.cache/lzbench/checkpoints/cenet-ortho-....pt \\
      --out cenet.onnx --frames-from holyrood-paradise-sim --scale quick
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lzbench.cliargs import non_negative_int, positive_int

    p.add_argument("method", help="registered method name (must match the checkpoint)")
    p.add_argument("--checkpoint", type=Path, required=True, help="checkpoint written by `lzbench run`")
    p.add_argument("--out", type=Path, required=True, help="ONNX file to write")
    p.add_argument(
        "--frames-from",
        default=None,
        metavar="DATASET",
        help="also save real network inputs from this dataset's validation split",
    )
    p.add_argument("--frames", type=positive_int, default=10, help="how many frames --frames-from saves (default 10)")
    p.add_argument("--scale", default=None, help="scale of --frames-from data (default: the checkpoint's)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--force", action="store_true", help="overwrite an existing OUT")


def example_cloud(input_kind: str, n: int = 4096, seed: int = 0):
    """A plausible cloud to fix the network's input shape when no real frame is given."""
    import numpy as np

    from lzbench.types import PointCloud

    rng = np.random.default_rng(seed)
    if input_kind == "map-crop":
        xyz = np.c_[rng.uniform(-50, 50, (n, 2)), rng.normal(0, 0.1, n)]
    else:  # a ring-scan-like cloud around the sensor
        az, el = rng.uniform(-np.pi, np.pi, n), np.deg2rad(rng.uniform(-15, 15, n))
        r = rng.uniform(5, 60, n)
        xyz = np.c_[r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)]
    return PointCloud(xyz.astype(np.float32), intensity=rng.uniform(0, 1, n).astype(np.float32))


def run(args: argparse.Namespace) -> int:
    import json

    from lzbench.backends.ort_backend import export_onnx, save_frames
    from lzbench.errors import DataError, OutputExistsError
    from lzbench.fsutil import write_text
    from lzbench.runner import PipelineSource, load_checkpoint_method
    from lzbench.scales import get_scale

    if args.out.exists() and not args.force:
        raise OutputExistsError(f"{args.out} exists; pass --force to overwrite it")
    method = load_checkpoint_method(args.checkpoint)
    if method.name != args.method:
        raise DataError(args.checkpoint, f"holds method {method.name!r}, not {args.method!r}")
    network = method.network()
    if network is None:
        raise DataError(args.checkpoint, f"{method.name} has no network to export")
    frames = []
    if args.frames_from:
        from lzbench.registry import create_dataset

        scale = get_scale(args.scale or method.scale)
        dataset = create_dataset(args.frames_from, scale=scale.name, seed=args.seed)
        dataset.ensure_ready()
        items = PipelineSource().items(dataset, method.input, "val", scale, args.seed)[: args.frames]
        frames = [tuple(method.network_inputs(method.prepare(i.cloud))) for i in items]
    example = frames[0] if frames else tuple(method.network_inputs(method.prepare(example_cloud(method.input))))
    info = export_onnx(network, example, args.out)
    sidecar = {
        "method": method.name,
        "config": method.config(),
        "checkpoint": str(args.checkpoint),
        "dataset": args.frames_from,
        "precision": "fp32",
        **info,
    }
    write_text(str(args.out) + ".json", json.dumps(sidecar, indent=2, default=str) + "\n")
    if frames:
        save_frames(args.out.with_suffix(".inputs.npz"), frames)
    print(
        f"wrote {args.out} ({info['exporter']} exporter, opset {info['opset']}, input "
        f"{' '.join('x'.join(map(str, s)) for s in info['input_shapes'])})"
        + (f" and {len(frames)} real frames" if frames else "")
    )
    return 0
