"""Generate a preset's SemanticKITTI tree: scenes, flights, ray casting, returns, ground truth.

    sequences/NN/velodyne/*.bin   float32 x y z intensity, sensor frame at each point's firing time
                                  (as the sensor reports it: not motion compensated)
    sequences/NN/labels/*.label   0 / 44 / 70 (lzbench.labels): LZ 44, non-LZ 70
    sequences/NN/times/*.bin      float64 seconds from the scan start, per point
    sequences/NN/rings/*.bin      uint16 VLP-16 ring (by elevation), Avia line, or ALS return number
    sequences/NN/materials/*.bin  uint8 material id (legend in dataset.json)
    sequences/NN/poses.txt        sensor-to-world pose at each scan start (KITTI 3 x 4 rows)
    sequences/NN/times.txt        scan start times (s)
    dataset.json, labels.yaml, preview.png (with --preview)
    generation-timing.json        {"seconds": ...}: the one file that differs between two runs

`generate(..., sensor=NAME)` writes the preset with each part's sensor swapped
(lzbench.sim.presets.with_sensor: the sensor swap of `lzbench sweep`); its dataset.json then says
`"sensor_swap": NAME`, the one key a swapped tree adds (without `sensor` nothing changes).

Sequences are numbered train parts first, then the same parts again over new terrain for
validation. Each sequence sits at its own world offset (5 km apart in x), so maps of several
sequences never overlap. Everything is a function of (preset, scale, seed): each scene and each
scan draws from its own seeded generator, so the same preset, scale, seed and options give
byte-identical files: every file of the tree except `generation-timing.json` (TIMING_FILE), which
holds the wall-clock seconds the generation took and is the one file that is not deterministic.
No file records a date, a host or an absolute path.
The tree is written into a temporary sibling folder and renamed into place at the end, so an
interrupted generation never leaves a half tree behind.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from lzbench.errors import DataError, OutputExistsError, UnknownNameError
from lzbench.fsutil import atomic_dir, write_json, write_text
from lzbench.io.semantickitti import write_frame, write_label_config, write_poses
from lzbench.labels import LabelSchema
from lzbench.progress import progress_bar
from lzbench.scales import get_scale
from lzbench.sim import flight as fl
from lzbench.sim.groundtruth import LabelRule, label_points, lz_grid
from lzbench.sim.materials import legend
from lzbench.sim.presets import PRESETS, Part, Preset, with_sensor
from lzbench.sim.randomise import Draw, apply_terrain
from lzbench.sim.raycast import Heightfield
from lzbench.sim.returns import respond
from lzbench.sim.scene import Scene
from lzbench.sim.sensors import ALSScanner, SensorBase, make_sensor
from lzbench.types import LZ, PointCloud

GENERATOR_VERSION = "1.1"  # 1.1: lighthouse snow drawn by share (layouts.SNOW_SHARE)
SEQUENCE_SPACING_M = 5000.0
RAYS_PER_BATCH = 240_000
# The generation's wall-clock time: kept apart from dataset.json (and named for what it is) so that
# every other file of the tree is a pure function of (preset, scale, seed, options).
TIMING_FILE = "generation-timing.json"
# how each platform flies (lzbench.sim.flight.fly's keywords): a survey aircraft flies level, with
# its bank capped in the turns between lines; the multirotors and the helicopter use fly's defaults
PLATFORM_FLIGHT: dict[str, dict[str, float]] = {"aircraft": {"tilt_deg_per_mps": 0.0, "max_bank_deg": 20.0}}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise UnknownNameError("preset", name, sorted(PRESETS))
    return PRESETS[name]


@dataclass
class SequencePlan:
    index: int
    split: str
    part: Part
    part_index: int
    sensor: SensorBase
    n_scans: int
    seed_key: tuple[int, ...]
    draw: Draw | None = None  # the flight's domain-randomised settings (randomised presets only)

    @property
    def name(self) -> str:
        return f"{self.index:02d}"


def plan(preset: Preset, scale: str, seed: int, scans: int | None = None) -> list[SequencePlan]:
    """The sequences of a preset: train parts, then the same parts over new terrain for val.
    `scans` overrides the scale's scans per sequence (tests, quick looks)."""
    get_scale(scale)
    out = []
    for s_i, split in enumerate(("train", "val")):
        for p_i, part in enumerate(preset.parts):
            idx = s_i * len(preset.parts) + p_i
            key = (int(seed), zlib.crc32(preset.name.encode()), zlib.crc32(part.name.encode()), s_i)
            sensor = make_sensor(part.sensor, **part.sensor_overrides)
            draw = None
            if preset.randomise is not None:
                draw = preset.randomise.draw(key)
                # the altitude stays within the range gate (0.8 of it), so every draw sees the ground
                altitude = min(part.altitude * draw.altitude_scale, 0.8 * sensor.max_range_m)
                part = replace(part, altitude=round(altitude, 3), speed=round(part.speed * draw.speed_scale, 3))
                sensor = replace(sensor, range_noise_m=round(draw.range_noise_m, 6))
            out.append(
                SequencePlan(idx, split, part, p_i, sensor, int(scans) if scans else part.scans[scale], key, draw)
            )
    return out


def horizontal_reach(part: Part, sensor: SensorBase) -> float:
    """How far from the track the sensor can see the ground (sizes the scene around the path)."""
    if isinstance(sensor, ALSScanner):
        return part.altitude * np.tan(np.radians(sensor.fov_deg / 2)) * 1.1 + 20
    if sensor.name == "avia":
        return part.altitude * np.tan(np.radians(max(sensor.fov_h_deg, sensor.fov_v_deg) / 2)) * 1.15 + 10
    r = sensor.max_range_m
    return float(np.sqrt(max(r * r - (part.altitude - 20) ** 2, 0.0))) + 10.0 if r > part.altitude else 20.0


def flight_path(part: Part, n_scans: int, period: float) -> np.ndarray:
    length = part.speed * (n_scans + 1) * period + 1.0
    if part.flight == "survey":
        return fl.survey_path((0.0, 0.0), part.heading_deg, part.line_length, part.line_spacing, length)
    if part.flight == "loop":
        radius = max(60.0, length / (2 * np.pi))
        return fl.loop_path((0.0, 0.0), radius, length, start_deg=-90.0)
    if part.flight == "line":
        return fl.line_path((0.0, 0.0), part.heading_deg, length)
    raise ValueError(f"unknown flight pattern {part.flight!r}")


@dataclass
class World:
    scene: Scene
    hf: Heightfield
    grid: np.ndarray
    trajectory: fl.Trajectory
    sensor: SensorBase
    rule: LabelRule
    ground_z: float
    draw: Draw | None = None


def build_world(preset: Preset, sp: SequencePlan) -> World:
    part, sensor = sp.part, sp.sensor
    rng = np.random.default_rng([*sp.seed_key, 1])
    path = flight_path(part, sp.n_scans, sensor.scan_period)
    # a swapped sensor on the native flight keeps the native sensor's scene (presets.with_sensor)
    sized_for = sensor if part.scene_sensor is None else make_sensor(part.scene_sensor[0], **part.scene_sensor[1])
    reach = horizontal_reach(part, sized_for)
    lo, hi = path.min(axis=0) - reach, path.max(axis=0) + reach
    if isinstance(sensor, ALSScanner):
        # km-sized ALS scenes: vertex counts the FFT is fast at (a prime count made the terrain
        # noise take seconds); the three drone presets keep their sizes (and their data)
        from scipy.fft import next_fast_len

        for a in range(2):
            n = next_fast_len(int(round((hi[a] - lo[a]) / part.res)) + 1)
            hi[a] = lo[a] + (n - 1) * part.res
    size = hi - lo
    path_local = path - lo
    origin = (sp.index * SEQUENCE_SPACING_M + lo[0], lo[1], 0.0)
    scene = Scene.flat(float(size[0]), float(size[1]), part.res, origin=origin, name=part.name)
    part.layout(scene, path_local, rng)
    if sp.draw is not None:
        apply_terrain(scene, sp.draw, sp.seed_key)
    ground_z = float(np.median(scene.sample_ground(path_local[:, 0], path_local[:, 1])))
    traj = fl.fly(
        path_local,
        part.altitude,
        part.speed,
        sp.n_scans,
        sensor.scan_period,
        ground_z=ground_z,
        **PLATFORM_FLIGHT.get(part.platform, {}),
    )
    return World(
        scene=scene,
        hf=Heightfield(scene.height, scene.res),
        grid=lz_grid(scene, preset.label_rule),
        trajectory=traj,
        sensor=sensor,
        rule=preset.label_rule,
        ground_z=ground_z,
        draw=sp.draw,
    )


@dataclass
class SimScan:
    cloud: PointCloud  # sensor frame at firing time, with labels, materials, time, ring
    world: np.ndarray  # (N, 3) float64 true world positions (for previews and tests)
    pose: np.ndarray  # (4, 4) sensor-to-world at the scan start


def simulate(world: World, seed_key: tuple[int, ...], progress: bool = False) -> Iterator[SimScan]:
    """Scans of one sequence, in order. Rays of several scans are cast together (one batch)."""
    sensor, traj, scene = world.sensor, world.trajectory, world.scene
    mount = sensor.mount
    lever = np.array([0.0, 0.0, -0.2])
    n_scans = len(traj) - 1
    poses = traj.sensor_poses(mount, lever)
    template = sensor.firings(0.0) if sensor.name == "vlp16" else None
    per_scan = len(template) if template is not None else 24_000
    if isinstance(sensor, ALSScanner):
        per_scan = sensor.rays_per_scan
    per_batch = max(1, RAYS_PER_BATCH // per_scan)
    dr = world.draw
    settings = (
        {}
        if dr is None
        else {
            "reflectance": dr.reflectance(),
            "dropout": dr.dropout,
            "intensity_gain": dr.intensity_gain,
            "intensity_offset": dr.intensity_offset,
        }
    )
    by_return = getattr(sensor, "ring_is_return_number", False)
    bar = progress_bar(total=n_scans, desc=f"  {scene.name}", unit="scan", leave=False, enabled=progress)
    for b0 in range(0, n_scans, per_batch):
        scans = range(b0, min(b0 + per_batch, n_scans))
        firings = [template if template is not None else sensor.firings(traj.times[s]) for s in scans]
        o_parts, d_parts = [], []
        for s, f in zip(scans, firings):
            frac = f.time / (traj.times[s + 1] - traj.times[s])
            d_parts.append(traj.rotate_in_scan(s, frac, f.direction @ mount.T))
            pos = traj.positions[s] + frac[:, None] * (traj.positions[s + 1] - traj.positions[s])
            o_parts.append(pos + traj.rotate_in_scan(s, frac, f.origin @ mount.T + lever))
        o, d = np.concatenate(o_parts), np.concatenate(d_parts)
        hits = world.hf.cast(o, d, sensor.max_range_m)
        start = 0
        for s, f in zip(scans, firings):
            sl = slice(start, start + len(f))
            start += len(f)
            rng = np.random.default_rng([*seed_key, 2, s])
            ret = respond(scene, world.hf, sensor, o[sl], d[sl], hits.t[sl], rng, **settings)
            xyz = (ret.range[:, None] * f.direction[ret.firing] + f.origin[ret.firing]).astype(np.float32)
            labels = label_points(scene, world.grid, ret.world[:, 0], ret.world[:, 1], ret.material)
            cloud = PointCloud(
                xyz=xyz,
                intensity=ret.intensity,
                time=f.time[ret.firing].astype(np.float64),
                ring=ret.return_number if by_return else f.channel[ret.firing].astype(np.uint16),
                labels=labels,
                materials=ret.material,
            )
            world_xyz = ret.world + scene.origin
            pose = poses[s].copy()
            pose[:3, 3] += scene.origin
            bar.update(1)
            yield SimScan(cloud=cloud, world=world_xyz, pose=pose)
    bar.close()


def generate(
    preset_name: str,
    scale: str,
    seed: int,
    out: str | Path,
    force: bool = False,
    progress: bool = True,
    pose_noise: bool = False,
    preview: bool = False,
    scans: int | None = None,
    sensor: str | None = None,
) -> Path:
    """Write the preset's tree to `out` (atomically: a temporary sibling renamed at the end).
    `scans` overrides the scans per sequence (the scale's numbers otherwise); `sensor` swaps each
    part's sensor (lzbench.sim.presets.with_sensor) and records `"sensor_swap"` in dataset.json."""
    preset = get_preset(preset_name)
    if sensor is not None:
        preset = with_sensor(preset, sensor)  # an unknown sensor fails before anything is written
    out = Path(out)
    if out.exists() and not force:
        raise OutputExistsError(f"{out} exists; use --force to replace it")
    t0 = time.perf_counter()
    with atomic_dir(out, replace=force) as tmp:
        info = _write_tree(preset, scale, int(seed), tmp, progress, pose_noise, preview, scans, sensor)
        info["seconds"] = round(time.perf_counter() - t0, 2)
        write_json(tmp / TIMING_FILE, {"seconds": info["seconds"]})
    return out


def _write_tree(
    preset: Preset,
    scale: str,
    seed: int,
    root: Path,
    progress: bool,
    pose_noise: bool,
    preview: bool,
    scans: int | None = None,
    sensor: str | None = None,
) -> dict:
    schema = LabelSchema.default()
    plans = plan(preset, scale, seed, scans)
    sequences = {}
    used_materials: set[int] = set()
    totals = np.zeros(2, np.int64)
    preview_data = None
    for sp in plans:
        world = build_world(preset, sp)
        seq_dir = root / "sequences" / sp.name
        (seq_dir / "velodyne").mkdir(parents=True, exist_ok=True)
        poses, n_pts, n_lz = [], 0, 0
        counts = np.zeros(256, np.int64)
        keep_preview = []
        for i, scan in enumerate(simulate(world, sp.seed_key, progress)):
            write_frame(seq_dir, i, scan.cloud, schema)
            poses.append(scan.pose)
            n_pts += len(scan.cloud)
            n_lz += int((scan.cloud.labels == LZ).sum())
            counts += np.bincount(scan.cloud.materials, minlength=256)
            if preview and sp.index == 0:
                keep_preview.append((scan.world, scan.cloud.intensity, scan.cloud.materials, scan.cloud.labels))
        poses = np.asarray(poses)
        if len(poses) == 0:
            raise DataError(seq_dir, "no scans were simulated")
        if pose_noise or sp.draw is not None:
            drift = sp.draw.pose_noise() if sp.draw is not None else {}
            poses = fl.apply_pose_noise(poses, np.random.default_rng([*sp.seed_key, 3]), **drift)
        write_poses(seq_dir / "poses.txt", poses)
        write_text(seq_dir / "times.txt", "".join(f"{t:.6e}\n" for t in world.trajectory.times[:-1]))
        used_materials |= set(np.flatnonzero(counts).tolist())
        totals += (n_pts, n_lz)
        sequences[sp.name] = {
            "part": sp.part.name,
            "split": sp.split,
            "description": sp.part.description,
            "platform": sp.part.platform,
            "sensor": sp.sensor.describe(),
            "altitude_m": sp.part.altitude,
            "speed_mps": sp.part.speed,
            "flight": sp.part.flight,
            "scans": int(len(poses)),
            "points": int(n_pts),
            "lz_share": round(n_lz / max(n_pts, 1), 4),
            "world_origin": [float(v) for v in world.scene.origin],
            "scene_size_m": [round(v, 2) for v in world.scene.size],
            "scene_res_m": world.scene.res,
            "material_points": {str(m): int(counts[m]) for m in np.flatnonzero(counts)},
        }
        if sp.draw is not None:
            sequences[sp.name]["randomisation"] = sp.draw.describe()
        if keep_preview:
            preview_data = [np.concatenate(a) for a in zip(*keep_preview)]
    splits = {s: [n for n, v in sequences.items() if v["split"] == s] for s in ("train", "val")}
    first = plans[0].sensor
    info = {
        "name": preset.name,
        "preset": preset.name,
        "kind": "synthetic",
        "description": preset.description,
        "scale": scale,
        "seed": seed,
        "generator_version": GENERATOR_VERSION,
        "splits": splits,
        "scans_override": scans,
        "materials": legend(),
        "materials_present": sorted(int(m) for m in used_materials),
        "sensor": first.describe(),
        "label_rule": preset.label_rule.describe(),
        "pose_noise": bool(pose_noise or preset.randomise is not None),
        "points": int(totals[0]),
        "lz_share": round(float(totals[1]) / max(int(totals[0]), 1), 4),
        "sequences": sequences,
    }
    # keys only the new presets have (the three original cards stay exactly as they were)
    if preset.randomise is not None:
        info["randomisation"] = {
            "ranges": preset.randomise.describe(),
            "text": "each sequence's draw is in sequences.NN.randomisation (lzbench.sim.randomise)",
        }
    if isinstance(first, ALSScanner):
        # the common scale of imports (docs/interop.md): [0, 1] as 8-bit reflectivity / 255, here by a
        # fixed divisor: 1.0 is a 100 % diffuse target at each part's reference range (its altitude)
        info["intensity"] = {
            "scale": "lzbench-reflectivity-v1",
            "mode": "fixed",
            "source": "als-16bit-sim",
            "mapping": (
                f"clip(DN / {first.intensity_full_scale_dn}, 0, 1), DN the simulated uint16 amplitude, "
                f"{first.intensity_full_scale_dn} for a 100 % diffuse target at the reference range"
            ),
            "divisor": first.intensity_full_scale_dn,
            "reference_range_m": {sp.name: sp.sensor.intensity_ref_range_m for sp in plans},  # type: ignore[attr-defined]
        }
        info["rings"] = "return number (1 = first return of the pulse)"
    if sensor is not None:
        info["sensor_swap"] = sensor  # only a swapped tree has it (the native cards stay as they were)
    write_json(root / "dataset.json", info)
    write_label_config(root, schema, splits)  # with split:, for semantic-kitti-api
    if preview_data is not None:
        from lzbench.sim.preview import preview_png

        preview_png(root / "preview.png", *preview_data, title=f"{preset.name} ({scale}, seed {seed}), sequence 00")
    return info
