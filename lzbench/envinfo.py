"""The environment a result was measured in: CPU, cores, threads, GPU, package versions, git commit.

Written into results.json (`env`) and into every timing-only record, so a figure always names the
hardware and software that produced it. Does not import torch or onnxruntime unless they are
already imported or asked for the GPU; versions come from package metadata.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import lzbench


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def usable_cores() -> int:
    """CPUs this process may run on (the affinity mask; a SLURM job's share, not the whole node)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def cpu_flags() -> list[str]:
    """The instruction-set extensions that matter for the optimised backends."""
    wanted = ("avx2", "avx512f", "avx512_bf16", "avx512_vnni", "amx_bf16", "amx_int8", "amx_tile")
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                have = set(line.split(":", 1)[1].split())
                return [f for f in wanted if f in have]
    except OSError:
        pass
    return []


def version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def gpu_name() -> str | None:
    """The CUDA device torch would use, if torch is installed and sees one."""
    try:
        import torch
    except ImportError:
        return None
    if not torch.cuda.is_available():
        return None
    return str(torch.cuda.get_device_name(torch.cuda.current_device()))


def git_commit() -> str | None:
    """HEAD of the checkout lzbench runs from, with "-dirty" when tracked files are modified."""
    here = Path(lzbench.__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}-dirty" if dirty else head


def environment(threads: int | None = None, gpu: bool = True) -> dict[str, Any]:
    """The `env` block of results.json."""
    return {
        "cpu": cpu_model(),
        "cores": usable_cores(),
        "threads": threads,
        "cpu_flags": cpu_flags(),
        "gpu": gpu_name() if gpu else None,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "lzbench": lzbench.__version__,
        "numpy": version("numpy"),
        "torch": version("torch"),
        "onnxruntime": version("onnxruntime") or version("onnxruntime-gpu"),
        "onnx": version("onnx"),
        "git_commit": git_commit(),
        "hostname": platform.node(),
    }
