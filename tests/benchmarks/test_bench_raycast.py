"""Ray caster throughput: one VLP-16 batch (8 revolutions) over a procedural paradise-sim scene.

Run with `make benchmarks` (pytest-benchmark); by default benchmarks are disabled and this runs
once as a smoke check. `extra_info` records rays and returns per second of the mean round (wall
clock), returns per second of the thread's CPU time (best of three), and the same for the numpy
walk (LZBENCH_JIT=0) next to the compiled one, whose hits must be the same bit for bit. `jit` says
which of the two the benchmark itself timed (the compiled one wherever numba is installed).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from lzbench.jit import jit_enabled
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


def _cpu_best_of(cast, o, d, max_range, rounds=3) -> float:
    """Thread CPU seconds of the fastest of `rounds` casts: on a shared machine wall clock counts
    other jobs' time too, and this is the per-core figure the goal (1 M returns/s) refers to."""
    cpu = []
    for _ in range(rounds):
        t0 = time.thread_time()
        cast(o, d, max_range)
        cpu.append(time.thread_time() - t0)
    return min(cpu)


def test_bench_raycast_vlp16(benchmark, vlp16_batch, monkeypatch):
    import torch

    torch.set_num_threads(1)
    world, o, d, max_range = vlp16_batch
    jit = jit_enabled()
    if jit:
        world.hf.cast(o[:1000], d[:1000], max_range)  # compile (or load) the kernel outside the timing
    hits = benchmark(world.hf.cast, o, d, max_range)
    n_hits = int(hits.hit.sum())
    assert n_hits > 0.3 * len(o)
    if jit:  # the compiled walk is the numpy one, bit for bit
        monkeypatch.setenv("LZBENCH_JIT", "0")
        ref = world.hf.cast(o, d, max_range)
        monkeypatch.delenv("LZBENCH_JIT")
        assert hits.t.tobytes() == ref.t.tobytes()
        assert (hits.iterations, hits.ray_steps) == (ref.iterations, ref.ray_steps)
    stats = getattr(benchmark, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        mean = stats.stats.mean
        info = dict(
            jit=jit,
            rays=len(o),
            returns=n_hits,
            rays_per_s=len(o) / mean,
            returns_per_s=n_hits / mean,
            returns_per_cpu_s=n_hits / _cpu_best_of(world.hf.cast, o, d, max_range),
        )
        if jit:
            monkeypatch.setenv("LZBENCH_JIT", "0")
            info["returns_per_cpu_s_numpy"] = n_hits / _cpu_best_of(world.hf.cast, o, d, max_range)
        benchmark.extra_info.update(info)
