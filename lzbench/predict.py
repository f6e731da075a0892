"""`lzbench predict`: a fitted method on your own point cloud, one label and one LZ score per input point.

The pipeline is `lzbench run`'s (docs/predict.md):

1. read: LAS/LAZ (every point, withheld ones flagged), PLY/PCD, a SemanticKITTI sequence folder
   (scans with poses.txt) or a ROS bag (scans with a pose topic);
2. map: scans go into the world frame as `lzbench.pipeline.mapping.PointMap` places them (motion
   compensated, full resolution); a LAS/PLY file already is a map;
3. crops (map-crop methods): Algorithm 1 along the trajectory when the input has one (a crop of
   the training crop size centred on pose k - 10, every `every`-th pose), else crop-size tiles covering
   the map (`lzbench.pipeline.tiles.tile_grid`). Each crop is cut by point index, in the local frame
   `PointMap.crop_box` gives (origin at the box centre and the map's lowest z), so every prediction
   maps back to its input point. Raw-scan methods get each scan in its sensor frame instead;
4. predict: `method.predict_scores(crop)`: `predict`'s labels and an LZ score per point from one
   pass; the method's `scores` hook (P(LZ) of the networks, scherer's margin score), or where it has
   none 1.0 where it said LZ and 0.0 elsewhere;
5. stitch: `lzbench.pipeline.tiles.stitch` with the overlap rule (`mean` or `nearest`); points no
   crop holds (withheld points, points far from a trajectory) get label 0 and score NaN;
6. sites (optional): `lzbench.sites.select_sites` on the predicted labels, shifted into the input's
   coordinates (its CRS for LAS).

The model is a checkpoint file, or the one `lzbench run` would use for a method trained on a
dataset at a scale and seed (`resolve_model`): found in the cache by the same key, fitted if missing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lzbench.errors import DataError
from lzbench.io.las import LasCrs
from lzbench.method import Method
from lzbench.scales import Scale, get_scale
from lzbench.types import LZ, NON_LZ, UNLABELED, Frame, PointCloud

LAS_SUFFIXES = (".las", ".laz")
POINT_SUFFIXES = (".ply", ".pcd")
BAG_SUFFIXES = (".bag", ".db3", ".mcap")
FORMATS = ("las", "ply", "label", "geojson")
DEFAULT_EVERY = 10  # Algorithm-1 crops every 10th pose: consecutive 100 m crops 1 m apart add little


# ---- input ------------------------------------------------------------------------------------------
@dataclass
class ReadOptions:
    """How to read the inputs: PLY/PCD fields, bag topics, a CRS to declare."""

    intensity_field: str | None = None
    cloud_topic: str | None = None
    pose_topic: str | None = None
    scan_every: int = 1
    max_frames: int | None = None
    min_range: float = 0.0
    pose_tolerance: float = 0.05
    crs: LasCrs | None = None
    # intensity onto the common scale, as `lzbench import` maps it (lzbench.pipeline.intensity): a checkpoint
    # normalises with its training statistics, so the input must be on the scale the training data was
    intensity: str = "auto"


@dataclass
class Scene:
    """One input as the pipeline sees it. cloud: every input point (world = xyz + origin), in file
    order (scans: scan after scan). used: the indices given to the method. poses: the trajectory, in
    the cloud's frame, or None for a map. frames / starts: the scans and the offset of each in cloud."""

    path: Path
    name: str
    kind: str  # "las" | "points" | "sequence" | "bag"
    cloud: PointCloud
    used: np.ndarray
    poses: np.ndarray | None = None
    frames: list[Frame] | None = None
    starts: np.ndarray | None = None
    crs: LasCrs | None = None
    read_ms: float = 0.0

    def __len__(self) -> int:
        return len(self.cloud)


def input_kind(path: Path) -> str:
    """ "las", "points", "sequence" or "bag" from the path; DataError naming it otherwise."""
    if path.is_dir():
        if (path / "velodyne").is_dir():
            return "sequence"
        if (path / "metadata.yaml").is_file():
            return "bag"  # a ROS 2 bag folder
        raise DataError(path, "a folder must be a SemanticKITTI sequence (velodyne/) or a ROS 2 bag (metadata.yaml)")
    if not path.exists():
        raise DataError(path, "no such file")
    suffix = path.suffix.lower()
    if suffix in LAS_SUFFIXES:
        return "las"
    if suffix in POINT_SUFFIXES:
        return "points"
    if suffix in BAG_SUFFIXES:
        return "bag"
    raise DataError(path, "expected .las/.laz, .ply/.pcd, a .bag, or a SemanticKITTI sequence folder")


def _scans_scene(path: Path, kind: str, frames: list[Frame], t0: float) -> Scene:
    from lzbench.pipeline.mapping import PointMap

    if not frames:
        raise DataError(path, "holds no scans")
    placer = PointMap()  # world_points: the map's placement of a scan (motion compensated when it can)
    world = [placer.world_points(f) for f in frames]
    counts = np.array([len(w) for w in world], np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)])
    inten = [f.cloud.intensity for f in frames if f.cloud.intensity is not None]
    cloud = PointCloud(np.concatenate(world), intensity=np.concatenate(inten) if len(inten) == len(frames) else None)
    if len(cloud) == 0:
        raise DataError(path, "its scans hold no points")
    cloud.validate(str(path))
    poses = np.stack([f.pose for f in frames])
    used = np.arange(len(cloud), dtype=np.int64)
    ms = (time.perf_counter() - t0) * 1e3
    return Scene(path, path.name, kind, cloud, used, poses, frames, starts, read_ms=ms)


def read_input(path: str | Path, options: ReadOptions | None = None) -> Scene:
    """The Scene of one input (module docstring); DataError naming the file for anything wrong."""
    from lzbench.io.las import las_crs, read_las
    from lzbench.io.pointfiles import read_point_file

    opts = options or ReadOptions()
    path = Path(path)
    kind = input_kind(path)
    t0 = time.perf_counter()
    if kind == "las":
        from lzbench.io.las import LAS_INTENSITY_MAX
        from lzbench.pipeline.intensity import map_cloud_intensity, source_name

        flags: list[np.ndarray] = []
        lines: list[np.ndarray] = []
        cloud = read_las(path, drop_withheld=False, withheld_out=flags, lines_out=lines)
        map_cloud_intensity(
            cloud, LAS_INTENSITY_MAX, mode=opts.intensity, source=source_name("las", LAS_INTENSITY_MAX), lines=lines
        )
        used = np.flatnonzero(~flags[0])
        if not len(used):
            raise DataError(path, "every point is flagged withheld: nothing to predict")
        crs = opts.crs or las_crs(path)
        ms = (time.perf_counter() - t0) * 1e3
        return Scene(path, path.stem, kind, cloud, used, crs=crs, read_ms=ms)
    if kind == "points":
        from lzbench.pipeline.intensity import map_cloud_intensity, source_name

        info: dict[str, Any] = {}
        cloud = read_point_file(path, intensity_field=opts.intensity_field, info=info)
        divisor = float(info.get("intensity_divisor") or 1.0)
        fmt = path.suffix.lstrip(".").lower() or "points"
        map_cloud_intensity(cloud, divisor, mode=opts.intensity, source=source_name(fmt, divisor))
        ms = (time.perf_counter() - t0) * 1e3
        return Scene(path, path.stem, kind, cloud, np.arange(len(cloud)), crs=opts.crs, read_ms=ms)
    if kind == "sequence":
        from lzbench.io.semantickitti import SequenceDir

        seq = SequenceDir(path)
        if not (path / "poses.txt").is_file():
            raise DataError(path, "no poses.txt: scans need poses to be mapped (estimate them, e.g. lzbench import)")
        frames = list(seq.frames(labels=False))
        if opts.max_frames:
            frames = frames[: opts.max_frames]
        return _scans_scene(path, kind, frames[:: max(opts.scan_every, 1)], t0)
    from lzbench.io.rosbag import BagScans

    scans = BagScans(
        path,
        cloud_topic=opts.cloud_topic,
        pose_topic=opts.pose_topic,
        every=opts.scan_every,
        max_frames=opts.max_frames,
        min_range=opts.min_range,
        pose_tolerance_s=opts.pose_tolerance,
    )
    scene = _scans_scene(path, kind, list(scans.frames()), t0)
    scene.name = path.stem if path.is_file() else path.name
    return scene


# ---- the model --------------------------------------------------------------------------------------
@dataclass
class Model:
    """A method ready to predict, and where it came from (printed by `lzbench predict`)."""

    method: Method
    scale: Scale
    source: str  # "checkpoint", "cached", "fitted" or "preset"
    checkpoint: Path | None = None
    data: Path | None = None  # the training data
    trained_on: str | None = None
    fit: dict[str, Any] = field(default_factory=dict)


def resolve_model(
    method: str | None = None,
    trained_on: str | None = None,
    scale: str = "quick",
    seed: int = 0,
    checkpoint: str | Path | None = None,
    device: str = "cpu",
    progress: bool = True,
    log: Callable[[str], None] = print,
    checkpoint_dir: Path | None = None,
) -> Model:
    """The model `--checkpoint`, or `--method --trained-on` (as `lzbench run` builds and caches it).

    With --trained-on the checkpoint is the one `lzbench run` keys by (method config, dataset card,
    scale, seed) in the cache's checkpoints/ folder; a missing one is fitted there now, as run would,
    and the catalogue names the cache's other checkpoints of that method and dataset. A method that
    learns nothing (scherer) may be given alone: its preset is used.
    """
    from lzbench.checkpoints import find_checkpoints, list_checkpoints, read_checkpoint_meta
    from lzbench.fsutil import cache_dir
    from lzbench.registry import create_dataset, create_method, get_method_class
    from lzbench.runner import FitRunner, PipelineSource, build_method, load_checkpoint_method

    if checkpoint is not None:
        if method is not None or trained_on is not None:
            raise DataError(checkpoint, "give either --checkpoint or --method with --trained-on, not both")
        path = Path(checkpoint)
        fitted = load_checkpoint_method(path, device=device)
        meta = read_checkpoint_meta(path)
        return Model(
            fitted, get_scale(fitted.scale), "checkpoint", path, None, meta.get("dataset"), meta.get("fit", {})
        )
    if method is None:
        raise DataError(None, "give --method (with --trained-on DATASET) or --checkpoint FILE")
    cls = get_method_class(method)
    sc = get_scale(scale)
    if trained_on is None:
        if cls.learned:
            raise DataError(None, f"{method} is a learned method: give --trained-on DATASET or --checkpoint FILE")
        return Model(create_method(method, scale=scale, seed=seed, device=device), sc, "preset")
    dataset = create_dataset(trained_on, scale=scale, seed=seed)
    root = dataset.ensure_ready(progress=progress)
    built = build_method(method, dataset, sc, seed, device)
    folder = checkpoint_dir or cache_dir() / "checkpoints"
    fitter = FitRunner(folder, progress=progress, log=log)
    path = fitter.path_for(built)
    if path.exists():
        try:
            loaded = load_checkpoint_method(path, device=device)
            fit = read_checkpoint_meta(path).get("fit", {})
            return Model(loaded, sc, "cached", path, root, trained_on, fit)
        except DataError as exc:
            log(f"checkpoint {path} is unreadable ({exc.problem}): fitting again")
    others = [r for r in find_checkpoints(list_checkpoints(folder), method, trained_on) if r["path"] != str(path)]
    if others:
        log(
            f"the cache holds {len(others)} other {method} checkpoint(s) trained on {trained_on} (other options, "
            "scale, seed or data: `lzbench checkpoints` lists them, --checkpoint FILE uses one)"
        )
    log(
        f"no cached {method} checkpoint for {trained_on} at scale {scale}, seed {seed}: "
        "fitting it now, as `lzbench run` would"
    )
    source = PipelineSource()
    kind = built.method.input
    train = source.items(dataset, kind, "train", sc, seed)
    val = source.items(dataset, kind, "val", sc, seed)
    if not train or not val:
        raise DataError(root, f"dataset {trained_on} gave {len(train)} train and {len(val)} val clouds for {kind}")
    fit = fitter.run(built, [i.cloud for i in train], [i.cloud for i in val])
    return Model(built.method, sc, "fitted", path, root, trained_on, fit)


# ---- prediction -------------------------------------------------------------------------------------
@dataclass
class Prediction:
    labels: np.ndarray  # (N,) uint8 0/1/2 per input point
    scores: np.ndarray  # (N,) float32 LZ score, NaN where no crop held the point
    mode: str  # "tiles", "algorithm-1" or "scans"
    crops: int
    timings_ms: dict[str, float]
    sites: list[Any] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        return {
            "unlabeled": int((self.labels == UNLABELED).sum()),
            "LZ": int((self.labels == LZ).sum()),
            "non-LZ": int((self.labels == NON_LZ).sum()),
        }


def _labels_and_scores(method: Method, cloud: PointCloud) -> tuple[np.ndarray, np.ndarray]:
    """The method's labels and LZ scores for one cloud (module docstring, step 4)."""
    labels, scores = method.predict_scores(cloud)  # the labels are predict()'s, whatever the scores
    return np.asarray(labels, np.uint8), np.asarray(scores, np.float32)


def score_source(method: Method) -> str:
    """ "method" where the method has its own `scores` hook, "labels" where scores come from its labels."""
    return "labels" if type(method).scores is Method.scores else "method"


def crop_cloud(cloud: PointCloud, index: np.ndarray, centre_xy: np.ndarray, z0: float) -> PointCloud:
    """The points `index` of `cloud` in a crop's local frame: float32, origin (cx, cy, z0) in the world."""
    local = np.asarray(cloud.xyz[index], np.float64)
    shift = np.array([centre_xy[0] - cloud.origin[0], centre_xy[1] - cloud.origin[1], z0 - cloud.origin[2]])
    xyz = (local - shift).astype(np.float32)
    inten = None if cloud.intensity is None else cloud.intensity[index]
    return PointCloud(xyz, intensity=inten, origin=cloud.origin + shift)


def predict_scene(
    scene: Scene,
    method: Method,
    crop_size: float,
    rule: str = "mean",
    coverage: int = 1,
    every: int = DEFAULT_EVERY,
    tiles: bool = False,
    progress: bool = True,
) -> Prediction:
    """Crops (or scans) through the method, stitched to one label and score per input point."""
    from lzbench.pipeline.crop import algorithm1_steps
    from lzbench.pipeline.splits import LAG
    from lzbench.pipeline.tiles import box_members, nearest_owner, stitch, tile_grid
    from lzbench.progress import progress_bar

    n = len(scene)
    timings = {"crop": 0.0, "predict": 0.0}
    if method.input == "raw-scan":
        if scene.frames is None or scene.starts is None:
            raise DataError(
                scene.path,
                f"{method.name} is a raw-scan method: it needs scans (a SemanticKITTI sequence or a bag), "
                "not a map; use a map-crop method (cenet-ortho, convpoint, scherer)",
            )
        labels = np.zeros(n, np.uint8)
        scores = np.full(n, np.nan, np.float32)
        for f, a, b in progress_bar(
            list(zip(scene.frames, scene.starts[:-1], scene.starts[1:])), enabled=progress, desc="predict", unit="scan"
        ):
            if b <= a:
                continue
            t0 = time.perf_counter()
            labels[a:b], scores[a:b] = _labels_and_scores(method, f.cloud)
            timings["predict"] += (time.perf_counter() - t0) * 1e3
        return Prediction(labels, scores, "scans", len(scene.frames), timings)
    t0 = time.perf_counter()
    used = scene.used
    xy = np.asarray(scene.cloud.xyz[used, :2], np.float64) + scene.cloud.origin[:2]
    if scene.poses is not None and not tiles:
        mode = "algorithm-1"
        steps = algorithm1_steps(len(scene.poses), LAG, every)
        centres = np.array([scene.poses[c, :2, 3] for _, c in steps]).reshape(-1, 2) + scene.cloud.origin[:2]
        members = box_members(xy, centres, crop_size)
    else:
        mode = "tiles"
        tiling = tile_grid(xy, crop_size, coverage, source=str(scene.path))
        centres, members = tiling.centres, tiling.indices
    keep = [i for i, m in enumerate(members) if len(m)]  # an empty box has nothing to predict
    centres, members = centres[keep], [members[i] for i in keep]
    z0 = float(np.asarray(scene.cloud.xyz[used, 2], np.float64).min()) + float(scene.cloud.origin[2])
    timings["crop"] += (time.perf_counter() - t0) * 1e3
    crop_labels, crop_scores = [], []
    for c, idx in progress_bar(
        list(zip(centres, members)), enabled=progress, desc="predict", unit="crop", total=len(members)
    ):
        t0 = time.perf_counter()
        crop = crop_cloud(scene.cloud, used[idx], c, z0)
        t1 = time.perf_counter()
        lab, sc = _labels_and_scores(method, crop)
        timings["crop"] += (t1 - t0) * 1e3
        timings["predict"] += (time.perf_counter() - t1) * 1e3
        crop_labels.append(lab)
        crop_scores.append(sc)
    t0 = time.perf_counter()
    owner = nearest_owner(xy, members, centres) if rule == "nearest" else None
    lab_u, sc_u = stitch(len(used), members, crop_labels, crop_scores, rule, owner)
    labels = np.zeros(n, np.uint8)
    scores = np.full(n, np.nan, np.float32)
    labels[used], scores[used] = lab_u, sc_u
    timings["stitch"] = (time.perf_counter() - t0) * 1e3
    return Prediction(labels, scores, mode, len(members), timings)


def find_sites(scene: Scene, pred: Prediction, vehicle: Any, k: int = 5, cell: float = 0.5) -> list[Any]:
    """Landing sites on the predicted labels of the used points, in the scene's local x-y frame."""
    from lzbench.sites import select_sites

    xyz = np.asarray(scene.cloud.xyz[scene.used], np.float64)
    return select_sites(xyz, pred.labels[scene.used], vehicle, cell=cell, k=k)


# ---- output -----------------------------------------------------------------------------------------
def output_paths(scene: Scene, out: Path, formats: list[str]) -> dict[str, Path]:
    """Where each format of one input goes; the run summary is always written (NAME.predict.json)."""
    paths: dict[str, Path] = {}
    for fmt in formats:
        if fmt == "las":
            suffix = scene.path.suffix.lower() if scene.kind == "las" else ".laz"
            paths["las"] = out / f"{scene.name}{suffix}"
        elif fmt == "ply":
            paths["ply"] = out / f"{scene.name}.ply"
        elif fmt == "label":
            # a sequence's predictions keep the SemanticKITTI layout: one .label per scan
            paths["label"] = out / scene.name if scene.frames is not None else out / f"{scene.name}.label"
        elif fmt == "geojson":
            paths["geojson"] = out / f"{scene.name}.sites.geojson"
    paths["summary"] = out / f"{scene.name}.predict.json"
    return paths


def label_rgb(labels: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 RGB of each internal label, from the label YAML's color_map (stored BGR)."""
    from lzbench.labels import LabelSchema

    schema = LabelSchema.default()
    lut = np.zeros((3, 3), np.uint8)
    for internal in (UNLABELED, LZ, NON_LZ):
        disk = int(schema.to_disk(np.array([internal]))[0])
        lut[internal] = np.asarray(schema.color_map.get(disk, [0, 0, 0]), np.uint8)[::-1]
    return lut[np.asarray(labels, np.int64)]


def _write_las_points(path: Path, scene: Scene, pred: Prediction) -> None:
    """A new LAS 1.4 file for an input that is not LAS: world xyz, intensity, lz_label, lz_score."""
    import laspy

    from lzbench.fsutil import atomic_path
    from lzbench.io.las import LAS_INTENSITY_MAX, PREDICTION_DIMS

    world = np.asarray(scene.cloud.xyz, np.float64) + scene.cloud.origin
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([0.001] * 3)
    header.offsets = np.floor(world.min(axis=0))
    header.add_extra_dims([laspy.ExtraBytesParams(name, kind, description=doc) for name, kind, doc in PREDICTION_DIMS])
    if scene.crs is not None and scene.crs.wkt:
        header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(scene.crs.wkt))
    las = laspy.LasData(header)
    las.x, las.y, las.z = world[:, 0], world[:, 1], world[:, 2]
    if scene.cloud.intensity is not None:  # [0, 1] back to LAS's 16-bit range
        las.intensity = np.round(np.clip(scene.cloud.intensity, 0, 1) * LAS_INTENSITY_MAX).astype(np.uint16)
    las["lz_label"] = pred.labels
    las["lz_score"] = pred.scores
    with atomic_path(path) as tmp:
        real_tmp = tmp.with_name(tmp.name + path.suffix)  # laspy picks LAZ from the suffix
        try:
            las.write(str(real_tmp))
            real_tmp.replace(tmp)
        finally:
            if real_tmp.exists():
                real_tmp.unlink()


def write_outputs(scene: Scene, pred: Prediction, paths: dict[str, Path], summary: dict[str, Any]) -> float:
    """Write every requested output (atomically) and the summary; returns the milliseconds it took."""
    from lzbench.fsutil import atomic_dir, write_json

    t0 = time.perf_counter()
    for fmt, path in paths.items():
        if fmt == "las":
            if scene.kind == "las":
                from lzbench.io.las import write_las_predictions

                write_las_predictions(scene.path, path, pred.labels, pred.scores)
            else:
                _write_las_points(path, scene, pred)
        elif fmt == "ply":
            from lzbench.io.pointfiles import write_ply_predictions

            world = np.asarray(scene.cloud.xyz, np.float64) + scene.cloud.origin
            write_ply_predictions(path, world, pred.labels, pred.scores, label_rgb(pred.labels), scene.cloud.intensity)
        elif fmt == "label":
            from lzbench.io.semantickitti import write_label, write_predictions

            if scene.frames is not None and scene.starts is not None:
                with atomic_dir(path, replace=True) as tmp:
                    for f, a, b in zip(scene.frames, scene.starts[:-1], scene.starts[1:]):
                        write_predictions(tmp, f.index, pred.labels[a:b])
            else:
                write_label(path, pred.labels)
        elif fmt == "geojson":
            from lzbench.sites import sites_geojson

            urn = scene.crs.urn() if scene.crs is not None else None
            extra = {"source": str(scene.path)}
            write_json(path, sites_geojson(pred.sites, scene.cloud.origin[:2].tolist(), urn, properties=extra))
    ms = (time.perf_counter() - t0) * 1e3
    write_json(paths["summary"], {**summary, "timings_ms": {**summary.get("timings_ms", {}), "write": ms}})
    return ms


def summary_record(scene: Scene, pred: Prediction, model: Model, rule: str, coverage: int) -> dict[str, Any]:
    """What NAME.predict.json records: input, model, pipeline, counts, sites (input coordinates)."""
    ox, oy = float(scene.cloud.origin[0]), float(scene.cloud.origin[1])
    sites = []
    for s in pred.sites:
        d = s.as_dict()
        d["centre"] = [d["centre"][0] + ox, d["centre"][1] + oy]
        sites.append(d)
    return {
        "input": str(scene.path),
        "kind": scene.kind,
        "points": len(scene),
        "points_used": int(len(scene.used)),
        "points_scored": int(np.isfinite(pred.scores).sum()),
        "crs": None if scene.crs is None else {"epsg": scene.crs.epsg, "name": scene.crs.name},
        "method": model.method.name,
        "config": model.method.config(),
        "model": model.source,
        "checkpoint": None if model.checkpoint is None else str(model.checkpoint),
        "trained_on": model.trained_on,
        "data": None if model.data is None else str(model.data),
        "mode": pred.mode,
        "crops": pred.crops,
        "crop_size_m": model.scale.crop_size_m,
        "overlap_rule": rule,
        "tile_coverage": coverage,
        "score_source": score_source(model.method),
        "labels": pred.counts(),
        "sites": sites,
        "timings_ms": {"read+map": scene.read_ms, **pred.timings_ms},
    }
