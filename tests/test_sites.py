"""Vehicle profiles, landing-site selection and site metrics on hand-made label grids."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lzbench.errors import DataError, UnknownNameError
from lzbench.sites import (
    SITE_COLOURS,
    Site,
    aggregate_site_metrics,
    disc_is_safe,
    draw_sites,
    label_grid,
    select_sites,
    site_metrics,
    sites_from_grid,
)
from lzbench.types import LZ, NON_LZ, UNLABELED
from lzbench.vehicles import VEHICLES, Vehicle, get_vehicle, load_vehicles, parse_vehicle_spec

CELL = 0.5


def field(width: float, height: float, spacing: float = 0.25, slope_deg: float = 0.0):
    """A flat (or tilted along x) field of points on a regular grid, 4 points per 0.5 m cell."""
    xs = np.arange(spacing / 2, width, spacing)
    ys = np.arange(spacing / 2, height, spacing)
    x, y = np.meshgrid(xs, ys)
    z = np.tan(np.radians(slope_deg)) * x
    return np.c_[x.ravel(), y.ravel(), z.ravel()]


def unsafe_cell_squares(xyz, labels, cell=CELL):
    """Lower-left corners of every cell holding a non-LZ or unlabelled point (brute force)."""
    bad = labels != LZ
    corners = np.floor(xyz[bad, :2] / cell) * cell
    return np.unique(corners, axis=0)


def min_distance_to_squares(centre, corners, cell=CELL):
    dx = np.maximum(np.maximum(corners[:, 0] - centre[0], centre[0] - corners[:, 0] - cell), 0)
    dy = np.maximum(np.maximum(corners[:, 1] - centre[1], centre[1] - corners[:, 1] - cell), 0)
    return float(np.hypot(dx, dy).min())


# ---- vehicles --------------------------------------------------------------------------------------
def test_builtin_vehicles_use_real_dimensions_and_the_heliport_clear_area():
    assert set(VEHICLES) >= {"m600", "m300", "bell412"}
    assert VEHICLES["m600"].length_m == pytest.approx(1.67)
    assert VEHICLES["bell412"].length_m == pytest.approx(17.1)
    assert 1.2 < VEHICLES["m300"].length_m < VEHICLES["m600"].length_m
    for v in VEHICLES.values():
        assert v.clear_m == pytest.approx(1.5 * v.length_m)
        assert v.clear_radius_m == pytest.approx(v.clear_m / 2)


def test_vehicle_specs_yaml_and_unknown_names(tmp_path):
    v = parse_vehicle_spec("name=heli,length=12.5,slope=6")
    assert (v.name, v.length_m, v.max_slope_deg, v.clear_factor) == ("heli", 12.5, 6.0, 1.5)
    assert get_vehicle("name=x,length=2,clear=2").clear_m == pytest.approx(4.0)
    assert get_vehicle("m300") is VEHICLES["m300"]
    with pytest.raises(UnknownNameError, match="m601"):
        get_vehicle("m601")
    with pytest.raises(DataError, match="length"):
        parse_vehicle_spec("name=x,slope=3")
    with pytest.raises(DataError, match="positive"):
        parse_vehicle_spec("name=x,length=-1")
    with pytest.raises(DataError, match="not a number"):
        parse_vehicle_spec("name=x,length=big")
    path = tmp_path / "fleet.yaml"
    path.write_text("a: {length: 3.0, slope: 7}\nb: {length: 9, clear_factor: 2}\n")
    fleet = load_vehicles(path)
    assert fleet["a"].max_slope_deg == 7 and fleet["b"].clear_m == pytest.approx(18.0)
    assert get_vehicle(f"{path}:b").length_m == 9
    with pytest.raises(DataError, match="holds 2 vehicles"):
        get_vehicle(str(path))
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: {length: 3, wingspan: 4}\n")
    with pytest.raises(DataError, match="wingspan") as err:
        load_vehicles(bad)
    assert str(bad) in str(err.value)


# ---- site selection --------------------------------------------------------------------------------
def test_clear_field_yields_a_site_at_its_centre():
    xyz = field(20, 20)
    labels = np.full(len(xyz), LZ, np.uint8)
    for name in ("m600", "m300"):
        sites = select_sites(xyz, labels, name, cell=CELL, k=3)
        assert sites, name
        top = sites[0]
        assert top.rank == 1 and top.vehicle == name
        assert math.hypot(top.centre[0] - 10, top.centre[1] - 10) <= CELL * math.sqrt(2) / 2 + 1e-9
        # the field edge is 10 m away; clearance is bounded by it (minus at most one cell)
        assert 10 - 2 * CELL <= top.clearance_m <= 10
        assert top.slope_deg == pytest.approx(0.0, abs=1e-6)
        assert top.area_m2 == pytest.approx(400.0)
        assert top.score == pytest.approx(top.clearance_m / top.radius)


def test_field_with_a_pond_yields_no_site_overlapping_the_pond():
    xyz = field(60, 40)  # room east of the pond for even a Bell 412's 25.7 m clear area
    pond_centre, pond_radius = np.array([15.0, 20.0]), 6.0
    in_pond = np.hypot(*(xyz[:, :2] - pond_centre).T) < pond_radius
    for pond_is in ("non-lz", "no returns"):
        labels = np.full(len(xyz), LZ, np.uint8)
        pts = xyz
        if pond_is == "non-lz":
            labels[in_pond] = NON_LZ
        else:  # water dropouts: no points at all over the pond
            pts, labels = xyz[~in_pond], labels[~in_pond]
        for name in ("m600", "bell412"):
            sites = select_sites(pts, labels, name, cell=CELL, k=5)
            assert sites, (pond_is, name)
            for s in sites:
                gap = math.hypot(s.centre[0] - pond_centre[0], s.centre[1] - pond_centre[1]) - pond_radius
                assert gap >= s.radius - CELL, (pond_is, name, s)
    # and the rank-1 site of the "no returns" pond is not over it (cells without points are unsafe)
    assert not np.hypot(*(np.array(sites[0].centre) - pond_centre)) < pond_radius


def test_field_narrower_than_the_clear_area_yields_none():
    m600 = VEHICLES["m600"]  # clear area 2.5 m
    for width, expect in ((2.0, False), (2.5, False), (5.0, True)):
        xyz = field(30, 30)
        labels = np.full(len(xyz), NON_LZ, np.uint8)
        strip = np.abs(xyz[:, 0] - 15) < width / 2
        labels[strip] = LZ
        sites = select_sites(xyz, labels, m600, cell=CELL)
        assert bool(sites) == expect, width
        for s in sites:
            assert abs(s.centre[0] - 15) + s.radius <= width / 2 + 1e-9


def test_unknown_cells_are_never_inside_a_site():
    rng = np.random.default_rng(3)
    xyz = field(40, 40)
    labels = np.full(len(xyz), LZ, np.uint8)
    # unlabelled specks and holes with no points at all, scattered over the field
    labels[rng.random(len(xyz)) < 0.002] = UNLABELED
    holes = rng.uniform(0, 40, (12, 2))
    keep = np.ones(len(xyz), bool)
    for h in holes:
        keep &= np.hypot(*(xyz[:, :2] - h).T) > 0.6
    xyz, labels = xyz[keep], labels[keep]
    sites = select_sites(xyz, labels, "m600", cell=CELL, k=10)
    assert len(sites) >= 3
    bad_squares = unsafe_cell_squares(xyz, labels)
    # empty cells: every cell of the field's grid that holds no point
    occupied = {tuple(c) for c in np.floor(xyz[:, :2] / CELL).astype(int)}
    empty = np.array([(i, j) for i in range(80) for j in range(80) if (i, j) not in occupied]) * CELL
    for s in sites:
        assert min_distance_to_squares(s.centre, bad_squares) >= s.radius - 1e-9
        assert min_distance_to_squares(s.centre, empty) >= s.radius - 1e-9
        # and the disc stays on the surveyed field
        assert s.radius <= s.centre[0] <= 40 - s.radius and s.radius <= s.centre[1] <= 40 - s.radius
    # ignore_unlabeled lets the unlabelled specks through, so the sites can only get roomier
    roomier = select_sites(xyz, labels, "m600", cell=CELL, k=1, ignore_unlabeled=True)
    assert roomier[0].clearance_m >= sites[0].clearance_m


def test_slope_limit_excludes_steep_ground():
    labels = None
    for slope, expect in ((3.0, True), (10.0, False)):
        xyz = field(20, 20, slope_deg=slope)
        labels = np.full(len(xyz), LZ, np.uint8)
        sites = select_sites(xyz, labels, "m600", cell=CELL)  # m600 limit: 5 degrees
        assert bool(sites) == expect, slope
        if sites:
            assert sites[0].slope_deg == pytest.approx(slope, abs=0.05)
    steep_ok = Vehicle("goat", 1.0, max_slope_deg=15.0)
    assert select_sites(field(20, 20, slope_deg=10.0), labels, steep_ok, cell=CELL)


def test_sites_are_distinct_ranked_and_follow_the_position():
    # two identical 12 x 12 m clearings separated by non-LZ ground
    xyz = field(40, 14)
    labels = np.full(len(xyz), NON_LZ, np.uint8)
    left = (xyz[:, 0] > 1) & (xyz[:, 0] < 13) & (xyz[:, 1] > 1) & (xyz[:, 1] < 13)
    right = (xyz[:, 0] > 27) & (xyz[:, 0] < 39) & (xyz[:, 1] > 1) & (xyz[:, 1] < 13)
    labels[left | right] = LZ
    near_right = select_sites(xyz, labels, "m600", cell=CELL, k=8, position=(38, 7))
    near_left = select_sites(xyz, labels, "m600", cell=CELL, k=8, position=(2, 7))
    assert near_right[0].centre[0] > 20 and near_left[0].centre[0] < 20
    for sites in (near_right, near_left):
        assert [s.rank for s in sites] == list(range(1, len(sites) + 1))
        cells = [math.floor(s.clearance_m / CELL + 1e-9) for s in sites]
        assert cells == sorted(cells, reverse=True)
        for i, a in enumerate(sites):
            for b in sites[i + 1 :]:
                assert math.hypot(a.centre[0] - b.centre[0], a.centre[1] - b.centre[1]) >= 2 * a.radius - 1e-9
    assert select_sites(xyz, labels, "m600", cell=CELL, k=0) == []


def test_site_selection_is_translation_invariant_and_checks_input():
    xyz = field(20, 20)
    labels = np.full(len(xyz), LZ, np.uint8)
    labels[(xyz[:, 0] > 4) & (xyz[:, 0] < 7)] = NON_LZ
    a = select_sites(xyz, labels, "m600", cell=CELL, k=3)
    b = select_sites(xyz + [1000.0, -500.0, 30.0], labels, "m600", cell=CELL, k=3)
    shifted = np.array([s.centre for s in a]) + [1000.0, -500.0]
    np.testing.assert_allclose(shifted, np.array([s.centre for s in b]), atol=1e-6)
    assert [s.clearance_m for s in a] == pytest.approx([s.clearance_m for s in b])
    with pytest.raises(DataError, match="labels"):
        select_sites(xyz, labels[:-1], "m600")
    with pytest.raises(DataError, match="0/1/2"):
        select_sites(xyz, np.full(len(xyz), 44), "m600")  # on-disk ids, not internal ones
    with pytest.raises(DataError, match="no points"):
        select_sites(np.zeros((0, 3)), np.zeros(0, np.uint8), "m600")
    with pytest.raises(DataError, match="NaN"):
        select_sites(np.full((4, 3), np.nan), np.ones(4, np.uint8), "m600")


# ---- site metrics ----------------------------------------------------------------------------------
def test_site_metrics_perfect_unsafe_and_none():
    xyz = field(30, 30)
    gt = np.full(len(xyz), LZ, np.uint8)
    pond = np.hypot(xyz[:, 0] - 15, xyz[:, 1] - 15) < 3
    gt[pond] = NON_LZ
    perfect = site_metrics(xyz, gt, gt, vehicles=("m600", "bell412"))
    assert perfect["m600"] == {"unsafe_site": 0, "site_found": 1, "site_offset_m": 0.0}
    assert perfect["bell412"]["site_found"] is None  # a 25.7 m disc fits nowhere beside the pond
    # a method blind to the pond lands in it
    blind = site_metrics(xyz, np.full(len(xyz), LZ, np.uint8), gt, vehicles=("m600",))["m600"]
    assert blind["unsafe_site"] == 1 and blind["site_found"] == 0 and blind["site_offset_m"] > 2.0
    # a method that sees no LZ at all proposes nothing: not unsafe, but not found either
    timid = site_metrics(xyz, np.full(len(xyz), NON_LZ, np.uint8), gt, vehicles=("m600",))["m600"]
    assert timid == {"unsafe_site": 0, "site_found": 0, "site_offset_m": None}
    agg = aggregate_site_metrics([perfect, {"m600": blind}, {"m600": timid}])
    assert agg["m600"]["unsafe_site_rate"] == pytest.approx(1 / 3)
    assert agg["m600"]["site_found_rate"] == pytest.approx(1 / 3)
    assert agg["m600"]["crops"] == 3 and agg["bell412"]["site_found_rate"] is None


def test_disc_is_safe_against_a_label_grid():
    xyz = field(20, 20)
    gt = np.full(len(xyz), LZ, np.uint8)
    gt[(xyz[:, 0] > 12) & (xyz[:, 0] < 12.5)] = NON_LZ  # one column of non-LZ cells at x in [12, 12.5)
    lg = label_grid(xyz, gt, cell=CELL)
    assert disc_is_safe(lg, (8.0, 10.0), 3.9)
    assert not disc_is_safe(lg, (8.0, 10.0), 4.1)
    assert not disc_is_safe(lg, (1.0, 10.0), 1.5)  # reaches past the surveyed edge
    sites = sites_from_grid(lg, "m300", k=5)
    assert all(disc_is_safe(lg, s.centre, s.radius) for s in sites)


def test_draw_sites_colours_safe_and_unsafe(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    xyz = field(30, 30)
    gt = np.full(len(xyz), LZ, np.uint8)
    gt[np.hypot(xyz[:, 0] - 15, xyz[:, 1] - 15) < 3] = NON_LZ
    top = select_sites(xyz, np.full(len(xyz), LZ, np.uint8), "m600", k=1)[0]  # blind: in the pond
    far = Site(centre=(5.0, 5.0), radius=top.radius, clearance_m=4.0, slope_deg=0.0, score=3.2, rank=2)
    pred_sites = [top, far]
    gt_grid = label_grid(xyz, gt)
    fig, ax = plt.subplots()
    draw_sites(ax, pred_sites, gt_grid, show_grid=True)
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(circles) == len(pred_sites)
    edge = {tuple(np.round(c.get_edgecolor()[:3], 3)) for c in circles}
    assert len(edge) == 2  # the top site (in the pond) red, the other green
    assert circles[0].center == pytest.approx(top.centre)
    assert np.allclose(circles[0].get_edgecolor()[:3], matplotlib.colors.to_rgb(SITE_COLOURS["unsafe"]))
    assert np.allclose(circles[1].get_edgecolor()[:3], matplotlib.colors.to_rgb(SITE_COLOURS["safe"]))
    fig.savefig(tmp_path / "sites.png")
    plt.close(fig)


# ---- the command -----------------------------------------------------------------------------------
def test_sites_command_prints_json_and_draws(tmp_path, capsys):
    from lzbench.cli import main
    from lzbench.io.semantickitti import write_bin, write_label

    xyz = field(20, 20).astype(np.float32)
    labels = np.full(len(xyz), LZ, np.uint8)
    seq = tmp_path / "sequences" / "00"
    write_bin(seq / "velodyne" / "000000.bin", xyz)
    write_label(seq / "predictions" / "000000.label", labels)
    assert (
        main(
            [
                "sites",
                str(seq / "velodyne" / "000000.bin"),
                "--vehicle",
                "m600",
                "--k",
                "2",
                "--json",
                "--out",
                str(tmp_path / "s.png"),
            ]
        )
        == 0
    )
    rec = json.loads(capsys.readouterr().out)
    assert len(rec["sites"]) == 2 and rec["vehicle"]["name"] == "m600"
    assert (tmp_path / "s.png").stat().st_size > 1000
    assert main(["sites", str(seq), "--vehicle", "name=big,length=30"]) == 0
    assert "no site" in capsys.readouterr().out
    assert main(["sites", str(tmp_path), "--vehicle", "m600"]) == 2  # not a sequence: one-line error
    assert "velodyne" in capsys.readouterr().err


def test_report_site_markers_are_outlined_and_ranked():
    """lzbench.report.style's markers (report and `sites` figures): a circle per site in the safe or
    unsafe colour with a black outline, and the rank written beside it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from lzbench.report.style import SITE_COLOURS as REPORT_SITE_COLOURS
    from lzbench.report.style import draw_site_markers

    a = Site(centre=(10.0, 10.0), radius=2.0, clearance_m=3.0, slope_deg=0.0, score=1.5, rank=1)
    b = Site(centre=(20.0, 5.0), radius=2.0, clearance_m=3.0, slope_deg=0.0, score=1.5, rank=2)
    fig, ax = plt.subplots()
    kinds = draw_site_markers(ax, [a, b], [True, False], offset=(5.0, 0.0))
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert kinds == {"safe", "unsafe"}
    assert [c.center for c in circles] == [(5.0, 10.0), (15.0, 5.0)]  # offset subtracted
    assert np.allclose(circles[0].get_edgecolor()[:3], matplotlib.colors.to_rgb(REPORT_SITE_COLOURS["safe"]))
    assert np.allclose(circles[1].get_edgecolor()[:3], matplotlib.colors.to_rgb(REPORT_SITE_COLOURS["unsafe"]))
    assert all(c.get_path_effects() for c in circles)  # outlined
    assert [t.get_text() for t in ax.texts] == ["1", "2"]
    plt.close(fig)


def test_sites_command_names_a_missing_file(tmp_path, capsys):
    from lzbench.cli import main
    from lzbench.io.semantickitti import write_bin

    assert main(["sites", str(tmp_path / "nope.bin"), "--vehicle", "m600"]) == 2
    err = capsys.readouterr().err
    assert "nope.bin" in err and "no such file" in err and "beside" not in err
    scan = tmp_path / "velodyne" / "000000.bin"
    write_bin(scan, field(10, 10).astype(np.float32))
    assert main(["sites", str(scan), "--vehicle", "m600", "--labels", str(tmp_path / "gone.label")]) == 2
    err = capsys.readouterr().err
    assert "gone.label" in err and "no such file" in err


def test_sites_figure_uses_the_label_yaml_colours(tmp_path):
    """LZ is drawn in color_map's LZ colour (blue), as in the report; no green LZ."""
    import matplotlib.image as mpimg

    from lzbench.cli import main
    from lzbench.io.semantickitti import write_bin, write_label
    from lzbench.report.style import Palette

    xyz = field(20, 20).astype(np.float32)
    seq = tmp_path / "sequences" / "00"
    write_bin(seq / "velodyne" / "000000.bin", xyz)
    write_label(seq / "predictions" / "000000.label", np.full(len(xyz), LZ, np.uint8))
    out = tmp_path / "s.png"
    assert main(["sites", str(seq / "velodyne" / "000000.bin"), "--vehicle", "m600", "--out", str(out)]) == 0
    rgb = mpimg.imread(out)[..., :3].reshape(-1, 3)
    near = lambda c: (np.abs(rgb - np.asarray(c)).max(axis=1) < 0.02).mean()  # noqa: E731
    assert near(Palette.of().lz) > 0.1  # much of the picture is LZ blue
    assert near((0.25, 0.65, 0.3)) == 0  # the old green LZ is gone
