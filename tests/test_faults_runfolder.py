"""Run folders under hostile input and faults (issue 13, items 2 and 3).

Paths read from results.json, dataset.json and the command line stay inside their folder; dataset
names that would share a folder are refused; one process owns a run folder at a time (`folder_lock`);
a merge builds its output beside `--out` and renames it into place; a killed `lzbench run` resumes to
the metrics of an uninterrupted one.

Run as a script (`python tests/test_faults_runfolder.py run ...`) this file is `lzbench` with the
toy methods and tiny dataset of tests/test_runner.py registered: the subprocess tests use it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lzbench.errors import DataError, OutputExistsError
from lzbench.fsutil import LOCK_FILE, FolderLockedError, folder_lock
from lzbench.results import RunFolder, new_document, write_results

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _cli(*argv: str) -> int:
    from lzbench.cli import main

    return main(list(argv))


# ---- hand-made run folders ---------------------------------------------------------------------------
def _record(method: str = "m", dataset: str = "toy", mode: str = "strict", **extra) -> dict:
    rec = {
        "method": method,
        "backend": "numpy",
        "dataset": dataset,
        "data": "real",
        "scale": "smoke",
        "seed": 0,
        "status": "ok",
        "metrics": {"miou": 0.5, "accuracy": 0.6, "mode": mode},
        "timing": {"runtime_ms": 1.0},
    }
    folder = RunFolder(Path("."))
    rec.update(
        timing_csv=folder.timing_rel(method, dataset, "numpy"),
        predictions=folder.predictions_rel(method, dataset, "numpy"),
        eval=folder.eval_rel(dataset, "map-crop"),
    )
    rec.update(extra)
    return rec


def _run_folder(root: Path, *records: dict) -> Path:
    """A run folder with the files its records name (a timing CSV, one prediction, one eval frame)."""
    folder = RunFolder(root)
    for rec in records:
        rel = rec.get("timing_csv")
        if rel and ".." not in rel:
            folder.path(rel).parent.mkdir(parents=True, exist_ok=True)
            folder.path(rel).write_text("frame,runtime_ms\n0,1.0\n")
        seq = folder.prediction_dir(rec["predictions"])
        seq.mkdir(parents=True, exist_ok=True)
        (seq / "000000.label").write_bytes(b"\x01\x00\x00\x00")
        ev = folder.sequence(rec["eval"])
        (ev / "velodyne").mkdir(parents=True, exist_ok=True)
        (ev / "velodyne" / "000000.bin").write_bytes(np.zeros(4, np.float32).tobytes())
        (ev / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    write_results(folder.results, new_document({"cpu": "test"}, list(records)))
    return root


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


# ---- paths stay inside their folder ------------------------------------------------------------------
def test_merge_refuses_a_file_path_out_of_the_input_and_writes_nothing(tmp_path, capsys):
    evil = _run_folder(tmp_path / "in", _record())
    doc = json.loads((evil / "results.json").read_text())
    doc["runs"][0]["timing_csv"] = "../payload.txt"
    (evil / "results.json").write_text(json.dumps(doc))
    (tmp_path / "payload.txt").write_text("precious")
    out = tmp_path / "merged"
    assert _cli("merge", str(evil), "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert "timing_csv '../payload.txt' is not a path inside the run folder" in err
    assert (tmp_path / "payload.txt").read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "payload.txt"]  # no --out, no temporary


def test_merge_refuses_symbolic_links_out_of_an_input(tmp_path):
    from lzbench.runner import merge_runs

    outside = tmp_path / "outside"
    (outside / "sequences" / "00").mkdir(parents=True)
    (outside / "sequences" / "00" / "secret.txt").write_text("secret")
    # a folder the record names is itself a link out of the run folder
    a = _run_folder(tmp_path / "a", _record())
    pred = a / "predictions" / "m" / "toy" / "numpy"
    for p in sorted(pred.rglob("*"), reverse=True):
        p.unlink() if p.is_file() else p.rmdir()
    pred.rmdir()
    pred.symlink_to(outside, target_is_directory=True)
    with pytest.raises(DataError, match="leads out of the run folder through a symbolic link"):
        merge_runs([a], tmp_path / "m1")
    # a link inside a tree the record names
    b = _run_folder(tmp_path / "b", _record())
    (b / "eval" / "toy" / "map-crop" / "sequences" / "00" / "leak").symlink_to(outside)
    (b / "eval" / "toy" / "map-crop" / "sequences" / "00" / "poses.txt").unlink()  # not complete: copied
    with pytest.raises(DataError, match="is a symbolic link"):
        merge_runs([b], tmp_path / "m2")
    assert not (tmp_path / "m1").exists() and not (tmp_path / "m2").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_results_reader_refuses_every_kind_of_escaping_path(tmp_path):
    from lzbench.results import read_results

    for bad in ("../x", "/etc/passwd", "timings/../../x", "a\0b", 7):
        folder = _run_folder(tmp_path / f"r{len(list(tmp_path.iterdir()))}", _record())
        doc = json.loads((folder / "results.json").read_text())
        doc["runs"][0]["predictions"] = bad
        (folder / "results.json").write_text(json.dumps(doc))
        with pytest.raises(DataError, match="is not a path inside the run folder"):
            read_results(folder)
    with pytest.raises(DataError, match="leaves the run folder"):
        RunFolder(tmp_path).path("../x")


@pytest.mark.parametrize(
    "argv",
    [
        ["--sequence", "../../x"],
        ["--sequence", "a/b"],
        ["--sequence", ".."],
        ["--splits", "val=../x"],
        ["--splits", "train=00,/etc"],
    ],
)
def test_import_refuses_sequence_names_that_are_paths(tmp_path, capsys, argv):
    ply = _ply(tmp_path / "in.ply", np.full(10, 1))
    out = tmp_path / "sub" / "out"
    with pytest.raises(SystemExit) as exc:
        _cli("import", "ply", str(ply), "--out", str(out), *argv)
    assert exc.value.code == 2 and "is not a plain name" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.ply"]


def test_import_refuses_a_split_given_twice_and_warns_about_overlap_and_missing_sequences(tmp_path, capsys):
    ply = _ply(tmp_path / "in.ply", np.r_[np.full(50, 1), np.full(50, 2)])
    args = ["import", "ply", str(ply), "--tile-size", "0", "--label-ids", "internal"]
    assert _cli(*args, "--out", str(tmp_path / "a"), "--splits", "train=00", "--splits", "train=01") == 2
    assert "--splits train=... given twice" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert _cli(*args, "--out", str(tmp_path / "b"), "--splits", "train=00", "--splits", "val=0,02") == 0
    err = capsys.readouterr().err
    assert "sequence(s) 00 are in both train and val" in err  # "0" is sequence 00, as readers name it
    assert "name sequence(s) 02 that" in err
    info = json.loads((tmp_path / "b" / "dataset.json").read_text())
    assert info["splits"] == {"train": ["00"], "val": ["00", "02"]}


def test_dataset_json_splits_that_are_paths_are_refused(tmp_path):
    from lzbench.registry import create_dataset

    root = tmp_path / "ds"
    (root / "sequences" / "00").mkdir(parents=True)
    (tmp_path / "elsewhere").mkdir()
    (root / "dataset.json").write_text(json.dumps({"splits": {"train": ["../../elsewhere"], "val": ["00"]}}))
    with pytest.raises(DataError, match="is not a plain name"):
        create_dataset(f"semantickitti:{root}").sequences("train")
    (root / "dataset.json").write_text("{not json")
    with pytest.raises(DataError, match="unreadable dataset card"):
        create_dataset(f"semantickitti:{root}").sequences("train")


def test_dataset_names_sharing_a_folder_are_refused_in_run_resume_and_merge(tmp_path, capsys):
    from lzbench.runner import merge_runs

    ue, ee = f"semantickitti:{tmp_path}/ds ü", f"semantickitti:{tmp_path}/ds é"
    for name in (ue, ee):
        (Path(name.split(":", 1)[1]) / "sequences").mkdir(parents=True)
    out = tmp_path / "run"
    assert _cli("run", "--methods", "scherer", "--datasets", f"{ue},{ee}", "--scale", "smoke", "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert repr(ue) in err and repr(ee) in err and "would share the folder name" in err
    assert not out.exists()
    # a resumed folder that holds the other name
    _run_folder(out, _record("scherer", ue))
    assert _cli("run", "--methods", "scherer", "--datasets", ee, "--scale", "smoke", "--out", str(out), "--resume") == 2
    assert "would share the folder name" in capsys.readouterr().err
    # shards of two such datasets
    a, b = _run_folder(tmp_path / "a", _record("m", ue)), _run_folder(tmp_path / "b", _record("m", ee))
    with pytest.raises(DataError, match="would share the folder name"):
        merge_runs([a, b], tmp_path / "merged")
    assert not (tmp_path / "merged").exists()


# ---- merge: inputs that cannot be combined, and failures -------------------------------------------
def test_merge_refuses_mixed_metric_modes_and_records_without_method(tmp_path, capsys):
    a = _run_folder(tmp_path / "a", _record("m1"))
    b = _run_folder(tmp_path / "b", _record("m2", mode="reference"))
    assert _cli("merge", str(a), str(b), "--out", str(tmp_path / "m")) == 2
    assert "metric mode 'reference'" in capsys.readouterr().err and not (tmp_path / "m").exists()
    c = _run_folder(tmp_path / "c", _record("m3"))
    doc = json.loads((c / "results.json").read_text())
    del doc["runs"][0]["method"]
    (c / "results.json").write_text(json.dumps(doc))
    assert _cli("merge", str(a), str(c), "--out", str(tmp_path / "m")) == 2
    assert "runs[0] has no 'method'" in capsys.readouterr().err and not (tmp_path / "m").exists()


def test_failed_merge_leaves_no_folder_and_force_keeps_the_old_files_atomically(tmp_path, monkeypatch):
    import lzbench.runner.merge as merge_mod
    from lzbench.runner import merge_runs

    a = _run_folder(tmp_path / "a", _record("m1"))
    b = _run_folder(tmp_path / "b", _record("m2"))
    calls = {"n": 0}
    real = merge_mod.write_bytes

    def failing(path, data):  # the disk fills up at the second file
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError(28, "No space left on device")
        real(path, data)

    monkeypatch.setattr(merge_mod, "write_bytes", failing)
    with pytest.raises(OSError):
        merge_runs([a, b], tmp_path / "m")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]  # no --out, no hidden sibling
    monkeypatch.setattr(merge_mod, "write_bytes", real)
    out = tmp_path / "m"
    merge_runs([a], out)
    (out / "notes.txt").write_text("mine")
    before = _tree(out)
    calls["n"] = 0
    monkeypatch.setattr(merge_mod, "write_bytes", failing)
    with pytest.raises(OSError):
        merge_runs([a, b], out, force=True)
    assert _tree(out) == before and len(json.loads((out / "results.json").read_text())["runs"]) == 1
    monkeypatch.setattr(merge_mod, "write_bytes", real)
    with pytest.raises(OutputExistsError):
        merge_runs([a, b], out)
    doc = merge_runs([a, b], out, force=True)
    assert [r["method"] for r in doc["runs"]] == ["m1", "m2"]
    assert (out / "notes.txt").read_text() == "mine" and set(before) <= set(_tree(out))  # today's --force
    assert not (out / LOCK_FILE).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "m"]


# ---- one process per run folder ---------------------------------------------------------------------
def test_folder_lock_is_exclusive_reentrant_and_leaves_nothing(tmp_path):
    target = tmp_path / "new"
    with folder_lock(target):
        assert (target / LOCK_FILE).read_text() == f"{os.getpid()}\n"
        with folder_lock(target):  # the same process, nested (a report inside a run)
            pass
        assert (target / LOCK_FILE).exists()
    assert not target.exists()  # created for the lock, nothing written: removed again
    (tmp_path / "file").write_text("x")
    with pytest.raises(DataError, match="is not a folder"):
        with folder_lock(tmp_path / "file"):
            pass
    with pytest.raises(DataError, match="cannot write to the output folder"):
        with folder_lock(tmp_path / "file" / "below"):
            pass


def _hold_lock(folder: Path) -> subprocess.Popen:
    """Another process holding `folder`'s lock until killed."""
    code = (
        "import sys, time\nfrom lzbench.fsutil import folder_lock\n"
        f"with folder_lock({str(folder)!r}):\n    print('held', flush=True)\n    time.sleep(120)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


@pytest.mark.slow
def test_second_process_on_a_locked_folder_exits_at_once_naming_the_holder(tmp_path, capsys):
    out = tmp_path / "run"
    _run_folder(out, _record("scherer", "holyrood-paradise-sim", data="synthetic"))
    holder = _hold_lock(out)
    try:
        with pytest.raises(FolderLockedError, match=f"in use by process {holder.pid}"):
            with folder_lock(out):
                pass
        before = _tree(out)
        t0 = time.monotonic()
        common = ["--scale", "smoke", "--no-progress", "--out", str(out), "--resume"]
        assert _cli("run", "--methods", "scherer", "--datasets", "holyrood-paradise-sim", *common) == 2
        assert _cli("merge", str(_run_folder(tmp_path / "a", _record())), "--out", str(out), "--force") == 2
        assert _cli("report", str(out), "--no-figures") == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 3 and all(f"in use by process {holder.pid}" in line for line in err), err
        assert time.monotonic() - t0 < 30  # at once: no data generated, nothing fitted
        assert _tree(out) == before
    finally:
        holder.kill()
        holder.wait()
    # the holder was killed: its lock died with it, though its pid is still in the file
    assert (out / LOCK_FILE).read_text().strip() == str(holder.pid)
    with folder_lock(out):
        assert (out / LOCK_FILE).read_text().strip() == str(os.getpid())


def test_unwritable_out_fails_before_any_fitting(tmp_path, capsys, monkeypatch):
    import lzbench.runner.benchmark as benchmark_mod

    fitted = []
    monkeypatch.setattr(benchmark_mod.FitRunner, "run", lambda *a, **k: fitted.append(1))
    monkeypatch.setattr(benchmark_mod.Benchmark, "_build", lambda *a, **k: fitted.append(1))
    (tmp_path / "taken").write_text("a file where the run folder should be")
    for out in (tmp_path / "taken", tmp_path / "taken" / "below"):
        rc = _cli(
            "run", "--methods", "scherer", "--datasets", "holyrood-paradise-sim", "--scale", "smoke", "--out", str(out)
        )
        assert rc == 2
        assert str(out) in capsys.readouterr().err
    assert fitted == [] and (tmp_path / "taken").read_text().startswith("a file")


def test_resume_in_another_metric_mode_is_refused(tmp_path, capsys):
    out = _run_folder(tmp_path / "run", _record("scherer", "holyrood-paradise-sim", data="synthetic"))
    args = ["run", "--methods", "scherer", "--datasets", "holyrood-paradise-sim", "--scale", "smoke", "--out", str(out)]
    assert _cli(*args, "--resume", "--metric-mode", "reference") == 2
    assert "metric mode strict, not 'reference'" in capsys.readouterr().err


def test_a_run_killed_before_its_first_record_can_be_resumed(tmp_path):
    from lzbench.runner.store import ResultsStore

    out = tmp_path / "run"
    (out / "eval" / "x").mkdir(parents=True)  # the eval clouds come before the first record
    (out / LOCK_FILE).write_text("12345\n")  # and the dead run's lock file
    (out / ".results.json.abc.tmp").write_text("{")  # a write cut short
    with pytest.raises(OutputExistsError, match="pass --resume"):
        ResultsStore(RunFolder(out), "smoke", 0, {})
    assert ResultsStore(RunFolder(out), "smoke", 0, {}, resume=True).records == []
    (out / "notes.txt").write_text("not lzbench's")
    with pytest.raises(OutputExistsError, match="holds no results.json"):
        ResultsStore(RunFolder(out), "smoke", 0, {}, resume=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / LOCK_FILE).write_text("")  # only a lock file: an empty folder
    assert ResultsStore(RunFolder(empty), "smoke", 0, {}).records == []


# ---- import: the LZ share and numeric arguments -----------------------------------------------------
def _ply(path: Path, labels: np.ndarray) -> Path:
    """An ASCII PLY of len(labels) points on a line, with internal labels (0/1/2)."""
    n = len(labels)
    rows = "".join(f"{i * 0.5} {i * 0.25} 0.0 {int(lab)}\n" for i, lab in enumerate(labels))
    path.write_text(
        f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        f"property int label\nend_header\n{rows}"
    )
    return path


@pytest.mark.parametrize("lz, warned", [(0, True), (3, True), (10, False), (200, False)])
def test_import_warns_when_the_lz_share_is_below_one_percent(tmp_path, capsys, lz, warned):
    labels = np.r_[np.full(lz, 1), np.full(1000 - lz, 2)]
    ply = _ply(tmp_path / "in.ply", labels)
    assert (
        _cli("import", "ply", str(ply), "--out", str(tmp_path / "o"), "--tile-size", "0", "--label-ids", "internal")
        == 0
    )
    err = capsys.readouterr().err
    assert ("of the labelled points are LZ" in err) == warned, err
    if warned:
        assert f"({lz:,} of 1,000, below 1%)" in err


@pytest.mark.parametrize(
    "fmt, argv",
    [  # each format's sub-command has its own options (`lzbench import las --help` lists LAS's only)
        ("ply", ["--tile-size", "-1"]),
        ("ply", ["--tile-size", "nan"]),
        ("ply", ["--min-tile-points", "0"]),
        ("ply", ["--intensity-max", "0"]),
        ("ply", ["--low-vegetation", "-0.5"]),
        ("las", ["--chunk-size", "0"]),
        ("bag", ["--every", "0"]),
        ("bag", ["--max-frames", "-3"]),
        ("bag", ["--min-range", "-1"]),
        ("bag", ["--pose-tolerance", "inf"]),
        ("ply", ["--origin", "0", "nan", "0"]),
        ("bag", ["--extrinsic", "0", "0", "0", "0", "0", "inf"]),
    ],
)
def test_import_numeric_arguments_are_range_checked(tmp_path, capsys, fmt, argv):
    with pytest.raises(SystemExit) as exc:
        _cli("import", fmt, str(tmp_path / f"x.{fmt}"), "--out", str(tmp_path / "o"), *argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"argument {argv[0]}: expected a" in err, err


# ---- a killed run resumes to the uninterrupted result -----------------------------------------------
def _toy_run(out: Path, data: Path, *extra: str, hang: Path | None = None) -> subprocess.Popen:
    # a checkpoint cache per run folder: the killed run must fit again what it had not finished
    cache = out.parent / f"cache-{out.name}"
    env = {**os.environ, "TOY_DATA": str(data), "OMP_NUM_THREADS": "1", "LZBENCH_CACHE": str(cache)}
    if hang is not None:
        env["TOY_HANG"] = str(hang)
    argv = ["run", "--methods", "toy-*", "--datasets", "toy-kitti", "--scale", "smoke", "--threads", "1"]
    argv += ["--no-progress", "--device", "cpu", "--out", str(out), *extra]
    return subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), *argv],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"the run ended first: {proc.communicate()}")
        assert time.monotonic() - t0 < timeout, "the run never reached the point to kill it at"
        time.sleep(0.1)


def _scores(out: Path) -> list[tuple]:
    doc = json.loads((out / "results.json").read_text())
    return [(r["method"], r["backend"], r["metrics"], r["sites"], r["status"]) for r in doc["runs"]]


@pytest.mark.slow
def test_sigkill_mid_run_then_resume_gives_the_uninterrupted_metrics_and_a_second_run_is_refused(tmp_path):
    data = tmp_path / "kitti"
    full = _toy_run(tmp_path / "full", data)
    assert full.wait(timeout=300) == 0, full.communicate()
    marker, out = tmp_path / "fitting", tmp_path / "run"
    victim = _toy_run(out, data, hang=marker)  # toy-conv's cell done, toy-heuristic's fit hangs
    try:
        _wait_for(marker, victim)
        assert [r[0] for r in _scores(out)] == ["toy-conv"]
        second = _toy_run(out, data, "--resume")
        _, err = second.communicate(timeout=300)
        assert second.returncode == 2 and f"in use by process {victim.pid}" in err, err
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=60)
    finally:
        if victim.poll() is None:
            victim.kill()
        victim.communicate()
    assert (out / LOCK_FILE).read_text().strip() == str(victim.pid)  # the dead holder's stale pid
    resumed = _toy_run(out, data, "--resume")
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert "1 of 2 cells already finished" in err
    assert _scores(out) == _scores(tmp_path / "full")
    for f in sorted((tmp_path / "full" / "predictions").rglob("*.label")):
        assert f.read_bytes() == (out / f.relative_to(tmp_path / "full")).read_bytes()
    assert not (out / LOCK_FILE).exists()


def _toy_main(argv: list[str]) -> int:
    """`lzbench` with tests/test_runner.py's toy methods and tiny dataset registered."""
    sys.path.insert(0, str(HERE))
    import test_runner as toys

    import lzbench.runner.benchmark as benchmark_mod
    from lzbench import registry
    from lzbench.cli import main
    from lzbench.dataset import Dataset

    data = Path(os.environ["TOY_DATA"])
    if not (data / "dataset.json").exists():
        toys.make_tree(data)

    class ToyKitti(Dataset):
        kind = "real"

        def __init__(self, root=None, **kw):
            super().__init__(root=root or data, **kw)

    registry._loaded = True  # the toys alone: the real plugins stay out of the way
    registry.register_method("toy-heuristic")(toys.ToyHeuristic)
    registry.register_method("toy-conv")(toys.ToyConv)
    registry.register_dataset("toy-kitti")(ToyKitti)
    benchmark_mod.PipelineSource = toys.FakeSource  # type: ignore[misc]
    benchmark_mod.default_site_fn = lambda: toys.fake_sites  # type: ignore[assignment]
    hang = os.environ.get("TOY_HANG")
    if hang:
        fit = toys.ToyHeuristic.fit

        def hanging_fit(self, *a, **k):
            Path(hang).write_text("fitting")
            time.sleep(600)
            return fit(self, *a, **k)

        toys.ToyHeuristic.fit = hanging_fit  # type: ignore[method-assign]
    return main(argv)


if __name__ == "__main__":
    sys.exit(_toy_main(sys.argv[1:]))


def test_a_failed_tree_copy_names_the_folder_and_the_first_reason(tmp_path, monkeypatch):
    """shutil.copytree reports every failed file as one list; the merge says the first and how many more."""
    import shutil

    import lzbench.runner.merge as merge_mod
    from lzbench.runner import merge_runs

    a = _run_folder(tmp_path / "a", _record("m1"))

    def full_disk(src, dst, **kw):
        raise shutil.Error([(f"{src}/{i}", f"{dst}/{i}", "[Errno 28] No space left on device") for i in range(3)])

    monkeypatch.setattr(merge_mod.shutil, "copytree", full_disk)
    with pytest.raises(DataError, match=r"No space left on device \(and 2 more files\)") as info:
        merge_runs([a], tmp_path / "m")
    assert str(tmp_path / "a") in str(info.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]  # no --out, no hidden sibling
