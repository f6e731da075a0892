"""Peak memory of paper-scale data preparation plus the first training steps (issue 18).

Runs `lzbench train METHOD --scale paper --set max_steps=N` on a paper-scale dataset in a child
process under a memory cap, so a regression stops there instead of OOM-killing the machine's other
work: the child is killed when its resident set passes --cap-gb (sampled every 0.2 s). An
address-space cap (`ulimit -v`, --as-cap-gb) is optional: the crop cache memory-maps its files, and
while `lzbench train` holds all crops of a split as mapped clouds their mappings (17 GB of address
space for the 480 training crops) count against it, though they are not resident. Reported per method:

* `peak_rss_gb`: the child's maximum resident set size, from the kernel's rusage of that child
  (`os.wait4`), the figure `/usr/bin/time -v` prints as "Maximum resident set size";
* `stages`: the highest RSS sampled (every 0.5 s from /proc) while each stage ran, the stage being the
  last log line the child printed (map + crops of the train split, of the val split, training);
* `wall_s`, the exit status, and the trainer's estimate line for the whole fit.

    .venv/bin/lzbench generate holyrood-paradise-sim --scale paper --seed 0 --out data/paper-hp
    .venv/bin/python docs/perf/paper_memory.py --data data/paper-hp --methods cenet-ortho \\
        --out docs/perf/paper-memory.json

The crop cache goes to --cache (default a fresh folder under /tmp), so the first method pays for
cutting the crops and the later ones read them back. Results: docs/perf/paper-scale.md.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STAGES = (  # (a substring of a log line, the stage that starts with it)
    ("train crops of", "train crops (maps + cutting)"),
    ("val crops of", "val crops (stream + cutting)"),
    ("train: estimated", "training steps"),
    ("stopped after", "checkpoint"),
)


def _rss_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def measure(
    method: str,
    data: Path,
    steps: int,
    cap_gb: float,
    cache: Path,
    preset: str,
    root: Path = ROOT,
    option: str = "",
    as_cap_gb: float | None = None,
) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "lzbench",
        "train",
        method,
        "--dataset",
        f"{preset}:{data}",
        "--scale",
        "paper",
        "--set",
        f"max_steps={steps}" if option != "epochs=1" else option,
        *(["--set", option] if option and option != "epochs=1" else []),
        "--retrain",  # measure a fit, not the load of a checkpoint an earlier run left
        "--no-progress",
    ]
    cap_kb = int(cap_gb * 1024**2)
    as_cap = None if as_cap_gb is None else int(as_cap_gb * 1024**3)
    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    if as_cap is not None and hard != resource.RLIM_INFINITY:  # under an outer `ulimit -v`: cannot raise it
        as_cap = min(as_cap, hard)

    def limit() -> None:  # in the child, before exec
        if as_cap is not None:
            resource.setrlimit(resource.RLIMIT_AS, (as_cap, as_cap))

    env = {**os.environ, "LZBENCH_CACHE": str(cache)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=limit)  # fmt: skip
    stage = ["startup (imports, dataset check)"]
    peaks: dict[str, int] = {}
    killed = [False]
    lines: list[str] = []
    done = threading.Event()

    def read_log() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line.rstrip())
            for needle, name in STAGES:
                if needle in line:
                    stage[0] = name

    def sample() -> None:
        while not done.is_set():
            rss = _rss_kb(proc.pid)
            peaks[stage[0]] = max(peaks.get(stage[0], 0), rss)
            if rss > cap_kb and not killed[0]:
                killed[0] = True
                lines.append(f"paper_memory: resident set {rss / 1024**2:.2f} GiB passed the cap: killed")
                proc.kill()
            time.sleep(0.2)

    threads = [threading.Thread(target=read_log, daemon=True), threading.Thread(target=sample, daemon=True)]
    for t in threads:
        t.start()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    done.set()
    for t in threads:
        t.join(timeout=5)
    out = proc.stdout.read() if proc.stdout else ""
    return {
        "method": method,
        "command": " ".join(cmd[1:]),
        "cap_gb": cap_gb,
        "as_cap_gb": as_cap_gb,
        "killed_at_cap": killed[0],
        "exit_status": proc.returncode,
        "wall_s": round(time.perf_counter() - t0, 1),
        "peak_rss_gb": round(usage.ru_maxrss / 1024**2, 3),  # ru_maxrss is in KiB on Linux
        "stages": {k: round(v / 1024**2, 3) for k, v in peaks.items()},
        "estimate": next((ln for ln in lines if "train: estimated" in ln), None),
        "log_tail": lines[-8:],
        "fit": _fit_summary(out),
    }


def _fit_summary(stdout: str) -> dict | None:
    try:
        summary = json.loads(stdout[stdout.index("{") :])
    except ValueError:
        return None
    fit = summary.get("fit", summary) if isinstance(summary, dict) else {}
    return {k: fit.get(k) for k in ("cut_short", "steps", "step_seconds", "estimated_seconds", "train_crops")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a paper-scale dataset folder (lzbench generate)")
    ap.add_argument("--preset", default="holyrood-paradise-sim")
    ap.add_argument("--methods", default="cenet-ortho", help="comma-separated learned methods")
    ap.add_argument("--steps", type=int, default=2, help="training steps (max_steps)")
    ap.add_argument("--cap-gb", type=float, default=10.0, help="resident-set cap of the child (GiB): killed above")
    ap.add_argument("--as-cap-gb", type=float, default=None, help="also an address-space cap (GiB), as ulimit -v")
    ap.add_argument("--cache", type=Path, default=None, help="LZBENCH_CACHE of the child (default: a new folder)")
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    ap.add_argument("--root", type=Path, default=ROOT, help="the lzbench tree to run (e.g. an older checkout)")
    ap.add_argument("--set", dest="option", default="", help="one more OPTION=VALUE (epochs=1: in place of max_steps)")
    args = ap.parse_args()
    cache = args.cache or Path(tempfile.mkdtemp(prefix="lzbench-paper-memory-"))
    results = []
    for method in [m.strip() for m in args.methods.split(",") if m.strip()]:
        r = measure(
            method,
            args.data.resolve(),
            args.steps,
            args.cap_gb,
            cache,
            args.preset,
            args.root,
            args.option,
            args.as_cap_gb,
        )
        results.append(r)
        print(json.dumps(r, indent=1), flush=True)
    blob = {"machine": os.uname().nodename, "cpus": os.cpu_count(), "load": os.getloadavg(), "runs": results}
    if args.out:
        from lzbench.fsutil import write_json

        write_json(args.out, blob)
    return 0 if all(r["exit_status"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
