"""The ALS scanner's nadir range image (lzbench.pipeline.spherical, sensor "als") on generated
als-survey-sim scans, and the two raw-scan methods on it (issue 14 items 5 and 7)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lzbench.cli import main
from lzbench.pipeline.spherical import project_spherical, sensor_option, sensor_settings
from lzbench.registry import create_dataset, create_method, get_method_class
from lzbench.sim.sensors import ALSScanner
from lzbench.types import LZ, NON_LZ, PointCloud

RAW_SCAN_METHODS = ("cenet-spherical", "fidnet")


def mirror_sweep(n_pulses: int = 10_000, altitude: float = 400.0) -> PointCloud:
    """One 0.1 s frame of the ALS mirror over flat ground `altitude` below, in firing order."""
    f = ALSScanner().firings(0.0)
    a = np.arctan2(f.direction[:, 1], -f.direction[:, 2])[:n_pulses]
    r = altitude / np.cos(a)
    xyz = (r[:, None] * f.direction[:n_pulses]).astype(np.float32)
    labels = np.where(np.arange(n_pulses) % 2 == 0, LZ, NON_LZ).astype(np.uint8)
    return PointCloud(xyz=xyz, intensity=np.full(n_pulses, 0.3, np.float32), time=f.time[:n_pulses], labels=labels)


@pytest.mark.parametrize("name", RAW_SCAN_METHODS)
def test_raw_scan_methods_take_the_nadir_image_of_an_als_card(name):
    card = {"sensor": {"name": "als", "fov_deg": 40.0, "mirror_hz": 40.0}}
    options = get_method_class(name).options_for_dataset(card)
    assert options["sensor"] == "als"
    # FiDNet's default KITTI statistics are far off an airborne scan: an ALS card asks for the split's
    assert options.get("norm") == ("train" if name == "fidnet" else None)
    assert "norm" not in get_method_class(name).options_for_dataset({"sensor": {"name": "vlp16"}})
    if name == "cenet-spherical":  # a nadir scan has x = 0: no z-rotation or x shift in training
        assert options["augment"] == {"p_rotate": 0.0, "translate_x": [0.0, 0.0]}
        assert "augment" not in get_method_class(name).options_for_dataset({"sensor": {"name": "vlp16"}})
    method = create_method(name, scale="smoke", seed=0, **options)
    cloud = mirror_sweep()
    proj = method.prepare(cloud)["proj"]
    h, w = proj.shape
    # cenet-spherical's smoke preset narrows a wide image by W_div 8, FiDNet keeps its size
    assert (h, w) == ((8, 160) if name == "cenet-spherical" else (8, 1280))
    # the whole sweep lands in the image: every scan line a row, the swath edge to edge
    assert set(np.unique(proj.py)) == set(range(8)) and proj.px.min() == 0 and proj.px.max() == w - 1
    # W / 8 = 160 columns hold 8 pulses each; at 1280 each pulse keeps a pixel of its own
    assert proj.mask.sum() == (h * w if w == 160 else len(cloud))
    labels = method.predict(cloud)
    assert labels.shape == (len(cloud),) and set(np.unique(labels)) <= {LZ, NON_LZ}


def test_an_als_scan_was_a_sliver_of_the_vlp16_image():
    """The bug this image fixes: the VLP-16 default put a downward scan in its bottom row."""
    cloud = mirror_sweep()
    vlp = project_spherical(cloud.xyz, cloud.intensity, **sensor_settings("vlp16"))
    assert np.all(vlp.py == 15) and vlp.mask.sum() <= 2 * 114  # +-20 deg of 360 -> 228 columns
    als = project_spherical(cloud.xyz, cloud.intensity, **sensor_settings("als"))
    assert als.mask.sum() == len(cloud)  # one pulse, one pixel


@pytest.fixture(scope="module")
def als_tree():
    ds = create_dataset("als-survey-sim", scale="smoke", seed=0, scans=4)
    ds.ensure_ready(progress=False)
    return ds


@pytest.mark.slow
def test_generated_als_scans_fill_their_own_pixels(als_tree):
    card = als_tree.card()
    assert sensor_option(card) == {"sensor": "als"}
    sensor = card["sensor"]
    lines_per_s = 2 * sensor["mirror_hz"]
    s = sensor_settings("als")
    assert s["H"] == round(lines_per_s / sensor["frame_rate_hz"]) and s["fov_h"] == sensor["fov_deg"]
    own, pulses_kept, on_line, n = [], [], [], 0
    for split in ("train", "val"):
        for seq in als_tree.sequences(split):
            for i in range(len(seq)):
                c = seq.cloud(i)
                n += len(c)
                # in the sensor frame at each pulse's firing: no along-track extent at all
                assert np.all(c.xyz[:, 0] == 0)
                proj = project_spherical(c.xyz, c.intensity, **s)
                won = np.zeros(len(c), bool)
                won[proj.idx[proj.mask]] = True
                own.append(won.mean())
                _, pulse = np.unique(c.time, return_inverse=True)
                has = np.zeros(pulse.max() + 1, bool)
                has[pulse[won]] = True
                pulses_kept.append(has.mean())
                on_line.append(np.mean(proj.py == np.floor(c.time * lines_per_s + 1e-9)))
                assert c.ring.max() > 1 or won.all()  # a pixel is lost only to another return of its pulse
    assert n > 30_000
    # measured: 91 % of the points (96-97 % town, 82-90 % wooded farmland), every pulse, 99.9 % on their line
    assert np.mean(own) > 0.85 and min(own) > 0.7
    assert min(pulses_kept) > 0.999
    assert min(on_line) > 0.998


@pytest.mark.slow
def test_run_scores_both_raw_scan_methods_on_the_als_preset(als_tree, tmp_path):
    out = tmp_path / "run"
    argv = ["run", "--scale", "smoke", "--datasets", f"als-survey-sim:{als_tree.root}", "--methods"]
    argv += [",".join(RAW_SCAN_METHODS), "--backend", "torch", "--out", str(out), "--no-progress"]
    argv += ["--set", "cenet-spherical.epochs=2", "--set", "fidnet.epochs=2", "--threads", "1"]
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    runs = {r["method"]: r for r in doc["runs"]}
    assert set(runs) == set(RAW_SCAN_METHODS) and not doc.get("skipped")
    for name, rec in runs.items():
        assert rec["status"] == "ok" and rec["config"]["sensor"] == "als", name
        m = rec["metrics"]
        conf = np.array(m["confusion"])
        # both classes are present in the scored points, every point is predicted LZ or non-LZ
        assert conf[LZ].sum() > 0 and conf[NON_LZ].sum() > 0 and conf[:, 0].sum() == 0
        assert m["points"] == conf.sum() > 10_000 and 0 <= m["miou"] <= 1
    assert (runs["fidnet"]["config"]["H"], runs["fidnet"]["config"]["W"]) == (8, 1280)
    assert runs["fidnet"]["config"]["norm"] == "train"
