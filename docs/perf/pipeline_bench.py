"""The quick-scale map-to-tensor path and the heuristic, numpy against the compiled kernels, in one process.

    LZBENCH_CACHE=... .venv/bin/python docs/perf/pipeline_bench.py [--dataset holyrood-paradise-sim]
        [--rounds 5] [--threads 1,2]

On the validation crops of a simulated preset at quick scale (Algorithm 1, as `lzbench run` sees
them), interleaved per crop so every variant sees the same machine load:

* the Algorithm-1 crop (`PointMap.crop_box`) at each crop's centre, from the stream map it was cut from;
* cenet-ortho's projection at quick width (metric, 128 x 128, 100/128 m pixels) + normalisation +
  back-projection of a label image;
* scherer's per-crop work (cell statistics with the plane fits, rules, labels).

Variants: "numpy" (LZBENCH_JIT=0, the reference) and "jit xN" (the compiled kernels on N threads,
lzbench.jit). Crops, images, pixel maps and labels are checked bit-identical to numpy's on every crop
and round. Prints min / median over crops x rounds of wall time (perf_counter; the kernels' threads
are not in the main thread's CPU time) and of main-thread CPU time, in ns per point, and M points/s
from the median wall time; then the pipeline sum (crop + projection + back-projection). The
figures in docs/perf/pipeline.md come from this script.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from lzbench import jit
from lzbench.pipeline import ortho, splits
from lzbench.registry import create_dataset, create_method
from lzbench.scales import get_scale


def timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float, float]:
    c0, w0 = time.thread_time(), time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - w0, time.thread_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default="holyrood-paradise-sim")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts of the compiled variants")
    args = ap.parse_args()
    ds = create_dataset(args.dataset, scale="quick", seed=0)
    crops = splits.map_crops(ds, "val", get_scale("quick"), 0)
    maps = {k[-1]: m for k, m in splits._MAPS.items() if k[1] == "val"}  # the stream maps, as cut from
    scherer = create_method("scherer", scale="quick", preset="holyrood-paradise", tune=False)
    labels_img = np.random.default_rng(0).integers(1, 3, (128, 128)).astype(np.uint8)
    kw = dict(size=128, scale="metric", pixel_m=100.0 / 128)
    variants = [("numpy", "0", 1)] + [(f"jit x{t}", "1", int(t)) for t in args.threads.split(",")]
    # (variant, step) -> (points, wall, cpu) lists
    rows: dict[tuple[str, str], tuple[list[int], list[float], list[float]]] = {}

    def add(variant: str, step: str, n: int, wall: float, cpu: float) -> None:
        r = rows.setdefault((variant, step), ([], [], []))
        r[0].append(n)
        r[1].append(wall)
        r[2].append(cpu)

    def ortho_pipeline(xyz: np.ndarray, inten: np.ndarray) -> tuple[Any, np.ndarray]:
        proj = ortho.project_ortho(xyz, inten, **kw)
        return proj, ortho.normalise(proj.image, proj.mask, ortho.KITTI_MEAN, ortho.KITTI_STD)

    def scherer_crop(cloud: Any) -> np.ndarray:
        inputs = scherer.prepare(cloud)
        return scherer.finish(scherer.forward(inputs), inputs, cloud)

    print(f"{args.dataset}: {len(crops)} quick validation crops, {np.mean([len(c.cloud) for c in crops]):,.0f} pts avg")
    for _name, flag, threads in variants:  # compile and warm every variant first
        os.environ[jit.ENV], _ = flag, jit.set_threads(threads)
        cut = maps[crops[0].sequence].crop_box(crops[0].cloud.origin[:2])
        ortho.backproject_ortho(labels_img, ortho_pipeline(cut.xyz, cut.intensity)[0])
        scherer_crop(cut)
    for _ in range(args.rounds):
        for crop in crops:
            ref: dict[str, Any] = {}
            for name, flag, threads in variants:
                os.environ[jit.ENV], _ = flag, jit.set_threads(threads)
                pmap = maps[crop.sequence]
                cut, w, c = timed(pmap.crop_box, crop.cloud.origin[:2])
                n = len(cut)
                add(name, "crop", n, w, c)
                (proj, image), w, c = timed(ortho_pipeline, cut.xyz, cut.intensity)
                add(name, "projection + normalisation", n, w, c)
                labels, w, c = timed(ortho.backproject_ortho, labels_img, proj)
                add(name, "back-projection", n, w, c)
                sl, w, c = timed(scherer_crop, cut)
                add(name, "scherer per crop", n, w, c)
                got = {"xyz": cut.xyz, "labels": cut.labels, "image": image, "idx": proj.idx, "ol": labels, "sl": sl}
                if not ref:
                    ref = got
                for k, v in got.items():  # bit for bit against numpy's
                    assert np.array_equal(np.asarray(v).view(np.uint8), np.asarray(ref[k]).view(np.uint8)), (name, k)
    os.environ[jit.ENV] = "1"
    print(f"{'variant':10s} {'step':28s} {'wall ns/pt min':>14s} {'median':>7s} {'cpu ns/pt min':>14s} {'M pts/s':>8s}")
    for (variant, step), (pts, wall, cpu) in rows.items():
        p = np.asarray(pts, float)
        w, c = np.asarray(wall) / p * 1e9, np.asarray(cpu) / p * 1e9
        print(f"{variant:10s} {step:28s} {w.min():14.2f} {np.median(w):7.2f} {c.min():14.2f} {1e3 / np.median(w):8.1f}")
    for variant, _, _ in variants:
        per_crop = sum(
            np.asarray(rows[(variant, s)][1]) for s in ("crop", "projection + normalisation", "back-projection")
        )
        pts = np.asarray(rows[(variant, "crop")][0], float)
        print(
            f"{variant:10s} pipeline (crop+proj+back): median {np.median(per_crop / pts) * 1e9:.2f} ns/pt, "
            f"{pts.sum() / per_crop.sum() / 1e6:.1f} M pts/s over all frames"
        )
    print("crops, images, pixel maps and labels: bit-identical to numpy's on every crop and round")


if __name__ == "__main__":
    main()
