"""Experiment configs (`--config`, `--set`, `--dump-config`), seeds, and the paths a run names.

Most tests run on tests/test_runner.py's toy methods and tiny dataset (seconds); one trains and
runs docs/configs/smoke.yaml through the real pipeline.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import pytest
import yaml
from test_runner import FakeSource, ToyHeuristic, bench, config, fake_sites
from test_runner import toys as toys  # noqa: PLC0414 - the fixture, used by name below

from lzbench import registry
from lzbench.cli import main
from lzbench.errors import DataError, LzbenchError, OptionError, UnknownNameError
from lzbench.experiment import (
    Experiment,
    experiment_from_dict,
    load_experiment,
    merge,
    parse_set,
    parse_value,
    resolve,
)
from lzbench.method import MethodOptions
from lzbench.results import read_results
from lzbench.runner import merge_runs

CONFIGS = Path(__file__).resolve().parents[1] / "docs" / "configs"


@dataclass(frozen=True)
class TypedOptions(MethodOptions):
    margin: float = 0.0
    rule: Literal["mean", "median"] = "mean"


class TypedHeuristic(ToyHeuristic):
    """The toy heuristic with typed options: `margin` moves its threshold (so it is in the key)."""

    Options: ClassVar[type[MethodOptions]] = TypedOptions
    SCALES: ClassVar[dict[str, dict[str, Any]]] = {"smoke": {}, "quick": {}, "paper": {}}

    def fit(self, train, val, *, progress=True, workdir=None):
        report = super().fit(train, val, progress=progress, workdir=workdir)
        self.threshold += float(self.settings.margin)  # type: ignore[attr-defined]
        return report


@pytest.fixture
def typed(toys, monkeypatch):
    """The toys plus `toy-typed`, with the CLI's data source and site function the fake ones."""
    import lzbench.runner as runner_mod
    import lzbench.runner.benchmark as benchmark_mod

    registry.register_method("toy-typed")(TypedHeuristic)
    monkeypatch.setattr(runner_mod, "PipelineSource", FakeSource)  # `lzbench train`
    monkeypatch.setattr(benchmark_mod, "PipelineSource", FakeSource)
    monkeypatch.setattr(benchmark_mod, "default_site_fn", lambda: fake_sites)
    yield toys
    registry.unregister_method("toy-typed")


def _write(path: Path, doc: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


def _dump(capsys, *argv: str) -> dict[str, Any]:
    capsys.readouterr()
    assert main([*argv, "--dump-config"]) == 0
    return yaml.safe_load(capsys.readouterr().out)


CLI = ["--threads", "1", "--no-progress", "--device", "cpu"]


# ---- parsing and validation -------------------------------------------------------------------------
def test_the_documented_configs_parse_and_resolve():
    exp = resolve(load_experiment(CONFIGS / "example.yaml"), default_methods=["x"], default_datasets=["y"])
    assert exp.methods == ("scherer", "cenet-ortho") and exp.seeds == (0, 1, 2)
    assert exp.backends == ("torch", "onnxruntime") and exp.scale == "quick" and exp.metric_mode == "strict"
    assert exp.options == {"scherer": {"cell": 3.0}, "cenet-ortho": {"width": 0.5}}
    smoke = resolve(load_experiment(CONFIGS / "smoke.yaml"), what="train")
    assert smoke.as_dict() == {
        "methods": ["scherer"],
        "datasets": ["holyrood-paradise-sim"],
        "backends": ["torch"],
        "scale": "smoke",
        "seeds": [0],
        "metric_mode": "strict",
        "selection": "holdout",
        "options": {"scherer": {"cell": 2.5}},
    }
    # nothing set: the presets, as `lzbench run` had them before configs
    bare = resolve(Experiment(), default_methods=["scherer"], default_datasets=["holyrood-paradise-sim"])
    assert (bare.backends, bare.scale, bare.seeds, bare.options) == (("torch",), "quick", (0,), {})


def test_unknown_keys_and_bad_values_are_refused_naming_the_file(tmp_path):
    cases = [
        ({"method": ["scherer"]}, "unknown key 'method'; known keys: methods, datasets"),
        ({"seeds": [0, 0]}, "seed 0 is given twice"),
        ({"seeds": [-1]}, "not a whole number >= 0"),
        ({"seeds": "0,x"}, "'x' is not a whole number"),
        ({"methods": 3}, "give a list of names"),
        ({"scale": ["smoke"]}, "scale is ['smoke'], not a name"),
        ({"options": {"scherer": 3}}, "options.scherer is not a mapping"),
        ({"options": {"nope": {"x": 1}}}, "options.nope: unknown method 'nope'"),
    ]
    for i, (doc, message) in enumerate(cases):
        f = _write(tmp_path / f"c{i}.yaml", doc)
        with pytest.raises(DataError, match=re.escape(message)) as exc:
            resolve(load_experiment(f), default_methods=["scherer"], default_datasets=["holyrood-paradise-sim"])
        assert exc.value.path == str(f)
    (tmp_path / "broken.yaml").write_text("methods: [scherer\n")
    with pytest.raises(DataError, match="not valid YAML"):
        load_experiment(tmp_path / "broken.yaml")
    with pytest.raises(DataError, match="no such experiment config file"):
        load_experiment(tmp_path / "missing.yaml")
    with pytest.raises(DataError, match="is a mapping of"):
        experiment_from_dict(["scherer"], "x.yaml")
    # a bad option value: the typed options' OptionError (method, option, allowed values) and the file
    f = _write(tmp_path / "opt.yaml", {"methods": ["scherer"], "options": {"scherer": {"residual": "l1"}}})
    with pytest.raises(OptionError, match=rf"scherer: option 'residual' cannot be 'l1' \(set in {f}\); allowed"):
        resolve(load_experiment(f), default_datasets=["holyrood-paradise-sim"])


def test_set_takes_both_forms_and_yaml_values():
    assert parse_set(["cenet-ortho.width=0.5", "epochs=2", "scherer.residual=rms"]) == [
        ("cenet-ortho", "width", 0.5),
        (None, "epochs", 2),
        ("scherer", "residual", "rms"),
    ]
    assert [parse_value(v) for v in ("[1, 2]", "true", "~", "None", "(1, 2)", "'3'", "1e-3")] == [
        [1, 2],
        True,
        None,
        None,
        (1, 2),
        "3",
        1e-3,
    ]
    for bad in ("width", "=1", "cenet-ortho.=1", ".width=1"):
        with pytest.raises(LzbenchError, match="OPTION=VALUE"):
            parse_set([bad])


def test_set_on_run_and_train_and_flags_override_the_file(typed, tmp_path, capsys):
    f = _write(
        tmp_path / "exp.yaml",
        {
            "methods": ["toy-typed", "toy-heuristic"],
            "datasets": ["toy-kitti"],
            "scale": "quick",
            "seeds": [0, 1],
            "backends": "torch,cpu-bf16",
            "options": {"toy-typed": {"margin": 0.5, "rule": "median"}, "toy-conv": {"unused": 1}},
        },
    )
    got = _dump(capsys, "run", "--config", str(f))
    assert got["seeds"] == [0, 1] and got["backends"] == ["torch", "cpu-bf16"]
    # options of a method the experiment does not run are left out (one file may serve several runs)
    assert got["options"] == {"toy-typed": {"margin": 0.5, "rule": "median"}}
    got = _dump(
        capsys,
        "run",
        "--config",
        str(f),
        "--methods",
        "toy-typed",
        "--scale",
        "smoke",
        "--seed",
        "3",
        "--backend",
        "torch",
        "--metric-mode",
        "reference",
        "--set",
        "toy-typed.margin=0.25",
    )
    assert got == {
        "methods": ["toy-typed"],
        "datasets": ["toy-kitti"],
        "backends": ["torch"],
        "scale": "smoke",
        "seeds": [3],
        "metric_mode": "reference",
        "selection": "holdout",
        "options": {"toy-typed": {"margin": 0.25, "rule": "median"}},
    }
    assert _dump(capsys, "run", "--config", str(f), "--seeds", "2,0")["seeds"] == [2, 0]
    # train: the old unprefixed form sets its method's option, and the prefixed form works too
    got = _dump(
        capsys, "train", "toy-typed", "--dataset", "toy-kitti", "--set", "margin=1", "--set", "toy-typed.rule=mean"
    )
    assert got["methods"] == ["toy-typed"] and got["options"] == {"toy-typed": {"margin": 1, "rule": "mean"}}
    assert _dump(capsys, "train", "--config", str(f))["methods"] == ["toy-typed", "toy-heuristic"]
    # refused, before any data or training: a bad value, an unknown option, a method not in the run
    capsys.readouterr()
    for argv, message in (
        (["--set", "toy-typed.rule=max"], "toy-typed: option 'rule' cannot be 'max'; allowed: 'mean', 'median'"),
        (["--set", "toy-typed.margin=wide"], "option 'margin' must be a number, got 'wide'"),
        (["--set", "toy-typed.width=1"], "option 'width' is unknown; known options: margin, rule"),
        (["--set", "toy-conv.x=1"], "toy-conv is not among the methods of this run"),
        (["--set", "nope.x=1"], "unknown method 'nope'"),
    ):
        assert main(["run", "--config", str(f), "--out", str(tmp_path / "never"), *argv]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "never").exists()
    assert main(["train", "--dataset", "toy-kitti"]) == 2
    assert "needs a method" in capsys.readouterr().err
    assert main(["run", "--methods", "toy-typed", "--datasets", "toy-kitti"]) == 2
    assert "needs --out" in capsys.readouterr().err


def test_dump_config_round_trips(typed, tmp_path, capsys):
    f = _write(
        tmp_path / "exp.yaml",
        {"methods": "toy-*", "datasets": ["toy-kitti"], "options": {"toy-typed": {"margin": 0.5}}},
    )
    first = _dump(capsys, "run", "--config", str(f), "--set", "toy-conv.shape=[2, 3]", "--seeds", "0,4")
    assert first["methods"] == ["toy-conv", "toy-heuristic", "toy-typed"]  # the glob, resolved
    assert first["options"] == {"toy-conv": {"shape": [2, 3]}, "toy-typed": {"margin": 0.5}}
    dumped = tmp_path / "dumped.yaml"
    dumped.write_text(yaml.safe_dump(first))
    assert _dump(capsys, "run", "--config", str(dumped)) == first
    assert resolve(experiment_from_dict(first)).as_dict() == first


# ---- runs ------------------------------------------------------------------------------------------
def test_results_json_stores_the_resolved_config(typed, tmp_path, capsys):
    f = _write(
        tmp_path / "exp.yaml",
        {
            "methods": ["toy-typed"],
            "datasets": ["toy-kitti"],
            "scale": "smoke",
            "options": {"toy-typed": {"margin": 0.5}},
        },
    )
    expected = _dump(capsys, "run", "--config", str(f))
    out = tmp_path / "run"
    assert main(["run", "--config", str(f), "--out", str(out), *CLI]) == 0
    doc, records = read_results(out)
    assert doc["config"] == expected and expected["options"] == {"toy-typed": {"margin": 0.5}}
    assert [r.raw["config"]["margin"] for r in records] == [0.5]  # the method got the option
    # a results file without the member (older) reads as before
    doc.pop("config")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "results.json").write_text(json.dumps(doc))
    assert len(read_results(tmp_path / "old")[1]) == 1


def test_train_with_set_then_run_with_set_reuses_the_checkpoint(typed, tmp_path, capsys):
    capsys.readouterr()
    train = ["train", "toy-typed", "--dataset", "toy-kitti", "--scale", "smoke", "--set", "margin=0.5", *CLI]
    assert main(train) == 0
    trained = json.loads(capsys.readouterr().out)
    assert trained["cached"] is False and trained["options"] == {"margin": 0.5}
    out = tmp_path / "run"
    run = ["run", "--methods", "toy-typed", "--datasets", "toy-kitti", "--scale", "smoke", "--out", str(out)]
    assert main([*run, "--set", "toy-typed.margin=0.5", *CLI]) == 0
    err = capsys.readouterr().err
    rec = json.loads((out / "results.json").read_text())["runs"][0]
    assert rec["fit"]["cached"] is True and rec["fit"]["checkpoint"] == trained["checkpoint"]
    # the log names the data and the checkpoint the cell used
    assert f"toy-typed / toy-kitti / seed 0: data {trained['data_path']}" in err
    assert f"toy-typed / toy-kitti / seed 0: checkpoint {trained['checkpoint']} (cached)" in err
    # the same run without the option is another checkpoint: fitted, not the one above
    assert main([*run[:-1], str(tmp_path / "plain"), *CLI]) == 0
    plain = json.loads((tmp_path / "plain" / "results.json").read_text())["runs"][0]
    assert plain["fit"]["cached"] is False and plain["fit"]["checkpoint"] != trained["checkpoint"]
    assert "(fitted now)" in capsys.readouterr().err


def test_seeds_give_one_record_per_seed_and_resume_skips_finished_seeds(toys):
    out = toys / "run"
    b = bench(config(out, methods=["toy-heuristic"], seeds=[0, 1]))
    doc = b.run()
    assert [(r["method"], r["seed"]) for r in doc["runs"]] == [("toy-heuristic", 0), ("toy-heuristic", 1)]
    assert b.fitter.fits == 2 and b.evaluations == 2  # one checkpoint per seed
    seed0, seed1 = doc["runs"]
    # seed 0 keeps the single-seed layout; another seed has its own files
    assert seed0["predictions"] == "predictions/toy-heuristic/toy-kitti/numpy"
    assert seed0["timing_csv"] == "timings/toy-heuristic__toy-kitti__numpy.csv"
    assert seed1["predictions"] == "predictions/toy-heuristic/toy-kitti/seed-1/numpy"
    assert seed1["timing_csv"] == "timings/toy-heuristic__toy-kitti__numpy__seed1.csv"
    assert seed1["eval"] == "eval/toy-kitti/seed-1/map-crop" and (out / seed1["timing_csv"]).is_file()
    assert seed0["fit"]["checkpoint"] != seed1["fit"]["checkpoint"]
    b = bench(config(out, methods=["toy-heuristic"], seeds=[0, 1, 2], resume=True))
    doc = b.run()
    assert b.evaluations == 1 and b.fitter.fits == 1  # seed 2 only
    assert [r["seed"] for r in doc["runs"]] == [0, 1, 2]
    b = bench(config(out, methods=["toy-heuristic"], seed=1, resume=True))  # the one-seed form
    b.run()
    assert b.evaluations == 0


def test_seeds_on_the_command_line_and_shards_of_seeds_merge(toys, monkeypatch, tmp_path):
    import lzbench.runner.benchmark as benchmark_mod

    monkeypatch.setattr(benchmark_mod, "PipelineSource", FakeSource)
    monkeypatch.setattr(benchmark_mod, "default_site_fn", lambda: fake_sites)
    argv = ["run", "--methods", "toy-heuristic", "--datasets", "toy-kitti", "--scale", "smoke", *CLI]
    assert main([*argv, "--seeds", "0,1", "--out", str(tmp_path / "both")]) == 0
    for s in (0, 1):
        assert main([*argv, "--seed", str(s), "--out", str(tmp_path / f"s{s}")]) == 0
    merged = merge_runs([tmp_path / "s0", tmp_path / "s1"], tmp_path / "merged")
    both = json.loads((tmp_path / "both" / "results.json").read_text())
    assert [r["seed"] for r in merged["runs"]] == [0, 1]
    assert [r["metrics"] for r in merged["runs"]] == [r["metrics"] for r in both["runs"]]
    for r in merged["runs"]:
        assert (tmp_path / "merged" / r["timing_csv"]).is_file() and (tmp_path / "merged" / r["predictions"]).is_dir()
    assert "config" not in merged  # the two runs' configs differ (seeds [0] and [1])
    with pytest.raises(LzbenchError, match="in both"):  # one seed of one cell in two inputs
        merge_runs([tmp_path / "s1", tmp_path / "both"], tmp_path / "twice")


def test_an_older_single_seed_folder_resumes(toys, monkeypatch):
    """A file written before --seeds: skipped cells carry no seed; they are the file's seed."""
    from test_runner import ToyConv

    monkeypatch.setattr(ToyConv, "network", lambda self: None)  # cpu-bf16 is skipped, not failed
    out = toys / "run"
    cfg = dict(methods=["toy-conv"], backends=["torch", "cpu-bf16"], seed=1)
    bench(config(out, **cfg)).run()
    doc = json.loads((out / "results.json").read_text())
    assert doc["skipped"][0]["seed"] == 1
    for entry in doc["skipped"]:
        entry.pop("seed")
    (out / "results.json").write_text(json.dumps(doc))
    logs: list[str] = []
    b = bench(config(out, resume=True, **cfg))
    b.log = logs.append
    b.run()
    assert b.evaluations == 0 and b.fitter.fits == 0
    assert "resume: 2 of 2 cells already finished" in " ".join(logs)  # the skipped cell is not retried


def test_a_folder_refuses_another_scale_but_not_another_seed(toys):
    from lzbench.errors import OutputExistsError

    out = toys / "run"
    bench(config(out, methods=["toy-heuristic"])).run()
    with pytest.raises(OutputExistsError, match="at scale 'smoke', not 'quick'"):
        bench(config(out, methods=["toy-heuristic"], scale="quick", resume=True)).run()
    doc = bench(config(out, methods=["toy-heuristic"], seed=5, resume=True)).run()
    assert [r["seed"] for r in doc["runs"]] == [0, 5]


def test_unknown_names_in_a_config_list_the_known_ones(typed, tmp_path):
    f = _write(tmp_path / "exp.yaml", {"methods": ["toy-typo"], "datasets": ["toy-kitti"]})
    with pytest.raises(UnknownNameError, match="unknown method 'toy-typo'"):
        resolve(load_experiment(f), default_methods=[], default_datasets=[])
    merged = merge(load_experiment(f), Experiment(methods=["toy-typed"]))
    assert resolve(merged, default_methods=[], default_datasets=[]).methods == ("toy-typed",)


@pytest.mark.slow
def test_smoke_config_trained_then_run_evaluates_that_checkpoint(tmp_path, capsys):
    """docs/configs/smoke.yaml through the real pipeline: `train --config`, then `run --config`."""
    smoke = str(CONFIGS / "smoke.yaml")
    capsys.readouterr()
    assert main(["train", "--config", smoke, *CLI]) == 0
    trained = json.loads(capsys.readouterr().out)
    assert trained["method"] == "scherer" and trained["options"] == {"cell": 2.5}
    out = tmp_path / "run"
    assert main(["run", "--config", smoke, "--out", str(out), *CLI]) == 0
    err = capsys.readouterr().err
    doc, records = read_results(out)
    (rec,) = [r.raw for r in records]
    assert rec["fit"]["cached"] is True and rec["fit"]["checkpoint"] == trained["checkpoint"]
    assert rec["config"]["cell"] == 2.5 and doc["config"]["options"] == {"scherer": {"cell": 2.5}}
    assert f"checkpoint {trained['checkpoint']} (cached)" in err and f"data {trained['data_path']}" in err


def test_selection_and_train_on_are_config_keys_and_flags(tmp_path, capsys):
    f = tmp_path / "exp.yaml"
    f.write_text("selection: val\ntrain_on: [holyrood-paradise-sim]\n")
    exp = resolve(load_experiment(f), default_methods=["scherer"], default_datasets=["lighthouse-bell412-sim"])
    assert exp.selection == "val" and exp.train_on == ("holyrood-paradise-sim",)
    assert exp.as_dict()["train_on"] == ["holyrood-paradise-sim"]
    f.write_text("selection: test\n")
    with pytest.raises(UnknownNameError, match="selection"):
        resolve(load_experiment(f), default_methods=["scherer"], default_datasets=["lighthouse-bell412-sim"])
