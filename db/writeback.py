"""The write-back: committed changes moved from the ``-wal`` into the ``.survey`` file ATOMICALLY.

SQLite's own write-back (a checkpoint) overwrites the pages of the file in place, lowest page
first: page 1, whose header counts the pages, is written before the pages it counts, and pages
that b-trees now point to are written after the pages pointing to them. A process killed inside a
checkpoint (or a copy taken during one) leaves a file that is short or that mixes old and new
pages; only the file together with its ``-wal`` is whole. Growing the file first would turn
"short" into "mixed", no better. So the survey file is never checkpointed in place: the
write-back copies the committed state (SQLite's backup API, page for page, from the writer's own
connection) into ``.NAME.PID.new`` beside it, with the original's mode and owner, ``fsync``s it and
``os.replace``s it over ``NAME`` (then ``fsync``s the folder). At every instant ``NAME`` is either
the old file or the new one, each whole.

Replacing a file other connections have open would split them from it (they would keep reading
and writing the old inode), so the write-back happens only when this connection is the only one:

- no other process holds a lock on the file or its ``-shm`` (Linux ``/proc/locks``; where that
  cannot be read the write-back is never done by replacement), and no other :class:`SurveyBase`
  of this process has it open (:func:`register`);
- a Surveyor process opening a survey holds a shared ``flock`` on the survey's folder from before
  it touches the file until its connection holds SQLite's shared lock (:func:`folder_lock`); the
  write-back holds it exclusively from the check until the new file is in place and its own
  connection reopened, so nobody opens the old file meanwhile.

Otherwise the commits stay in the ``-wal`` (the file with its ``-wal`` is whole, the file alone is
whole as of the last write-back) until the last connection writes them back at its close, or the
next open does.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sqlite3
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path

_REGISTRY_LOCK = threading.Lock()
_OPEN_HERE: dict[tuple[int, int], int] = {}


def file_key(path: Path) -> tuple[int, int] | None:
    """``(device, inode)`` of ``path`` (following symlinks), ``None`` if it does not exist."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def register(path: Path) -> tuple[int, int] | None:
    """Count a connection of this process on ``path``'s file; returns its key for :func:`unregister`."""
    key = file_key(path)
    if key is not None:
        with _REGISTRY_LOCK:
            _OPEN_HERE[key] = _OPEN_HERE.get(key, 0) + 1
    return key


def unregister(key: tuple[int, int] | None) -> None:
    if key is None:
        return
    with _REGISTRY_LOCK:
        left = _OPEN_HERE.get(key, 0) - 1
        if left > 0:
            _OPEN_HERE[key] = left
        else:
            _OPEN_HERE.pop(key, None)


def open_here(path: Path) -> int:
    """How many connections of this process have ``path``'s file open.

    While it is not 0, nothing may open and close the file with plain file I/O in this process:
    closing any descriptor of a file drops every POSIX lock the process holds on it, SQLite's
    included, and another process could then take the file for unused and delete its ``-wal``.
    """
    key = file_key(path)
    with _REGISTRY_LOCK:
        return 0 if key is None else _OPEN_HERE.get(key, 0)


@contextlib.contextmanager
def folder_lock(path: Path, *, exclusive: bool, wait_s: float) -> Iterator[bool]:
    """Hold an ``flock`` on ``path``'s folder (shared while opening, exclusive while replacing);
    yields whether it is held (``False``: not within ``wait_s``, or the folder cannot be opened —
    a folder we cannot open is one nobody replaces files in as us)."""
    try:
        fd = os.open(path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        yield False
        return
    try:
        deadline = time.monotonic() + wait_s
        mode = (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB
        while True:
            try:
                fcntl.flock(fd, mode)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    yield False
                    return
                time.sleep(0.01)
            except OSError:  # a file system without flock
                yield False
                return
        yield True
    finally:
        os.close(fd)  # releases the flock; a folder's descriptor holds none of SQLite's locks


def _proc_key(st: os.stat_result) -> tuple[int, int, int]:
    return os.major(st.st_dev), os.minor(st.st_dev), st.st_ino


def others_have_it_open(path: Path) -> bool:
    """Whether any connection but this one may have ``path`` open (see the module docstring);
    ``True`` when that cannot be known."""
    if open_here(path) > 1:
        return True
    keys = set()
    for p in (path, Path(f"{path}-shm")):
        with contextlib.suppress(OSError):
            keys.add(_proc_key(os.stat(p)))
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return True
    me = os.getpid()
    for line in lines:
        fields = line.split()
        if len(fields) < 6 or fields[1] == "->":
            continue
        with contextlib.suppress(ValueError):
            major, minor, inode = fields[5].split(":")
            if (int(major, 16), int(minor, 16), int(inode)) in keys and int(fields[4]) != me:
                return True
    return False


class NotReplaceable(Exception):
    """The file cannot be replaced keeping what it is (another owner we cannot give it, hard links)."""


def wal_is_empty(path: Path) -> bool:
    try:
        return os.stat(f"{path}-wal").st_size == 0
    except FileNotFoundError:
        return True


def replace_with_snapshot(conn: sqlite3.Connection, path: Path) -> None:
    """Write the committed state ``conn`` reads into a new file beside ``path`` and move it over
    ``path`` atomically (mode and owner kept, data and folder ``fsync``ed). ``path`` is never
    changed in place; on any error the new file is removed and ``path`` is as it was.

    Raises
    ------
    NotReplaceable
        ``path`` has other hard links, or belongs to an owner this process cannot give a file.
    OSError, sqlite3.Error
        Disk full and the like, while writing the new file (``path`` untouched).
    """
    real = path.resolve()
    st = os.stat(real)
    if st.st_nlink > 1:
        raise NotReplaceable(f"{real} has {st.st_nlink} hard links")
    tmp = real.with_name(f".{real.name}.{os.getpid()}.new")
    for stale in (tmp, Path(f"{tmp}-journal"), Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
        stale.unlink(missing_ok=True)
    try:
        target = sqlite3.connect(tmp.as_uri() + "?mode=rwc", uri=True, isolation_level=None)
        try:
            target.execute("PRAGMA journal_mode = OFF")  # a private file: no journal needed
            conn.backup(target)  # page for page, so the -wal's frames equal the new file's pages
        finally:
            target.close()
        fd = os.open(tmp, os.O_RDWR)
        try:
            os.fchmod(fd, stat.S_IMODE(st.st_mode))
            if (st.st_uid, st.st_gid) != (os.geteuid(), os.getegid()):
                try:
                    os.fchown(fd, st.st_uid, st.st_gid)
                except PermissionError:
                    raise NotReplaceable(f"{real} belongs to another user") from None
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, real)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_path(real.parent)


def fsync_path(path: Path) -> None:
    """``fsync`` a file (not one this process has open in SQLite) or a folder; errors ignored for
    folders (some file systems refuse it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        if path.is_dir():
            return
        raise
    try:
        with contextlib.suppress(OSError) if path.is_dir() else contextlib.nullcontext():
            os.fsync(fd)
    finally:
        os.close(fd)


__all__ = ["NotReplaceable", "file_key", "folder_lock", "fsync_path", "open_here", "others_have_it_open",
           "register", "replace_with_snapshot", "unregister", "wal_is_empty"]
