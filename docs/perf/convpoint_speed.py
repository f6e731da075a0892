"""ConvPoint quick-scale speed on real pipeline crops, this tree against earlier revisions in one process
(docs/perf/convpoint.md, issue 15 item 3).

    python docs/perf/convpoint_speed.py [--preset holyrood-paradise-sim] [--crops 0,2] [--threads 1,2]
                                        [--steps 3] [--rounds 2] [--compare HEAD,c0d00d3] [--set grid=centred ...]
                                        [--also knn_backend=grid ...]

Each revision named by ``--compare`` has its ``methods/convpoint.py`` and ``lzbench/nn/ptconv.py``
(``git show REV:path``) loaded as separate modules beside this tree's, and every figure is measured
for every variant in turn, round after round, so that a loaded, shared machine slows them alike.
Per variant and thread count it prints one JSON line: per validation crop its points, blocks, wall and
process-CPU seconds of `predict` (prepare + forward + finish: everything the runner times per crop);
points/s over those crops; the wall / CPU seconds of a training step (batch draw, forward, backward,
Adam; every variant gets the same batches), medians over the rounds. A last line gives the ratios of
this tree to each revision. Each variant uses its own quick defaults (``--set`` applies to this tree's
only; each ``--also`` adds this tree once more with that option, as variant ``tree+KEY=VALUE``).
Threads are set as the runner sets them (`lzbench.timing.fix_threads`: torch and the compiled
kernels). Models are untrained: speed does not depend on the weights.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import types
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from lzbench.commands.train import parse_options
from lzbench.registry import create_dataset
from lzbench.runner import PipelineSource
from lzbench.scales import get_scale
from lzbench.timing import fix_threads

ROOT = Path(__file__).resolve().parents[2]


def load_revision(rev: str) -> Any:
    """The ConvPoint class of revision `rev`, with that revision's ptconv module, not registered."""
    tag = "".join(ch if ch.isalnum() else "_" for ch in rev)

    def source(path: str) -> str:
        done = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True, capture_output=True, text=True)
        return done.stdout

    ptconv = types.ModuleType(f"convpoint_speed_{tag}_ptconv")
    sys.modules[ptconv.__name__] = ptconv
    exec(compile(source("lzbench/nn/ptconv.py"), f"{rev}:lzbench/nn/ptconv.py", "exec"), ptconv.__dict__)
    text = source("methods/convpoint.py").replace("from lzbench.nn.ptconv import", f"from {ptconv.__name__} import")
    text = text.replace('@register_method("convpoint")\n', "")
    module = types.ModuleType(f"convpoint_speed_{tag}")
    sys.modules[module.__name__] = module
    exec(compile(text, f"{rev}:methods/convpoint.py", "exec"), module.__dict__)
    return module.ConvPoint


def time_inference(method: Any, clouds: list[Any]) -> list[dict[str, float]]:
    rows = []
    for cloud in clouds:
        w, c = time.perf_counter(), time.process_time()
        inputs = method.prepare(cloud)
        method.finish(method.forward(inputs), inputs, cloud)
        wall, cpu = time.perf_counter() - w, time.process_time() - c
        rows.append({"points": len(cloud), "blocks": len(inputs["pts"]), "wall_s": wall, "cpu_s": cpu})
    return rows


def time_training(method: Any, train: list[Any], steps: int, seed: int) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds of `steps` training steps after one warm-up, on batches drawn from `seed`."""
    index_cls = sys.modules[type(method).__module__].BlockIndex
    indexes = [index_cls(np.asarray(c.xyz)[:, :2]) for c in train]
    model, rng, gen = method.model, np.random.default_rng(seed), torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()
    walls, cpus = [], []
    for _ in range(steps + 1):
        w, c = time.perf_counter(), time.process_time()
        pts, tgt = method._training_batch(train, indexes, rng)
        p = torch.from_numpy(pts)
        logits = model(torch.ones((*p.shape[:2], 1)), p, gen)
        loss = F.cross_entropy(logits.reshape(-1, 2), torch.from_numpy(tgt).reshape(-1), ignore_index=-100)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    model.eval()
    return walls[1:], cpus[1:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="holyrood-paradise-sim")
    ap.add_argument("--crops", default="0,2", help="validation crop indices")
    ap.add_argument("--threads", default="1,2", help="torch thread counts, each measured")
    ap.add_argument("--steps", type=int, default=3, help="training steps timed per round (after one warm-up)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--compare", default="HEAD", help="revisions to measure beside this tree ('' for none)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a convpoint option (this tree)")
    ap.add_argument("--also", action="append", default=[], metavar="KEY=VALUE", help="this tree again with an option")
    args = ap.parse_args()
    from lzbench.methods.convpoint import ConvPoint

    scale = get_scale("quick")
    ds = create_dataset(args.preset, scale="quick", seed=0)
    ds.ensure_ready(progress=False)
    source = PipelineSource()
    val = [i.cloud for i in source.items(ds, "map-crop", "val", scale, 0)]
    crops = [val[int(c)] for c in args.crops.split(",")]
    train = [i.cloud for i in source.items(ds, "map-crop", "train", scale, 0)][:8]
    variants = {"tree": ConvPoint(scale="quick", seed=0, **parse_options(args.set))}
    for extra in args.also:
        variants[f"tree+{extra}"] = ConvPoint(scale="quick", seed=0, **parse_options([*args.set, extra]))
    for rev in filter(None, args.compare.split(",")):
        variants[rev] = load_revision(rev)(scale="quick", seed=0)
    for method in variants.values():  # compiles the kernels (lzbench.jit) and warms the caches, untimed
        time_inference(method, crops[:1])
    results: dict[tuple[str, int], dict[str, list[Any]]] = {}
    for r in range(args.rounds):
        for threads in (int(t) for t in args.threads.split(",")):
            fix_threads(threads)
            for name, method in variants.items():
                rec = results.setdefault((name, threads), {"crops": [], "step_wall": [], "step_cpu": []})
                rec["crops"].append(time_inference(method, crops))
                walls, cpus = time_training(method, train, args.steps, seed=r)
                rec["step_wall"] += walls
                rec["step_cpu"] += cpus
    summary = {}
    for (name, threads), rec in results.items():
        rows = rec["crops"]
        points = sum(c["points"] for c in rows[0])
        wall = float(np.median([sum(c["wall_s"] for c in rnd) for rnd in rows]))
        cpu = float(np.median([sum(c["cpu_s"] for c in rnd) for rnd in rows]))
        line = {
            "variant": name,
            "threads": threads,
            "preset": args.preset,
            "crops": [{"crop": int(k), **c} for k, c in zip(args.crops.split(","), rows[-1])],
            "points_per_s": points / wall,
            "points_per_cpu_s": points / cpu,
            "train_step_wall_s": float(np.median(rec["step_wall"])),
            "train_step_cpu_s": float(np.median(rec["step_cpu"])),
        }
        summary[(name, threads)] = line
        print(json.dumps(line))
    ratios = {}
    for (name, threads), line in summary.items():
        if name.startswith("tree"):
            continue
        for tree in (v for v in variants if v.startswith("tree")):
            new = summary[(tree, threads)]
            ratios[f"{tree} / {name} @{threads}"] = {
                "inference_wall": new["points_per_s"] / line["points_per_s"],
                "inference_cpu": new["points_per_cpu_s"] / line["points_per_cpu_s"],
                "train_steps_per_s_wall": line["train_step_wall_s"] / new["train_step_wall_s"],
                "train_steps_per_cpu_s": line["train_step_cpu_s"] / new["train_step_cpu_s"],
            }
    print(json.dumps({"ratios": ratios}))


if __name__ == "__main__":
    main()
