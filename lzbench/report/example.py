"""A small, schema-exact example run folder, for the report's tests and documentation pictures.

`write_example_run(out)` writes `results.json` (docs/contracts.md) plus the eval crops and the
per-method predictions the qualitative figures read, for a made-up 100 m x 100 m field with a pond,
a flat-roofed building, trees and a road. The numbers in results.json are computed from those
files with lzbench.metrics, so they agree with the pictures. It is example data, marked as such
(`env.note`): never a benchmark result.

With `trust=True` the records also hold the fields of a trustworthy comparison (docs/contracts.md):
`train_dataset`, `selection`, per-crop confusions and their bootstrap `ci95` (lzbench.stats), a
made-up learning curve and training budget, a per-point LZ score's `pr_curve` and
`operating_point` (lzbench.operating, on scores made from the example predictions), and
`share_scored`; `seeds` writes a copy of every cell per seed.
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.fsutil import write_text
from lzbench.io.semantickitti import write_frame, write_predictions
from lzbench.labels import LabelSchema
from lzbench.metrics import ConfusionMatrix
from lzbench.results import RunFolder, new_document, write_results
from lzbench.types import LZ, NON_LZ, PointCloud

MATERIALS = {1: "grass", 2: "asphalt", 3: "water", 4: "flat roof", 5: "vegetation", 6: "rock"}
# How each method errs, so the pictures show the kinds of error the paper discusses:
# (chance to flip any label, chance to call water LZ, whether errors come in blobs)
METHOD_ERRORS = {
    "scherer": (0.06, 0.9, True),  # geometry only: a flat pond looks landable
    "convpoint": (0.05, 0.2, False),
    "cenet-ortho": (0.015, 0.02, True),
}
RAW_SCAN_METHODS = {"fidnet": (0.12, 0.3, False), "cenet-spherical": (0.08, 0.1, False)}
BACKENDS = {"cenet-ortho": ["torch", "onnxruntime"]}


def example_crop(seed: int, n: int = 6000, size: float = 100.0) -> PointCloud:
    """A field (grass, LZ) with a pond, a building with a flat roof, a road, trees and a rock pile."""
    rng = np.random.default_rng(seed)
    half = size / 2
    xy = rng.uniform(-half, half, (n, 2))
    x, y = xy[:, 0], xy[:, 1]
    z = 0.02 * x + rng.normal(0, 0.03, n)
    mat = np.full(n, 1, np.uint8)
    pond_c = np.array([-18.0 + 8 * np.sin(seed), 12.0])
    pond = np.hypot(x - pond_c[0], y - pond_c[1]) < 14
    mat[pond] = 3
    z[pond] = -0.3 + rng.normal(0, 0.01, pond.sum())
    road = np.abs(y + 25 + 0.2 * x) < 4
    mat[road & ~pond] = 2
    house = (x > 15) & (x < 35) & (y > 5) & (y < 25)
    mat[house] = 4
    z[house] = 6.0 + rng.normal(0, 0.02, house.sum())
    trees = (np.hypot(x - 30, y + 5) < 8) | (np.hypot(x + 35, y - 38) < 9)
    trees &= ~house & ~pond
    mat[trees] = 5
    z[trees] += rng.uniform(1, 9, trees.sum())
    rock = (np.hypot(x + 5, y + 42) < 5) & ~road
    mat[rock] = 6
    z[rock] += rng.uniform(0, 1.5, rock.sum())
    # Ground truth: grass, asphalt and the wide flat roof are landable; water, vegetation, rock are not.
    labels = np.where(np.isin(mat, [1, 2, 4]), LZ, NON_LZ).astype(np.uint8)
    # A sliver of unlabelled points (the edge of the labelled area) to exercise "ignored".
    labels[(x > half - 2)] = 0
    # Water returns weakly; vegetation is bright.
    intensity = np.select([mat == 3, mat == 5, mat == 2], [0.05, 0.6, 0.2], 0.4) + rng.normal(0, 0.03, n)
    xyz = np.column_stack([x, y, z]).astype(np.float32)
    return PointCloud(xyz=xyz, intensity=np.clip(intensity, 0, 1).astype(np.float32), labels=labels, materials=mat)


def _predict(cloud: PointCloud, errors: tuple[float, float, bool], seed: int) -> np.ndarray:
    flip_p, water_p, blobs = errors
    rng = np.random.default_rng(seed)
    gt = cloud.labels.copy()
    gt[gt == 0] = LZ  # methods label every point
    flip = rng.random(len(gt)) < flip_p
    if blobs:  # errors in patches, as a 2-D network makes them
        centres = rng.uniform(-50, 50, (6, 2))
        d = np.min(np.hypot(cloud.xyz[:, None, 0] - centres[:, 0], cloud.xyz[:, None, 1] - centres[:, 1]), axis=1)
        flip = (d < 6) & (rng.random(len(gt)) < 0.7) | (rng.random(len(gt)) < flip_p / 4)
    pred = np.where(flip, 3 - gt, gt).astype(np.uint8)
    water = cloud.materials == 3
    pred[water & (rng.random(len(gt)) < water_p)] = LZ
    return pred


def _sites(cloud: PointCloud, pred: np.ndarray) -> dict[str, Any] | None:
    try:
        from lzbench.sites import site_metrics
    except ImportError:  # site selection not installed: the record simply has no sites
        return None
    # 2 m cells: the example clouds are sparse (2 pts/m²), and empty cells count as unknown (unsafe)
    return site_metrics(cloud.xyz, pred, cloud.labels, cell=2.0)


def _timing(method: str, backend: str, points: int, hardware: str, rng: np.random.Generator) -> dict[str, Any]:
    base = {
        "scherer": 40.0,
        "convpoint": 900.0,
        "fidnet": 60.0,
        "cenet-spherical": 80.0,
        "cenet-ortho": 100.0,
    }
    network = base.get(method, 100.0) * (0.45 if backend != "torch" else 1.0) * rng.uniform(0.95, 1.05)
    crop, proj, reproj = 0.2, 5.0, 2.0
    inference = network + reproj
    runtime = inference + crop
    e2e = runtime + proj
    return {
        "crop_ms": crop,
        "projection_ms": proj,
        "network_ms": network,
        "reprojection_ms": reproj,
        "inference_ms": inference,
        "runtime_ms": runtime,
        "end_to_end_ms": e2e,
        "end_to_end_hz": 1000 / e2e,
        "throughput_pts_s": points / (inference / 1000),
        "rate_hz": 1000 / runtime,
        "p50_ms": runtime * 1.01,
        "p90_ms": runtime * 1.05,
        "p99_ms": runtime * 1.08,
        "frames": 3,
        "warmup": 1,
        "points_per_frame": points,
        "hardware": hardware,
    }


def write_example_run(
    out: str | Path,
    datasets: tuple[str, ...] = ("holyrood-paradise-sim", "lighthouse-bell412-sim"),
    crops: int = 3,
    scale: str = "smoke",
    hardware: str = "Example CPU (2 cores)",
    points: int = 20000,
    commit: str = "0000000example",
    trust: bool = False,
    seeds: tuple[int, ...] = (0,),
) -> Path:
    """Write an example run folder under `out`; returns the path of its results.json.

    `trust` adds the trust fields (see the module docstring); `seeds` (with trust) one record per
    seed of every cell, each seed's predictions drawn afresh (the figures read seed 0's files)."""
    out = Path(out)
    folder = RunFolder(out)
    runs: list[dict[str, Any]] = []
    rng = np.random.default_rng(0)
    for d_i, dataset in enumerate(datasets):
        inputs = {"map-crop": METHOD_ERRORS, "raw-scan": RAW_SCAN_METHODS}
        for input_kind, methods in inputs.items():
            eval_rel = folder.eval_rel(dataset, input_kind)
            # the materials' names beside the clouds, where the figures' legends look for them
            schema = replace(LabelSchema.default(), materials=dict(MATERIALS))
            write_text(folder.path(eval_rel) / "labels.yaml", schema.to_yaml())
            clouds = []
            for c in range(crops):
                n = points if input_kind == "map-crop" else points // 3
                cloud = example_crop(seed=100 * d_i + c + (50 if input_kind == "raw-scan" else 0), n=n)
                write_frame(folder.sequence(eval_rel), c, cloud)
                clouds.append(cloud)
            for m_i, (method, errors) in enumerate(methods.items()):
                backends = BACKENDS.get(method, ["torch"] if method != "scherer" else ["numpy"])
                for seed, backend in itertools.product(seeds if trust else (0,), backends):
                    pred_rel = folder.predictions_rel(method, dataset, backend, seed)
                    cm = ConfusionMatrix()
                    per_crop_sites = []
                    crop_conf, preds = [], []
                    for c, cloud in enumerate(clouds):
                        # Backends agree on almost every label: same seed, so identical here.
                        pred = _predict(cloud, errors, seed=1000 * d_i + 10 * m_i + c + 7919 * seed)
                        write_predictions(folder.sequence(pred_rel), c, pred)
                        cm.update(pred, cloud.labels, cloud.materials)
                        if trust:
                            one = ConfusionMatrix()
                            one.update(pred, cloud.labels)
                            crop_conf.append(np.asarray(one.conf[:3, :3]).ravel().tolist())
                            preds.append(pred)
                        site = _sites(cloud, pred)
                        if site is not None:
                            per_crop_sites.append(site)
                    metrics = cm.compute(MATERIALS)
                    metrics.pop("confusion", None)
                    rec: dict[str, Any] = {
                        "method": method,
                        "dataset": dataset,
                        "backend": backend,
                        "data": "synthetic",
                        "scale": scale,
                        "seed": seed,
                        "input": input_kind,
                        "config": {"example": True},
                        "params": 0 if method == "scherer" else 123_456,
                        "reference_params": 0,
                        "fit": {
                            "seconds": 1.0,
                            "epochs": 0 if method == "scherer" else 10,
                            "train_crops": 6,
                            "val_crops": crops,
                            "best_val_miou": metrics["miou"],
                        },
                        "metrics": metrics,
                        "timing": _timing(method, backend, points, hardware, rng),
                        "timing_csv": folder.timing_rel(method, dataset, backend, seed),
                        "predictions": pred_rel,
                        "eval": eval_rel,
                    }
                    if method == "scherer":
                        rec["fit"]["thresholds"] = {
                            "n_min": 20,
                            "sigma_max": 0.6 + 0.3 * d_i,
                            "rho_max": 0.9,
                            "theta_max_deg": 4 + 2 * d_i,
                        }
                    if per_crop_sites:
                        from lzbench.sites import aggregate_site_metrics

                        rec["sites"] = aggregate_site_metrics(per_crop_sites)
                    if trust:
                        _add_trust_fields(rec, crop_conf, clouds, preds, errors, seed)
                    if backend == "onnxruntime":
                        rec["parity"] = {
                            "reference_backend": "torch",
                            "label_agreement": 1.0,
                            "miou_delta": 0.0,
                        }
                    runs.append(rec)
    env = {
        "cpu": hardware,
        "cores": 2,
        "threads": 2,
        "gpu": None,
        "platform": "example",
        "python": "3.11",
        "lzbench": "0.1.0",
        "torch": None,
        "onnxruntime": None,
        "git_commit": commit,
        "note": "example data written by lzbench.report.example, not a benchmark result",
    }
    stamp = "2026-01-01T00:00:00Z"
    return write_results(folder.results, new_document(env, runs, created=stamp, updated=stamp))


def _scores(cloud: PointCloud, pred: np.ndarray, sharpness: float, rng: np.random.Generator) -> np.ndarray:
    """A made-up per-point LZ score in [0, 1] that agrees with the prediction (> 0.5 where LZ)."""
    margin = rng.beta(sharpness, 1.0, len(pred)) * 0.5
    return np.where(pred == LZ, 0.5 + margin, 0.5 - margin)


def _add_trust_fields(
    rec: dict[str, Any],
    crop_conf: list[list[int]],
    clouds: list[PointCloud],
    preds: list[np.ndarray],
    errors: tuple[float, float, bool],
    seed: int,
) -> None:
    from lzbench.operating import operating_point, pr_curve
    from lzbench.stats import bootstrap_ci

    rec["train_dataset"] = rec["dataset"]
    rec["selection"] = "holdout"
    rec["crop_confusion"] = crop_conf
    rec["ci95"] = bootstrap_ci(crop_conf, "strict", n_boot=200, seed=0)
    rec["share_scored"] = 1.0
    rng = np.random.default_rng(17 + seed + 31 * len(rec["method"]))
    sharp = 1.0 / max(errors[0], 0.01)
    scores = np.concatenate([_scores(c, p, sharp, rng) for c, p in zip(clouds, preds)])
    gt = np.concatenate([c.labels for c in clouds])
    half = len(gt) // 2  # the first half stands in for the held-out training part
    rec["operating_point"] = operating_point(scores[:half], gt[:half], scores[half:], gt[half:], target=0.01)
    rec["pr_curve"] = pr_curve(scores[half:], gt[half:])
    if rec["method"] == "scherer":
        rec["fit"]["converged"] = True
        return
    steps = 8 if rec["scale"] == "smoke" else 400
    final = float(rec["metrics"]["miou"] or 0.0)
    curve = []
    for k in range(1, 9):
        step = steps * k // 8
        curve.append(
            {
                "step": step,
                "samples": step * 8,
                "seconds": round(0.5 * step * (1 + 0.2 * len(rec["method"]) % 3), 3),
                "holdout_miou": round(final * (1 - 0.6 * np.exp(-k / 2)), 4),
            }
        )
    rec["fit"].update(
        {
            "budget": {
                "unit": "samples",
                "steps": steps,
                "batch_size": 8,
                "samples": steps * 8,
                "max_samples": steps * 8,
            },
            "learning_curve": curve,
            "converged": curve[-1]["holdout_miou"] - curve[5]["holdout_miou"] < 0.01,
            "plateau_rule": "the last quarter of training raised held-out mIoU by less than 0.01",
        }
    )


def write_timing_only(
    path: str | Path,
    hardware: str = "NVIDIA Jetson AGX Orin (example)",
    dataset: str = "holyrood-paradise-sim",
) -> Path:
    """A results.json holding only timing-only records, as `lzbench time` on another machine writes."""
    rng = np.random.default_rng(1)
    env = {"cpu": "ARM Cortex-A78AE", "gpu": hardware, "git_commit": "0000000example"}
    runs = [
        {
            "kind": "timing-only",
            "method": "cenet-ortho",
            "dataset": dataset,
            "backend": b,
            "timing": _timing("cenet-ortho", b, 6000, hardware, rng),
            "env": env,
        }
        for b in ("torch", "tensorrt")
    ]
    # what `lzbench time` writes for an exported model: the network alone
    runs.append(
        {
            "kind": "timing-only",
            "method": "cenet-ortho",
            "dataset": None,
            "backend": "onnxruntime-cuda",
            "timing": {
                "network_ms": 12.5,
                "network_hz": 80.0,
                "frames": 20,
                "warmup": 5,
                "measured_steps": ["network"],
                "hardware": hardware,
            },
            "env": env,
        }
    )
    stamp = "2026-01-02T00:00:00Z"
    return write_results(path, new_document(env, runs, created=stamp, updated=stamp))
