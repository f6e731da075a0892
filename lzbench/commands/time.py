"""Time an exported ONNX model with onnxruntime alone (e.g. on a Jetson) and write a timing record.

Needs only numpy and onnxruntime on the target machine. Runs real frames when MODEL.inputs.npz
(from `lzbench export --frames-from`) lies beside the model or --inputs names one, random tensors
otherwise (the record says which). Only the network is measured, so the record holds network
figures only; `lzbench merge` or `lzbench report` put it beside the benchmark's Table VI.

example:
  lzbench time cenet.onnx --provider tensorrt --frames 200 --warmup 25 \\
      --hardware "Jetson AGX Xavier, MAXN, jetson_clocks" --out xavier-timing.json
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", type=Path, help="ONNX file from `lzbench export`")
    p.add_argument(
        "--provider",
        default="cpu",
        help="cpu, cuda, tensorrt, openvino, or a full onnxruntime provider name (default: cpu)",
    )
    p.add_argument("--frames", type=int, default=50, help="timed frames (default 50)")
    p.add_argument("--warmup", type=int, default=10, help="untimed warm-up frames first (default 10)")
    p.add_argument(
        "--threads", type=int, default=None, help="intra-op threads (default: onnxruntime's choice)"
    )
    p.add_argument(
        "--inputs", type=Path, default=None, help="frames file (default: MODEL.inputs.npz if present)"
    )
    p.add_argument("--hardware", default=None, help="what this is, e.g. 'Jetson AGX Xavier, MAXN' (recorded)")
    p.add_argument("--out", type=Path, default=None, help="record file to write (default: MODEL.timing.json)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")


def run(args: argparse.Namespace) -> int:
    from datetime import UTC, datetime

    from lzbench.errors import OutputExistsError
    from lzbench.fsutil import write_json
    from lzbench.timing import time_onnx_model

    out = args.out or args.model.with_suffix(".timing.json")
    if out.exists() and not args.force:
        raise OutputExistsError(f"{out} exists; pass --force to overwrite it")
    record = time_onnx_model(
        args.model, args.provider, args.frames, args.warmup, args.threads, args.inputs, args.hardware
    )
    doc = {
        "schema": "lzbench-results/1",
        "created": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "env": record["env"],
        "runs": [record],
    }
    write_json(out, doc)
    t = record["timing"]
    print(
        f"{record['method']} on {t['hardware']} ({', '.join(record['providers'])}): network "
        f"{t['network_ms']:.2f} ms mean, p50 {t['network_p50_ms']:.2f}, p99 {t['network_p99_ms']:.2f} "
        f"({t['frames']} frames after {t['warmup']} warm-up; {t['inputs']})"
    )
    print(f"wrote {out}")
    return 0
