"""ConvPoint: exact SegBig parameter count, the continuous convolution's invariances, KNN against
brute force, the reduction samplers, sliding-block score accumulation (every sample counts) and a
short training run on a hand-made crop (flat ground is LZ, rough ground is not)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest
import torch
from lzbench.methods.convpoint import (
    BlockIndex,
    ConvPoint,
    SegBig,
    accumulate_block_scores,
    block_centres,
    box_members,
    fill_unsampled,
)

from lzbench.errors import DataError, OptionError
from lzbench.nn.budget import PLATEAU_RULE
from lzbench.nn.ptconv import (
    PtConv,
    farthest_point_sample,
    kdtree_knn,
    knn,
    least_used_sample,
    least_used_sample_loop,
    random_sample,
)
from lzbench.registry import create_method, get_method_class
from lzbench.types import LZ, NON_LZ, PointCloud

torch.set_num_threads(1)


def rough_and_flat_crop(seed: int, size: float = 32.0, density: float = 2.0) -> PointCloud:
    """A square crop centred on 0: flat ground (1 cm noise) for x < 0 is LZ, ground with 0-1.5 m of
    random roughness for x >= 0 is non-LZ; a few points are unlabeled."""
    rng = np.random.default_rng(seed)
    n = int(size * size * density)
    xy = rng.uniform(-size / 2, size / 2, (n, 2))
    rough = xy[:, 0] >= 0
    z = np.where(rough, rng.uniform(0, 1.5, n), rng.normal(0, 0.01, n))
    labels = np.where(rough, NON_LZ, LZ).astype(np.uint8)
    labels[rng.random(n) < 0.02] = 0
    return PointCloud(np.column_stack([xy, z]).astype(np.float32), labels=labels)


def test_reference_parameter_count():
    # one constant input feature, 2 outputs: the LZ setting (docs/reference.md §4.2)
    assert sum(p.numel() for p in SegBig(1, 2).parameters()) == 2_328_754
    assert sum(p.numel() for p in SegBig(1, 8).parameters()) == 2_329_528  # Semantic3D nocolor
    assert ConvPoint.reference_params == 2_328_754
    assert get_method_class("convpoint") is ConvPoint and ConvPoint.input == "map-crop"
    assert ConvPoint(scale="smoke").network() is None  # the sampler does not export


@pytest.mark.parametrize("backend", ["torch", "kdtree", "grid"])
def test_knn_matches_brute_force(backend):
    g = torch.Generator().manual_seed(0)
    ref = torch.rand((2, 300, 3), generator=g) * 16 + 1000.0  # far from the origin on purpose
    query = torch.rand((2, 70, 3), generator=g) * 16 + 1000.0
    got = knn(query, ref, 5, max_elements=2000, backend=backend)  # forces many chunks
    d = ((query.double()[:, :, None] - ref.double()[:, None]) ** 2).sum(-1)
    want = d.topk(5, dim=2, largest=False).indices
    assert got.shape == (2, 70, 5)
    assert torch.equal(got, want)


def test_batched_kdtree_keeps_every_cloud_apart():
    # clouds of very different sizes and places share one tree: each point's neighbours must still be
    # its own cloud's nearest, exactly as brute force finds them
    rng = np.random.default_rng(4)
    ref = rng.uniform(0, 1, (3, 400, 3)) * np.array([[[16.0]], [[0.5]], [[300.0]]]) + np.array(
        [[[0.0]], [[-40.0]], [[5e3]]]
    )
    query = ref[:, :90] + rng.normal(0, 0.01, (3, 90, 3))
    got = kdtree_knn(query, ref, 7)
    d = ((query[:, :, None] - ref[:, None]) ** 2).sum(-1)
    assert np.array_equal(got, np.argsort(d, axis=2, kind="stable")[:, :, :7])


@pytest.mark.parametrize(
    ("b", "n", "k", "m"), [(2, 30, 3, 8), (3, 300, 16, 250), (2, 3000, 16, 2048), (4, 64, 8, 16), (2, 16, 4, 16)]
)
@pytest.mark.parametrize("jit", ["1", "0"])
def test_least_used_sampler_equals_the_one_pick_loop(b, n, k, m, jit, monkeypatch):
    # the phase-parallel picker (jit off) and the compiled heap (jit on) must give the loop's picks in
    # the loop's order, duplicates included
    monkeypatch.setenv("LZBENCH_JIT", jit)
    g = torch.Generator().manual_seed(n)
    pts = torch.rand((b, n, 3), generator=g) * torch.tensor([16.0, 16.0, 2.0])
    pts[:, n // 2 :] = pts[:, : n - n // 2]  # exact duplicates, as sampling with replacement gives
    table = knn(pts, pts, k)
    want = least_used_sample_loop(table, m, torch.Generator().manual_seed(7))
    got = least_used_sample(table, m, torch.Generator().manual_seed(7))
    assert torch.equal(got, want)
    assert all(len(set(row.tolist())) == m for row in got)


@pytest.mark.parametrize("jit", ["1", "0"])
def test_least_used_sampler_on_a_block_of_few_distinct_points(jit, monkeypatch):
    # an edge block of 5 points sampled to 3,000 with replacement: every neighbourhood is duplicates
    monkeypatch.setenv("LZBENCH_JIT", jit)
    g = torch.Generator().manual_seed(3)
    pts = (torch.rand((1, 5, 3), generator=g) * 16)[:, torch.randint(0, 5, (3000,), generator=g)]
    table = knn(pts, pts, 16)
    got = least_used_sample(table, 2048, torch.Generator().manual_seed(0))
    assert torch.equal(got, least_used_sample_loop(table, 2048, torch.Generator().manual_seed(0)))
    assert len(set(got[0].tolist())) == 2048


def test_knn_rejects_too_many_neighbours():
    with pytest.raises(ValueError):
        knn(torch.zeros(1, 2, 3), torch.zeros(1, 3, 3), 4)


def test_first_mlp_layer_shortcut_equals_the_explicit_differences():
    torch.manual_seed(0)
    conv = PtConv(3, 5)
    rel = torch.randn(2, 7, 4, 3, requires_grad=True)
    fast, slow = conv._first_layer(rel), conv.reference_first_layer(rel)
    torch.testing.assert_close(fast, slow, rtol=1e-5, atol=1e-5)
    g_fast = torch.autograd.grad(fast.sum(), (conv.centers, conv.mlp[0].weight))
    g_slow = torch.autograd.grad(slow.sum(), (conv.centers, conv.mlp[0].weight))
    for a, b in zip(g_fast, g_slow):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_ptconv_is_translation_and_scale_invariant():
    torch.manual_seed(0)
    conv = PtConv(4, 6)
    pts = torch.rand(1, 40, 3)
    x = torch.randn(1, 40, 4)
    nxt = pts[:, :10]
    nbr = knn(nxt, pts, 8)
    base = conv(x, pts, nbr, nxt)
    shift = torch.tensor([100.0, -50.0, 7.0])
    # neighbourhoods are normalised by their largest distance: moving or scaling them changes nothing
    torch.testing.assert_close(conv(x, pts + shift, nbr, nxt + shift), base, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(conv(x, pts * 3.0, nbr, nxt * 3.0), base, rtol=1e-4, atol=1e-4)
    # but the features matter, linearly
    torch.testing.assert_close(conv(2 * x, pts, nbr, nxt), 2 * base, rtol=1e-4, atol=1e-4)


def test_least_used_sampler_spreads_its_picks():
    # points on a line, K = 3 (self and two neighbours): while unused points remain, a pick is
    # never next to an earlier one; with m = N every point is picked once
    line = torch.arange(30, dtype=torch.float32)[None, :, None].repeat(1, 1, 3)
    nbr = knn(line, line, 3)
    g = torch.Generator().manual_seed(1)
    picks = least_used_sample(nbr, 8, g)[0]
    gaps = (picks[:, None] - picks[None, :]).abs() + 100 * torch.eye(8, dtype=torch.long)
    assert int(gaps.min()) >= 2
    full = least_used_sample(nbr, 30, torch.Generator().manual_seed(2))[0]
    assert sorted(full.tolist()) == list(range(30))


def test_other_samplers_pick_distinct_points():
    pts = torch.rand(2, 50, 3)
    for picks in (
        farthest_point_sample(pts, 20, torch.Generator().manual_seed(0)),
        random_sample(2, 50, 20, torch.Generator().manual_seed(0)),
    ):
        assert picks.shape == (2, 20)
        assert all(len(set(row.tolist())) == 20 for row in picks)


def test_segbig_runs_every_sampler_on_a_reduced_schedule():
    for sampler in ("least-used", "fps", "random"):
        torch.manual_seed(0)
        net = SegBig(1, 2, width=0.125, schedule=(64, 32, 16, 8, 8, 4), sampler=sampler).eval()
        pts = torch.rand(2, 80, 3) * 16
        out = net(torch.ones(2, 80, 1), pts, torch.Generator().manual_seed(0))
        assert out.shape == (2, 80, 2) and torch.isfinite(out).all()
    with pytest.raises(ValueError):
        net(torch.ones(1, 10, 1), torch.rand(1, 10, 3))  # fewer points than the first reduction


def test_every_sample_counts_in_the_accumulated_scores():
    # two blocks; point 0 is sampled twice in block 0, point 2 twice in block 1, point 3 never
    idx = np.array([[0, 0, 1], [1, 2, 2]])
    logits = np.array([[[1.0, 0.0], [2.0, 0.5], [0.0, 3.0]], [[0.0, 1.0], [4.0, 0.0], [1.0, 1.0]]])
    scores, counts = accumulate_block_scores(4, idx, logits)
    assert counts.tolist() == [2, 2, 2, 0]
    np.testing.assert_allclose(scores, [[3.0, 0.5], [0.0, 4.0], [5.0, 1.0], [0.0, 0.0]])
    # numpy's `a[idx] += b` (the reference) would have kept one sample of point 0: [2.0, 0.5]
    probs, _ = accumulate_block_scores(4, idx, logits, mode="softmax")
    np.testing.assert_allclose(probs.sum(axis=1), counts)
    xyz = np.array([[0, 0, 0], [5, 0, 0], [10, 0, 0], [9, 0, 0]], float)
    filled = fill_unsampled(xyz, scores, counts)
    np.testing.assert_allclose(filled[3], scores[2])  # the nearest sampled point is point 2
    np.testing.assert_allclose(filled[:3], scores[:3])


def test_block_grid_and_box_queries():
    xy = np.array([[-0.5, 3.0], [7.9, -8.1], [8.1, 0.0], [15.0, 15.0]])
    # the code: unique(int(xy / step)) * step, truncating toward zero
    assert block_centres(xy, 8.0).tolist() == [[0.0, -8.0], [0.0, 0.0], [8.0, 0.0], [8.0, 8.0]]
    assert block_centres(xy, 8.0, "centred").tolist() == [[-4.0, 4.0], [4.0, -12.0], [12.0, 4.0], [12.0, 12.0]]
    index = BlockIndex(xy)
    assert index.box(0.0, 0.0, 8.0).tolist() == [0]  # |y| = 8.1 and |x| = 8.1 fall outside
    assert index.box(8.0, 0.0, 8.0).tolist() == [2]
    assert index.box(8.0, -8.0, 8.0).tolist() == [1]  # the box is strict: |y + 8| = 8 is out
    assert sorted(index.box(4.0, 0.0, 20.0).tolist()) == [0, 1, 2, 3]


def test_fitted_grid_covers_every_point_with_fewer_blocks():
    # a partial crop (as in flight): 36 m x 100 m of points, 16 m blocks tiling it
    rng = np.random.default_rng(2)
    xy = rng.uniform([-50.0, -50.0], [-14.0, 50.0], (20000, 2))
    fit = block_centres(xy, 16.0, "fit", 16.0)
    inside = (np.abs(xy[:, None, :] - fit[None]) < 8.0).all(axis=2)
    assert inside.any(axis=1).all()  # every point lies in a block
    assert len(fit) == 3 * 7 < len(block_centres(xy, 16.0, "centred"))
    assert (fit.min(axis=0) - 8.0 >= xy.min(axis=0) - 0.1).all()  # no block sticks out past the cloud
    # overlapping blocks (step 8 m of a 16 m block): centres at most a step apart
    over = block_centres(xy, 8.0, "fit", 16.0)
    assert len(over) == 4 * 12  # ceil((36 - 16) / 8) + 1 by ceil((100 - 16) / 8) + 1
    assert np.diff(np.unique(over[:, 1])).max() <= 8.0
    assert block_centres(xy[:1], 16.0, "fit", 16.0).tolist() == [xy[0].tolist()]
    with pytest.raises(ValueError, match="grid must be"):
        block_centres(xy, 16.0, "other")


def test_box_members_equals_the_block_index():
    rng = np.random.default_rng(0)
    grid = (rng.integers(-400, 400, (4000, 2)) / 25).astype(np.float32)  # ties in x, points on box edges
    xy = np.concatenate([grid, rng.uniform(-20, 20, (4000, 2)).astype(np.float32)])
    index = BlockIndex(xy)
    for k in rng.integers(0, len(xy), 200):
        cx, cy = xy[k].astype(np.float64)
        assert np.array_equal(box_members(xy, cx, cy, 8.0), index.box(cx, cy, 8.0))


class _View(Sequence[PointCloud]):
    """Clouds behind an index, not a list: what a streamed (paper-scale) split hands to fit."""

    def __init__(self, clouds: list[PointCloud]):
        self.clouds = clouds

    def __len__(self) -> int:
        return len(self.clouds)

    def __getitem__(self, i):  # type: ignore[override]
        return self.clouds[i]


def test_a_streamed_split_trains_exactly_as_a_list():
    train, val = [rough_and_flat_crop(s) for s in range(3)], [rough_and_flat_crop(9)]
    states = []
    for wrap in (list, _View):
        method = create_method("convpoint", scale="smoke", seed=3, max_steps=3)
        report = method.fit(wrap(train), wrap(val), progress=False)
        assert report["steps"] == 3
        states.append(method.state_dict()["model"])
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])


def test_a_streamed_split_names_a_bad_crop_when_drawn():
    bad = rough_and_flat_crop(0)
    bad = bad.with_fields(labels=np.full(len(bad), 3, np.uint8))
    method = create_method("convpoint", scale="smoke", max_steps=1)
    with pytest.raises(DataError, match="training crop 0 has labels outside 0/1/2"):
        method.fit(_View([bad]), _View([bad]), progress=False)
    with pytest.raises(DataError, match="no validation crops"):
        method.fit(_View([bad]), _View([]), progress=False)


def test_fit_reports_its_budget_and_learning_curve():
    train, val = [rough_and_flat_crop(s, size=20.0) for s in range(2)], [rough_and_flat_crop(9, size=20.0)]
    # 24 samples of batch 4 = 6 steps = 3 epochs of 2 iterations, validated after each
    method = create_method("convpoint", scale="smoke", seed=1, max_samples=24, iters_per_epoch=2, val_every=1)
    report = method.fit(train, val, progress=False)
    assert report["epochs"] == 3 and report["steps"] == 6
    assert report["budget"] == {"unit": "samples", "steps": 6, "batch_size": 4, "samples": 24, "max_samples": 24}
    curve = report["learning_curve"]
    assert [p["step"] for p in curve] == [2, 4, 6] and [p["samples"] for p in curve] == [8, 16, 24]
    assert all(0.0 <= p["holdout_miou"] <= 1.0 for p in curve)
    assert all(a["seconds"] < b["seconds"] for a, b in zip(curve, curve[1:]))
    assert max(p["holdout_miou"] for p in curve) == pytest.approx(report["best_val_miou"])
    assert report["converged"] is False  # fewer than four validations never count as a plateau
    assert report["plateau_rule"] == PLATEAU_RULE and report["stopped_at_plateau"] is False


def test_prediction_labels_every_point():
    method = ConvPoint(scale="smoke", seed=0)
    crop = rough_and_flat_crop(3)
    pred = method.predict(crop)
    assert pred.shape == (len(crop),) and pred.dtype == np.uint8
    assert set(np.unique(pred)) <= {LZ, NON_LZ}
    assert np.array_equal(pred, method.predict(crop))  # deterministic by seed


def test_fit_rejects_bad_input():
    method = ConvPoint(scale="smoke")
    crop = rough_and_flat_crop(0)
    with pytest.raises(DataError):
        method.fit([crop.with_fields(labels=None)], [crop], progress=False)
    with pytest.raises(DataError):
        method.fit([], [crop], progress=False)
    with pytest.raises(OptionError, match="option 'npoints' is 100, below the first reduction 256"):
        ConvPoint(scale="smoke", npoints=100)  # below the first reduction of the schedule
    with pytest.raises(OptionError, match="option 'schedule' must be 6 non-increasing"):
        ConvPoint(scale="smoke", schedule=(256, 128))
    with pytest.raises(OptionError, match="option 'sampler' cannot be 'grid'; allowed: 'least-used', 'fps'"):
        ConvPoint(scale="smoke", sampler="grid")


@pytest.mark.slow
def test_short_training_learns_flat_versus_rough():
    train = [rough_and_flat_crop(s) for s in range(3)]
    val = [rough_and_flat_crop(10)]
    # 80 steps at lr 3e-4: at the default 1e-3 these 60-step runs are chaotic (float32 rounding of the
    # gradients alone decides between ~0.25 and ~0.95 held-out mIoU, seed by seed, for the chunked
    # PtConv and the whole-layer one alike); at 3e-4 both learn (docs/perf/convpoint.md)
    method = create_method("convpoint", scale="smoke", seed=0, epochs=8, val_every=4, lr=3e-4)
    report = method.fit(train, val, progress=False)
    assert report["last_loss"] < 0.8 * report["first_loss"]
    assert report["best_val_miou"] > 0.8  # a constant label gives at most ~0.34
    assert report["iterations"] == 80 and report["params"] == method.num_params()
    pred = method.predict(val[0])
    labelled = val[0].labels > 0
    # a constant label scores ~0.5; predict draws other block samples than validation (a 32 m crop of
    # 2,048 points in 512-point blocks: a third of the points are filled from a neighbour)
    assert (pred[labelled] == val[0].labels[labelled]).mean() > 0.8


@pytest.mark.slow
def test_training_is_deterministic_under_a_seed():
    train, val = [rough_and_flat_crop(1)], [rough_and_flat_crop(2)]
    states = []
    for seed in (5, 5, 6):
        method = create_method("convpoint", scale="smoke", seed=seed, epochs=1, iters_per_epoch=2)
        method.fit(train, val, progress=False)
        states.append(method.state_dict()["model"])
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    assert not all(torch.equal(states[0][k], states[2][k]) for k in states[0])


def test_scores_are_mean_logit_probabilities_that_agree_with_the_labels():
    method = ConvPoint(scale="smoke", seed=0)
    crop = rough_and_flat_crop(4)
    labels, scores = method.predict_scores(crop)
    assert np.array_equal(labels, method.predict(crop))
    assert scores.dtype == np.float32 and 0 <= scores.min() and scores.max() <= 1
    assert np.array_equal(scores > 0.5, labels == LZ)
    inputs = method.prepare(crop)
    logits = method.forward(inputs)
    sums, counts = accumulate_block_scores(len(crop), inputs["sample_idx"], logits)
    hit = np.flatnonzero(counts > 0)[:50]
    mean = sums[hit] / counts[hit, None]
    want = 1 / (1 + np.exp(mean[:, 1] - mean[:, 0]))  # softmax of the mean logits, class 0 = LZ
    np.testing.assert_allclose(scores[hit], want, rtol=1e-5, atol=1e-6)
