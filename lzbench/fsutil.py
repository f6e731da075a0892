"""Atomic writes: write to a temporary name in the same folder, then rename.

Also where lzbench keeps its files (`cache_dir`), and the lock that gives an output folder to one
process at a time (`folder_lock`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from lzbench.errors import DataError, LzbenchError

LOCK_FILE = ".lock"  # inside the locked folder; holds the owner's pid while it is held


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it over `path` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates mode 0600; give the file the mode a plain open() would have
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def cache_dir() -> Path:
    """Where generated data and checkpoints go: $LZBENCH_CACHE, else ~/.cache/lzbench."""
    return Path(os.environ.get("LZBENCH_CACHE", Path.home() / ".cache" / "lzbench"))


@contextmanager
def atomic_dir(path: str | Path, *, replace: bool = False) -> Iterator[Path]:
    """Yield a new, empty hidden sibling folder of `path`; rename it to `path` if the block succeeds.

    The folder is `.NAME.tmp-PID-HEX` beside `path`, so the rename never crosses a file system and
    readers see either no tree or a whole one. If the block raises (anything, KeyboardInterrupt
    included) the folder is removed and `path` is left as it was.

    An existing `path`: with `replace=False` it raises FileExistsError, on entry (before any work)
    and again at the end should one have appeared meanwhile. With `replace=True` it is renamed to
    `.NAME.old-PID-HEX`, the new tree renamed into place, then the old one deleted; if the second
    rename fails the old tree is put back.

    A process killed inside the block leaves its sibling behind; on entry, siblings of the same
    target whose PID is no longer running are deleted (their `.old-` siblings too, but only while
    `path` exists, since one left between the two renames is the only copy of the old tree). A PID
    that is alive, or that cannot be checked, is left alone: a reused PID only delays the clean-up.
    """
    path = Path(path)
    if os.path.lexists(path) and not replace:
        raise FileExistsError(f"{path} exists")
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_siblings(path)
    tmp = _new_sibling(path)
    try:
        yield tmp
        if os.path.lexists(path):
            if not replace:
                raise FileExistsError(f"{path} exists")
            old = tmp.with_name(f".{path.name}.old-{tmp.name.rsplit('.tmp-', 1)[1]}")
            os.replace(path, old)
            try:
                os.replace(tmp, path)
            except BaseException:
                os.replace(old, path)
                raise
            _remove(old)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _new_sibling(path: Path) -> Path:
    # os.mkdir, not tempfile.mkdtemp: the tree gets the mode a plain mkdir gives (mkdtemp's is 0700)
    while True:
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")
        try:
            tmp.mkdir()
        except FileExistsError:
            continue
        return tmp


def remove_stale_siblings(path: str | Path) -> list[Path]:
    """Delete what killed `atomic_dir` blocks left beside `path` (see there); return what was deleted."""
    path = Path(path)
    # the optional -HEX also matches the plain `.NAME.tmp-PID` older versions of lzbench wrote
    pattern = re.compile(rf"\.{re.escape(path.name)}\.(tmp|old)-(\d+)(?:-[0-9a-f]+)?")
    try:
        entries = list(path.parent.iterdir())
    except FileNotFoundError:
        return []
    removed = []
    target_exists = os.path.lexists(path)
    for entry in entries:
        m = pattern.fullmatch(entry.name)
        if m is None or _pid_alive(int(m.group(2))):
            continue
        if m.group(1) == "old" and not target_exists:
            continue
        _remove(entry)
        removed.append(entry)
    return removed


def _pid_alive(pid: int) -> bool:
    if pid <= 0:  # os.kill(0 or negative) would signal a process group, not check one process
        return True
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):  # OverflowError: beyond any PID the OS hands out
        return False
    except OSError:  # PermissionError: someone else's live process; anything else: don't guess
        return True
    return True


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)


def atomic_write(path: str | Path, writer: Callable[[IO[Any]], object], mode: str = "wb") -> None:
    with atomic_path(path) as tmp, open(tmp, mode) as f:
        writer(f)


def write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write(path, lambda f: f.write(data))


def write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text), mode="w")


def read_json(path: str | Path) -> Any:
    """A JSON file's content; DataError naming the file when it cannot be read or parsed."""
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(p, f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(p, f"cannot read: {exc}") from exc


def write_json(path: str | Path, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


# ---- one process per output folder --------------------------------------------------------------------
class FolderLockedError(LzbenchError):
    """Another process holds the folder's lock (`folder_lock`)."""

    def __init__(self, folder: Path, holder: int | None):
        self.folder, self.holder = folder, holder
        who = f"process {holder}" if holder else "another process"
        super().__init__(
            f"{folder} is in use by {who} (lock {folder / LOCK_FILE}); wait for it to finish, or choose another --out"
        )


# Locks this process holds, so that nested use on one folder (a report built inside a run) is no
# deadlock: flock locks belong to an open file, and a second open of the same file would conflict.
_HELD: dict[Path, int] = {}


@contextmanager
def folder_lock(path: str | Path) -> Iterator[Path]:
    """Hold `path`/.lock (fcntl.flock, non-blocking) for the block; create `path` if it is missing.

    A second process raises FolderLockedError at once, naming the holder's pid (written into the
    lock file). The lock dies with its process, so a killed holder never blocks the next start; the
    stale pid it leaves in the file is simply overwritten. Taking the lock is also the write test of
    the folder: a file in its place, a read-only or full file system raise DataError naming the path
    before any work is done. On release the lock file is removed, and `path` too when this call
    created it and nothing else was written into it (a command that failed early leaves no folder).
    """
    path = Path(path)
    key = path.resolve()
    if key in _HELD:
        _HELD[key] += 1
        try:
            yield path
        finally:
            _HELD[key] -= 1
        return
    created = not os.path.lexists(path)
    lock = path / LOCK_FILE
    fd = _acquire(path, lock)
    _HELD[key] = 1
    try:
        yield path
    finally:
        del _HELD[key]
        # unlinked while still held: a process that opens the name afterwards gets a new file, and
        # one that opened the old file before checks, after its flock, that the name is still it
        try:
            lock.unlink(missing_ok=True)
        except OSError:
            pass
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
        if created:
            try:
                path.rmdir()
            except OSError:  # not empty (the command wrote its output) or already gone
                pass


def _acquire(path: Path, lock: Path) -> int:
    for _ in range(20):  # retried only while another process removes the file or folder meanwhile
        try:
            path.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        except FileNotFoundError:
            continue
        except FileExistsError as exc:  # mkdir: a file (or a dangling link) has the folder's name
            raise DataError(path, "is not a folder; choose another output path") from exc
        except OSError as exc:
            raise DataError(path, f"cannot write to the output folder: {exc.strerror or exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_pid(fd)
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderLockedError(path, holder) from None
            raise DataError(lock, f"cannot lock: {exc.strerror or exc}") from exc
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the holder released and removed the file between our open and flock
            os.close(fd)
            continue
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            os.fsync(fd)
        except OSError as exc:  # e.g. a full disk: better now than after an hour of fitting
            os.close(fd)
            raise DataError(path, f"cannot write to the output folder: {exc.strerror or exc}") from exc
        return fd
    raise LzbenchError(f"{lock}: could not take the lock (the folder keeps being removed and recreated)")


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def folder_is_empty(path: str | Path) -> bool:
    """True when `path` is missing or holds nothing but the lock file (`folder_lock`)."""
    try:
        return all(entry.name == LOCK_FILE for entry in Path(path).iterdir())
    except FileNotFoundError:
        return True
