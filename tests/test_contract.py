"""The method contract, over every registered method (lzbench.registry.list_methods()).

Each method is fitted at the smoke scale on tiny hand-made data (map-crop methods: crop-like clouds
with landable ground and non-LZ objects; raw-scan methods: VLP-16-like ring scans), then must give
exactly one label in {1 LZ, 2 non-LZ} per input point, the same labels for the same seed, and a
DataError for an empty cloud. A new method is one file plus this test passing.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lzbench.errors import DataError, OptionError
from lzbench.registry import create_method, get_method_class, list_methods
from lzbench.types import LZ, NON_LZ, PointCloud

torch.set_num_threads(1)


def crop_like(seed: int, n: int = 3000) -> PointCloud:
    """A 100 m x 100 m crop in its local frame: flat ground with a building, trees and a slope."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-50, 50, (n, 2))
    z = rng.normal(0.0, 0.03, n)
    building = (np.abs(xy[:, 0] - 15) < 10) & (np.abs(xy[:, 1] + 10) < 8)
    tree = np.hypot(xy[:, 0] + 20, xy[:, 1] - 20) < 6
    slope = xy[:, 0] < -35
    z[building] += 8.0
    z[tree] += rng.uniform(2, 12, int(tree.sum()))
    z[slope] += (-35 - xy[slope, 0]) * 0.6
    non_lz = building | tree | slope
    return PointCloud(
        np.c_[xy, z].astype(np.float32),
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        labels=np.where(non_lz, NON_LZ, LZ).astype(np.uint8),
        materials=np.where(non_lz, 2, 1).astype(np.uint8),
    )


def ring_scan(seed: int, azimuths: int = 256) -> PointCloud:
    """A VLP-16-like scan from 2 m above flat ground: 16 rings from -15 to +15 degrees.

    Rays going down hit the ground (LZ) or a box on it (non-LZ); rays going up hit a wall 30 m out.
    """
    rng = np.random.default_rng(seed)
    el = np.deg2rad(np.linspace(-15, 15, 16))[:, None].repeat(azimuths, 1)
    az = np.linspace(-np.pi, np.pi, azimuths, endpoint=False)[None, :].repeat(16, 0) + rng.normal(0, 1e-3, el.shape)
    ring = np.arange(16)[:, None].repeat(azimuths, 1)
    down = el < -np.deg2rad(0.5)
    r = np.where(down, 2.0 / np.sin(np.maximum(-el, 1e-3)), 30.0 / np.cos(el))
    r = np.minimum(r, 60.0) + rng.normal(0, 0.01, el.shape)
    box = down & (np.abs(az - 0.8) < 0.3)
    r[box] = np.minimum(r[box], 6.0)
    xyz = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], -1).reshape(-1, 3)
    labels = np.where((down & ~box).ravel(), LZ, NON_LZ).astype(np.uint8)
    t = ((az + np.pi) / (2 * np.pi) * 0.1).ravel()
    return PointCloud(
        xyz.astype(np.float32),
        intensity=rng.uniform(0, 1, xyz.shape[0]).astype(np.float32),
        time=t.astype(np.float64),
        ring=ring.ravel().astype(np.uint16),
        labels=labels,
    )


def tiny_data(input_kind: str) -> tuple[list[PointCloud], list[PointCloud], PointCloud]:
    make = crop_like if input_kind == "map-crop" else ring_scan
    return [make(s) for s in range(3)], [make(10)], make(20)


def fitted(name: str, seed: int):
    cls = get_method_class(name)
    train, val, test = tiny_data(cls.input)
    method = create_method(name, scale="smoke", seed=seed)
    method.fit(train, val, progress=False)
    return method, test


@pytest.mark.slow
@pytest.mark.parametrize("name", list_methods())
def test_method_contract(name: str):
    cls = get_method_class(name)
    assert cls.input in ("map-crop", "raw-scan") and cls.name == name
    method, test = fitted(name, seed=0)

    labels = np.asarray(method.predict(test))
    assert labels.shape == (len(test),), "exactly one label per input point"
    assert set(np.unique(labels).tolist()) <= {LZ, NON_LZ}, "labels are 1 (LZ) or 2 (non-LZ), never 0"

    # the three stages the runner times give what predict gives
    inputs = method.prepare(test)
    staged = np.asarray(method.finish(method.forward(inputs), inputs, test))
    np.testing.assert_array_equal(staged, labels)

    again, _ = fitted(name, seed=0)
    np.testing.assert_array_equal(np.asarray(again.predict(test)), labels, err_msg="not deterministic under a seed")

    with pytest.raises(DataError):
        method.predict(PointCloud(np.zeros((0, 3), np.float32)))

    if cls.learned and method.network() is not None:  # what backends are handed must run
        from lzbench.backends import create_backend

        args = tuple(method.network_inputs(inputs))
        assert all(isinstance(a, np.ndarray) for a in args)
        net = method.network()
        assert not net.training, "network() is handed to backends in eval mode"
        # the eager backend on network() is what the runner times: it must give predict's labels
        backend = create_backend("torch", threads=1)
        backend.load(net, args)
        via_backend = np.asarray(method.finish(backend.predict(args), inputs, test))
        np.testing.assert_array_equal(via_backend, labels)


@pytest.mark.parametrize("name", list_methods())
def test_method_options_contract(name: str):
    """Options go through lzbench.method.resolve_options: one error type, naming the method."""
    with pytest.raises(OptionError, match=f"^{name}: option 'no_such_option' is unknown; known options: "):
        create_method(name, scale="smoke", no_such_option=1)
    with pytest.raises(OptionError, match=f"^{name}: option 'scale' cannot be 'huge'"):
        create_method(name, scale="huge")
    method = create_method(name, scale="smoke", seed=3)
    config = method.config()
    assert (config["method"], config["scale"], config["seed"]) == (name, "smoke", 3)
    # a checkpoint rebuilds the method from init.options: the same configuration again
    again = create_method(name, scale=method.scale, seed=method.seed, **method.options)
    assert again.config() == config
