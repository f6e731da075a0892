"""`lzbench predict`: a LAZ with a CRS round-trips with every field kept, plus lz_label and lz_score."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lzbench.cli import main
from lzbench.errors import DataError
from lzbench.io.las import las_crs
from lzbench.types import LZ, NON_LZ, UNLABELED

DATA = Path(__file__).parent / "data"
# a minimal WKT of Lambert-93 (the CRS of the IGN tiles), enough for the outermost EPSG id
WKT_2154 = (
    'PROJCS["RGF93 v1 / Lambert-93",GEOGCS["RGF93 v1",DATUM["Reseau_Geodesique_Francais_1993_v1",'
    'SPHEROID["GRS 1980",6378137,298.257222101]],PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],'
    'PROJECTION["Lambert_Conformal_Conic_2SP"],UNIT["metre",1,AUTHORITY["EPSG","9001"]],AUTHORITY["EPSG","2154"]]'
)
X0, Y0 = 770_000.0, 6_277_000.0


def _synthetic_laz(path: Path) -> dict[str, np.ndarray]:
    """60 x 60 m of flat ground (class 2) with a 10 m block of 8 m tall "trees" (class 5), point format
    6 with GPS time, returns, an extra dimension, a withheld point and the CRS as a WKT VLR."""
    import laspy

    rng = np.random.default_rng(0)
    v = np.arange(0.0, 60.0, 0.5)
    gx, gy = np.meshgrid(v, v)
    x, y = gx.ravel(), gy.ravel()
    z = 100.0 + rng.normal(0, 0.01, len(x))
    cls = np.full(len(x), 2, np.uint8)
    trees = (x >= 40) & (x < 50) & (y >= 40) & (y < 50)
    z[trees] += rng.uniform(0, 8, trees.sum())
    cls[trees] = 5
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array([X0, Y0, 0.0])
    header.add_extra_dims([laspy.ExtraBytesParams("reflectance", "float32")])
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(WKT_2154))
    header.global_encoding.wkt = True
    las = laspy.LasData(header)
    las.x, las.y, las.z = x + X0, y + Y0, z
    las.classification = cls
    las.intensity = rng.integers(100, 3000, len(x)).astype(np.uint16)
    las.gps_time = np.arange(len(x)) * 1e-5
    las.return_number = np.ones(len(x), np.uint8)
    las.number_of_returns = np.ones(len(x), np.uint8)
    las.point_source_id = np.full(len(x), 7, np.uint16)
    las["reflectance"] = rng.normal(0, 1, len(x)).astype(np.float32)
    withheld = np.zeros(len(x), bool)
    withheld[5] = True
    las.withheld = withheld
    las.write(str(path))
    return {"trees": trees, "withheld": withheld}


def _predict(*argv: str) -> int:
    return main(["predict", *argv, "--no-progress"])


@pytest.mark.slow
def test_a_laz_round_trips_with_every_field_the_crs_and_its_landing_sites(tmp_path):
    import laspy
    import plyfile

    src = tmp_path / "tile.laz"
    truth = _synthetic_laz(src)
    out = tmp_path / "P"
    assert (
        _predict(
            str(src), "--method", "scherer", "--out", str(out), "--format", "las,ply,label,geojson", "--sites", "m600"
        )
        == 0
    )
    a, b = laspy.read(str(src)), laspy.read(str(out / "tile.laz"))
    assert len(b.points) == len(a.points) == 14_400
    for dim in a.point_format.dimension_names:  # every original field, extra bytes included
        np.testing.assert_array_equal(np.asarray(a[dim]), np.asarray(b[dim]), err_msg=dim)
    np.testing.assert_array_equal(b.header.scales, a.header.scales)
    np.testing.assert_array_equal(b.header.offsets, a.header.offsets)
    assert {"reflectance", "lz_label", "lz_score"} <= set(b.point_format.extra_dimension_names)
    crs = las_crs(out / "tile.laz")
    assert crs is not None and crs.epsg == 2154 and crs.wkt == WKT_2154
    label, score = np.asarray(b["lz_label"]), np.asarray(b["lz_score"])
    # the withheld point is not given to the method; every other point gets one label and score
    assert label[truth["withheld"]].tolist() == [UNLABELED] and np.isnan(score[truth["withheld"]]).all()
    scored = ~truth["withheld"]
    assert set(np.unique(label[scored])) <= {LZ, NON_LZ} and np.isfinite(score[scored]).all()
    np.testing.assert_array_equal(score[scored] > 0.5, label[scored] == LZ)  # scherer's margin score (docs/predict.md)
    assert (label[truth["trees"]] == NON_LZ).mean() > 0.9  # the 8 m clutter is not landable
    far = scored & (np.hypot(np.asarray(a.x) - X0 - 15, np.asarray(a.y) - Y0 - 15) < 10)
    assert (label[far] == LZ).mean() > 0.9  # open flat ground is
    # GeoJSON: the sites as closed polygons in Lambert-93 metres, the CRS named
    geo = json.loads((out / "tile.sites.geojson").read_text())
    assert geo["type"] == "FeatureCollection" and geo["crs"]["properties"]["name"] == "urn:ogc:def:crs:EPSG::2154"
    assert [f["properties"]["rank"] for f in geo["features"]] == list(range(1, len(geo["features"]) + 1))
    assert len(geo["features"]) >= 1
    for f in geo["features"]:
        ring = np.array(f["geometry"]["coordinates"][0])
        assert f["geometry"]["type"] == "Polygon" and (ring[0] == ring[-1]).all() and len(ring) == 65
        c = np.array([f["properties"]["centre_x"], f["properties"]["centre_y"]])
        assert X0 <= c[0] <= X0 + 60 and Y0 <= c[1] <= Y0 + 60
        np.testing.assert_allclose(np.hypot(*(ring - c).T), f["properties"]["radius_m"])
        assert not (40 <= c[0] - X0 < 50 and 40 <= c[1] - Y0 < 50)  # never in the trees
    # PLY: world coordinates, the label colours of labels.yaml's color_map (stored BGR), the fields
    ply = plyfile.PlyData.read(str(out / "tile.ply"))["vertex"]
    assert ply.count == 14_400
    np.testing.assert_allclose(ply["x"], np.asarray(a.x), atol=1e-6)
    from lzbench.labels import LabelSchema

    bgr = LabelSchema.default().color_map
    rgb = np.column_stack([np.asarray(ply[c]) for c in ("red", "green", "blue")])
    for internal, disk in ((LZ, 44), (NON_LZ, 70), (UNLABELED, 0)):
        mine = np.asarray(ply["lz_label"]) == internal
        assert mine.any() and (rgb[mine] == np.asarray(bgr[disk])[::-1]).all()
    # SemanticKITTI .label: on-disk ids 44 / 70, one per point
    raw = np.fromfile(out / "tile.label", np.uint32)
    assert len(raw) == 14_400 and set(np.unique(raw[scored])) <= {44, 70}
    summary = json.loads((out / "tile.predict.json").read_text())
    assert summary["points"] == 14_400 and summary["points_used"] == 14_399 and summary["crs"]["epsg"] == 2154
    assert set(summary["timings_ms"]) >= {"read+map", "crop", "predict", "stitch", "sites", "write"}


def test_outputs_are_kept_unless_forced_and_an_input_is_never_replaced(tmp_path, capsys):
    src = tmp_path / "tile.laz"
    _synthetic_laz(src)
    out = tmp_path / "P"
    assert _predict(str(src), "--method", "scherer", "--out", str(out)) == 0
    before = (out / "tile.laz").stat().st_mtime_ns
    assert _predict(str(src), "--method", "scherer", "--out", str(out)) == 2
    assert "use --force" in capsys.readouterr().err and (out / "tile.laz").stat().st_mtime_ns == before
    assert _predict(str(src), "--method", "scherer", "--out", str(out), "--force") == 0
    assert _predict(str(src), "--method", "scherer", "--out", str(tmp_path), "--force") == 2
    assert "replace its own input" in capsys.readouterr().err
    assert _predict(str(tmp_path / "missing.laz"), "--method", "scherer", "--out", str(out)) == 2
    assert "missing.laz: no such file" in capsys.readouterr().err
    assert _predict(str(src), "--method", "cenet-ortho", "--out", str(out), "--force") == 2
    assert "--trained-on" in capsys.readouterr().err
    assert _predict(str(src), "--method", "scherer", "--out", str(out), "--format", "geojson") == 2
    assert "--sites" in capsys.readouterr().err


def test_the_real_tile_keeps_its_geokey_crs_and_point_count(tmp_path):
    import laspy

    src = DATA / "ign_lidarhd_77050_627755_suburban.laz"
    assert _predict(str(src), "--method", "scherer", "--out", str(tmp_path), "--tile-coverage", "2") == 0
    b = laspy.read(str(tmp_path / src.name))
    assert len(b.points) == 84_524 and las_crs(tmp_path / src.name).epsg == 2154
    assert set(np.unique(np.asarray(b["lz_label"]))) <= {LZ, NON_LZ}


def _tiny_cenet_checkpoint(path: Path):
    """A cenet-ortho at 1/8 width on 32 x 32 images, fitted for one epoch on two crops of the scene."""
    from lzbench.checkpoints import save_checkpoint
    from lzbench.registry import create_method
    from lzbench.types import PointCloud

    rng = np.random.default_rng(3)
    clouds = []
    for _ in range(3):
        xyz = rng.uniform([-50, -50, 0], [50, 50, 0.05], size=(4000, 3)).astype(np.float32)
        tall = (xyz[:, 0] > 20) & (xyz[:, 1] > 20)
        xyz[tall, 2] += 8
        labels = np.where(tall, NON_LZ, LZ).astype(np.uint8)
        clouds.append(PointCloud(xyz, intensity=rng.random(4000).astype(np.float32), labels=labels))
    m = create_method("cenet-ortho", scale="smoke", epochs=1, width=0.125, size=32, batch_size=2, augment=False)
    fit = m.fit(clouds[:2], clouds[2:], progress=False)
    blob = {
        "method": m.name,
        "config": m.config(),
        "init": {"scale": m.scale, "seed": m.seed, "options": m.options},
        "key": "test",
        "dataset": "synthetic-test",
        "fit": fit,
        "state": m.state_dict(),
    }
    save_checkpoint(path, blob)
    return m


@pytest.mark.slow
def test_a_checkpoint_predicts_each_tile_as_the_method_does(tmp_path):
    import laspy

    from lzbench.predict import crop_cloud, read_input

    src = tmp_path / "tile.laz"
    _synthetic_laz(src)
    ckpt = tmp_path / "tiny.pt"
    m = _tiny_cenet_checkpoint(ckpt)
    assert _predict(str(src), "--checkpoint", str(ckpt), "--out", str(tmp_path / "P")) == 0
    got = np.asarray(laspy.read(str(tmp_path / "P" / "tile.laz"))["lz_label"])
    scene = read_input(src)  # one 100 m tile holds the 60 m map: the method's labels for that crop
    xy = scene.cloud.xyz[scene.used, :2].astype(np.float64) + scene.cloud.origin[:2]
    centre = (xy.min(axis=0) + xy.max(axis=0)) / 2
    z0 = float(scene.cloud.xyz[scene.used, 2].min()) + scene.cloud.origin[2]
    want = m.predict(crop_cloud(scene.cloud, scene.used, centre, z0))
    np.testing.assert_array_equal(got[scene.used], want)


def test_a_sequence_is_cropped_along_its_trajectory_and_labelled_per_scan(tmp_path):
    from lzbench.io.semantickitti import read_label, write_frame, write_poses
    from lzbench.types import PointCloud

    seq = tmp_path / "sequences" / "00"
    rng = np.random.default_rng(4)
    poses, sizes = [], []
    for i in range(14):
        n = 3000 + 10 * i
        xyz = np.column_stack([rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), np.full(n, -40.0)]).astype(np.float32)
        write_frame(seq, i, PointCloud(xyz, intensity=rng.random(n).astype(np.float32)))
        pose = np.eye(4)
        pose[:3, 3] = [2.0 * i, 0.0, 40.0]
        poses.append(pose)
        sizes.append(n)
    write_poses(seq / "poses.txt", np.array(poses))
    out = tmp_path / "P"
    assert (
        _predict(str(seq), "--method", "scherer", "--out", str(out), "--format", "las,label", "--crop-every", "2") == 0
    )
    summary = json.loads((out / "00.predict.json").read_text())
    assert summary["mode"] == "algorithm-1" and summary["crops"] == 2  # k = 10, 12 on 14 poses
    assert summary["points"] == sum(sizes)
    for i, n in enumerate(sizes):
        labels = read_label(out / "00" / "predictions" / f"{i:06d}.label", n)
        assert len(labels) == n
    import laspy

    assert len(laspy.read(str(out / "00.laz")).points) == sum(sizes)
    with pytest.raises(DataError, match="raw-scan method"):
        from lzbench.predict import predict_scene, read_input
        from lzbench.registry import create_method

        predict_scene(read_input(DATA / "ign_lidarhd_77050_627755_suburban.laz"), create_method("fidnet"), 100.0)


@pytest.mark.slow
def test_trained_on_fits_once_then_resolves_to_the_cached_checkpoint(tmp_path, capsys):
    from lzbench.checkpoints import find_checkpoints, list_checkpoints
    from lzbench.fsutil import cache_dir
    from lzbench.predict import resolve_model

    src = tmp_path / "tile.laz"
    _synthetic_laz(src)
    # the test session's cache is shared: another test may have fitted this scherer already
    for row in find_checkpoints(list_checkpoints(cache_dir() / "checkpoints"), "scherer", "holyrood-paradise-sim"):
        Path(row["path"]).unlink()
    argv = ["--method", "scherer", "--trained-on", "holyrood-paradise-sim", "--scale", "smoke"]
    assert _predict(str(src), *argv, "--out", str(tmp_path / "A")) == 0
    first = capsys.readouterr()
    assert "fitting it now" in first.err and "method: scherer (fitted)" in first.out
    model = resolve_model("scherer", "holyrood-paradise-sim", "smoke", 0, progress=False)
    assert model.source == "cached" and f"checkpoint: {model.checkpoint}" in first.out
    assert f"data: {model.data}" in first.out
    rows = find_checkpoints(
        list_checkpoints(cache_dir() / "checkpoints"), "scherer", "holyrood-paradise-sim", "smoke", 0
    )
    assert [r["path"] for r in rows] == [str(model.checkpoint)]
    assert _predict(str(src), *argv, "--out", str(tmp_path / "B")) == 0
    assert "method: scherer (cached)" in capsys.readouterr().out
    summary = json.loads((tmp_path / "B" / "tile.predict.json").read_text())
    assert summary["checkpoint"] == str(model.checkpoint) and summary["trained_on"] == "holyrood-paradise-sim"


def test_a_ply_map_gets_a_new_las_and_sites_in_the_declared_crs(tmp_path):
    import laspy
    import plyfile

    rng = np.random.default_rng(5)
    n = 30_000
    rows = np.empty(n, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("intensity", "<f4")])
    rows["x"] = X0 + rng.uniform(0, 30, n)
    rows["y"] = Y0 + rng.uniform(0, 30, n)
    rows["z"] = 50.0 + rng.normal(0, 0.01, n)
    rows["intensity"] = rng.random(n)
    src = tmp_path / "flat.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(rows, "vertex")]).write(str(src))
    out = tmp_path / "P"
    argv = [
        "--method",
        "scherer",
        "--out",
        str(out),
        "--format",
        "las,geojson",
        "--sites",
        "m600",
        "--crs",
        "EPSG:2154",
    ]
    assert _predict(str(src), *argv) == 0
    las = laspy.read(str(out / "flat.laz"))
    assert len(las.points) == n
    np.testing.assert_allclose(np.asarray(las.x), rows["x"], atol=1e-3)  # 1 mm LAS scale, float64-exact origin
    np.testing.assert_allclose(np.asarray(las.intensity) / 65535.0, rows["intensity"], atol=1e-4)
    assert set(np.unique(np.asarray(las["lz_label"]))) <= {LZ, NON_LZ}
    geo = json.loads((out / "flat.sites.geojson").read_text())
    assert geo["crs"]["properties"]["name"] == "urn:ogc:def:crs:EPSG::2154" and geo["features"]
    c = geo["features"][0]["properties"]
    assert X0 < c["centre_x"] < X0 + 30 and Y0 < c["centre_y"] < Y0 + 30


def test_a_ros_bag_is_read_with_its_topics_and_labelled_per_point(tmp_path):
    from test_importers import _scene_bag  # the importer tests' three-scan bag with odometry

    bag, clouds = _scene_bag(tmp_path, ros2=False)
    out = tmp_path / "P"
    argv = ["--method", "scherer", "--out", str(out), "--cloud-topic", "/velodyne_points", "--pose-topic", "/odom"]
    assert _predict(str(bag), *argv, "--format", "label,las") == 0
    summary = json.loads((out / "ros1.predict.json").read_text())
    assert summary["kind"] == "bag" and summary["points"] == sum(len(c) for c in clouds) == 150
    assert summary["mode"] == "algorithm-1" and summary["crops"] == 1  # 3 poses < lag: one crop on pose 0
    assert summary["labels"]["unlabeled"] == 0
    assert sorted(p.name for p in (out / "ros1" / "predictions").iterdir()) == [f"{i:06d}.label" for i in range(3)]
