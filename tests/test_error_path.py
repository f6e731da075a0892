"""One error path for the user (issue 13, items 4 and 6): what `lzbench` prints and returns when a
file, the file system, the numbers or an argument are bad.

Every case goes through `lzbench.cli.main`, as a user's command would, and checks the exit code
(2 bad input, 1 a failure while working, 130 interrupted), that stderr is one `lzbench: error:` line
naming the file, and that no traceback is shown unless --debug or LZBENCH_DEBUG=1 asks for it.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys

import numpy as np
import pytest

from lzbench import cli
from lzbench.errors import DataError, LzbenchError, RuntimeFailure, TrainingDivergedError
from lzbench.io import semantickitti as sk
from lzbench.types import PointCloud

ROOT_USER = hasattr(os, "geteuid") and os.geteuid() == 0  # root ignores file permissions


@pytest.fixture
def scan(tmp_path):
    """A small flat scan (a valid prelabel input) and a plain file to get in the way."""
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 20, (500, 3)).astype(np.float32)
    xyz[:, 2] *= 0.01
    path = tmp_path / "scan.bin"
    sk.write_bin(path, xyz, rng.uniform(0, 1, 500).astype(np.float32))
    (tmp_path / "afile").write_text("not a folder\n")
    return path


def _main(capsys, *argv: str) -> tuple[int, str]:
    """(exit code, stderr) of `lzbench ARGV`; stderr must be exactly one error line."""
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines[0].startswith("lzbench: error: ")
    assert "Traceback" not in err
    return rc, lines[0]


# ---- OSError: one line naming the file ---------------------------------------------------------------
def test_output_folder_below_a_file(scan, capsys):
    out = scan.parent / "afile" / "sub"
    rc, line = _main(capsys, "prelabel", scan, "--out", out)
    assert rc == 1
    assert str(out) in line and "NotADirectoryError" in line
    assert f"{scan.parent / 'afile'} is a file, where a folder is needed" in line


@pytest.mark.slow  # imports matplotlib / runs torch: seconds on the 2-core CI machine
def test_output_file_below_a_file(scan, capsys):
    sk.write_label(scan.with_suffix(".label"), np.ones(500, np.uint8))
    out = scan.parent / "afile" / "sites.png"
    rc, line = _main(capsys, "sites", scan, "--vehicle", "m600", "--labels", scan.with_suffix(".label"), "--out", out)
    assert rc == 1
    assert f"{scan.parent / 'afile'}: File exists" in line and "is a file, where a folder is needed" in line


@pytest.mark.skipif(ROOT_USER, reason="root ignores file permissions")
def test_unwritable_output_folder(scan, capsys):
    locked = scan.parent / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        rc, line = _main(capsys, "prelabel", scan, "--out", locked / "sub")
    finally:
        locked.chmod(0o755)
    assert rc == 1
    assert str(locked / "sub") in line and "Permission denied" in line


@pytest.mark.skipif(ROOT_USER, reason="root ignores file permissions")
def test_unreadable_input(scan, capsys):
    scan.chmod(0)
    try:
        rc, line = _main(capsys, "prelabel", scan, "--out", scan.parent / "out")
    finally:
        scan.chmod(0o644)
    assert rc == 1
    assert str(scan) in line and "Permission denied" in line


def test_permission_denied_while_writing(scan, capsys, monkeypatch):
    """The same path as the two tests above, for any user (root included): the system's
    PermissionError from a write deep inside a command."""

    def denied(path, data):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))

    monkeypatch.setattr(sk, "write_bytes", denied)
    rc, line = _main(capsys, "prelabel", scan, "--out", scan.parent / "out")
    assert rc == 1
    assert str(scan.parent / "out") in line and "Permission denied [PermissionError]" in line


def test_disk_full(scan, capsys, monkeypatch):
    def full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # write() does not say which file

    monkeypatch.setattr(sk, "write_bytes", full)
    rc, line = _main(capsys, "prelabel", scan, "--out", scan.parent / "out")
    assert rc == 1
    assert line == "lzbench: error: No space left on device (free some space or choose another --out) [OSError]"


def test_disk_full_names_the_file_not_its_temporary_name(scan, capsys, monkeypatch):
    def full(path, data):  # what a copy into lzbench.fsutil's hidden temporary file reports
        tmp = path.parent / f".{path.name}.k2x9_q7a.tmp"
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))

    monkeypatch.setattr(sk, "write_bytes", full)
    rc, line = _main(capsys, "prelabel", scan, "--out", scan.parent / "out")
    assert rc == 1
    label = scan.parent / "out" / "labels" / "000000.label"
    assert f"{label} (while writing it): No space left on device" in line


def test_missing_input_file_is_bad_input(scan, capsys, monkeypatch):
    def missing(path, *args, **kwargs):
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(path))

    monkeypatch.setattr(sk, "read_bin", missing)
    rc, line = _main(capsys, "prelabel", scan, "--out", scan.parent / "out")
    assert rc == 2  # a file the user named that is not there: their input, not a failure
    assert f"{scan}: No such file or directory [FileNotFoundError]" in line


def test_missing_input_named_by_the_readers(tmp_path, capsys):
    rc, line = _main(capsys, "prelabel", tmp_path / "absent.bin", "--out", tmp_path / "out")
    assert rc == 2 and str(tmp_path / "absent.bin") in line


# ---- --debug and LZBENCH_DEBUG show the traceback ----------------------------------------------------
@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_flag_reraises(scan, where, monkeypatch):
    monkeypatch.delenv("LZBENCH_DEBUG", raising=False)
    argv = ["prelabel", str(scan), "--out", str(scan.parent / "afile" / "sub")]
    argv = ["--debug", *argv] if where == "before" else [*argv, "--debug"]
    with pytest.raises(NotADirectoryError):
        cli.main(argv)


def test_debug_environment_variable_reraises(scan, monkeypatch):
    monkeypatch.setenv("LZBENCH_DEBUG", "1")
    with pytest.raises(NotADirectoryError):
        cli.main(["prelabel", str(scan), "--out", str(scan.parent / "afile" / "sub")])
    monkeypatch.setenv("LZBENCH_DEBUG", "0")  # "0" means off
    assert cli.main(["prelabel", str(scan), "--out", str(scan.parent / "afile" / "sub")]) == 1


@pytest.mark.slow  # two interpreter starts
def test_debug_shows_the_traceback_in_a_real_process(scan):
    argv = [sys.executable, "-m", "lzbench", "prelabel", str(scan), "--out", str(scan.parent / "afile" / "sub")]
    env = {k: v for k, v in os.environ.items() if k != "LZBENCH_DEBUG"}
    plain = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=120)
    debug = subprocess.run([*argv, "--debug"], capture_output=True, text=True, env=env, timeout=120)
    assert plain.returncode == 1 and "Traceback" not in plain.stderr
    assert plain.stderr.strip().count("\n") == 0
    assert debug.returncode == 1
    assert "Traceback (most recent call last)" in debug.stderr and "NotADirectoryError" in debug.stderr


# ---- exit codes of lzbench's own errors --------------------------------------------------------------
def _command_raising(monkeypatch, exc: BaseException) -> None:
    from lzbench.commands import listing

    def run(args):
        raise exc

    monkeypatch.setattr(listing, "run_methods", run)


@pytest.mark.parametrize(
    ("exc", "code"),
    [
        (DataError("/data/x.bin", "size 3 bytes is not a multiple of 16"), 2),
        (LzbenchError("plain"), 2),
        (RuntimeFailure("the backend crashed"), 1),
        (TrainingDivergedError("loss is nan"), 1),
    ],
)
def test_exit_codes(monkeypatch, capsys, exc, code):
    _command_raising(monkeypatch, exc)
    rc, line = _main(capsys, "methods")
    assert rc == code and line == f"lzbench: error: {exc}"


def test_multi_line_message_stays_one_line(monkeypatch, capsys):
    _command_raising(monkeypatch, LzbenchError("two cells failed:\n  a\n  b"))
    rc, line = _main(capsys, "methods")
    assert rc == 2 and line == "lzbench: error: two cells failed:; a; b"


def test_interrupt_is_130(monkeypatch, capsys):
    _command_raising(monkeypatch, KeyboardInterrupt())
    assert cli.main(["methods"]) == 130
    assert "interrupted" in capsys.readouterr().err


def test_a_bug_still_shows_its_traceback(monkeypatch):
    _command_raising(monkeypatch, ZeroDivisionError("a bug"))
    with pytest.raises(ZeroDivisionError):
        cli.main(["methods"])


# ---- NaN intensity and NaN loss ----------------------------------------------------------------------
def test_nan_intensity_is_rejected_naming_the_source():
    cloud = PointCloud(xyz=np.zeros((4, 3), np.float32), intensity=np.array([0.1, np.nan, 0.3, np.inf], np.float32))
    with pytest.raises(DataError, match=r"training crop 3: 2 points have NaN/inf intensity \(first at index 1\)"):
        cloud.validate("training crop 3")
    from lzbench.method import check_training_clouds

    cloud.labels = np.ones(4, np.uint8)
    with pytest.raises(DataError, match="train crop 0: 2 points have NaN/inf intensity"):
        check_training_clouds([cloud], "train crop")


def test_nan_intensity_in_a_scan_file(scan, capsys):
    data = np.fromfile(scan, np.float32).reshape(-1, 4)
    data[7, 3] = np.nan
    data.tofile(scan)
    rc, line = _main(capsys, "prelabel", scan, "--out", scan.parent / "out")
    assert rc == 2
    assert f"{scan}: 1 points have NaN/inf intensity (first at index 7)" in line


def _diverging_fit():
    import torch

    from lzbench.nn.trainer import TrainConfig, Trainer

    model = torch.nn.Conv2d(2, 3, 1)
    cfg = TrainConfig(epochs=1, batch_size=1, lr=0.05, schedule="constant")

    def nan_loss(outputs, labels):  # what a diverged optimisation gives
        return outputs.sum() * float("nan")

    trainer = Trainer(model, cfg, torch.ones(3), loss_fn=nan_loss)
    batch = (torch.zeros(1, 2, 4, 4), torch.zeros(1, 4, 4, dtype=torch.long))
    trainer.fit(lambda epoch: [batch], None, progress=False)


@pytest.mark.slow  # imports matplotlib / runs torch: seconds on the 2-core CI machine
def test_nan_loss_is_a_runtime_failure_saying_what_to_change():
    pytest.importorskip("torch")
    with pytest.raises(TrainingDivergedError) as err:
        _diverging_fit()
    message = str(err.value)
    assert "training of Conv2d diverged: the loss is nan at learning rate 0.05" in message
    assert "--set lr=0.005" in message
    assert isinstance(err.value, FloatingPointError) and err.value.exit_code == 1


@pytest.mark.slow  # imports matplotlib / runs torch: seconds on the 2-core CI machine
def test_nan_loss_through_the_cli(monkeypatch, capsys):
    pytest.importorskip("torch")
    from lzbench.commands import train

    monkeypatch.setattr(train, "run", lambda args: _diverging_fit())
    rc, line = _main(capsys, "train", "cenet-ortho", "--dataset", "holyrood-paradise-sim")
    assert rc == 1 and "diverged" in line and "lower the learning rate" in line


# ---- numeric arguments are range-checked by argparse -------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "option", "problem"),
    [
        (["generate", "holyrood-paradise-sim", "--out", "x", "--scans", "0"], "--scans", ">= 1, got '0'"),
        (["generate", "holyrood-paradise-sim", "--out", "x", "--scans", "-3"], "--scans", ">= 1, got '-3'"),
        (["generate", "holyrood-paradise-sim", "--out", "x", "--seed", "-1"], "--seed", ">= 0"),
        (["generate", "holyrood-paradise-sim", "--out", "x", "--scans", "two"], "--scans", "whole number, got 'two'"),
        (["run", "--out", "x", "--threads", "0"], "--threads", ">= 1"),
        (["run", "--out", "x", "--seed", "-2"], "--seed", ">= 0"),
        (["train", "scherer", "--dataset", "d", "--threads", "-1"], "--threads", ">= 1"),
        (["time", "m.onnx", "--frames", "0"], "--frames", ">= 1"),
        (["time", "m.onnx", "--warmup", "-1"], "--warmup", ">= 0"),
        (["export", "m", "--checkpoint", "c.pt", "--out", "o.onnx", "--frames", "0"], "--frames", ">= 1"),
        (["sites", "s.bin", "--vehicle", "m600", "--k", "0"], "--k", ">= 1"),
        (["sites", "s.bin", "--vehicle", "m600", "--cell", "nan"], "--cell", "finite number, got 'nan'"),
        (["sites", "s.bin", "--vehicle", "m600", "--cell", "0"], "--cell", "> 0"),
        (["prelabel", "s.bin", "--out", "o", "--patch", "-1"], "--patch", "> 0"),
        (["prelabel", "s.bin", "--out", "o", "--min-points", "-5"], "--min-points", ">= 0"),
        (["prelabel", "s.bin", "--out", "o", "--origin", "inf", "0"], "--origin", "finite number"),
    ],
)
def test_numeric_arguments_are_range_checked(capsys, argv, option, problem):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {option}: " in err and problem in err
    assert "Traceback" not in err
