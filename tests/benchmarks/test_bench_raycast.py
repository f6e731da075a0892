"""Ray caster throughput: one VLP-16 batch (8 revolutions) over a procedural paradise-sim scene.

Run with `make benchmarks` (pytest-benchmark); by default benchmarks are disabled and this runs
once as a smoke check. `extra_info` records rays and returns per second of the mean round (wall
clock) and returns per second of process CPU time (best of three).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from lzbench.sim.generate import build_world, get_preset, plan


@pytest.fixture(scope="module")
def vlp16_batch():
    preset = get_preset("holyrood-paradise-sim")
    sp = plan(preset, "smoke", 0)[0]
    world = build_world(preset, sp)
    sensor, traj = world.sensor, world.trajectory
    f = sensor.firings(0.0)
    mount = sensor.mount
    o_parts, d_parts = [], []
    for s in range(8):
        frac = f.time / (traj.times[s + 1] - traj.times[s])
        d_parts.append(traj.rotate_in_scan(s, frac, f.direction @ mount.T))
        o_parts.append(traj.positions[s] + frac[:, None] * (traj.positions[s + 1] - traj.positions[s]))
    return world, np.concatenate(o_parts), np.concatenate(d_parts), sensor.max_range_m


def test_bench_raycast_vlp16(benchmark, vlp16_batch):
    import torch

    torch.set_num_threads(1)
    world, o, d, max_range = vlp16_batch
    hits = benchmark(world.hf.cast, o, d, max_range)
    n_hits = int(hits.hit.sum())
    assert n_hits > 0.3 * len(o)
    stats = getattr(benchmark, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        mean = stats.stats.mean
        # wall clock on a shared machine counts other jobs' time too; the process CPU time of the
        # best of three extra casts is the per-core figure the goal (1 M returns/s) refers to
        cpu = []
        for _ in range(3):
            t0 = time.process_time()
            world.hf.cast(o, d, max_range)
            cpu.append(time.process_time() - t0)
        benchmark.extra_info.update(
            rays=len(o),
            returns=n_hits,
            rays_per_s=len(o) / mean,
            returns_per_s=n_hits / mean,
            returns_per_cpu_s=n_hits / min(cpu),
        )
