"""Checkpoints load without pickle: hostile files never run, damaged ones name themselves (issue 13).

A crafted pickle whose unpickling would create a marker file is handed to `lzbench export` and
planted in the checkpoint cache; the marker must never appear. Each test first proves its payload
works (a full unpickle does create the marker), so a refusal is not a payload that never fires.
"""

from __future__ import annotations

import math
import pickle
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from lzbench.checkpoints import (
    FORMAT,
    LEGACY_FORMAT,
    NeedsPickleError,
    checkpoint_digest,
    load_weights_only,
    read_checkpoint,
    save_checkpoint,
)
from lzbench.cli import main
from lzbench.errors import DataError
from lzbench.method import Method
from lzbench.registry import create_method, list_methods
from lzbench.runner.fit import BuiltMethod, FitRunner, checkpoint_key, load_checkpoint_method
from lzbench.scales import get_scale
from lzbench.types import LZ, NON_LZ, PointCloud


class Payload:
    """Unpickling this calls open(marker, "w"): the marker appears iff the pickle was executed."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def crafted(path: Path, marker: Path, *, raw: bool = False) -> Path:
    """A checkpoint-looking file whose state is the payload: torch.save's zip, or a bare pickle."""
    blob = {
        "format": LEGACY_FORMAT,
        "method": "cenet-ortho",
        "init": {"scale": "smoke", "seed": 0, "options": {}},
        "key": "x",
        "fit": {},
        "state": Payload(marker),
    }
    if raw:
        path.write_bytes(pickle.dumps(blob))
    else:
        torch.save(blob, path)
    return path


def assert_payload_fires(path: Path, tmp_path: Path) -> None:
    """Guard: the same kind of file does run code under a full unpickle (to another marker)."""
    proof = tmp_path / "proof"
    if path.suffix == ".pkl":
        pickle.loads(crafted(tmp_path / "proof.pkl", proof, raw=True).read_bytes())
    else:
        torch.load(crafted(tmp_path / "proof.pt", proof), weights_only=False)
    assert proof.exists()


# ---- a small method for the cache ------------------------------------------------------------------
class SeededNet(Method):
    """fit() adds to the initial weights, so a refit reproduces only from the untouched initial state."""

    input = "map-crop"
    learned = True
    name = "seeded-net"

    def __init__(self, **kw: Any):
        super().__init__(**kw)
        torch.manual_seed(self.seed)
        self.net = torch.nn.Linear(3, 2)
        self.threshold = np.float32(0.0)

    def fit(self, train, val, *, progress=True, workdir=None):
        with torch.no_grad():
            for p in self.net.parameters():
                p.add_(1.0)
        z = np.concatenate([c.xyz[:, 2] for c in train])
        self.threshold = np.float32(z.mean())
        return {"epochs": 1, "best_val_miou": np.float64(0.75), "history": [(1, 0.5)]}

    def prepare(self, cloud):
        return {"z": cloud.xyz[:, 2]}

    def forward(self, inputs):
        return inputs["z"] > self.threshold

    def finish(self, outputs, inputs, cloud):
        return np.where(outputs, NON_LZ, LZ).astype(np.uint8)

    def state_dict(self):
        return {"model": self.net.state_dict(), "threshold": self.threshold}

    def load_state_dict(self, state):
        self.net.load_state_dict(state["model"])
        self.threshold = np.float32(state["threshold"])


def clouds(n: int = 2) -> list[PointCloud]:
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        xyz = rng.normal(0, 1, (50, 3)).astype(np.float32)
        out.append(PointCloud(xyz, intensity=np.zeros(50, np.float32), labels=np.full(50, LZ, np.uint8)))
    return out


def built(seed: int = 0) -> BuiltMethod:
    method = SeededNet(scale="smoke", seed=seed)
    card, scale = {"name": "toy"}, get_scale("smoke")
    return BuiltMethod(method, card, scale, seed, checkpoint_key(method, card, seed, scale))


def weights(method: SeededNet) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in method.net.state_dict().items()}


# ---- exact round trips -----------------------------------------------------------------------------
def assert_same(a: Any, b: Any, where: str = "blob") -> None:
    """Equal values of the same types: tensors and arrays by dtype, shape and content."""
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True), where
    elif isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        assert getattr(a, "_metadata", None) == getattr(b, "_metadata", None), f"{where}: _metadata"
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float | np.floating) and math.isnan(a):
        assert math.isnan(b), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def test_awkward_values_round_trip_exactly(tmp_path):
    base = torch.arange(12.0)
    blob = {
        "method": "m",
        "init": {"scale": "smoke", "seed": 0, "options": {"sizes": (3, 4)}},
        "key": "k",
        "fit": {"nan": float("nan"), "inf": -math.inf, "np": np.float32(0.1), "flag": np.bool_(True), "none": None},
        "state": {
            "arrays": [np.arange(6, dtype=np.uint16).reshape(2, 3), np.array(2.5), np.zeros((0, 3), np.float64)],
            "big_endian": np.arange(3, dtype=">f4"),
            "view": base[2:5],  # saved without its whole base storage
            "bf16": torch.ones(2, dtype=torch.bfloat16),
            "int_keys": {1: "a", (2, 3): "b"},
            "tag_clash": {"$lz": "tensor", "t": "0"},  # user data that looks like a tag stays data
            "nested": OrderedDict([("b", (1, [2.0, "x"])), ("a", np.int64(7))]),
        },
    }
    path = tmp_path / "c.pt"
    save_checkpoint(path, blob)
    back = read_checkpoint(path)
    assert back["format"] == FORMAT
    expected = {**blob, "state": {**blob["state"], "big_endian": blob["state"]["big_endian"].astype(">f4")}}
    assert_same({k: v for k, v in back.items() if k != "format"}, expected)
    assert back["state"]["big_endian"].dtype == np.dtype(">f4")
    assert back["state"]["view"].untyped_storage().nbytes() == 3 * 4
    # the file is plain tensors and text: the weights-only unpickler reads it as such
    raw = torch.load(path, weights_only=True)
    assert set(raw) == {"format", "meta", "tensors", "sha256"} and isinstance(raw["meta"], str)


def test_unsaveable_state_is_refused_at_save_naming_the_entry(tmp_path):
    from dataclasses import dataclass

    @dataclass
    class Thresholds:
        n: float

    with pytest.raises(TypeError, match=r"state\.thresholds.*Thresholds"):
        save_checkpoint(tmp_path / "c.pt", {"state": {"thresholds": Thresholds(1.0)}})
    with pytest.raises(TypeError, match="dtype object"):
        save_checkpoint(tmp_path / "c.pt", {"state": np.array([object()])})
    assert not (tmp_path / "c.pt").exists()


def test_the_round_trip_covers_the_built_in_methods():
    assert {"scherer", "convpoint", "fidnet", "cenet-spherical", "cenet-ortho"} <= set(list_methods())


@pytest.mark.parametrize("name", list_methods())
def test_every_method_state_round_trips(name, tmp_path):
    method = create_method(name, scale="smoke", seed=0)
    state = method.state_dict()
    path = tmp_path / f"{name}.pt"
    blob = {"method": name, "init": {"scale": "smoke", "seed": 0, "options": method.options}, "key": "k"}
    save_checkpoint(path, {**blob, "config": method.config(), "fit": {}, "state": state})
    back = read_checkpoint(path)
    assert_same(back["state"], state)
    assert back["config"] == method.config()
    fresh = create_method(name, scale="smoke", seed=1)  # other initial weights, which the load replaces
    fresh.load_state_dict(back["state"])
    mine = {k: v for k, v in fresh.state_dict().items() if k != "config"}  # config: the instance's own seed
    assert_same(mine, {k: v for k, v in state.items() if k != "config"})


# ---- hostile and damaged files ----------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".pt", ".pkl"])
def test_export_refuses_a_crafted_pickle_without_running_it(suffix, tmp_path, capsys):
    assert_payload_fires(tmp_path / f"x{suffix}", tmp_path)
    marker = tmp_path / "pwned"
    path = crafted(tmp_path / f"crafted{suffix}", marker, raw=suffix == ".pkl")
    rc = main(["export", "cenet-ortho", "--checkpoint", str(path), "--out", str(tmp_path / "m.onnx")])
    err = capsys.readouterr().err
    assert rc == 2
    assert not marker.exists()
    assert str(path) in err and "needs pickle" in err and "never unpickles" in err
    assert not (tmp_path / "m.onnx").exists()


def test_the_refusal_names_the_old_format_and_the_callable(tmp_path):
    path = crafted(tmp_path / "crafted.pt", tmp_path / "pwned")
    with pytest.raises(NeedsPickleError, match=r"lzbench-checkpoint/1.*it calls (io|builtins)\.open"):
        read_checkpoint(path)
    assert not (tmp_path / "pwned").exists()


def test_a_crafted_pickle_in_the_cache_is_refitted_never_run(tmp_path):
    assert_payload_fires(tmp_path / "x.pt", tmp_path)
    marker = tmp_path / "pwned"
    logs: list[str] = []
    runner = FitRunner(tmp_path / "cache", progress=False, log=logs.append)
    b = built()
    path = runner.path_for(b)
    path.parent.mkdir(parents=True)
    crafted(path, marker)
    result = runner.run(b, clouds(), clouds(1))
    assert not marker.exists()
    assert runner.fits == 1 and result["cached"] is False
    assert len(logs) == 1 and logs[0].startswith(f"checkpoint {path} is unreadable (") and "fitting again" in logs[0]
    # the refit replaced the planted file with one the next run loads
    again = FitRunner(tmp_path / "cache", progress=False, log=logs.append)
    second = built()
    assert again.run(second, clouds(), clouds(1))["cached"] is True and again.fits == 0
    assert_same(weights(second.method), weights(b.method))
    assert not marker.exists() and len(logs) == 1


@pytest.mark.parametrize("damage", ["empty", "truncated", "garbage", "wrong-key", "bad-state"])
def test_a_damaged_cache_entry_is_reported_and_refitted_from_the_initial_state(damage, tmp_path):
    logs: list[str] = []
    runner = FitRunner(tmp_path / "cache", progress=False, log=logs.append)
    good = built()
    runner.run(good, clouds(), clouds(1))
    path = runner.path_for(good)
    data = path.read_bytes()
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(b"not a checkpoint at all" * 20)
    else:
        saved = read_checkpoint(path)
        if damage == "wrong-key":
            saved["key"] = "0" * 20
        else:  # the first tensor fits, the second does not: load_state_dict stops half way
            model = saved["state"]["model"]
            model["weight"] = torch.full_like(model["weight"], 99.0)
            model["bias"] = torch.zeros(5)
        save_checkpoint(path, saved)
    b = built()
    result = runner.run(b, clouds(), clouds(1))
    assert result["cached"] is False and runner.fits == 2
    assert len(logs) == 1 and str(path) in logs[0] and "unreadable" in logs[0] and "fitting again" in logs[0]
    assert_same(weights(b.method), weights(good.method))  # as the clean fit, not 99 + 1
    assert read_checkpoint(path)["key"] == b.key


def test_a_cache_hit_gives_back_the_fit_report_and_state_exactly(tmp_path):
    runner = FitRunner(tmp_path / "cache", progress=False, log=lambda s: None)
    first = built()
    report = runner.run(first, clouds(), clouds(1))
    second = built()
    cached = runner.run(second, clouds(), clouds(1))
    assert runner.fits == 1 and cached["cached"] is True
    drop = ("cached", "seconds")
    assert_same({k: v for k, v in cached.items() if k not in drop}, {k: v for k, v in report.items() if k not in drop})
    assert type(cached["best_val_miou"]) is np.float64 and cached["history"] == [(1, 0.5)]
    assert_same(second.method.state_dict(), first.method.state_dict())


@pytest.mark.parametrize(
    "damage",
    [
        "empty",
        "truncated",
        "garbage",
        "flipped-bit",
        "not-a-blob",
        "bad-meta",
        "missing-tensor",
        "nesting-bomb",
        "bad-tag",
    ],
)
def test_damaged_files_are_data_errors_naming_the_file(damage, tmp_path, capsys):
    path = tmp_path / "c.pt"
    init = {"scale": "smoke", "seed": 0, "options": {}}
    save_checkpoint(path, {"method": "m", "init": init, "key": "k", "fit": {}, "state": {"w": torch.ones(3)}})
    assert read_checkpoint(path)["state"]["w"].tolist() == [1.0, 1.0, 1.0]  # sound before the damage
    data = path.read_bytes()
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(data[:-40])
    elif damage == "garbage":
        path.write_bytes(bytes(range(256)) * 4)
    elif damage == "not-a-blob":
        torch.save([torch.ones(2)], path)
    elif damage == "flipped-bit":  # in the weights: torch itself would load it silently
        where = data.find(torch.ones(3).numpy().tobytes())
        path.write_bytes(data[:where] + bytes([data[where] ^ 1]) + data[where + 1 :])
    else:  # well-formed files (their digest matches) whose metadata is not
        meta = {
            "bad-meta": "{not json",
            "nesting-bomb": "[" * 100_000 + "]" * 100_000,
            "missing-tensor": '{"state": {"$lz": "tensor", "t": "7"}}',
            "bad-tag": '{"state": {"$lz": "pickle", "v": "cos\\nsystem"}}',
        }[damage]
        torch.save({"format": FORMAT, "meta": meta, "tensors": {}, "sha256": checkpoint_digest(meta, {})}, path)
    with pytest.raises(DataError) as info:
        read_checkpoint(path)
    assert info.value.path == str(path)
    problem = {
        "empty": "empty (0 bytes)",
        "truncated": "corrupt or truncated",
        "garbage": "corrupt or truncated",
        "flipped-bit": "does not match its SHA-256",
        "not-a-blob": "not an lzbench checkpoint",
        "bad-meta": "corrupt checkpoint metadata",
        "nesting-bomb": "corrupt checkpoint metadata",
        "missing-tensor": "does not hold",
        "bad-tag": "unknown tagged object 'pickle'",
    }[damage]
    assert problem in info.value.problem
    assert not isinstance(info.value, NeedsPickleError)
    with pytest.raises(DataError, match=str(path)):
        load_checkpoint_method(path)
    rc = main(["export", "cenet-ortho", "--checkpoint", str(path), "--out", str(tmp_path / "m.onnx")])
    err = capsys.readouterr().err
    assert rc == 2 and str(path) in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_an_incomplete_blob_is_a_data_error(tmp_path):
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"method": "scherer", "key": "k", "fit": {}, "state": {}})  # no init
    with pytest.raises(DataError, match="lacks 'init'"):
        read_checkpoint(path)
    save_checkpoint(
        path,
        {"method": "no-such", "init": {"scale": "smoke", "seed": 0, "options": {}}, "key": "k", "fit": {}, "state": {}},
    )
    with pytest.raises(DataError, match=r"cannot rebuild its method: unknown method 'no-such'"):
        load_checkpoint_method(path)
    scherer = create_method("scherer", scale="smoke")
    init = {"scale": "smoke", "seed": 0, "options": scherer.options}
    save_checkpoint(path, {"method": "scherer", "init": init, "key": "k", "fit": {}, "state": {"thresholds": {}}})
    with pytest.raises(DataError, match=rf"{path}: its state does not fit scherer"):
        load_checkpoint_method(path)


# ---- old files ---------------------------------------------------------------------------------------
def legacy(path: Path) -> tuple[Path, Method]:
    """A checkpoint as lzbench wrote it before format 2: a full pickle (numpy scalars in the report)."""
    method = create_method("cenet-ortho", scale="smoke", seed=3)
    blob = {
        "format": LEGACY_FORMAT,
        "method": method.name,
        "config": method.config(),
        "init": {"scale": method.scale, "seed": method.seed, "options": method.options},
        "key": "0123456789abcdef0123",
        "dataset": "holyrood-paradise-sim",
        "fit": {"best_val_miou": np.float64(0.5)},
        "state": method.state_dict(),
    }
    torch.save(blob, path)
    return path, method


def test_an_old_pickle_checkpoint_is_refused_and_converts_as_documented(tmp_path):
    path, original = legacy(tmp_path / "old.pt")
    with pytest.raises(NeedsPickleError, match=str(path)) as err:
        load_checkpoint_method(path)
    assert "Old checkpoints" in err.value.problem
    # the conversion docs/running.md shows, run by the file's owner (not by lzbench)
    new = tmp_path / "new.pt"
    save_checkpoint(new, torch.load(path, map_location="cpu", weights_only=False))
    assert_same(load_checkpoint_method(new).state_dict(), original.state_dict())
    assert read_checkpoint(new)["fit"] == {"best_val_miou": 0.5}


def test_an_old_file_of_plain_tensors_loads_without_trust(tmp_path):
    # format 1 files whose state held no numpy load with weights_only=True already: nothing can run
    method = create_method("scherer", scale="smoke")
    blob = {"format": LEGACY_FORMAT, "method": "scherer", "key": "k", "fit": {}, "state": method.state_dict()}
    torch.save({**blob, "init": {"scale": "smoke", "seed": 0, "options": method.options}}, tmp_path / "old.pt")
    assert load_checkpoint_method(tmp_path / "old.pt").state_dict() == method.state_dict()


def test_export_refuses_an_old_pickle_file(tmp_path, capsys):
    path, _ = legacy(tmp_path / "old.pt")
    out = tmp_path / "m.onnx"
    assert main(["export", "cenet-ortho", "--checkpoint", str(path), "--out", str(out)]) == 2
    assert "never unpickles" in capsys.readouterr().err and not out.exists()


def test_load_weights_only_reads_a_bare_state_dict_and_refuses_pickle(tmp_path):
    bare = tmp_path / "bare.pt"
    net = torch.nn.Linear(2, 2)
    torch.save(net.state_dict(), bare)
    assert set(load_weights_only(bare)) == {"weight", "bias"}
    with pytest.raises(NeedsPickleError):
        load_weights_only(crafted(tmp_path / "c.pt", tmp_path / "pwned"))
    assert not (tmp_path / "pwned").exists()


def test_random_damage_is_a_data_error_or_an_exact_load(tmp_path):
    # seeded truncations, flipped bytes and noise of a good, a crafted and a bare-pickle file: each
    # either loads exactly (a flip in padding) or is a DataError, and the payload never runs
    rng = np.random.default_rng(0)
    good = tmp_path / "good.pt"
    save_checkpoint(
        good, {"method": "m", "init": {"scale": "s", "seed": 0, "options": {}}, "key": "k", "fit": {}, "state": {}}
    )
    marker = tmp_path / "pwned"
    sources = [good.read_bytes(), crafted(tmp_path / "c.pt", marker).read_bytes()]
    sources.append(crafted(tmp_path / "c.pkl", marker, raw=True).read_bytes())
    expected = read_checkpoint(good)
    path = tmp_path / "fuzz.pt"
    for _ in range(150):
        data = bytearray(sources[rng.integers(len(sources))])
        kind = rng.integers(3)
        if kind == 0:
            data = data[: rng.integers(len(data))]
        elif kind == 1:
            for i in rng.integers(len(data), size=rng.integers(1, 8)):
                data[i] = rng.integers(256)
        else:
            data = bytearray(rng.bytes(int(rng.integers(1, 3000))))
        path.write_bytes(bytes(data))
        try:
            assert read_checkpoint(path) == expected
        except DataError as exc:
            assert exc.path == str(path)
    assert not marker.exists()
