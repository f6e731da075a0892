"""The Scherer heuristic on hand-made geometry whose labels are known."""

from __future__ import annotations

import importlib.util
import itertools

import numpy as np
import pytest
from lzbench.methods import scherer as scherer_module
from lzbench.methods.scherer import (
    PRESETS,
    CellStats,
    Scherer,
    Thresholds,
    _moment_sums,
    _moment_sums_compiled,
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
def test_blocked_statistics_give_the_reference_labels_on_simulated_crops(monkeypatch):
    """Real Algorithm-1 crops of a simulated preset (smoke scale): same cells, same labels."""
    from lzbench.pipeline import splits
    from lzbench.registry import create_dataset
    from lzbench.scales import get_scale

    crops = splits.map_crops(create_dataset("holyrood-paradise-sim", scale="smoke"), "val", get_scale("smoke"))
    assert crops
    for crop in crops:
        assert_same_labels(crop.cloud.xyz)
    if importlib.util.find_spec("numba") is not None:  # and the compiled kernels give the numpy path's
        for crop in crops:
            assert_paths_identical(crop.cloud.xyz, monkeypatch)


# ---- the compiled kernels (lzbench.jit) against the numpy path, bit for bit ---------------------

needs_numba = pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba is not installed")
STAT_FIELDS = ("point_key", "cell_of_key", "cell_of_point", "n", "std_z", "fit_ok", "residual", "slope_deg")


def stats_with(jit: str, monkeypatch: pytest.MonkeyPatch, xyz: np.ndarray, **kw: str) -> CellStats:
    monkeypatch.setenv("LZBENCH_JIT", jit)
    return cell_statistics(xyz, **kw)


def assert_paths_identical(xyz: np.ndarray, monkeypatch: pytest.MonkeyPatch) -> None:
    """CellStats arrays and labels of the compiled path equal the numpy path's exactly (NaN where NaN)."""
    for kw in ({"residual": "ssr"}, {"residual": "rms", "fit_success": "rank"}):
        ref = stats_with("0", monkeypatch, xyz, **kw)
        new = stats_with("1", monkeypatch, xyz, **kw)
        for key in STAT_FIELDS:
            a, b = getattr(ref, key), getattr(new, key)
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), key
    crop = PointCloud(np.ascontiguousarray(np.asarray(xyz)[:, :3]))
    for preset in ("scherer-default", "holyrood-paradise"):
        method = Scherer(preset=preset, tune=False)
        labels = []
        for jit in ("0", "1"):  # the per-crop stages (predict would refuse NaN coordinates first)
            monkeypatch.setenv("LZBENCH_JIT", jit)
            inputs = method.prepare(crop)
            labels.append(method.finish(method.forward(inputs), inputs, crop))
        assert labels[1].dtype == np.uint8 and np.array_equal(labels[1], labels[0])
        assert set(np.unique(labels[1])) <= {LZ, NON_LZ}


def raw_sums_identical(xyz: np.ndarray, ids: np.ndarray | None = None) -> int:
    """`_moment_sums_compiled` == `_moment_sums` bit for bit: raw (10, size) sums and cell ids."""
    pts = np.ascontiguousarray(xyz[:, :3])
    lo = pts.min(axis=0).astype(np.float64)
    nx = int(np.floor((pts[:, 0].max() - lo[0]) / 3.0)) + 1
    size = nx * (int(np.floor((pts[:, 1].max() - lo[1]) / 3.0)) + 1) if ids is None else int(ids.max()) + 1
    ref_sums, ref_flat = _moment_sums(pts, lo, 3.0, nx, size, None if ids is None else ids.copy())
    new_sums, new_flat = _moment_sums_compiled(pts, lo, 3.0, nx, size, None if ids is None else ids.copy())
    assert new_sums.shape == ref_sums.shape == (10, size)
    np.testing.assert_array_equal(new_sums, ref_sums)  # exact, NaN where NaN
    np.testing.assert_array_equal(new_flat, ref_flat)
    return size


@needs_numba
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_moment_sums_are_bitwise_numpys(dtype):
    xyz = terrain(80_000, seed=5).astype(dtype)  # three blocks of 32k points: per-block order matters
    raw_sums_identical(xyz)
    raw_sums_identical(xyz[:1000])  # one block
    # given ids (the sparse path): any numbering of the points into cells
    ids = np.random.default_rng(0).integers(0, 50, len(xyz))
    raw_sums_identical(xyz, ids)
    # a grid so large that a block is 4 * size points long, not 32k (and still two blocks)
    wide = xyz.copy()
    wide[::7, :2] *= 3
    size = raw_sums_identical(wide)
    assert 4 * size > scherer_module._BLOCK and len(wide) > 4 * size


@needs_numba
def test_compiled_statistics_and_labels_equal_the_numpy_path(monkeypatch):
    assert_paths_identical(terrain(100_000), monkeypatch)  # multi-block dense grid, float32
    assert_paths_identical(terrain(20_000, seed=1).astype(np.float64), monkeypatch)  # float64 input
    assert_paths_identical(np.c_[terrain(3_000, seed=2), np.ones(3_000, np.float32)], monkeypatch)  # 4 columns
    assert_paths_identical(grid_points(0, 30, 0, 30), monkeypatch)  # points exactly on cell edges


@needs_numba
def test_compiled_path_on_edge_cases(monkeypatch):
    one = np.array([[1.0, 2.0, 3.0]], np.float32)
    assert_paths_identical(one, monkeypatch)  # one point
    assert len(stats_with("1", monkeypatch, one)) == 1
    assert_paths_identical(grid_points(0.1, 2.9, 0.1, 2.9), monkeypatch)  # one cell
    assert_paths_identical(np.c_[np.linspace(0.1, 2.9, 40), np.full(40, 1.5), np.zeros(40)], monkeypatch)  # a line
    bad = terrain(5_000, seed=4)
    bad[10, 2], bad[20, 2], bad[30, 2] = np.nan, np.inf, -np.inf  # spoil their own cells only
    assert_paths_identical(bad, monkeypatch)
    new = stats_with("1", monkeypatch, bad)
    spoiled = np.unique(new.cell_of_point[[10, 20, 30]])
    assert np.isnan(new.std_z[spoiled]).all() and np.isfinite(np.delete(new.std_z, spoiled)).all()
    all_bad = np.zeros((10, 3), np.float32)
    all_bad[:, 2] = np.nan  # z_min NaN is replaced by 0, as in the numpy path
    assert_paths_identical(all_bad, monkeypatch)
    sparse = terrain(5_000, seed=3).astype(np.float64)
    sparse[-1, :2] = [4e6, -3e6]  # far outlier: the sparse path
    assert_paths_identical(sparse, monkeypatch)
    keyed = stats_with("1", monkeypatch, sparse)
    assert np.array_equal(keyed.cell_of_key, np.arange(len(keyed)))  # sparse: keys are the cells
    sparse32 = sparse.astype(np.float32)
    assert_paths_identical(sparse32, monkeypatch)
    # bad input fails the same way on both paths
    nan_x = terrain(100)
    nan_x[3, 0] = np.nan
    for jit in ("0", "1"):
        with pytest.raises(DataError, match="NaN|span"):
            stats_with(jit, monkeypatch, nan_x)


@needs_numba
def test_the_switch_selects_the_path(monkeypatch):
    xyz = terrain(5_000, seed=6)

    def broken(*args: object) -> None:
        raise AssertionError("the other path ran")

    with monkeypatch.context() as m:
        m.setattr(scherer_module, "_moment_sums", broken)
        stats_with("1", m, xyz)  # compiled: never calls the numpy sums
        with pytest.raises(AssertionError, match="other path"):
            stats_with("0", m, xyz)
    with monkeypatch.context() as m:
        m.setattr(scherer_module, "_moments_kernel", broken)
        stats_with("0", m, xyz)
        with pytest.raises(AssertionError, match="other path"):
            stats_with("1", m, xyz)


@needs_numba
def test_moments_kernel_rejects_ids_outside_the_grid():
    xyz = terrain(100)
    lo = xyz.min(axis=0).astype(np.float64)
    with pytest.raises(ValueError, match="outside the grid"):
        _moment_sums_compiled(xyz, lo, 3.0, 40, 5, ids=np.full(100, 7, np.int64))
