"""Which per-crop work each timing figure covers, for every registered method (issue 15 item 5).

The method's three stages are replaced by fakes that advance a fake clock by known amounts, so the
figures the runner records are exact sums (no sleeping, no timed asserts):

* a method without a network (not `learned`: runs under backend "numpy") must have ALL of its
  per-crop work in `inference_ms`: prepare (Scherer's plane fits) + forward + finish;
* a network method keeps the paper's definition: `inference_ms` = network + re-projection, its
  prepare (projection / sampling) is `projection_ms`, and `end_to_end_ms` covers all of it.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np
import pytest

from lzbench import timing
from lzbench.backends import REFERENCE_BACKEND
from lzbench.registry import create_method, get_method_class, list_methods
from lzbench.results import NO_NETWORK
from lzbench.runner.evaluate import EvalRunner, backend_stages, deploy
from lzbench.runner.sources import EvalItem
from lzbench.types import PointCloud

PREPARE_MS, FORWARD_MS, FINISH_MS = 7.0, 11.0, 13.0


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now

    def spend(self, ms: float) -> None:
        self.now += ms / 1000.0


def _items(n_frames: int = 3) -> list[EvalItem]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(n_frames):
        xyz = rng.uniform(0, 30, (500, 3)).astype(np.float32)
        labels = np.where(xyz[:, 0] < 15, 1, 2).astype(np.uint8)
        out.append(EvalItem(PointCloud(xyz=xyz, labels=labels), i, crop_ms=1.0))
    return out


def _fake_stages(method: Any, clock: FakeClock, calls: list[str]) -> None:
    """Replace prepare / forward / finish on this instance by fakes that spend known fake time."""

    def prepare(cloud: PointCloud) -> dict[str, Any]:
        calls.append("prepare")
        clock.spend(PREPARE_MS)
        return {"n": len(cloud)}

    def forward(inputs: dict[str, Any]) -> np.ndarray:
        calls.append("forward")
        clock.spend(FORWARD_MS)
        return np.ones(inputs["n"], np.uint8)

    def finish(outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        calls.append("finish")
        clock.spend(FINISH_MS)
        return np.asarray(outputs, np.uint8)

    method.prepare, method.forward, method.finish = prepare, forward, finish


class FakeBackend:
    """Stands in for a deployed network: its predict is the method's (faked) forward."""

    def __init__(self, method: Any) -> None:
        self.method = method

    def predict(self, args: Any) -> Any:
        return self.method.forward(args)

    def synchronize(self) -> None:
        pass


def _stages(name: str, method: Any) -> Any:
    """The stages the runner would use for `method` (deploy's choice), with a fake backend for a network."""
    if not get_method_class(name).learned:
        return deploy(method, NO_NETWORK, [], [], 1, "cpu")[0]
    if method.network() is None:  # e.g. ConvPoint: the reference backend runs method.forward
        return deploy(method, REFERENCE_BACKEND, [], [], 1, "cpu")[0]
    method.network_inputs = lambda inputs: inputs  # the fake forward takes the prepared inputs
    return backend_stages(method, FakeBackend(method))


@pytest.mark.parametrize("name", list_methods())
def test_inference_covers_the_methods_per_crop_work(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = FakeClock()
    monkeypatch.setattr(timing, "time", types.SimpleNamespace(perf_counter=clock.perf_counter))
    method = create_method(name, scale="smoke")
    calls: list[str] = []
    _fake_stages(method, clock, calls)
    stages = _stages(name, method)
    items = _items()
    result = EvalRunner(warmup=1, progress=False).run(name, stages, items, with_sites=False)
    assert calls == ["prepare", "forward", "finish"] * (len(items) + 1)  # one warm-up frame
    summary = timing.summarise(result.timings)
    assert summary["frames"] == len(items)
    everything = PREPARE_MS + FORWARD_MS + FINISH_MS
    if not get_method_class(name).learned:
        # no network: every step the method computes per crop is its inference (Scherer's plane fits too)
        assert summary["inference_ms"] == pytest.approx(everything)
        assert summary["projection_ms"] == pytest.approx(0.0)
    else:
        assert summary["projection_ms"] == pytest.approx(PREPARE_MS)
        assert summary["inference_ms"] == pytest.approx(FORWARD_MS + FINISH_MS)
    assert summary["end_to_end_ms"] == pytest.approx(everything + 1.0)  # + the 1 ms crop
    assert summary["runtime_ms"] == pytest.approx(summary["inference_ms"] + 1.0)
    assert summary["throughput_pts_s"] == pytest.approx(500 / (summary["inference_ms"] / 1000.0))


def test_scherer_prepare_is_inside_inference_in_a_real_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """The real heuristic, its real statistics: `prepare` runs inside the timed network stage."""
    method = create_method("scherer", scale="smoke")
    seen: list[str] = []
    real_prepare = method.prepare

    def prepare(cloud: PointCloud) -> dict[str, Any]:
        seen.append("prepare")
        return real_prepare(cloud)

    method.prepare = prepare
    stages = deploy(method, NO_NETWORK, [], [], 1, "cpu")[0]
    cloud = _items(1)[0].cloud
    inputs, args = stages.prepare(cloud)
    assert seen == []  # nothing of the method runs in the projection step
    labels = stages.finish(stages.network(args), inputs, cloud)
    assert seen == ["prepare"]
    direct = method.finish(method.forward(real_prepare(cloud)), real_prepare(cloud), cloud)
    np.testing.assert_array_equal(labels, direct)
