"""The Scherer heuristic on hand-made geometry whose labels are known."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from lzbench.methods.scherer import (
    PRESETS,
    Scherer,
    Thresholds,
    _score,
    cell_statistics,
    evaluate_rules,
    get_preset,
    grid_search,
)

from lzbench.errors import DataError, OptionError, UnknownNameError
from lzbench.registry import create_method, get_method_class
from lzbench.types import LZ, NON_LZ, PointCloud


def grid_points(x0: float, x1: float, y0: float, y1: float, spacing: float = 0.3) -> np.ndarray:
    """Points on a regular grid starting at (x0, y0), so the 3 m cells' edges are known."""
    xs = np.arange(x0, x1, spacing)
    ys = np.arange(y0, y1, spacing)
    x, y = np.meshgrid(xs, ys)
    return np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]


def cloud(xyz: np.ndarray, labels: np.ndarray | None = None) -> PointCloud:
    return PointCloud(xyz=xyz.astype(np.float32), labels=labels)


def test_registration_and_presets():
    cls = get_method_class("scherer")
    assert cls is Scherer and cls.input == "map-crop" and not cls.learned and cls.reference_params == 0
    assert create_method("scherer").num_params() == 0
    # Table II of the paper: N_min / sigma (m) / rho / theta (deg)
    assert PRESETS["scherer-default"] == Thresholds(15, 0.50, 4.0, 5.0)
    assert PRESETS["holyrood-paradise"] == Thresholds(20, 0.60, 0.9, 4.0)
    assert PRESETS["lighthouse-bell412"] == Thresholds(20, 0.90, 2.0, 6.0)
    assert PRESETS["hkairport-amtown"] == Thresholds(20, 0.50, 2.0, 8.0)
    assert get_preset("hkairport-amtown-sim") == PRESETS["hkairport-amtown"]
    assert Scherer().thresholds == PRESETS["scherer-default"]  # the paper's default until fit tunes it
    assert Scherer(preset="holyrood-paradise", theta_max_deg=7).thresholds == Thresholds(20, 0.6, 0.9, 7.0)
    with pytest.raises(UnknownNameError):
        get_preset("nowhere")
    with pytest.raises(OptionError, match="scherer: option 'preset' cannot be 'nowhere'; allowed: .*'holyrood"):
        Scherer(preset="nowhere")
    with pytest.raises(OptionError, match="option 'residual' cannot be 'mad'; allowed: 'ssr', 'rms'"):
        Scherer(residual="mad")
    with pytest.raises(OptionError, match="option 'cell' must be positive"):
        Scherer(cell=0)
    with pytest.raises(OptionError, match="option 'n_min' must be a number or None"):
        Scherer(n_min="many")
    with pytest.raises(OptionError, match="option 'scale' cannot be 'huge'"):
        Scherer(scale="huge")
    # single thresholds and the tuning grid are recorded only when given (the checkpoint key of a
    # run that sets none is unchanged)
    assert "n_min" not in Scherer().config() and "search_grid" not in Scherer().config()
    assert Scherer(n_min=20, cell=3).config()["n_min"] == 20 and Scherer(cell=3).config()["cell"] == 3.0
    assert Scherer(search_grid={"n_min": [3, 5]}).search_grid()["n_min"] == (3.0, 5.0)


def test_flat_plane_is_lz_slope_is_not():
    flat = grid_points(0, 30, 0, 30)
    labels = Scherer().predict(cloud(flat))
    assert labels.dtype == np.uint8 and (labels == LZ).all()
    tilted = flat.copy()
    tilted[:, 2] = np.tan(np.radians(10.0)) * tilted[:, 0]
    assert (Scherer().predict(cloud(tilted)) == NON_LZ).all()
    # 4 degrees passes the default 5-degree rule, but the 3 m cell's 0.1 m spread stays under 0.5 m
    gentle = flat.copy()
    gentle[:, 2] = np.tan(np.radians(4.0)) * gentle[:, 0]
    assert (Scherer().predict(cloud(gentle)) == LZ).all()


def test_one_metre_step_is_not_lz():
    xyz = grid_points(0, 30, 0, 30)
    xyz[xyz[:, 0] >= 16.5, 2] = 1.0  # the step runs through the middle of cells [15, 18)
    labels = Scherer().predict(cloud(xyz))
    at_step = (xyz[:, 0] >= 15) & (xyz[:, 0] < 18)
    assert (labels[at_step] == NON_LZ).all()
    assert (labels[~at_step] == LZ).all()  # cells on either side are flat


def test_sparse_cells_are_non_lz():
    dense = grid_points(0, 3, 0, 3)  # 100 points in the cell [0, 3)^2
    sparse = grid_points(3, 6, 0, 3, spacing=1.0)  # 9 points: fails n > 15
    xyz = np.r_[dense, sparse]
    labels = Scherer().predict(cloud(xyz))
    assert (labels[: len(dense)] == LZ).all() and (labels[len(dense) :] == NON_LZ).all()
    # with n_min lowered the sparse (flat) cell passes
    assert (Scherer(n_min=5).predict(cloud(xyz)) == LZ).all()


def test_fit_success_and_residual_definitions():
    # collinear points: std and count pass but no plane can be fitted
    line = np.c_[np.linspace(0.1, 2.9, 40), np.full(40, 1.5), np.zeros(40)]
    assert (Scherer().predict(cloud(line)) == NON_LZ).all()
    # three non-collinear points: full rank, but lstsq reports no residual for n == 3
    tri = np.array([[0.5, 0.5, 0.0], [2.5, 0.5, 0.0], [0.5, 2.5, 0.0]])
    assert (Scherer(n_min=0, fit_success="lstsq").predict(cloud(tri)) == NON_LZ).all()
    assert (Scherer(n_min=0, fit_success="rank").predict(cloud(tri)) == LZ).all()
    # rough ground: 0.3 m noise over 100 points gives SSR ~ 9 m^2 > 4 but RMS 0.3 m < 4
    rng = np.random.default_rng(0)
    rough = grid_points(0, 3, 0, 3)
    rough[:, 2] = rng.normal(0, 0.3, len(rough))
    assert (Scherer(residual="ssr").predict(cloud(rough)) == NON_LZ).all()
    assert (Scherer(residual="rms").predict(cloud(rough)) == LZ).all()


def test_cell_statistics_match_numpy_lstsq():
    rng = np.random.default_rng(1)
    xyz = np.c_[rng.uniform(0, 9, (900, 2)), np.zeros(900)]
    xyz[:, 2] = 0.1 * xyz[:, 0] - 0.05 * xyz[:, 1] + rng.normal(0, 0.05, 900) + 100.0
    stats = cell_statistics(xyz)
    rms = cell_statistics(xyz, residual="rms")
    assert len(stats) == 9
    for c in range(9):
        p = xyz[stats.cell_of_point == c]
        a = np.c_[p[:, 0], p[:, 1], np.ones(len(p))]
        coef, ssr, rank, _ = np.linalg.lstsq(a, p[:, 2], rcond=None)
        assert rank == 3 and stats.fit_ok[c]
        assert stats.n[c] == len(p)
        assert stats.residual[c] == pytest.approx(ssr[0], rel=1e-6)
        assert rms.residual[c] == pytest.approx(np.sqrt(ssr[0] / len(p)), rel=1e-6)
        assert stats.std_z[c] == pytest.approx(p[:, 2].std(), rel=1e-9)
        assert stats.slope_deg[c] == pytest.approx(np.degrees(np.arctan(np.hypot(*coef[:2]))), rel=1e-6)


def test_grid_search_equals_brute_force():
    rng = np.random.default_rng(2)
    pieces, labels = [], []
    for _ in range(12):  # cells of random roughness and slope, labelled by a rule the grid cannot fit exactly
        x0, y0 = rng.integers(0, 10, 2) * 3
        p = grid_points(x0, x0 + 3, y0, y0 + 3, spacing=rng.choice([0.3, 0.6, 1.0]))
        slope, noise = np.tan(np.radians(rng.uniform(0, 12))), rng.uniform(0.01, 0.4)
        p[:, 2] = slope * p[:, 0] + rng.normal(0, noise, len(p))
        pieces.append(p)
        labels.append(np.where(rng.random(len(p)) < rng.uniform(0, 1), LZ, NON_LZ))
    xyz, lab = np.concatenate(pieces), np.concatenate(labels)
    stats = cell_statistics(xyz)
    n_lz = np.bincount(stats.cell_of_point[lab == LZ], minlength=len(stats)).astype(float)
    n_non = np.bincount(stats.cell_of_point[lab == NON_LZ], minlength=len(stats)).astype(float)
    grid = {
        "n_min": (5, 15, 40, 90),
        "sigma_max": (0.05, 0.2, 0.5),
        "rho_max": (0.5, 4, 20),
        "theta_max_deg": (2, 5, 9),
    }
    for metric in ("miou", "accuracy"):
        best, score = grid_search(stats, n_lz, n_non, grid, metric)

        def score_of(t: Thresholds, metric: str = metric) -> float:
            passed = evaluate_rules(stats, t)
            return float(_score(n_lz[passed].sum(), n_non[passed].sum(), n_lz.sum(), n_non.sum(), metric))

        brute = max(score_of(Thresholds(*c)) for c in itertools.product(*grid.values()))
        assert score == pytest.approx(brute)
        assert score_of(best) == pytest.approx(score)


def designed_case(seed: int) -> list[PointCloud]:
    """Dense rough grass (LZ) whose SSR exceeds the default 4 m^2, beside 12-degree ground (non-LZ)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2):
        grass = grid_points(0, 15, 0, 15, spacing=0.2)
        grass[:, 2] = rng.normal(0, 0.2, len(grass))  # 225 points/cell x 0.04 m^2: SSR ~ 9 m^2 > 4
        hill = grid_points(15, 30, 0, 15, spacing=0.2)
        hill[:, 2] = np.tan(np.radians(12.0)) * (hill[:, 0] - 15) + rng.normal(0, 0.02, len(hill))
        xyz = np.r_[grass, hill]
        labels = np.r_[np.full(len(grass), LZ), np.full(len(hill), NON_LZ)].astype(np.uint8)
        out.append(cloud(xyz, labels))
    return out


def test_tuning_beats_the_default_on_a_designed_case():
    train, val = designed_case(0), designed_case(1)
    default = Scherer(tune=False)
    report_default = default.fit(train, val)
    assert report_default["thresholds"] == PRESETS["scherer-default"].as_dict()
    tuned = Scherer()
    report = tuned.fit(train, val)
    assert set(report["thresholds"]) == {"n_min", "sigma_max", "rho_max", "theta_max_deg"}
    assert report["tuned"] and report["train_miou"] > report["preset_train_miou"] + 0.2
    assert report["best_val_miou"] > report_default["best_val_miou"] + 0.2
    assert report["best_val_miou"] > 0.95
    assert tuned.thresholds.rho_max > 4.0  # the residual rule had to loosen
    assert 0 < tuned.thresholds.theta_max_deg <= 12.0  # and the slope rule still rejects the hill
    # the state round-trips and reproduces the predictions
    fresh = Scherer(tune=False)
    fresh.load_state_dict(tuned.state_dict())
    assert fresh.thresholds == tuned.thresholds
    assert np.array_equal(fresh.predict(val[0]), tuned.predict(val[0]))
    with pytest.raises(DataError, match="thresholds"):
        fresh.load_state_dict({"thresholds": {"n_min": 3}})
    with pytest.raises(DataError, match="residual"):
        Scherer(residual="rms").load_state_dict(tuned.state_dict())


def test_fit_needs_labels_and_predict_checks_input():
    with pytest.raises(DataError, match="no labels"):
        Scherer().fit([cloud(grid_points(0, 3, 0, 3))], [])
    with pytest.raises(DataError, match="empty"):
        Scherer().predict(PointCloud(np.zeros((0, 3), np.float32)))
    bad = grid_points(0, 3, 0, 3)
    bad[0, 2] = np.nan
    with pytest.raises(DataError, match="NaN"):
        Scherer().predict(cloud(bad))


# ---- the blocked moment pass gives today's labels -----------------------------------------------


def reference_cell_statistics(xyz: np.ndarray, cell: float = 3.0, residual: str = "ssr") -> dict[str, np.ndarray]:
    """The statistics as computed before the blocked pass (two passes of whole-cloud bincounts,
    centred on each cell's mean), kept here as the reference the fast code must agree with."""
    cols = [np.ascontiguousarray(np.asarray(xyz, np.float64)[:, i]) for i in range(3)]
    ix = np.floor((cols[0] - cols[0].min()) / cell).astype(np.int64)
    iy = np.floor((cols[1] - cols[1].min()) / cell).astype(np.int64)
    flat = iy * (int(ix.max()) + 1) + ix
    _, flat = np.unique(flat, return_inverse=True)
    flat = flat.reshape(-1)
    size = int(flat.max()) + 1
    n = np.bincount(flat, minlength=size).astype(np.float64)
    dx, dy, dz = (c - (np.bincount(flat, c, size) / n)[flat] for c in cols)
    sxx, syy, sxy = (np.bincount(flat, w, size) for w in (dx * dx, dy * dy, dx * dy))
    sxz, syz, szz = (np.bincount(flat, w, size) for w in (dx * dz, dy * dz, dz * dz))
    det = sxx * syy - sxy * sxy
    full_rank = (sxx + syy > 0) & (det > 1e-10 * np.square(sxx + syy))
    fit_ok = full_rank & (n > 3)
    safe_det = np.where(full_rank, det, 1.0)
    a = np.where(full_rank, (syy * sxz - sxy * syz) / safe_det, 0.0)
    b = np.where(full_rank, (sxx * syz - sxy * sxz) / safe_det, 0.0)
    ssr = np.maximum(szz - a * sxz - b * syz, 0.0)
    res = ssr if residual == "ssr" else np.sqrt(ssr / n)
    return {
        "cell_of_point": flat,
        "n": n,
        "std_z": np.sqrt(szz / n),
        "fit_ok": fit_ok,
        "residual": np.where(fit_ok, res, np.inf),
        "slope_deg": np.where(fit_ok, np.degrees(np.arctan(np.hypot(a, b))), 90.0),
    }


def terrain(n: int, seed: int = 0) -> np.ndarray:
    """A 100 m crop-like cloud: gentle slopes, a ramp, a building, noise, 30 m above the map minimum."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-50, 50, (n, 2))
    z = 30 + 0.02 * xy[:, 0] + 0.4 * np.sin(xy[:, 1] / 9) + rng.normal(0, 0.03, n)
    z += np.where((xy[:, 0] > 10) & (xy[:, 0] < 25) & (xy[:, 1] > -5), 8.0, 0.0)  # a roof
    z += np.where(xy[:, 1] < -30, 0.15 * (xy[:, 1] + 30), 0.0)  # a steep ramp
    return np.c_[xy, z].astype(np.float32)


def assert_same_labels(xyz: np.ndarray) -> None:
    for residual in ("ssr", "rms"):
        ref = reference_cell_statistics(xyz, residual=residual)
        new = cell_statistics(xyz, residual=residual)
        np.testing.assert_array_equal(new.cell_of_point, ref["cell_of_point"])
        np.testing.assert_array_equal(new.n, ref["n"])
        np.testing.assert_array_equal(new.fit_ok, ref["fit_ok"])
        for key in ("std_z", "residual", "slope_deg"):
            np.testing.assert_allclose(getattr(new, key), ref[key], rtol=1e-7, atol=1e-9)
        for t in [*PRESETS.values(), Thresholds(10, 0.2, 0.3, 3.0)]:
            ref_pass = (
                (ref["n"] > t.n_min)
                & (ref["std_z"] < t.sigma_max)
                & ref["fit_ok"]
                & (ref["residual"] < t.rho_max)
                & (ref["slope_deg"] < t.theta_max_deg)
            )
            np.testing.assert_array_equal(evaluate_rules(new, t), ref_pass)


def test_blocked_statistics_give_the_reference_labels():
    assert_same_labels(terrain(100_000))  # three blocks of the moment pass


def test_sparse_wide_clouds_number_the_occupied_cells_like_the_dense_path():
    xyz = terrain(5_000, seed=3).astype(np.float64)
    xyz[-1, :2] = [4e6, -3e6]  # far outlier: the grid is too large to be dense
    assert_same_labels(xyz)


@pytest.mark.slow
def test_blocked_statistics_give_the_reference_labels_on_simulated_crops():
    """Real Algorithm-1 crops of a simulated preset (smoke scale): same cells, same labels."""
    from lzbench.pipeline import splits
    from lzbench.registry import create_dataset
    from lzbench.scales import get_scale

    crops = splits.map_crops(create_dataset("holyrood-paradise-sim", scale="smoke"), "val", get_scale("smoke"))
    assert crops
    for crop in crops:
        assert_same_labels(crop.cloud.xyz)
