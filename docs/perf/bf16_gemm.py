"""The two large 3x3 convolutions of CENet against the GEMM rate, in one process (issue 17 item 4).

    .venv/bin/python docs/perf/bf16_gemm.py --threads 2 --size 100 [--compile]

CENet at reference width spends 53 % of its FLOPs in conv_1 (640 -> 256) and conv_2 (256 -> 128),
3x3 at the full image size (300 x 300). Each is timed alone (random input and weights; the speed
of a convolution does not depend on the values) in the ways the cpu-bf16 backend could run it:

    fp32 eager             NCHW, the eager reference
    bf16 eager NCHW        bf16 weights and input, contiguous
    bf16 channels_last     bf16, channels-last (oneDNN's nhwc kernels, what cpu-bf16 feeds)
    bf16 frozen+fused      conv + bias + Hardswish, TorchScript trace + freeze with the oneDNN Graph
                           fuser, as cpu-bf16 runs it
    bf16 inductor          torch.compile (Inductor, freezing) of the same, with --compile

and the GEMM rate (2048^3 matmul) of fp32 and bf16 is measured in the same process before and after,
so each line gives its fraction of the GEMM rate of its own dtype. Times are wall clock, min and
median over --reps calls after one warm-up call; the CPU's flags (AMX, AVX-512 BF16) are printed,
since without them bf16 is emulated in software.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def gemm(dtype: Any, n: int = 2048, reps: int = 4) -> tuple[float, float]:
    """(best, median) GFLOP/s of an n^3 matmul, wall clock."""
    import torch

    a = torch.randn(n, n).to(dtype)
    a @ a
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        a @ a
        ts.append(time.perf_counter() - t)
    return 2.0 * n**3 / min(ts) / 1e9, 2.0 * n**3 / statistics.median(ts) / 1e9


def timed(fn: Callable[[], Any], reps: int) -> list[float]:
    fn()
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def variants(cin: int, cout: int, size: int, compile_too: bool) -> dict[str, Callable[[], Any]]:
    import torch

    torch.manual_seed(0)
    conv = torch.nn.Conv2d(cin, cout, 3, padding=1).eval()
    block = torch.nn.Sequential(copy.deepcopy(conv), torch.nn.Hardswish()).eval()  # .to() works in place
    x32 = torch.randn(1, cin, size, size)
    out: dict[str, Callable[[], Any]] = {}
    with torch.no_grad():
        out["fp32 eager"] = lambda: conv(x32)
        c16 = torch.nn.Conv2d(cin, cout, 3, padding=1).eval().to(torch.bfloat16)
        x16 = x32.to(torch.bfloat16)
        out["bf16 eager NCHW"] = lambda: c16(x16)
        c16cl = c16.to(memory_format=torch.channels_last)
        x16cl = x16.contiguous(memory_format=torch.channels_last)
        out["bf16 channels_last"] = lambda: c16cl(x16cl)
        b16 = block.to(torch.bfloat16).to(memory_format=torch.channels_last)
        was = torch.jit.onednn_fusion_enabled()
        torch.jit.enable_onednn_fusion(True)
        try:
            frozen = torch.jit.freeze(torch.jit.trace(b16, (x16cl,), check_trace=False))
            for _ in range(3):
                frozen(x16cl)
        finally:
            torch.jit.enable_onednn_fusion(was)
        out["bf16 frozen+fused"] = lambda: frozen(x16cl)
        if compile_too:
            import torch._inductor.config as cfg

            cfg.freezing = True
            compiled = torch.compile(b16, dynamic=False)
            compiled(x16cl)
            out["bf16 inductor"] = lambda: compiled(x16cl)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--size", type=int, default=300, help="image edge (300: the reference frame)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--compile", action="store_true", help="also torch.compile (minutes; needs a C++ compiler)")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    flags = open("/proc/cpuinfo").read().split("flags")[1].split("\n")[0].split()
    wanted = ("avx512f", "avx512_bf16", "amx_bf16", "amx_int8", "avx512_vnni", "avx_vnni")
    print(
        f"# torch {torch.__version__}, {torch.backends.cpu.get_cpu_capability()}, threads {args.threads}, "
        f"load {os.getloadavg()}; flags: " + ", ".join(f"{f} {'yes' if f in flags else 'NO'}" for f in wanted)
    )
    rates = {"fp32": gemm(torch.float32), "bf16": gemm(torch.bfloat16)}
    print(
        "# GEMM 2048^3 (best / median GFLOP/s): " + ", ".join(f"{k} {v[0]:.0f} / {v[1]:.0f}" for k, v in rates.items())
    )
    print("| conv | variant | min / median (ms) | GFLOP/s (min) | of GEMM rate (best) |")
    print("|---|---|---|---|---|")
    for cin, cout in ((640, 256), (256, 128)):
        flops = 2.0 * cin * 9 * cout * args.size * args.size
        for name, fn in variants(cin, cout, args.size, args.compile).items():
            with torch.no_grad():
                ts = timed(fn, args.reps)
            rate = flops / min(ts) / 1e9
            dtype = "bf16" if name.startswith("bf16") else "fp32"
            print(
                f"| {cin} -> {cout} at {args.size}^2 ({flops / 1e9:.1f} GFLOP) | {name} "
                f"| {1e3 * min(ts):.0f} / {1e3 * statistics.median(ts):.0f} | {rate:.0f} "
                f"| {rate / rates[dtype][0]:.0%} of {dtype} |",
                flush=True,
            )
    after = {"fp32": gemm(torch.float32), "bf16": gemm(torch.bfloat16)}
    print(
        "# GEMM again, after (best / median GFLOP/s): "
        + ", ".join(f"{k} {v[0]:.0f} / {v[1]:.0f}" for k, v in after.items())
        + f"; load {os.getloadavg()}"
    )


if __name__ == "__main__":
    main()
