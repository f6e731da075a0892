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
from typing import Any

from lzbench.cliargs import non_negative_int, positive_int

# Short names for the onnxruntime execution providers `--provider` accepts; anything else is passed through.
PROVIDERS = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
    "coreml": "CoreMLExecutionProvider",
    "dml": "DmlExecutionProvider",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", type=Path, help="ONNX file from `lzbench export`")
    p.add_argument(
        "--provider",
        default="cpu",
        help="cpu, cuda, tensorrt, openvino, or a full onnxruntime provider name (default: cpu)",
    )
    p.add_argument("--frames", type=positive_int, default=50, help="timed frames (default 50)")
    p.add_argument("--warmup", type=non_negative_int, default=10, help="untimed warm-up frames first (default 10)")
    p.add_argument(
        "--threads", type=positive_int, default=None, help="intra-op threads (default: onnxruntime's choice)"
    )
    p.add_argument("--inputs", type=Path, default=None, help="frames file (default: MODEL.inputs.npz if present)")
    p.add_argument("--hardware", default=None, help="what this is, e.g. 'Jetson AGX Xavier, MAXN' (recorded)")
    p.add_argument("--out", type=Path, default=None, help="record file to write (default: MODEL.timing.json)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")


def provider_name(name: str) -> str:
    return PROVIDERS.get(name.lower(), name)


def time_onnx_model(
    model: str | Path,
    provider: str = "cpu",
    frames: int = 50,
    warmup: int = 10,
    threads: int | None = None,
    inputs: str | Path | None = None,
    hardware: str | None = None,
) -> dict[str, Any]:
    """Time an exported network with onnxruntime alone; returns a timing-only run record.

    Only the network step is measured here, so only network figures are written: nothing about
    projection, re-projection or cropping on this hardware is claimed.
    """
    import json

    import numpy as np

    from lzbench.backends.ort_backend import OrtBackend, load_frames
    from lzbench.envinfo import cpu_model, environment
    from lzbench.errors import DataError
    from lzbench.timing import StepTimer, percentiles

    model = Path(model)
    if not model.exists():
        raise DataError(model, "model file not found")
    if frames < 1 or warmup < 0:
        raise DataError(None, f"--frames must be >= 1 and --warmup >= 0 (got {frames}, {warmup})")
    sidecar_path = Path(str(model) + ".json")
    sidecar = json.loads(sidecar_path.read_text()) if sidecar_path.exists() else {}
    prov = provider_name(provider)
    backend = OrtBackend(
        threads=threads,
        device="cuda" if prov != "CPUExecutionProvider" else "cpu",
        providers=[prov, "CPUExecutionProvider"] if prov != "CPUExecutionProvider" else [prov],
    )
    try:
        backend.open(model)
    except Exception as exc:  # onnxruntime's errors (InvalidProtobuf, Fail, ...) derive from Exception only
        from onnxruntime.capi import onnxruntime_pybind11_state as ort_state

        if type(exc).__module__ != ort_state.__name__:
            raise
        raise DataError(model, f"not a model onnxruntime can load ({type(exc).__name__}: {exc})") from exc
    active = backend.session.get_providers()
    if prov not in active:
        raise DataError(model, f"onnxruntime did not start {prov} (session runs on {', '.join(active)})")
    frames_path = Path(inputs) if inputs else model.with_suffix(".inputs.npz")
    if frames_path.exists():
        real = load_frames(frames_path)
        source = f"real frames ({len(real)}) from {frames_path.name}"
    elif inputs:
        raise DataError(frames_path, "frames file not found")
    else:
        rng = np.random.default_rng(0)
        shapes = [[d if isinstance(d, int) else 1 for d in s] for s in backend.input_shapes]
        real = [tuple(rng.standard_normal(s).astype(np.float32) for s in shapes)]
        source = "random tensors (no frames file: export with --frames-from for real frames)"
    timer = StepTimer(backend.synchronize)
    for k in range(warmup):
        timer(backend.predict, real[k % len(real)])
    ms = [timer(backend.predict, real[k % len(real)])[1] for k in range(frames)]
    arr = np.asarray(ms)
    timing = {
        "network_ms": float(arr.mean()),
        "network_std_ms": float(arr.std()),
        **{f"network_{k}": v for k, v in percentiles(arr).items()},
        "network_hz": 1000.0 / float(arr.mean()),
        "frames": frames,
        "warmup": warmup,
        "measured_steps": ["network"],
        "inputs": source,
        "hardware": hardware
        or (cpu_model() if prov == "CPUExecutionProvider" else f"unnamed device via {prov} (pass --hardware)"),
    }
    return {
        "kind": "timing-only",
        "method": sidecar.get("method", model.stem),
        "backend": f"onnxruntime-{provider.lower()}",
        "dataset": sidecar.get("dataset"),
        "model": model.name,
        "precision": sidecar.get("precision", "fp32"),
        "input_shapes": sidecar.get("input_shapes"),
        "providers": active,
        "timing": timing,
        "env": environment(backend.threads, gpu=False),
    }


def run(args: argparse.Namespace) -> int:
    from lzbench.errors import OutputExistsError
    from lzbench.results import new_document, write_results

    out = args.out or args.model.with_suffix(".timing.json")
    if out.exists() and not args.force:
        raise OutputExistsError(f"{out} exists; pass --force to overwrite it")
    record = time_onnx_model(
        args.model, args.provider, args.frames, args.warmup, args.threads, args.inputs, args.hardware
    )
    write_results(out, new_document(record["env"], [record]))
    t = record["timing"]
    print(
        f"{record['method']} on {t['hardware']} ({', '.join(record['providers'])}): network "
        f"{t['network_ms']:.2f} ms mean, p50 {t['network_p50_ms']:.2f}, p99 {t['network_p99_ms']:.2f} "
        f"({t['frames']} frames after {t['warmup']} warm-up; {t['inputs']})"
    )
    print(f"wrote {out}")
    return 0
