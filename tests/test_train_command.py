"""`lzbench train`: option parsing and its refusals (the torchrun path is in test_distributed.py)."""

from __future__ import annotations

import pytest

from lzbench.cli import main
from lzbench.commands.train import parse_options
from lzbench.errors import LzbenchError


def test_set_values_are_yaml_or_python_literals_or_strings():
    got = parse_options(["width=1.0", "size=300", "augment=False", "winner=nearest", "aux_weights=(1, 0.5, 0.5)"])
    assert got == {"width": 1.0, "size": 300, "augment": False, "winner": "nearest", "aux_weights": (1, 0.5, 0.5)}
    # YAML forms, and the Python literals YAML 1.1 would read as strings
    got = parse_options(["a=[1, 2]", "b=true", "c=null", "d=None", "e=1e-3", "f='1'", "g={x: 1}"])
    assert got == {"a": [1, 2], "b": True, "c": None, "d": None, "e": 1e-3, "f": "1", "g": {"x": 1}}
    for bad in ("width", "=3", "x.=1", ".y=1"):
        with pytest.raises(LzbenchError, match="OPTION=VALUE"):
            parse_options([bad])
    with pytest.raises(LzbenchError, match="names a method"):
        parse_options(["cenet-ortho.width=0.5"])  # the prefixed form is --set's, not this dict's
    with pytest.raises(LzbenchError, match="not valid YAML"):
        parse_options(["a=[1,"])


def test_methods_without_the_shared_trainer_refuse_torchrun(monkeypatch, capsys):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    assert main(["train", "convpoint", "--dataset", "holyrood-paradise-sim", "--scale", "smoke"]) == 2
    assert "cannot train under torchrun" in capsys.readouterr().err
    assert main(["train", "no-such-method", "--dataset", "holyrood-paradise-sim"]) == 2
