"""Peak resident memory of `lzbench import las` on a tile of at least 3 million points.

Run from the repository root:  .venv/bin/python docs/perf/las_memory.py [--code DIR] [--outlier-km 50]

The tile is built under /tmp (never committed) from the shared Delft AHN3 tile
(/work/shared/data/ahn3_delft_urban_cropped_1.laz, 640,510 points, 192 x 228 m): `--copies` copies (5)
side by side in x, 200 m apart, so 3,202,550 points over 992 x 228 m. The Delft tile has no vegetation
class, which would leave the height-above-ground grid of the ASPRS rule unused; every copy therefore
writes its unassigned points (class 1, 31 %) as low vegetation (3), so the whole rule runs.
`--outlier-km D` adds one unassigned point D km east and D km north of the tile's far corner (the
hostile case of issue 13).

Each measurement is one `python -m lzbench import las` child process; its peak RSS is the child's
`ru_maxrss` (resource.getrusage(RUSAGE_CHILDREN), read in a fresh wrapper process so that no other
child is counted). `--code DIR` puts DIR first on PYTHONPATH to measure another checkout with the same
venv, e.g. the last commit: `mkdir /tmp/lzbench-head && git archive HEAD | tar -x -C /tmp/lzbench-head`.
`--limit-gib G` runs the child under RLIMIT_AS = G GiB, so a code that would allocate a huge grid
fails fast instead of swapping the machine. Prints one JSON line per run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DELFT = Path("/work/shared/data/ahn3_delft_urban_cropped_1.laz")
ROOT = Path(__file__).resolve().parents[2]

# Runs in a fresh interpreter: start the import as its only child, report that child's peak RSS.
_WRAPPER = r"""
import json, resource, subprocess, sys, time
limit = float(sys.argv[1])
cmd = sys.argv[2:]
def cap():
    if limit > 0:
        n = int(limit * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (n, n))
t0 = time.perf_counter()
r = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=cap)
wall = time.perf_counter() - t0
kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux
tail = (r.stdout + r.stderr).strip().splitlines()
print(json.dumps({"rc": r.returncode, "peak_rss_mib": round(kib / 1024, 1), "wall_s": round(wall, 1),
                  "last_line": tail[-1] if tail else ""}))
"""


def build_tile(path: Path, copies: int, outlier_km: float | None) -> int:
    """Write the tiled LAZ (see the module docstring); returns its point count."""
    import laspy
    import numpy as np

    las = laspy.read(str(DELFT))
    x, y, z = (np.asarray(v, np.float64) for v in (las.x, las.y, las.z))
    cls = np.asarray(las.classification, np.uint8).copy()
    cls[cls == 1] = 3  # unassigned -> low vegetation: exercises the height-above-ground grid
    inten = np.asarray(las.intensity, np.uint16)
    parts = [(x + 200.0 * k, y, z, cls, inten) for k in range(copies)]
    if outlier_km:
        one = np.ones(1)
        far = outlier_km * 1e3
        parts.append(
            (
                one * (x.max() + 200.0 * (copies - 1) + far),
                one * (y.max() + far),
                one * z.mean(),
                one.astype(np.uint8),
                np.zeros(1, np.uint16),
            )
        )
    cat = [np.concatenate(c) for c in zip(*parts)]
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(np.array([cat[0].min(), cat[1].min(), 0.0]))
    out = laspy.LasData(header)
    out.x, out.y, out.z = cat[0], cat[1], cat[2]
    out.classification, out.intensity = cat[3], cat[4]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".part" + path.suffix)
    out.write(str(tmp))
    tmp.replace(path)
    return len(cat[0])


def measure(tile: Path, code: Path | None, limit_gib: float) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if code is not None:
        env["PYTHONPATH"] = str(code) + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryDirectory(prefix="lzbench-mem-") as tmp:
        cmd = [sys.executable, "-m", "lzbench", "import", "las", str(tile), "--out", str(Path(tmp) / "ds")]
        # cwd outside the checkout: `python -m` puts the cwd first on sys.path, ahead of PYTHONPATH
        run = dict(capture_output=True, text=True, env=env, cwd=tmp)
        r = subprocess.run([sys.executable, "-c", _WRAPPER, str(limit_gib), *cmd], check=True, **run)
        res = json.loads(r.stdout.strip().splitlines()[-1])
        # which lzbench the child imported, so a PYTHONPATH mistake cannot pass unnoticed
        where = subprocess.run([sys.executable, "-c", "import lzbench; print(lzbench.__file__)"], **run)
        res["lzbench"] = where.stdout.strip()
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copies", type=int, default=5)
    ap.add_argument("--outlier-km", type=float, default=0.0)
    ap.add_argument("--tile", type=Path, help="tile path (default /tmp/lzbench-mem/delft-xC[-outD].laz)")
    ap.add_argument("--code", type=Path, help="a checkout to measure instead of this one (PYTHONPATH)")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--limit-gib", type=float, default=0.0, help="RLIMIT_AS of the import, 0 = none")
    args = ap.parse_args()
    suffix = f"-ne{args.outlier_km:g}km" if args.outlier_km else ""
    tile = args.tile or Path(f"/tmp/lzbench-mem/delft-x{args.copies}{suffix}.laz")
    if not tile.exists():
        t0 = time.perf_counter()
        n = build_tile(tile, args.copies, args.outlier_km)
        print(json.dumps({"built": str(tile), "points": n, "s": round(time.perf_counter() - t0, 1)}), flush=True)
    for _ in range(args.runs):
        res = measure(tile, args.code, args.limit_gib)
        print(json.dumps({"tile": str(tile), **res}), flush=True)


if __name__ == "__main__":
    main()
