"""Training on a mixture of datasets: `lzbench run --train-on A+B` (lzbench.mixture).

The mixture's items are its parts' items in order, its fit never reads any part's evaluation split,
its checkpoint key depends on every part and on their order, and it is refused as an evaluation target.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from lzbench.cli import main
from lzbench.errors import DataError, LzbenchError, UnknownNameError
from lzbench.mixture import MixedDataset, is_mixture, mixture_parts
from lzbench.registry import create_dataset, create_method, list_datasets
from lzbench.runner.fit import build_method
from lzbench.runner.sources import PipelineSource
from lzbench.scales import get_scale

A, B = "holyrood-paradise-sim", "lighthouse-bell412-sim"
MIX = f"{A}+{B}"
KNOWN = list_datasets()


def test_mixture_names():
    assert is_mixture(MIX, KNOWN) and not is_mixture(A, KNOWN)
    assert not is_mixture("semantickitti:/data/a+b", KNOWN)  # a '+' inside one part's path
    assert mixture_parts(f"semantickitti:/d/a+b+{A}", KNOWN) == ["semantickitti:/d/a+b", A]
    assert mixture_parts(f"{A}+semantickitti:/d/x+y", KNOWN) == [A, "semantickitti:/d/x+y"]
    assert mixture_parts(f"{A}+{B}+hkairport-amtown-sim", KNOWN) == [A, B, "hkairport-amtown-sim"]
    for bad in (f"{A}+{A}", A):
        with pytest.raises(LzbenchError):
            mixture_parts(bad, KNOWN)
    for unknown in (f"{A}+no-such-set", f"{A}+"):  # not a part: one dataset name, which is unknown
        with pytest.raises(UnknownNameError, match="unknown dataset"):
            create_dataset(unknown, scale="smoke")


def test_mixture_items_are_the_parts_items_in_order():
    scale = get_scale("smoke")
    mix = create_dataset(MIX, scale="smoke", seed=0)
    assert isinstance(mix, MixedDataset) and [p.name for p in mix.parts] == [A, B]
    mix.ensure_ready(progress=False)
    source = PipelineSource()
    for split in ("fit", "holdout"):
        got = source.items(mix, "map-crop", split, scale, 0)
        want = [i for p in mix.parts for i in source.items(p, "map-crop", split, scale, 0)]
        assert len(got) == len(want) > 0
        assert [i.index for i in got] == list(range(len(want)))
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g.cloud.xyz, w.cloud.xyz)
            np.testing.assert_array_equal(g.cloud.labels, w.cloud.labels)
    card = mix.card()
    assert card["name"] == MIX and [c["name"] for c in card["mixture"]] == [A, B]


def test_the_checkpoint_key_depends_on_every_part_and_their_order():
    scale = get_scale("smoke")
    keys = {
        name: build_method("scherer", create_dataset(name, scale="smoke", seed=0), scale, 0).key
        for name in (A, B, MIX, f"{B}+{A}")
    }
    assert len(set(keys.values())) == 4


def test_raw_scan_methods_refuse_parts_of_different_sensors():
    scale = get_scale("smoke")
    mix = create_dataset(f"{A}+hkairport-amtown-sim", scale="smoke", seed=0)  # VLP-16 and Livox Avia
    method = create_method("cenet-spherical", scale="smoke", seed=0)
    with pytest.raises(DataError, match="different sensors"):  # a direct caller; the runners skip first
        PipelineSource().items(mix, method.input, "fit", scale, 0)


@pytest.mark.slow
def test_run_trains_on_a_mixture_and_refuses_to_evaluate_on_one(tmp_path):
    out = tmp_path / "run"
    argv = ["run", "--methods", "scherer", "--train-on", MIX, "--datasets", A, "--scale", "smoke"]
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    (rec,) = json.loads((out / "results.json").read_text())["runs"]
    assert rec["train_dataset"] == MIX and rec["dataset"] == A
    single = tmp_path / "single"
    assert main(["run", "--methods", "scherer", "--datasets", A, "--scale", "smoke", "--out", str(single)]) == 0
    (alone,) = json.loads((single / "results.json").read_text())["runs"]
    assert rec["fit"]["train_crops"] > alone["fit"]["train_crops"]  # both parts' fit crops
    assert rec["fit"]["checkpoint_key"] != alone["fit"]["checkpoint_key"]
    refused = ["run", "--methods", "scherer", "--datasets", MIX, "--scale", "smoke", "--out", str(tmp_path / "r")]
    assert main(refused) != 0


@pytest.mark.slow
def test_a_mixtures_fit_reads_only_its_parts_fit_and_holdout_parts(tmp_path):
    """The evaluation split of no part is read before the fit: tracing every split the source serves."""
    from lzbench.runner.benchmark import Benchmark, RunConfig

    reads: list[tuple[str, str]] = []

    class Tracing(PipelineSource):
        def items(self, dataset, input_kind, split, scale, seed):
            if not isinstance(dataset, MixedDataset):
                reads.append((dataset.name, split))
            return super().items(dataset, input_kind, split, scale, seed)

    config = RunConfig(methods=["scherer"], datasets=[A], train_on=[MIX], scale="smoke", out=tmp_path, progress=False)
    Benchmark(config, source=Tracing(), site_fn=None, log=lambda _: None).run()
    first_val = reads.index((A, "val"))
    assert set(reads[:first_val]) == {(A, "fit"), (A, "holdout"), (B, "fit"), (B, "holdout")}


@pytest.mark.slow
def test_a_raw_scan_method_on_parts_of_two_sensors_is_skipped_not_fatal(tmp_path):
    out = tmp_path / "run"
    mix = f"{A}+hkairport-amtown-sim"  # VLP-16 and Livox Avia
    argv = ["run", "--methods", "cenet-spherical,scherer", "--train-on", mix, "--datasets", A, "--scale", "smoke"]
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert [r["method"] for r in doc["runs"]] == ["scherer"]
    (skip,) = [s for s in doc["skipped"] if s["method"] == "cenet-spherical"]
    assert "different sensors" in skip["reason"]


def test_spaces_around_the_separator_name_the_same_mixture():
    from lzbench.runner.plan import resolve_names

    assert resolve_names("dataset", [f"{A} + {B}"], KNOWN, []) == [MIX]


def test_a_raw_scan_method_is_not_fitted_on_an_imported_map():
    """An imported map (tiles, no scans) as training data, alone or as a part: refused with the reason."""
    from lzbench.dataset import Dataset
    from lzbench.registry import get_method_class
    from lzbench.runner.sources import training_refusal

    class ImportedMap(Dataset):
        name = "semantickitti"

        def card(self):
            return {"name": self.name, "format": "laz"}

    scans = create_dataset(A, scale="smoke", seed=0)
    tile = ImportedMap(root="/nonexistent/tile")
    fidnet, scherer = get_method_class("fidnet"), get_method_class("scherer")
    for data in (tile, MixedDataset(f"{A}+semantickitti:/nonexistent/tile", [scans, tile])):
        assert "imported map" in (training_refusal(fidnet, data, "D") or "")
        assert training_refusal(scherer, data, "D") is None  # a map-crop method takes it
