"""The README's "Adding a method" example runs as written and satisfies the method contract.

The code block is read from README.md itself, so the test fails as soon as the README's example
stops working (a missing import, a changed Method signature).
"""

from __future__ import annotations

import re
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lzbench.errors import DataError
from lzbench.method import Method
from lzbench.registry import get_method_class, unregister_method
from lzbench.types import LZ, NON_LZ, PointCloud

README = Path(__file__).resolve().parents[1] / "README.md"
SECTION = "## Adding a method"
EXAMPLE_NAME = "my-method"


def example_code() -> str:
    """The first ```python block after the "Adding a method" heading."""
    text = README.read_text(encoding="utf-8")
    start = text.find(SECTION)
    assert start >= 0, f"README.md has no {SECTION!r} section"
    block = re.search(r"```python\n(.*?)```", text[start:], re.DOTALL)
    assert block is not None, f"no python code block under {SECTION!r}"
    return block.group(1)


@pytest.fixture(scope="module")
def example() -> Iterator[dict[str, Any]]:
    # Executed as a module of its own; it registers into the global registry, so the name is
    # removed afterwards (other tests list every registered method).
    # It runs as a real module (dataclasses look their module up in sys.modules).
    module = types.ModuleType("readme_example")
    sys.modules[module.__name__] = module
    try:
        exec(compile(example_code(), str(README), "exec"), module.__dict__)
        yield module.__dict__
    finally:
        unregister_method(EXAMPLE_NAME)
        sys.modules.pop(module.__name__, None)


def small_cloud(seed: int = 0, n: int = 500) -> PointCloud:
    """Flat ground (z near 0) with a raised block on it, labelled like a map crop."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-20, 20, (n, 2))
    block = (np.abs(xy[:, 0]) < 5) & (np.abs(xy[:, 1]) < 5)
    z = rng.normal(0.0, 0.02, n) + np.where(block, 3.0, 0.0)
    return PointCloud(
        np.c_[xy, z].astype(np.float32),
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        labels=np.where(block, NON_LZ, LZ).astype(np.uint8),
    )


def test_readme_example_registers_a_method(example: dict[str, Any]) -> None:
    cls = example["MyMethod"]
    assert issubclass(cls, Method)
    assert get_method_class(EXAMPLE_NAME) is cls and cls.name == EXAMPLE_NAME
    assert cls.input in ("map-crop", "raw-scan")


def test_readme_example_labels_every_point(example: dict[str, Any]) -> None:
    method = example["MyMethod"](scale="smoke", seed=0)
    report = method.fit([small_cloud(1)], [small_cloud(2)], progress=False)
    assert isinstance(report, dict)

    cloud = small_cloud(3)
    labels = np.asarray(method.predict(cloud))
    assert labels.shape == (len(cloud),)
    assert set(np.unique(labels).tolist()) <= {LZ, NON_LZ}
    # the example thresholds z at 0.5 m: the ground is LZ, the block non-LZ
    np.testing.assert_array_equal(labels, cloud.labels)

    inputs = method.prepare(cloud)
    np.testing.assert_array_equal(method.finish(method.forward(inputs), inputs, cloud), labels)
    method.load_state_dict(method.state_dict())
    with pytest.raises(DataError):
        method.predict(PointCloud(np.zeros((0, 3), np.float32)))


def test_readme_example_options_are_typed(example: dict[str, Any]) -> None:
    from lzbench.errors import OptionError

    cls = example["MyMethod"]
    assert cls(scale="quick").config()["z_max"] == 0.5
    method = cls(scale="smoke", z_max=4.0)  # above the block: every point is "low"
    assert method.config()["z_max"] == 4.0
    assert set(np.unique(method.predict(small_cloud(3))).tolist()) == {LZ}
    with pytest.raises(OptionError, match="'below', 'above'"):
        cls(scale="smoke", rule="sideways")
    with pytest.raises(OptionError, match="known options"):
        cls(scale="smoke", z_mx=1.0)
