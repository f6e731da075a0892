"""Score a fitted method: validation frames through prepare / network / finish, timed per step.

A backend replaces only the network stage (`deploy`); every other backend's labels are checked
against eager fp32 (`parity`). Per frame: labels, a `FrameTiming`; per pass: the confusion matrix,
per-material accuracy and landing-site metrics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lzbench.backends import REFERENCE_BACKEND, create_backend, get_backend_class
from lzbench.errors import DataError, LzbenchError
from lzbench.method import Method, check_cloud
from lzbench.metrics import ConfusionMatrix
from lzbench.results import NO_NETWORK
from lzbench.runner.sources import EvalItem
from lzbench.timing import FrameTiming, StepTimer
from lzbench.types import PointCloud

PARITY_MIN_AGREEMENT = 0.999  # share of points with the eager fp32 label
PARITY_MAX_MIOU_DELTA = 0.005

SiteFn = Callable[[np.ndarray, np.ndarray, np.ndarray], dict[str, dict[str, Any]]]


class NotDeployable(LzbenchError):
    """The method has no fixed network a backend could take (e.g. ConvPoint's sampler): skipped."""


def default_site_fn() -> SiteFn:
    from lzbench.sites import site_metrics

    return site_metrics


@dataclass
class Stages:
    """prepare / network / finish as the runner times them; a backend replaces only `network`."""

    prepare: Callable[[PointCloud], tuple[dict[str, Any], Any]]
    network: Callable[[Any], Any]
    finish: Callable[[Any, dict[str, Any], PointCloud], np.ndarray]
    sync: Callable[[], None] | None = None
    # per-point P(LZ) from the network stage's outputs (Method.scores), computed after the timed
    # steps of a frame, so the operating point needs no second pass over the evaluation frames
    scores: Callable[[Any, dict[str, Any], PointCloud, np.ndarray], np.ndarray] | None = None


def method_stages(method: Method) -> Stages:
    """The method's own three stages (heuristics; the eager reference when there is no network)."""

    def prepare(cloud: PointCloud) -> tuple[dict[str, Any], Any]:
        inputs = method.prepare(cloud)
        return inputs, inputs

    return Stages(prepare=prepare, network=method.forward, finish=method.finish, scores=method.lz_scores)


def whole_method_stages(method: Method) -> Stages:
    """A method without a network (the heuristic): all of its per-crop work in the timed inference.

    Its `prepare` (Scherer's plane fits) is real per-crop computation, not a projection for a
    network, so it runs inside the network stage: projection_ms is ~0 and inference_ms
    (network + re-projection) covers prepare + forward + finish (issue 15 item 5, docs/running.md).
    """

    def prepare(cloud: PointCloud) -> tuple[dict[str, Any], Any]:
        return {}, cloud

    def network(cloud: PointCloud) -> tuple[dict[str, Any], Any]:
        inputs = method.prepare(cloud)
        return inputs, method.forward(inputs)

    def finish(outputs: tuple[dict[str, Any], Any], _: dict[str, Any], cloud: PointCloud) -> np.ndarray:
        inputs, raw = outputs
        return method.finish(raw, inputs, cloud)

    def scores(outputs: tuple[dict[str, Any], Any], _: dict[str, Any], cloud: PointCloud, labels: np.ndarray):
        inputs, raw = outputs
        return method.lz_scores(raw, inputs, cloud, labels)

    return Stages(prepare=prepare, network=network, finish=finish, scores=scores)


def backend_stages(method: Method, backend: Any) -> Stages:
    """network_inputs is part of the projection step: the backend times the network alone."""

    def prepare(cloud: PointCloud) -> tuple[dict[str, Any], Any]:
        inputs = method.prepare(cloud)
        return inputs, method.network_inputs(inputs)

    return Stages(
        prepare=prepare,
        network=backend.predict,
        finish=method.finish,
        sync=backend.synchronize,
        scores=method.lz_scores,
    )


def deploy(
    method: Method,
    backend_name: str,
    val: Sequence[EvalItem],
    train: Sequence[EvalItem],
    threads: int,
    device: str,
) -> tuple[Stages, dict[str, Any]]:
    """The stages of `method` under a backend, and the backend's description for the record.

    Methods without a network, and the reference backend of methods without `network_inputs`,
    run as their own code; any other backend then raises NotDeployable.
    """
    if backend_name == NO_NETWORK:
        return whole_method_stages(method), {"backend": NO_NETWORK, "threads": threads}
    network = method.network()
    if network is None:
        if backend_name != REFERENCE_BACKEND:
            raise NotDeployable(f"{method.name} exposes no network, so backend {backend_name!r} cannot run it")
        return method_stages(method), {"backend": backend_name, "mode": "method.forward", "threads": threads}
    try:
        example = tuple(method.network_inputs(method.prepare(val[0].cloud)))
    except NotImplementedError:
        if backend_name != REFERENCE_BACKEND:
            raise NotDeployable(
                f"{method.name} gives no network_inputs, so backend {backend_name!r} cannot run it"
            ) from None
        return method_stages(method), {"backend": backend_name, "mode": "method.forward", "threads": threads}
    frames = get_backend_class(backend_name).calibration_frames
    calibration = [tuple(method.network_inputs(method.prepare(i.cloud))) for i in train[:frames]]
    backend = create_backend(backend_name, threads=threads, device=device)
    backend.load(network, example, calibration=calibration)
    return backend_stages(method, backend), backend.describe()


@dataclass
class EvalResult:
    predictions: list[np.ndarray]
    timings: list[FrameTiming]
    metrics: dict[str, Any]
    confusion: ConfusionMatrix
    sites: dict[str, dict[str, Any]] = field(default_factory=dict)
    scores: list[np.ndarray] | None = None  # per frame P(LZ), when the run was asked for them


def score(predictions: Sequence[np.ndarray], items: Sequence[EvalItem], metric_mode: str) -> EvalResult:
    """Metrics of labels read back from a run folder (no timing, no sites)."""
    conf = ConfusionMatrix(metric_mode)
    for p, item in zip(predictions, items):
        if item.cloud.labels is None:
            raise DataError(None, f"validation cloud {item.index} has no labels: nothing to score against")
        conf.update(p, item.cloud.labels)
    return EvalResult(list(predictions), [], conf.compute(), conf)


class EvalRunner:
    """Validation frames through the three stages: labels, per-frame timings, metrics, sites."""

    def __init__(
        self,
        warmup: int,
        metric_mode: str = "strict",
        material_names: dict[int, str] | None = None,
        site_fn: SiteFn | None = None,
        progress: bool = True,
    ):
        self.warmup = int(warmup)
        self.metric_mode = metric_mode
        self.material_names = material_names or {}
        self.site_fn = site_fn
        self.progress = progress

    def _frame(
        self, stages: Stages, timer: StepTimer, item: EvalItem, warmup: bool, method_name: str, with_scores: bool
    ) -> tuple[np.ndarray, FrameTiming, np.ndarray | None]:
        cloud = item.cloud
        (inputs, args), projection_ms = timer(stages.prepare, cloud)
        outputs, network_ms = timer(stages.network, args)
        labels, reprojection_ms = timer(stages.finish, outputs, inputs, cloud)
        labels = np.asarray(labels)
        if labels.shape != (len(cloud),):
            raise LzbenchError(f"method {method_name} returned {labels.shape} labels for {len(cloud)} points")
        timing = FrameTiming(item.index, len(cloud), item.crop_ms, projection_ms, network_ms, reprojection_ms, warmup)
        scores = None
        if with_scores:  # after the timer: the operating point's scores are not inference
            if stages.scores is None:
                raise LzbenchError(f"{method_name}: these stages give no per-point scores")
            scores = stages.scores(outputs, inputs, cloud, labels)
        return labels, timing, scores

    def run(
        self,
        method_name: str,
        stages: Stages,
        items: Sequence[EvalItem],
        desc: str = "",
        with_sites: bool = True,
        with_scores: bool = False,
    ) -> EvalResult:
        """`with_scores`: also each frame's per-point P(LZ) (`EvalResult.scores`), untimed."""
        from lzbench.progress import progress_bar
        from lzbench.sites import aggregate_site_metrics

        for item in items:
            check_cloud(item.cloud, f"validation cloud {item.index}")
            if item.cloud.labels is None:
                raise DataError(None, f"validation cloud {item.index} has no labels: nothing to score against")
        timer = StepTimer(stages.sync)
        timings: list[FrameTiming] = []
        # Warm-up: the first frames once through the whole pipeline (caches, allocator, lazy init),
        # kept in the CSV with warmup=1 and out of every figure.
        for item in items[: self.warmup]:
            timings.append(self._frame(stages, timer, item, True, method_name, False)[1])
        conf = ConfusionMatrix(self.metric_mode)
        preds: list[np.ndarray] = []
        scores: list[np.ndarray] = []
        per_frame_sites = []
        for item in progress_bar(
            items, enabled=self.progress, total=len(items), desc=desc or "evaluate", unit="frame", leave=False
        ):
            labels, t, frame_lz = self._frame(stages, timer, item, False, method_name, with_scores)
            bad = ~np.isin(labels, (1, 2))
            if bad.any():
                raise LzbenchError(
                    f"method {method_name} returned labels {np.unique(labels[bad])[:5].tolist()} "
                    "outside {1 LZ, 2 non-LZ}"
                )
            labels = labels.astype(np.uint8)
            timings.append(t)
            preds.append(labels)
            if frame_lz is not None:
                scores.append(frame_lz)
            conf.update(labels, item.cloud.labels, item.cloud.materials)
            if with_sites and self.site_fn is not None:
                xyz = np.asarray(item.cloud.xyz, dtype=np.float64)
                if item.gravity is not None:  # raw scans: sensor frame -> gravity-aligned, z up
                    xyz = xyz @ np.asarray(item.gravity, dtype=np.float64).T
                per_frame_sites.append(self.site_fn(xyz, labels, item.cloud.labels))
        metrics = conf.compute(self.material_names)
        if metrics["miou"] is None:  # undefined, not 0: say so instead of recording a number
            raise DataError(None, f"{method_name}: the validation clouds hold no labelled point: nothing to score")
        sites = aggregate_site_metrics(per_frame_sites)
        return EvalResult(preds, timings, metrics, conf, sites, scores if with_scores else None)


def parity(
    labels: Sequence[np.ndarray], reference: Sequence[np.ndarray], miou: float, reference_miou: float
) -> dict[str, Any]:
    a, b = np.concatenate(list(labels)), np.concatenate(list(reference))
    agreement = float(np.mean(a == b)) if len(a) else 1.0
    delta = abs(float(miou) - float(reference_miou))
    return {
        "reference_backend": REFERENCE_BACKEND,
        "label_agreement": agreement,
        "miou_delta": delta,
        "points": int(len(a)),
        "passed": bool(agreement >= PARITY_MIN_AGREEMENT and delta <= PARITY_MAX_MIOU_DELTA),
        "thresholds": {"label_agreement": PARITY_MIN_AGREEMENT, "miou_delta": PARITY_MAX_MIOU_DELTA},
    }


def reference_parity(result: EvalResult) -> dict[str, Any]:
    """The parity entry of the reference backend's own record."""
    return {
        "reference_backend": REFERENCE_BACKEND,
        "label_agreement": 1.0,
        "miou_delta": 0.0,
        "points": int(sum(len(p) for p in result.predictions)),
        "passed": True,
        "reference": True,
    }
