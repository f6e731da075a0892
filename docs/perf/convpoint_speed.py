"""ConvPoint quick-scale speed on real pipeline crops (docs/perf/convpoint.md, issue 15 item 3).

    python docs/perf/convpoint_speed.py [--preset holyrood-paradise-sim] [--crops 0,2] [--threads 2]
                                        [--steps 4] [--set grid=centred ...]

Prints one JSON line: per validation crop its points, blocks, wall and process-CPU seconds of
`predict` (prepare + forward + finish: everything the runner times per crop); points/s over those
crops; and the mean wall / CPU seconds of a training step (batch draw, forward, backward, Adam) after
one warm-up step. The model is untrained (speed does not depend on the weights). On a loaded machine
prefer `--threads 1` and the CPU figures: two threads spin and wait when other jobs hold the cores.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import torch.nn.functional as F

from lzbench.commands.train import parse_options
from lzbench.registry import create_dataset, create_method
from lzbench.runner import PipelineSource
from lzbench.scales import get_scale


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="holyrood-paradise-sim")
    ap.add_argument("--crops", default="0,2", help="validation crop indices")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=4, help="training steps timed (after one warm-up)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a convpoint option")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    scale = get_scale("quick")
    ds = create_dataset(args.preset, scale="quick", seed=0)
    ds.ensure_ready(progress=False)
    source = PipelineSource()
    val = [i.cloud for i in source.items(ds, "map-crop", "val", scale, 0)]
    method = create_method("convpoint", scale="quick", seed=0, **parse_options(args.set))
    rows, points, wall_total, cpu_total = [], 0, 0.0, 0.0
    for k in (int(c) for c in args.crops.split(",")):
        cloud = val[k]
        w, c = time.perf_counter(), time.process_time()
        inputs = method.prepare(cloud)
        method.finish(method.forward(inputs), inputs, cloud)
        wall, cpu = time.perf_counter() - w, time.process_time() - c
        rows.append({"crop": k, "points": len(cloud), "blocks": len(inputs["pts"]), "wall_s": wall, "cpu_s": cpu})
        points, wall_total, cpu_total = points + len(cloud), wall_total + wall, cpu_total + cpu
    train = [i.cloud for i in source.items(ds, "map-crop", "train", scale, 0)][:8]
    from lzbench.methods.convpoint import BlockIndex

    indexes = [BlockIndex(np.asarray(c.xyz)[:, :2]) for c in train]
    model, rng, gen = method.model, np.random.default_rng(0), torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()
    walls, cpus = [], []
    for _ in range(args.steps + 1):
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
    print(
        json.dumps(
            {
                "preset": args.preset,
                "threads": args.threads,
                "set": args.set,
                "crops": rows,
                "points_per_s": points / wall_total,
                "points_per_cpu_s": points / cpu_total,
                "train_step_wall_s": float(np.mean(walls[1:])),
                "train_step_cpu_s": float(np.mean(cpus[1:])),
            }
        )
    )


if __name__ == "__main__":
    main()
