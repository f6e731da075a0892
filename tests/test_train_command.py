"""`lzbench train`: option parsing and its refusals (the torchrun path is in test_distributed.py)."""

from __future__ import annotations

import pytest

from lzbench.cli import main
from lzbench.commands.train import parse_options
from lzbench.errors import LzbenchError


def test_set_values_are_python_literals_or_strings():
    got = parse_options(["width=1.0", "size=300", "augment=False", "winner=nearest", "aux_weights=(1, 0.5, 0.5)"])
    assert got == {"width": 1.0, "size": 300, "augment": False, "winner": "nearest", "aux_weights": (1, 0.5, 0.5)}
    for bad in ("width", "=3"):
        with pytest.raises(LzbenchError, match="KEY=VALUE"):
            parse_options([bad])


def test_methods_without_the_shared_trainer_refuse_torchrun(monkeypatch, capsys):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    assert main(["train", "convpoint", "--dataset", "holyrood-paradise-sim", "--scale", "smoke"]) == 2
    assert "cannot train under torchrun" in capsys.readouterr().err
    assert main(["train", "no-such-method", "--dataset", "holyrood-paradise-sim"]) == 2
