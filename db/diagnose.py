"""Say what really went wrong with a survey file before calling it damaged.

SQLite reports a full disk, a read-only folder, a lock held elsewhere and a broken file through
one exception type; a person needs to know which, because only the last one means their data is
hurt. :func:`explain` turns an :class:`sqlite3.Error` or :class:`OSError` met while working on a
file into one :class:`~surveyor.errors.UserInputError` line (a :class:`ResourceError`, exit 1, for
the machine's problems), and :func:`lock_holders` names the processes holding a file's locks.
"""

from __future__ import annotations

import contextlib
import errno
import os
import resource
import sqlite3
from collections.abc import Iterator
from pathlib import Path

from surveyor.errors import ResourceError, UserInputError

#: Below this much free space a write error is taken for a full disk.
LOW_SPACE_BYTES = 16 * 2**20

_FULL_ERRNOS = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT}
_PERMISSION_ERRNOS = {errno.EACCES, errno.EPERM, errno.EROFS}


def _files(path: Path) -> list[Path]:
    return [path, Path(f"{path}-wal"), Path(f"{path}-shm")]


def space_is_short(path: Path) -> bool:
    """Whether the disk holding ``path`` is (nearly) full or a file there reached the process's
    file size limit (``ulimit -f``)."""
    try:
        stats = os.statvfs(path.parent if not path.is_dir() else path)
        if stats.f_bavail * stats.f_frsize < LOW_SPACE_BYTES:
            return True
    except OSError:
        pass
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft == resource.RLIM_INFINITY:
        return False
    # The file written may be the survey, its -wal, or a temporary .NAME.PID.new being built.
    candidates = [*_files(path), *path.parent.glob(f".{path.name}.*")]
    sizes = [p.stat().st_size for p in candidates if p.exists()]
    return bool(sizes) and max(sizes) + 2**20 >= soft


def lock_holders(path: Path) -> list[str]:
    """``"PID (command line)"`` of the other processes holding POSIX locks on ``path`` or its
    ``-shm`` file (Linux ``/proc/locks``); empty where that cannot be known."""
    inodes = set()
    for p in (path, Path(f"{path}-shm")):
        with contextlib.suppress(OSError):
            st = p.stat()
            inodes.add((os.major(st.st_dev), os.minor(st.st_dev), st.st_ino))
    pids: list[int] = []
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return []
    for line in lines:
        fields = line.split()
        if len(fields) < 6 or fields[1] == "->":
            continue
        with contextlib.suppress(ValueError):
            major, minor, inode = fields[5].split(":")
            key = (int(major, 16), int(minor, 16), int(inode))
            pid = int(fields[4])
            if key in inodes and pid > 0 and pid != os.getpid() and pid not in pids:
                pids.append(pid)
    return [f"PID {pid} ({_command_line(pid)})" for pid in pids]


def _command_line(pid: int) -> str:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return "ended"
    words = [w.decode("utf-8", "replace") for w in raw.split(b"\0") if w]
    # "python -m surveyor import …" / ".venv/bin/surveyor import …": show from the program name on.
    for i, word in enumerate(words):
        if word.endswith("surveyor") or word == "-m":
            words = words[i:] if word != "-m" else words[i + 1:]
            break
    text = " ".join(Path(words[0]).name.split() + words[1:]) if words else "?"
    return text if len(text) <= 80 else text[:77] + "…"


def permission_problem(path: Path, *, writing: bool) -> str | None:
    """Why ``path`` cannot be opened (or written), in words, or ``None`` when permissions allow it."""
    folder = path.parent
    if path.exists() and not os.access(path, os.R_OK):
        return f"{path}: no permission to read the file"
    if not writing:
        return None
    if path.exists() and not os.access(path, os.W_OK):
        return f"{path}: read-only file (no permission to write it); the survey is not damaged"
    if not os.access(folder, os.W_OK | os.X_OK):
        return (f"{path}: its folder {folder} is read-only (SQLite writes {path.name}-wal beside the "
                "file); the survey is not damaged — copy it to a writable folder")
    return None


def disk_full_message(path: Path) -> str:
    return (f"{path}: disk full (or the file size limit reached) while writing; nothing of this "
            "command was kept and the survey is as it was — free some space and try again")


def explain(path: str | os.PathLike, error: BaseException, *, writing: bool = True) -> UserInputError:
    """The one-line error for ``error`` (an :class:`sqlite3.Error` or :class:`OSError`) on ``path``."""
    path = Path(path)
    name = getattr(error, "sqlite_errorname", "") or ""
    code = getattr(error, "errno", None)
    if name == "SQLITE_FULL" or code in _FULL_ERRNOS or (
            (name.startswith("SQLITE_IOERR") or isinstance(error, OSError)) and space_is_short(path)):
        return ResourceError(disk_full_message(path))
    if name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")):
        holders = lock_holders(path)
        who = ", ".join(holders) if holders else "another process"
        return ResourceError(f"{path}: locked by {who}; waited {busy_timeout_s():g} s — the survey is "
                             "not damaged, try again when that process has finished")
    if name.startswith(("SQLITE_READONLY", "SQLITE_CANTOPEN", "SQLITE_PERM", "SQLITE_AUTH")) or (
            code in _PERMISSION_ERRNOS):
        problem = permission_problem(path, writing=writing) or permission_problem(path, writing=True)
        if problem:
            return ResourceError(problem)
        if name.startswith("SQLITE_CANTOPEN") or isinstance(error, OSError):
            return ResourceError(f"{path}: cannot open ({_reason(error)})")
    if name.startswith("SQLITE_IOERR") or isinstance(error, OSError):
        return ResourceError(f"{path}: input/output error from the disk ({_reason(error)}); "
                             f"run `surveyor db check {path}` once the disk is sound")
    return UserInputError(f"{path}: damaged survey file ({_reason(error)}); "
                          f"`surveyor db check {path}` lists the problems")


def _reason(error: BaseException) -> str:
    if isinstance(error, OSError):
        return error.strerror or type(error).__name__
    return str(error).splitlines()[0] if str(error) else type(error).__name__


def busy_timeout_s() -> float:
    """How long a command waits for another process's write lock: ``SURVEYOR_LOCK_WAIT_S`` or 15 s."""
    try:
        value = float(os.environ.get("SURVEYOR_LOCK_WAIT_S", "15"))
    except ValueError:
        return 15.0
    return value if 0 <= value <= 3600 else 15.0


@contextlib.contextmanager
def explained(path: str | os.PathLike, *, writing: bool = True) -> Iterator[None]:
    """Turn SQLite errors met while working on ``path`` into :func:`explain`'s one line (OS errors
    are left alone: inside a command they may be about another file)."""
    try:
        yield
    except (sqlite3.ProgrammingError, sqlite3.InterfaceError):
        raise
    except sqlite3.Error as error:
        raise explain(path, error, writing=writing) from None
