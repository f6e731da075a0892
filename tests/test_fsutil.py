"""lzbench.fsutil: atomic folders (atomic_dir) and the cache location (cache_dir)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lzbench.fsutil import atomic_dir, cache_dir, remove_stale_siblings


def _dead_pid() -> int:
    # a child that has exited and been reaped: its PID is free (reuse within the test is unlikely)
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_success_renames_the_temporary_sibling_into_place(tmp_path):
    target = tmp_path / "sub" / "tree"  # the parent is created too
    with atomic_dir(target) as tmp:
        assert tmp.parent == target.parent and tmp.name.startswith(f".tree.tmp-{os.getpid()}-")
        assert tmp.is_dir() and not target.exists()
        (tmp / "a.txt").write_text("a")
    assert (target / "a.txt").read_text() == "a"
    assert _names(target.parent) == ["tree"]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o777 & ~umask  # a plain mkdir's mode, not mkdtemp's 0700


def test_exception_removes_the_temporary_folder_and_keeps_the_old_target(tmp_path):
    target = tmp_path / "tree"
    target.mkdir()
    (target / "old.txt").write_text("old")
    for exc in (RuntimeError, KeyboardInterrupt):
        with pytest.raises(exc), atomic_dir(target, replace=True) as tmp:
            (tmp / "new.txt").write_text("new")
            raise exc
        assert _names(tmp_path) == ["tree"] and _names(target) == ["old.txt"]
    with pytest.raises(RuntimeError), atomic_dir(tmp_path / "fresh") as tmp:
        raise RuntimeError
    assert _names(tmp_path) == ["tree"]


def test_existing_target_refused_unless_replace(tmp_path):
    target = tmp_path / "tree"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with pytest.raises(FileExistsError), atomic_dir(target):
        pytest.fail("the block must not run when the target exists")
    # a target that appears while the block runs is not replaced either
    other = tmp_path / "other"
    with pytest.raises(FileExistsError), atomic_dir(other) as tmp:
        (tmp / "new.txt").write_text("new")
        other.mkdir()
    assert _names(other) == []
    with atomic_dir(target, replace=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert _names(target) == ["new.txt"]
    assert _names(tmp_path) == ["other", "tree"]  # no .old- sibling left


def test_stale_sibling_of_a_dead_process_is_removed_a_live_ones_kept(tmp_path):
    dead = _dead_pid()
    stale = tmp_path / f".tree.tmp-{dead}-0123abcd"
    legacy = tmp_path / f".tree.tmp-{dead}"  # the name lzbench generate used before atomic_dir
    live = tmp_path / f".tree.tmp-{os.getpid()}-0123abcd"  # this process: running
    other_target = tmp_path / f".treehouse.tmp-{dead}-0123abcd"  # another target's sibling
    for p in (stale, legacy, live, other_target):
        p.mkdir()
        (p / "partial.bin").write_bytes(b"x")
    with atomic_dir(tmp_path / "tree") as tmp:
        (tmp / "a.txt").write_text("a")
        assert not stale.exists() and not legacy.exists()
    assert live.is_dir() and other_target.is_dir()
    assert _names(tmp_path) == sorted([live.name, other_target.name, "tree"])


def test_stale_old_sibling_is_removed_only_while_the_target_exists(tmp_path):
    # killed between its two renames, a process leaves the old tree as .NAME.old-PID-HEX and no target:
    # then that is the only copy, and is kept
    dead = _dead_pid()
    old = tmp_path / f".tree.old-{dead}-0123abcd"
    old.mkdir()
    assert remove_stale_siblings(tmp_path / "tree") == []
    assert old.is_dir()
    (tmp_path / "tree").mkdir()
    assert remove_stale_siblings(tmp_path / "tree") == [old]
    assert _names(tmp_path) == ["tree"]


def test_cache_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("LZBENCH_CACHE", str(tmp_path))
    assert cache_dir() == tmp_path
    monkeypatch.delenv("LZBENCH_CACHE")
    assert cache_dir() == Path.home() / ".cache" / "lzbench"
