"""Per-point LZ scores: `Method.predict_scores` and each method's `scores` hook (docs/predict.md, LZ scores).

Every method's scores are float32 in [0, 1], one per point, from the pass that gives `predict`'s
labels; a method's own score is above 0.5 exactly where its label is LZ (networks: through every
back-projection; scherer: its margin to the thresholds on known geometry).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lzbench.methods.lz_scores import KNN_LEVELS, agree, knn_scores, lz_probability, nla_scores
from test_contract import crop_like, ring_scan  # the contract tests' hand-made crops and VLP-16 scans

from lzbench.method import Method
from lzbench.registry import create_method, get_method_class, list_methods
from lzbench.types import LZ, NON_LZ, PointCloud

torch.set_num_threads(1)


def _cloud(name: str) -> PointCloud:
    return crop_like(20) if get_method_class(name).input == "map-crop" else ring_scan(20)


def _check(method: Method, cloud: PointCloud) -> tuple[np.ndarray, np.ndarray]:
    labels, scores = method.predict_scores(cloud)
    assert scores.shape == (len(cloud),) and scores.dtype == np.float32
    assert np.isfinite(scores).all() and scores.min() >= 0 and scores.max() <= 1
    np.testing.assert_array_equal(labels, method.predict(cloud))
    return labels, scores


SLOW = {"convpoint"}  # ~5 s for its two passes on 2 CPU cores


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in list_methods()])
def test_every_method_scores_each_point_with_predicts_labels(name: str):
    method = create_method(name, scale="smoke", seed=0)
    labels, scores = _check(method, _cloud(name))
    if type(method).scores is Method.scores:  # no hook: the scores are the labels
        np.testing.assert_array_equal(scores, (labels == LZ).astype(np.float32))
    else:
        np.testing.assert_array_equal(scores > 0.5, labels == LZ)


NETWORK_CASES = [
    ("cenet-ortho", {}),  # pixel back-projection
    ("cenet-ortho", {"backproject": "knn"}),
    ("cenet-spherical", {}),  # knn
    ("cenet-spherical", {"backproject": "pixel"}),
    ("fidnet", {}),  # nla
    ("fidnet", {"backproject": "knn"}),
]


@pytest.mark.parametrize(("name", "options"), NETWORK_CASES)
def test_network_scores_are_probabilities_that_agree_with_the_labels(name: str, options: dict):
    method = create_method(name, scale="smoke", seed=1, **options)
    cloud = _cloud(name)
    labels, scores = _check(method, cloud)
    assert np.mean((scores > 0.5) == (labels == LZ)) >= 0.999
    assert len(np.unique(scores)) > 10, "a probability, not a label"
    # where the point's label is its own pixel's, the score is that pixel's softmax P(LZ)
    inputs = method.prepare(cloud)
    logits = np.asarray(method.forward(inputs))
    logits = logits[0] if logits.ndim == 4 else logits
    prob = lz_probability(logits)
    proj = inputs["proj"]
    inside = np.asarray(proj.px) >= 0
    own = np.zeros(len(cloud), np.float32)
    own[inside] = prob[proj.py[inside], proj.px[inside]]
    mode = options.get("backproject", method.settings.backproject)
    if mode == "pixel":
        np.testing.assert_array_equal(scores[inside], agree(own, labels)[inside])
    else:  # knn / nla: most points keep their own pixel's probability
        same = (own > 0.5) == (labels == LZ)
        assert np.mean(np.isclose(scores[same], own[same], atol=1e-6)) > 0.9


def test_softmax_over_the_two_point_classes():
    logits = np.zeros((3, 1, 3), np.float32)
    logits[1, 0] = [2.0, 0.0, -1.0]
    logits[2, 0] = [0.0, 0.0, 1.0]
    logits[0, 0] = 50.0  # the empty-pixel class does not enter a point's score
    np.testing.assert_allclose(lz_probability(logits)[0], [1 / (1 + np.exp(-2)), 0.5, 1 / (1 + np.exp(2))], rtol=1e-6)


class _Proj:
    """A hand-made 1 x 5 range image: every pixel holds one point at range 10."""

    def __init__(self, w: int = 5):
        self.px = np.arange(w)
        self.py = np.zeros(w, np.int64)
        self.range = np.full(w, 10.0, np.float32)
        self.range_image = np.full((1, w), 10.0, np.float32)
        self.mask = np.ones((1, w), bool)


def test_knn_scores_bracket_the_voters_median_and_keep_the_label():
    from lzbench.pipeline.spherical import knn_backproject

    proj = _Proj()
    prob = np.array([[0.95, 0.85, 0.35, 0.75, 0.05]], np.float32)
    pix = np.where(prob >= 0.5, LZ, NON_LZ).astype(np.uint8)

    def vote(image: np.ndarray) -> np.ndarray:
        return knn_backproject(image, proj, knn=3, search=3, cutoff=1.0)

    labels = vote(pix)
    scores = agree(knn_scores(prob, pix, labels, proj, vote), labels)
    np.testing.assert_array_equal(scores > 0.5, labels == LZ)
    # point 2 (own 0.35) is outvoted by 0.85 and 0.75: its score moves into the voters' median band
    assert labels[2] == LZ and 0.7 <= scores[2] <= 0.8
    assert scores[0] == np.float32(0.95) and 0.5 in KNN_LEVELS


def test_nla_scores_take_the_pixel_the_label_came_from():
    from lzbench.pipeline.spherical import nla_backproject

    proj = _Proj(300)  # wider than 256 pixels: the pixel index needs two uint8 digits
    proj.range = proj.range.copy()
    proj.range[7] = 10.5  # no pixel at its range: NLA takes the nearest range in its window
    proj.range_image[0, 8] = 10.4
    prob = np.linspace(0, 1, 300, dtype=np.float32)[None]
    got = nla_scores(prob, proj)
    assert got[7] == prob[0, 8] and got[100] == prob[0, 100] and got[299] == prob[0, 299]
    labels = nla_backproject(np.where(prob >= 0.5, LZ, NON_LZ), proj)
    np.testing.assert_array_equal(agree(got, labels) > 0.5, labels == LZ)


def test_scherer_margin_score_is_above_half_exactly_on_flat_ground():
    rng = np.random.default_rng(0)
    g = np.arange(0.0, 30, 0.5)
    gx, gy = (a.ravel() for a in np.meshgrid(g, g))
    z = rng.normal(0, 0.01, len(gx))
    wall = gx >= 21  # the last three 3 m columns of cells: a 10 m step wall / a 40 degree slope
    z[wall & (gy < 15)] += np.where((gx[wall & (gy < 15)] % 3) < 1.5, 0.0, 10.0)
    z[wall & (gy >= 15)] += np.tan(np.deg2rad(40)) * (gx[wall & (gy >= 15)] - 21)
    cloud = PointCloud(np.c_[gx, gy, z].astype(np.float32))
    method = create_method("scherer", scale="smoke", preset="scherer-default")
    labels, scores = _check(method, cloud)
    np.testing.assert_array_equal(labels, np.where(wall, NON_LZ, LZ))
    np.testing.assert_array_equal(scores > 0.5, labels == LZ)
    assert scores[~wall].min() > 0.9 and scores[wall].max() < 0.1  # far from every threshold both ways


@pytest.mark.slow
def test_predict_writes_probability_scores_for_a_network(tmp_path):
    import json

    import laspy
    from test_predict import _predict, _synthetic_laz, _tiny_cenet_checkpoint

    src = tmp_path / "tile.laz"
    _synthetic_laz(src)
    ckpt = tmp_path / "tiny.pt"
    _tiny_cenet_checkpoint(ckpt)
    assert _predict(str(src), "--checkpoint", str(ckpt), "--out", str(tmp_path / "P")) == 0
    las = laspy.read(str(tmp_path / "P" / "tile.laz"))
    score, label = np.asarray(las["lz_score"]), np.asarray(las["lz_label"])
    scored = np.isfinite(score)
    assert scored.sum() > 0.99 * len(score)
    assert len(np.unique(score[scored])) > 10, "a network's scores are probabilities, not 0/1"
    np.testing.assert_array_equal(score[scored] > 0.5, label[scored] == LZ)
    meta = json.loads(next((tmp_path / "P").glob("*.predict.json")).read_text())
    assert meta["score_source"] == "method"


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in list_methods()])
def test_the_runners_timed_pass_gives_predict_scores_scores(name: str):
    """The operating point takes its evaluation scores from the timed pass (no second pass): they must
    be exactly `predict_scores`' under the stages the runner deploys for the reference backend."""
    from lzbench.backends import REFERENCE_BACKEND
    from lzbench.results import NO_NETWORK
    from lzbench.runner.evaluate import EvalRunner, deploy
    from lzbench.runner.sources import EvalItem

    method = create_method(name, scale="smoke", seed=0)
    clouds = [_cloud(name), _cloud(name)]
    for cloud in clouds:
        cloud.labels = np.where(np.arange(len(cloud)) % 3 == 0, LZ, NON_LZ).astype(np.uint8)
    items = [EvalItem(c, i, crop_ms=0.0) for i, c in enumerate(clouds)]
    backend = REFERENCE_BACKEND if get_method_class(name).learned else NO_NETWORK
    stages, _ = deploy(method, backend, items, items, 1, "cpu")
    result = EvalRunner(warmup=1, progress=False).run(name, stages, items, with_sites=False, with_scores=True)
    assert result.scores is not None and len(result.scores) == len(items)
    for cloud, labels, scores in zip(clouds, result.predictions, result.scores):
        want_labels, want_scores = method.predict_scores(cloud)
        np.testing.assert_array_equal(labels, want_labels)
        np.testing.assert_array_equal(scores, want_scores)
    assert EvalRunner(warmup=0, progress=False).run(name, stages, items, with_sites=False).scores is None
