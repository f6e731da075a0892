"""Before / after, in one process, of the quick-scale map-to-tensor path and of the heuristic.

    LZBENCH_CACHE=... .venv/bin/python docs/perf/pipeline_bench.py [--dataset holyrood-paradise-sim] [--rounds 5]

On the validation crops of a simulated preset at quick scale (Algorithm 1, as `lzbench run` sees
them), interleaved per crop so both sides see the same machine load:

* cenet-ortho's projection at quick width (metric, 128 x 128, 100/128 m pixels) + normalisation +
  back-projection: the general path (what ran before the fused metric pass; forced here by extrema
  that hold NaN) against the fused pass. Images, pixel maps and labels are checked bit-identical.
* scherer's per-crop work (cell statistics with the plane fits, rules, labels): the two-pass
  whole-cloud bincount formulation that ran before (copied below) against the blocked moment pass.
  Labels are checked identical.
* the Algorithm-1 crop itself (`PointMap.crop_box`) at the same centres, from the compacted map.

Prints min / median over crops x rounds of CPU time (thread_time) and wall time, in ns per point,
and M points / s from the min. The figures in docs/perf/pipeline.md come from this script.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from lzbench.pipeline import ortho, splits
from lzbench.registry import create_dataset, create_method
from lzbench.scales import get_scale


def old_cell_statistics(xyz: np.ndarray, cell: float = 3.0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """scherer's statistics before the blocked pass (dense grid path), for the comparison."""
    cols = [np.ascontiguousarray(np.asarray(xyz, np.float64)[:, i]) for i in range(3)]
    ix = np.floor((cols[0] - cols[0].min()) / cell).astype(np.int64)
    iy = np.floor((cols[1] - cols[1].min()) / cell).astype(np.int64)
    nx = int(ix.max()) + 1
    flat = iy * nx + ix
    occupied = np.bincount(flat, minlength=nx * (int(iy.max()) + 1)) > 0
    flat = (np.cumsum(occupied) - 1)[flat]
    size = int(flat.max()) + 1
    n = np.bincount(flat, minlength=size).astype(np.float64)
    dx, dy, dz = (c - (np.bincount(flat, c, size) / n)[flat] for c in cols)
    sxx, syy, sxy = (np.bincount(flat, w, size) for w in (dx * dx, dy * dy, dx * dy))
    sxz, syz, szz = (np.bincount(flat, w, size) for w in (dx * dz, dy * dz, dz * dz))
    det = sxx * syy - sxy * sxy
    full_rank = (sxx + syy > 0) & (det > 1e-10 * np.square(sxx + syy))
    fit_ok = full_rank & (n > 3)
    safe_det = np.where(full_rank, det, 1.0)
    a = np.where(full_rank, (syy * sxz - sxy * syz) / safe_det, 0.0)
    b = np.where(full_rank, (sxx * syz - sxy * sxz) / safe_det, 0.0)
    ssr = np.maximum(szz - a * sxz - b * syz, 0.0)
    stats = {
        "n": n,
        "std_z": np.sqrt(szz / n),
        "fit_ok": fit_ok,
        "residual": np.where(fit_ok, ssr, np.inf),
        "slope_deg": np.where(fit_ok, np.degrees(np.arctan(np.hypot(a, b))), 90.0),
    }
    return flat, stats


def old_scherer_labels(method: Any, xyz: np.ndarray) -> np.ndarray:
    flat, s = old_cell_statistics(xyz, method.cell)
    t = method.thresholds
    passed = (
        (s["n"] > t.n_min)
        & (s["std_z"] < t.sigma_max)
        & s["fit_ok"]
        & (s["residual"] < t.rho_max)
        & (s["slope_deg"] < t.theta_max_deg)
    )
    return np.where(passed, 1, 2).astype(np.uint8)[flat]


def new_scherer(method: Any, cloud: Any) -> np.ndarray:
    inputs = method.prepare(cloud)
    return method.finish(method.forward(inputs), inputs, cloud)


def timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float, float]:
    c0, w0 = time.thread_time(), time.perf_counter()
    out = fn(*args)
    return out, time.thread_time() - c0, time.perf_counter() - w0


def report(name: str, points: list[int], cpu: list[float], wall: list[float]) -> float:
    p = np.asarray(points, float)
    c, w = np.asarray(cpu) / p * 1e9, np.asarray(wall) / p * 1e9
    print(
        f"{name:44s} cpu ns/pt min {c.min():6.1f} med {np.median(c):6.1f} | wall ns/pt min {w.min():6.1f} "
        f"med {np.median(w):6.1f} | {1e3 / c.min():6.1f} M pts/s (cpu, min)"
    )
    return float(np.median(c))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default="holyrood-paradise-sim")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    ds = create_dataset(args.dataset, scale="quick", seed=0)
    crops = splits.map_crops(ds, "val", get_scale("quick"), 0)
    maps = {k[-1]: m for k, m in splits._MAPS.items() if k[1] == "val"}  # the compacted stream maps
    scherer = create_method("scherer", scale="quick", preset="holyrood-paradise", tune=False)
    labels_img = np.random.default_rng(0).integers(1, 3, (128, 128)).astype(np.uint8)
    kw = dict(size=128, scale="metric", pixel_m=100.0 / 128)
    nan3 = np.full(3, np.nan, np.float32)
    real_extrema = ortho.column_extrema
    rows: dict[str, tuple[list[int], list[float], list[float]]] = {}

    def add(name: str, n: int, c: float, w: float) -> None:
        r = rows.setdefault(name, ([], [], []))
        r[0].append(n)
        r[1].append(c)
        r[2].append(w)

    def ortho_pipeline(xyz: np.ndarray, inten: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        proj = ortho.project_ortho(xyz, inten, **kw)
        image = ortho.normalise(proj.image, proj.mask, ortho.KITTI_MEAN, ortho.KITTI_STD)
        return proj, image, ortho.backproject_ortho(labels_img, proj)

    print(f"{args.dataset}: {len(crops)} quick validation crops, {np.mean([len(c.cloud) for c in crops]):,.0f} pts avg")
    for _ in range(args.rounds):
        for crop in crops:
            xyz, inten, n = crop.cloud.xyz, crop.cloud.intensity, len(crop.cloud)
            ortho.column_extrema = lambda a: (nan3, nan3)  # the general path: what ran before
            (p0, i0, l0), c, w = timed(ortho_pipeline, xyz, inten)
            ortho.column_extrema = real_extrema
            add("ortho quick: project+normalise+backproject OLD", n, c, w)
            (p1, i1, l1), c, w = timed(ortho_pipeline, xyz, inten)
            add("ortho quick: project+normalise+backproject NEW", n, c, w)
            assert np.array_equal(i0.view(np.uint32), i1.view(np.uint32)) and np.array_equal(l0, l1)
            assert np.array_equal(p0.idx, p1.idx) and np.array_equal(p0.slot, p1.slot)
            old, c, w = timed(old_scherer_labels, scherer, xyz)
            add("scherer per crop (stats+rules+labels) OLD", n, c, w)
            new, c, w = timed(new_scherer, scherer, crop.cloud)
            add("scherer per crop (stats+rules+labels) NEW", n, c, w)
            assert np.array_equal(old, new)
            pmap = maps[crop.sequence]
            cut, c, w = timed(pmap.crop_box, crop.cloud.origin[:2])
            add("Algorithm-1 crop (crop_box, compacted map)", len(cut), c, w)
    med = {k: report(k, *v) for k, v in rows.items()}
    for what in ("ortho quick: project+normalise+backproject", "scherer per crop (stats+rules+labels)"):
        print(f"speed-up {what}: {med[what + ' OLD'] / med[what + ' NEW']:.2f}x (median cpu)")
    print("images, pixel maps, labels: bit-identical on every crop and round")


if __name__ == "__main__":
    main()
