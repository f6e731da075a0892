"""One definition of a landing zone on both sides (lzbench.pipeline.lzrule): the synthetic ground truth
(lzbench.sim.groundtruth) and the ASPRS import rule (lzbench.io.asprs.AsprsLabelRule) applied to a
synthetic map whose materials are mapped to ASPRS classes (lzbench.sim.asprs) agree on at least 95 %
of the points (docs/synthetic-world.md)."""

from __future__ import annotations

import numpy as np
import pytest

from lzbench.pipeline.lzrule import LabelRule, point_lz_labels
from lzbench.sim import scene as sc
from lzbench.sim.asprs import ASPRS_CLASS, asprs_classes, window_labels
from lzbench.sim.generate import generate, get_preset
from lzbench.sim.groundtruth import label_points, lz_grid
from lzbench.sim.materials import MATERIALS, mid
from lzbench.types import LZ, NON_LZ

SCANS = 8  # per sequence: train maps of 70,000-190,000 points


def test_every_material_has_an_asprs_class_and_landable_ones_are_ground():
    assert set(ASPRS_CLASS) == {m.name for m in MATERIALS}
    for m in MATERIALS:
        if m.landable:
            assert ASPRS_CLASS[m.name] == 2, m.name
    ids = np.array([mid("grass"), mid("road"), mid("water_calm"), mid("tree"), mid("roof_flat"), mid("vehicle")])
    assert asprs_classes(ids).tolist() == [2, 11, 9, 5, 6, 1]


def _grid_points(scene: sc.Scene, step: float = 0.25):
    """A dense, noise-free point sample of the scene's surface (x, y, z) and its materials."""
    ys, xs = np.mgrid[0 : scene.size[1] : step, 0 : scene.size[0] : step]
    x, y = xs.ravel(), ys.ravel()
    return np.column_stack([x, y, scene.sample_height(x, y)]), scene.material_at(x, y)


def test_point_rule_is_the_grid_rule_on_an_exact_sample():
    """On noise-free points of a known scene, the point rule gives the grid rule's labels."""
    rng = np.random.default_rng(4)
    s = sc.Scene.flat(80, 80, 0.25)
    s.height += sc.smooth_noise(s.shape, 0.25, 20, 0.3, rng)
    s.ground[:] = s.height
    sc.add_building(s, 25, 25, 14, 10, 0.0, 6.0)
    sc.raise_box(s, 55, 55, 4.6, 1.8, 0.3, 1.6, "vehicle")
    sc.paint_rect(s, 60, 20, 30, 8, 0.0, "water_calm")
    rule = LabelRule()
    xyz, mats = _grid_points(s)
    truth = label_points(s, lz_grid(s, rule), xyz[:, 0], xyz[:, 1], mats)
    got = point_lz_labels(xyz, asprs_classes(mats) == 2, rule, cell=0.25)
    # the scene's own plane fit is exact only a half window inside its edge (scenes extend beyond
    # every sensor's reach): compare away from it
    inner = np.all((xyz[:, :2] > 5) & (xyz[:, :2] < 75), axis=1)
    truth, got = truth[inner], got[inner]
    assert (truth == LZ).mean() > 0.4 and (truth == NON_LZ).mean() > 0.1
    assert (got == truth).mean() > 0.99
    # sparse windows are unknown, not safe
    lone = point_lz_labels(xyz[::400], np.ones(len(xyz[::400]), bool), rule, cell=0.5, min_points=15)
    assert (lone == 0).all()
    # a far outlier is refused with the file's name, not answered with a grid of 10^12 cells
    from lzbench.errors import DataError

    far = np.vstack([xyz[:1000], [[4e5, 4e5, 0.0]]])
    with pytest.raises(DataError, match="tile.laz"):
        point_lz_labels(far, np.ones(len(far), bool), rule, source="tile.laz")


def test_obstacles_keep_their_clearance_stray_ground_points_do_not():
    ys, xs = np.mgrid[0:40:0.25, 0:40:0.25]
    xyz = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    classes = np.full(len(xyz), 2, np.uint8)
    near = lambda c: np.hypot(xyz[:, 0] - c[0], xyz[:, 1] - c[1])  # noqa: E731
    # an unassigned point lying on the ground at (10, 20); a car-high unassigned point at (30, 20)
    stray, car = int(np.argmin(near((10, 20)))), int(np.argmin(near((30, 20))))
    classes[[stray, car]] = 1
    xyz[car, 2] = 1.5
    got = window_labels(xyz, classes, LabelRule())
    inner = np.all((xyz[:, :2] > 4) & (xyz[:, :2] < 36), axis=1)
    assert got[stray] == NON_LZ and got[car] == NON_LZ
    # within the clearance of the raised point (1.5 m, measured between 0.5 m cells: less half a
    # cell diagonal, 0.35 m, for a point at a cell's corner)
    ring = inner & (near((30, 20)) > 0.5) & (near((30, 20)) < 1.5 - 0.5 * np.sqrt(0.5))
    assert ring.any() and np.all(got[ring] == NON_LZ)
    assert np.all(got[inner & (near((10, 20)) > 0.1) & (near((30, 20)) > 5)] == LZ)
    # water is an obstacle at ground level
    classes[stray] = 9
    got = window_labels(xyz, classes, LabelRule())
    assert np.all(got[inner & (near((10, 20)) < 1.5 - 0.5 * np.sqrt(0.5))] == NON_LZ)


def _train_map(preset: str, tmp_path):
    from lzbench.pipeline.mapping import build_map
    from lzbench.registry import create_dataset

    root = generate(preset, "smoke", 0, tmp_path / preset, progress=False, scans=SCANS)
    ds = create_dataset(preset, root=root, scale="smoke")
    for seq in ds.sequences("train"):
        pc = build_map(seq.frames()).points()
        yield seq.path.name, pc.xyz - pc.xyz.min(axis=0), pc.materials, pc.labels


@pytest.mark.slow
@pytest.mark.parametrize(
    "preset", ["holyrood-paradise-sim", "lighthouse-bell412-sim", "hkairport-amtown-sim", "als-survey-sim"]
)
def test_import_rule_agrees_with_the_synthetic_ground_truth(preset, tmp_path):
    """The simulated, noisy map of each preset's training flights, its materials as ASPRS classes,
    labelled by the ASPRS classes with the synthetic rule's geometry: >= 95 % of the preset's points
    agree with the ground truth, and >= 85 % in every sequence: the VLP-16 at 168 m (Bell412-6,
    0.875) leaves windows too sparse to judge (unknown, hence non-LZ, where the truth knows the
    surface) and hardly ever hits the thin fences and poles that make their surroundings non-LZ."""
    rule = get_preset(preset).label_rule
    agree = total = 0
    for name, xyz, mats, truth in _train_map(preset, tmp_path):
        got = window_labels(xyz, asprs_classes(mats), rule)
        share = float((got == truth).mean())
        assert share >= 0.85, (name, share)
        agree += int((got == truth).sum())
        total += len(truth)
    assert agree / total >= 0.95, agree / total


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["holyrood-paradise-sim", "als-survey-sim"])
def test_asprs_rule_defaults_agree_with_the_synthetic_ground_truth(preset, tmp_path):
    """`AsprsLabelRule()` as an import uses it, on the presets whose limits are the defaults (5 deg):
    the same >= 95 % agreement as `window_labels` (it is the same labelling)."""
    from lzbench.io.asprs import AsprsLabelRule

    assert get_preset(preset).label_rule == LabelRule()  # the defaults are these presets' rule
    agree = total = 0
    for name, xyz, mats, truth in _train_map(preset, tmp_path):
        got = AsprsLabelRule().apply(xyz, asprs_classes(mats))
        np.testing.assert_array_equal(got, window_labels(xyz, asprs_classes(mats), LabelRule()))
        assert (got == truth).mean() >= 0.95, name
        agree += int((got == truth).sum())
        total += len(truth)
    assert agree / total >= 0.95, agree / total
