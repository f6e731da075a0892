"""The environment a result was measured in: CPU, cores, threads, GPU, package versions, git commit.

Written into results.json (`env`) and into every timing-only record, so a figure always names the
hardware and software that produced it. Does not import torch or onnxruntime unless they are
already imported or asked for the GPU; versions come from package metadata.

`env["hardware"]` (`hardware()`) describes the machine for a reader: the CPU model with its
microarchitecture (from the x86 family/model/stepping: "Intel(R) Xeon(R) Processor" alone names no
generation), physical cores and logical CPUs this process may use, every AVX-512 / AMX / AVX flag,
memory in GiB, the GPU, and a one-line `summary` the report prints. The older top-level keys
(cpu, cores, threads, cpu_flags, gpu) stay as they were for existing readers.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import lzbench
from lzbench.jit import jit_enabled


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


# (vendor, family, model) -> microarchitecture; a list holds (lowest stepping, name) pairs, for models
# that several generations share. Intel's are the server and recent client parts, AMD's the Zen ones.
_INTEL_FAMILY6: dict[int, str | list[tuple[int, str]]] = {
    63: "Haswell",
    79: "Broadwell",
    85: [(0, "Skylake-SP"), (5, "Cascade Lake"), (10, "Cooper Lake")],
    94: "Skylake",
    106: "Ice Lake-SP",
    108: "Ice Lake-D",
    126: "Ice Lake",
    140: "Tiger Lake",
    143: "Sapphire Rapids",
    151: "Alder Lake",
    154: "Alder Lake",
    158: "Coffee Lake",
    165: "Comet Lake",
    173: "Granite Rapids",
    175: "Sierra Forest",
    183: "Raptor Lake",
    186: "Raptor Lake",
    207: "Emerald Rapids",
}
_AMD: dict[int, list[tuple[int, str]]] = {  # family -> (lowest model, name)
    23: [(0, "Zen"), (0x30, "Zen 2")],
    25: [(0, "Zen 3"), (0x10, "Zen 4"), (0x20, "Zen 3"), (0x60, "Zen 4")],
    26: [(0, "Zen 5")],
}
_SIMD_FLAG = re.compile(r"^(avx512\w*|amx\w*|avx_vnni\w*|avx_ifma|avx2|avx|fma|f16c)$")


def _cpuinfo_fields() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo, lower-case keys; {} where there is none."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    out: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if out:
                break  # the first processor is enough
            continue
        key, _, value = line.partition(":")
        out.setdefault(key.strip().lower(), value.strip())
    return out


def _lscpu_fields() -> dict[str, str]:
    try:
        text = subprocess.run(
            ["lscpu"], capture_output=True, text=True, timeout=5, check=True, env={**os.environ, "LC_ALL": "C"}
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return {k.strip().lower(): v.strip() for k, _, v in (line.partition(":") for line in text.splitlines()) if v}


def microarchitecture(vendor: str, family: int | None, model: int | None, stepping: int | None) -> str | None:
    """The microarchitecture an x86 family/model/stepping names, None when not in the tables."""
    if family is None or model is None:
        return None
    if "intel" in vendor.lower() and family == 6:
        entry = _INTEL_FAMILY6.get(model)
        if isinstance(entry, list):
            return [name for low, name in entry if (stepping or 0) >= low][-1]
        return entry
    if "amd" in vendor.lower() and family in _AMD:
        return [name for low, name in _AMD[family] if model >= low][-1]
    return None


def short_cpu_name(model_name: str) -> str:
    """ "Intel(R) Xeon(R) Platinum 8480+ CPU @ 2.00GHz" -> "Intel Xeon Platinum 8480+"."""
    name = re.sub(r"\((R|TM|r|tm)\)", "", model_name)
    name = re.sub(r"@.*$", "", name)
    name = re.sub(r"\b(CPU|Processor|\d+-Core)\b", "", name)
    return " ".join(name.split()) or model_name.strip()


def physical_cores(cpus: set[int] | None = None) -> int | None:
    """Physical cores among `cpus` (default: those this process may use), from sysfs; None off Linux."""
    cpus = cpus if cpus is not None else set(_affinity())
    seen = set()
    for cpu in cpus:
        topo = Path(f"/sys/devices/system/cpu/cpu{cpu}/topology")
        try:
            seen.add(
                (topo.joinpath("physical_package_id").read_text().strip(), topo.joinpath("core_id").read_text().strip())
            )
        except OSError:
            return None
    return len(seen) or None


def _affinity() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:
        return list(range(os.cpu_count() or 1))


def memory_gib() -> float | None:
    """Total memory in GiB (MemTotal of /proc/meminfo; os.sysconf elsewhere)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) * 1024 / 2**30, 1)
    except (OSError, ValueError, IndexError):
        pass
    try:
        return round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (AttributeError, ValueError, OSError):
        return None


def gpu_description() -> str | None:
    """The CUDA device with its memory, e.g. "NVIDIA H100 80GB HBM3 (79.1 GiB)"; only when torch is
    already imported (importing it here would cost a second or more for a figure's footnote)."""
    torch = sys.modules.get("torch")
    if torch is None:
        return None
    try:
        if not torch.cuda.is_available():
            return None
        i = torch.cuda.current_device()
        props = torch.cuda.get_device_properties(i)
        return f"{torch.cuda.get_device_name(i)} ({props.total_memory / 2**30:.1f} GiB)"
    except (RuntimeError, AssertionError, AttributeError):  # a broken CUDA install: no GPU to name
        return None


def hardware(gpu: str | None = None) -> dict[str, Any]:
    """env["hardware"]: cpu_model, microarchitecture, cores, threads, flags, memory_gib, gpu, summary.

    gpu: a description to record (e.g. `gpu_name()`), "" for none; default: `gpu_description()`."""
    info = _cpuinfo_fields()
    lscpu = _lscpu_fields() if not info.get("model name") else {}

    def number(*keys: str) -> int | None:
        for key in keys:
            value = info.get(key) or lscpu.get(key)
            if value is not None:
                try:
                    return int(value, 0) if value.startswith("0x") else int(value)
                except ValueError:
                    continue
        return None

    model_name = info.get("model name") or lscpu.get("model name") or cpu_model()
    vendor = info.get("vendor_id") or lscpu.get("vendor id") or ""
    arch = microarchitecture(vendor, number("cpu family"), number("model"), number("stepping"))
    flags_text = info.get("flags") or lscpu.get("flags") or ""
    flags = sorted(f for f in set(flags_text.split()) if _SIMD_FLAG.match(f))
    threads = len(_affinity())
    cores = physical_cores() or threads
    memory = memory_gib()
    gpu = (gpu if gpu is not None else gpu_description()) or None
    return {
        "cpu_model": model_name,
        "microarchitecture": arch,
        "vendor": vendor or None,
        "family": number("cpu family"),
        "model": number("model"),
        "stepping": number("stepping"),
        "cores": int(cores),
        "threads": int(threads),
        "flags": flags,
        "memory_gib": memory,
        "gpu": gpu,
        "summary": hardware_summary(model_name, arch, cores, threads, flags, memory, gpu),
    }


def hardware_summary(
    model_name: str,
    arch: str | None,
    cores: int,
    threads: int,
    flags: list[str],
    memory: float | None,
    gpu: str | None = None,
) -> str:
    """One line, e.g. "Intel Xeon (Sapphire Rapids), 2 cores, AVX-512+AMX, 23 GiB"."""
    name = short_cpu_name(model_name)
    parts = [f"{name} ({arch})" if arch else name]
    parts.append(f"{cores} core{'s' if cores != 1 else ''}" + (f" / {threads} threads" if threads != cores else ""))
    simd = [
        label
        for label, prefix in (("AVX2", "avx2"), ("AVX-512", "avx512f"), ("AMX", "amx"))
        if any(f.startswith(prefix) for f in flags)
    ]
    if "AVX-512" in simd:
        simd.remove("AVX2")  # implied
    if simd:
        parts.append("+".join(simd))
    if memory is not None:
        parts.append(f"{int(memory)} GiB")  # floor: 23.5 GiB is not "24 GiB"
    if gpu:
        parts.append(gpu)
    return ", ".join(parts)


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
    name = gpu_name() if gpu else None
    return {
        "cpu": cpu_model(),
        "cores": usable_cores(),
        "threads": threads,
        "cpu_flags": cpu_flags(),
        "gpu": name,
        # gpu_name() has imported torch: gpu_description() adds the memory ("" = no GPU, do not look)
        "hardware": hardware(gpu=(gpu_description() or name) if name else ""),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "lzbench": lzbench.__version__,
        "numpy": version("numpy"),
        "numba": version("numba"),
        "jit": jit_enabled(),  # the compiled pipeline kernels (lzbench.jit) ran, not the numpy reference
        "torch": version("torch"),
        "onnxruntime": version("onnxruntime") or version("onnxruntime-gpu"),
        "onnx": version("onnx"),
        "git_commit": git_commit(),
        "hostname": platform.node(),
    }
