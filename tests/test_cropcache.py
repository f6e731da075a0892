"""The on-disk crop cache: streamed splits give the in-memory path's crops, bit for bit, memory-mapped,
written atomically, and a damaged cache is rebuilt or refused with a message naming the file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lzbench.dataset import Dataset
from lzbench.errors import DataError
from lzbench.pipeline import cropcache, splits
from lzbench.runner.sources import CropItems, PipelineSource
from tests.test_mapping import TINY, write_tiny_tree

FIELDS = ("xyz", "intensity", "labels", "materials")


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path / "cache"))
    write_tiny_tree(tmp_path / "data")
    splits.clear_cache()
    yield Dataset(root=tmp_path / "data", splits={"train": ["00"], "val": ["01"]})
    splits.clear_cache()


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for f in FIELDS:
            u, v = getattr(x.cloud, f), getattr(y.cloud, f)
            assert u.dtype == v.dtype and u.shape == v.shape
            assert np.array_equal(u, v)
        assert np.array_equal(x.cloud.origin, y.cloud.origin)
        assert np.array_equal(x.centre, y.centre)
        assert x.index == y.index and x.sequence == y.sequence and x.size == y.size
        assert (x.pose is None) == (y.pose is None)
        if x.pose is not None:
            assert np.array_equal(x.pose, y.pose)


@pytest.mark.parametrize("split", ["train", "val"])
def test_streamed_split_is_bit_identical_and_memory_mapped(tiny, split, tmp_path):
    memory = splits.map_crops(tiny, split, TINY, seed=3, stream=False)
    splits.clear_cache()
    streamed = splits.map_crops(tiny, split, TINY, seed=3, stream=True)
    assert isinstance(streamed, cropcache.CachedCrops) and isinstance(memory, list)
    _same(memory, streamed)
    crop = streamed[0]
    # the points stay on disk until touched: the arrays map the cache files, read-only
    assert isinstance(crop.cloud.xyz.base, np.memmap | type(None)) or not crop.cloud.xyz.flags.owndata
    assert not crop.cloud.xyz.flags.writeable
    assert streamed.folder.parent == tmp_path / "cache" / "crops"
    # a new process reads the same folder back instead of rebuilding the maps
    splits.clear_cache()
    again = splits.map_crops(tiny, split, TINY, seed=3, stream=True)
    assert again.folder == streamed.folder
    _same(memory, again)


def test_the_key_separates_seeds_and_scales(tiny):
    a = splits.map_crops(tiny, "train", TINY, seed=0, stream=True)
    b = splits.map_crops(tiny, "train", TINY, seed=1, stream=True)
    assert a.folder != b.folder
    assert [c.centre.tolist() for c in a] != [c.centre.tolist() for c in b]


def test_pipeline_source_streams_items(tiny):
    src = PipelineSource()
    streamed = splits.map_crops(tiny, "val", TINY, stream=True)
    items = CropItems(streamed)
    assert len(items) == len(streamed) and items[-1].index == len(streamed) - 1
    assert np.array_equal(items[1].pose[:3, 3], streamed[1].cloud.origin)
    listed = src.items(tiny, "map-crop", "val", TINY, 0)  # TINY is not streamed: the list, as before
    assert isinstance(listed, list) and [i.index for i in listed] == [i.index for i in items]
    assert all(np.array_equal(a.cloud.xyz, b.cloud.xyz) for a, b in zip(listed, items))


def test_writing_is_atomic(tmp_path):
    folder = tmp_path / "crops" / "x"

    def failing():
        yield from []
        raise RuntimeError("killed half way")

    with pytest.raises(RuntimeError):
        cropcache.write_crops(folder, failing(), {"k": 1})
    assert not folder.exists() and not list((tmp_path / "crops").iterdir())  # no half-written split


def test_a_truncated_file_is_detected_and_rebuilt(tiny):
    first = splits.map_crops(tiny, "train", TINY, seed=0, stream=True)
    expected = [c.cloud.xyz.copy() for c in first]
    victim = first.folder / "000001.xyz.npy"
    victim.write_bytes(victim.read_bytes()[:-40])
    with pytest.raises(DataError, match="truncated"):
        cropcache.CachedCrops(first.folder).check()
    logged = []
    splits.clear_cache()
    material = splits.crop_material(tiny, "train", TINY, 0)
    rebuilt = cropcache.open_or_build(
        first.folder, material, lambda: splits.cut_crops(tiny, "train", TINY, 0, keep_maps=False), logged.append
    )
    assert logged and "000001.xyz.npy" in logged[0] and "building it again" in logged[0]
    assert all(np.array_equal(c.cloud.xyz, x) for c, x in zip(rebuilt, expected))


def test_a_damaged_header_is_refused_with_the_file_named(tiny):
    crops = splits.map_crops(tiny, "val", TINY, stream=True)
    victim = crops.folder / "000000.labels.npy"
    data = bytearray(victim.read_bytes())
    data[:6] = b"NOTNPY"  # same size, so only loading can tell
    victim.write_bytes(bytes(data))
    with pytest.raises(DataError, match="damaged crop-cache file") as err:
        crops[0]
    assert "000000.labels.npy" in str(err.value)


def test_a_foreign_manifest_is_rebuilt(tiny):
    crops = splits.map_crops(tiny, "val", TINY, stream=True)
    manifest = crops.folder / "manifest.json"
    info = json.loads(manifest.read_text())
    info["key"]["split"] = "other"
    manifest.write_text(json.dumps(info))
    logged = []
    material = splits.crop_material(tiny, "val", TINY, 0)
    again = cropcache.open_or_build(
        crops.folder, material, lambda: splits.cut_crops(tiny, "val", TINY, 0, keep_maps=False), logged.append
    )
    assert logged and "other crop settings" in logged[0] and len(again) == len(crops)


def test_cached_clouds_are_handed_on_by_reference(tiny):
    from lzbench.types import PointCloud

    clouds = [c.cloud for c in splits.map_crops(tiny, "train", TINY, stream=True)]
    view = cropcache.lazy_clouds(clouds)
    assert isinstance(view, cropcache.LazyClouds) and len(view) == len(clouds)
    assert view[1] is not clouds[1]  # mapped afresh on every access, dropped after use
    assert all(np.array_equal(a.xyz, b.xyz) and np.array_equal(a.labels, b.labels) for a, b in zip(view, clouds))
    mixed = [*clouds, PointCloud(np.zeros((1, 3), np.float32))]
    assert cropcache.lazy_clouds(mixed) is mixed  # not all from the cache: left as it is


def test_clouds_of_streamed_items_are_a_lazy_view(tiny):
    from lzbench.runner.sources import ItemClouds, clouds_of

    items = CropItems(splits.map_crops(tiny, "val", TINY, stream=True))
    view = clouds_of(items)
    assert isinstance(view, ItemClouds) and len(view) == len(items)
    assert view[0] is not view[0] and np.array_equal(view[0].xyz, items[0].cloud.xyz)
    listed = [items[0], items[1]]
    assert isinstance(clouds_of(listed), list) and clouds_of(listed)[1] is listed[1].cloud
