"""Data-parallel training under torchrun (lzbench.nn.distributed and the shared Trainer)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lzbench.nn.distributed import DistContext, shard_batches, steps_per_rank

WORKER = Path(__file__).parent / "helpers" / "ddp_worker.py"


def test_context_reads_the_torchrun_environment(monkeypatch):
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    assert DistContext.from_env() == DistContext(0, 1, 0)
    assert not DistContext.from_env().distributed
    monkeypatch.setenv("RANK", "3")
    monkeypatch.setenv("WORLD_SIZE", "4")
    monkeypatch.setenv("LOCAL_RANK", "1")
    ctx = DistContext.from_env()
    assert (ctx.rank, ctx.world_size, ctx.local_rank, ctx.is_main) == (3, 4, 1, False)
    assert ctx.device_for(torch.device("cuda")) == torch.device("cuda", 1)
    assert ctx.device_for(torch.device("cpu")) == torch.device("cpu")
    monkeypatch.setenv("RANK", "4")
    with pytest.raises(ValueError, match="RANK=4 WORLD_SIZE=4"):
        DistContext.from_env()


def test_shards_cover_every_full_round_once():
    class Shardable:
        built: list[int] = []

        def __len__(self):
            return 7

        def __iter__(self):
            return iter(range(7))

        def shard(self, rank, world):
            return iter(range(rank, 7, world))

    world = 3
    steps = steps_per_rank(7, world)
    assert steps == 2
    for batches in (list(range(7)), Shardable()):
        shards = [list(shard_batches(batches, r, world, steps)) for r in range(world)]
        assert shards == [[0, 3], [1, 4], [2, 5]]  # batch 6 would leave ranks 1 and 2 waiting
    assert list(shard_batches(range(5), 0, 1, 5)) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="fewer than the 4 processes"):
        steps_per_rank(3, 4)


@pytest.mark.slow
def test_torchrun_ddp_equals_one_process_with_the_global_batch(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    env["OMP_NUM_THREADS"] = "1"
    run = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        str(WORKER),
        str(tmp_path),
    ]
    subprocess.run(run, check=True, env=env, timeout=300, capture_output=True)
    subprocess.run(
        [sys.executable, str(WORKER), str(tmp_path), "--reference"],
        check=True,
        env=env,
        timeout=300,
        capture_output=True,
    )
    r0, r1, ref = (torch.load(tmp_path / f"{n}.pt", weights_only=False) for n in ("rank0", "rank1", "reference"))
    assert r0["report"]["world_size"] == 2 and ref["report"]["world_size"] == 1
    assert r0["report"]["steps"] == ref["report"]["steps"] == 9  # 3 epochs x 3 steps on each rank
    for k, w in ref["weights"].items():
        assert torch.equal(r0["weights"][k], r1["weights"][k]), k  # the ranks stay in step
        torch.testing.assert_close(r0["weights"][k], w, rtol=1e-5, atol=1e-6)
    # the history's loss is the mean over ranks, the same as the reference's global-batch loss
    for a, b in zip(r0["history"], ref["history"]):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-5)
        assert a["val_miou"] == b["val_miou"]

    def drop_seconds(history):
        # wall times differ between the two runs; everything computed must not
        return [{k: v for k, v in h.items() if k not in ("seconds", "train_seconds")} for h in history]

    assert drop_seconds(r0["history"]) == drop_seconds(r1["history"])
    ckpt = torch.load(tmp_path / "ckpt.pt", weights_only=False)
    assert ckpt["world_size"] == 2 and ckpt["epoch"] == 2


@pytest.mark.slow
def test_lzbench_train_under_torchrun_caches_what_run_evaluates(tmp_path):
    """Two CPU processes train smoke cenet-ortho; `lzbench run` then evaluates that checkpoint."""
    import json

    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    env["OMP_NUM_THREADS"] = "1"
    common = ["--scale", "smoke", "--no-progress"]
    train = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        "-m",
        "lzbench",
        "train",
        "cenet-ortho",
        "--dataset",
        "holyrood-paradise-sim",
        "--device",
        "cpu",
        "--threads",
        "1",
        *common,
    ]
    done = subprocess.run(train, env=env, timeout=600, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout[done.stdout.index("{") :])
    assert summary["world_size"] == 2 and summary["cached"] is False and summary["data"] == "synthetic"
    assert Path(summary["checkpoint"]).exists()
    out = tmp_path / "run"
    run = [
        sys.executable,
        "-m",
        "lzbench",
        "run",
        "--methods",
        "cenet-ortho",
        "--datasets",
        "holyrood-paradise-sim",
        "--device",
        "cpu",
        "--threads",
        "1",
        "--out",
        str(out),
        *common,
    ]
    done = subprocess.run(run, env=env, timeout=600, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    rec = json.loads((out / "results.json").read_text())["runs"][0]
    assert rec["fit"]["cached"] is True and rec["fit"]["world_size"] == 2
    assert rec["fit"]["checkpoint"] == summary["checkpoint"]
    # `lzbench run` itself refuses to run under torchrun (each rank would write the whole matrix)
    bad = subprocess.run(run, env={**env, "WORLD_SIZE": "2", "RANK": "1"}, timeout=120, capture_output=True, text=True)
    assert bad.returncode == 2 and "lzbench train" in bad.stderr
