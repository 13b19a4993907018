"""Opening and creating survey files, safe against crashes, races, full disks and read-only places.

- A file is inspected from its header before SQLite touches it (:mod:`db.schema`), and every
  SQLite/OS error is explained (:mod:`db.diagnose`): full disk, permission, lock, damage.
- Read-only opens never leave ``-wal``/``-shm`` files behind; a writable open finishes the
  write-back a killed writer left in the ``-wal`` and removes the temporary files of dead processes.
- A new file is built under ``.NAME.PID.new`` and linked into place only if ``NAME`` is still
  absent; a second process creating the same file waits for the first (``.NAME.creating``) and
  then adds to the file it made, so no import is silently lost.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

from db import writeback
from db.diagnose import busy_timeout_s, disk_full_message, explained, lock_holders, permission_problem
from db.schema import APPLICATION_ID, SCHEMA_VERSION, check_openable, migrate, read_header, refuse_newer
from db.survey import Survey
from surveyor import __version__
from surveyor.errors import ResourceError, UserInputError

#: The default wait for another process's lock (``SURVEYOR_LOCK_WAIT_S`` overrides it).
BUSY_TIMEOUT_MS = 15000

_SIDE_FILES = ("-wal", "-shm")


def _connect(path: Path, *, readonly: bool, create: bool = False) -> sqlite3.Connection:
    mode = "rwc" if create else "rw"
    query_only = readonly
    # A read-only SQLite connection cannot remove the -wal/-shm files it creates; a read-write one
    # told not to write (query_only) removes them when it closes, as the last connection does.
    if readonly and permission_problem(path, writing=True) is not None:
        mode, query_only = "ro", False
        wal = Path(f"{path}-wal")
        if not (wal.exists() and wal.stat().st_size):
            # Nobody can write a file that is read-only or sits in a read-only folder (a writer
            # needs the -wal there), so it cannot change under us: read it as immutable, which
            # needs no -shm and creates nothing.
            mode = "ro&immutable=1"
    uri = path.resolve().as_uri() + f"?mode={mode}"
    timeout = busy_timeout_s()
    # isolation_level=None: no implicit transactions; Survey.transaction() is the only way to write.
    conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=timeout, check_same_thread=False)
    conn.execute(f"PRAGMA busy_timeout = {int(timeout * 1000)}")
    conn.execute("PRAGMA foreign_keys = ON")
    if query_only:
        conn.execute("PRAGMA query_only = ON")
    if mode != "ro":
        # NORMAL is durable against a killed process in WAL mode (only power loss can drop the last
        # commits), and much faster than FULL for a capture loop.
        conn.execute("PRAGMA synchronous = NORMAL")
        # SQLite's own write-back overwrites the file in place; ours replaces it (db.writeback).
        conn.execute("PRAGMA wal_autocheckpoint = 0")
    return conn


def _can_write_back(path: Path, readonly: bool) -> bool:
    """Whether a connection :func:`_connect` opens may write the file back (not ``mode=ro``)."""
    return not readonly or permission_problem(path, writing=True) is None


def _stored_version(conn: sqlite3.Connection) -> int:
    (user_version,) = conn.execute("PRAGMA user_version").fetchone()
    return int(user_version)


def open_survey(path: str | os.PathLike, *, readonly: bool = False) -> Survey:
    """Open an existing survey file, upgrading an older schema (unless ``readonly``).

    A file that is missing, not SQLite, truncated, not a survey, or from a newer Surveyor is refused
    with :class:`UserInputError` before any connection touches it; a permission, lock or disk
    problem is a :class:`ResourceError` saying which.
    """
    path = Path(path)
    # Reading the header with plain file I/O is skipped while this process has the file open
    # already: closing that descriptor would drop SQLite's locks (db.writeback.open_here).
    if not writeback.open_here(path):
        check_openable(path, read_header(path))
    problem = permission_problem(path, writing=not readonly)
    if problem:
        raise ResourceError(problem)
    remove_dead_temporaries(path)  # also on a read-only open: they are litter, not the survey
    # Nobody replaces the file (db.writeback) while this opens it, until its connection holds
    # SQLite's shared lock.
    with writeback.folder_lock(path, exclusive=False, wait_s=busy_timeout_s()), \
            explained(path, writing=not readonly):
        conn, version = _open_checked(path, readonly)
    reconnect = (lambda: _connect(path, readonly=readonly)) if _can_write_back(path, readonly) else None
    try:
        with explained(path, writing=not readonly):
            if not readonly:
                conn.execute("PRAGMA journal_mode = WAL")
                version = _stored_version(conn)
                refuse_newer(path, version)
                if version < SCHEMA_VERSION:
                    migrate(conn, version, program_version=__version__)
            survey = Survey(path, conn, readonly=readonly, reconnect=reconnect)
    except BaseException:
        conn.close()
        raise
    try:
        with explained(path, writing=not readonly):
            survey.meta()  # fails early on a damaged schema
            if not readonly:
                # Finish the write-back a killed writer left in the -wal, so the file alone is whole.
                survey.write_back()
    except BaseException:
        survey.conn.close()
        writeback.unregister(survey._key)
        raise
    return survey


def _open_checked(path: Path, readonly: bool) -> tuple[sqlite3.Connection, int]:
    """A connection to ``path`` (holding SQLite's shared lock) once its version and application
    are known to be ours; the header may lag behind a WAL never written back, so SQLite is asked,
    first by a connection that cannot write."""
    probe = _connect(path, readonly=True)
    try:
        version = _stored_version(probe)
        (app_id,) = probe.execute("PRAGMA application_id").fetchone()
        refuse_newer(path, version)
        if (app_id & 0xFFFFFFFF) != APPLICATION_ID:
            raise UserInputError(f"{path}: not a survey file (an SQLite database of another application)")
        if readonly and version < SCHEMA_VERSION:
            raise UserInputError(
                f"{path}: written by an older Surveyor (schema {version} < {SCHEMA_VERSION}); "
                f"run `surveyor db upgrade {path}` first")
        conn = _connect(path, readonly=readonly)
        try:
            _stored_version(conn)  # takes SQLite's shared lock before the probe lets go of its own
        except BaseException:
            conn.close()
            raise
    finally:
        probe.close()  # never the last connection here, so SQLite writes nothing back in place
    return conn, version


def _temporary_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.new")


_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.new(-wal|-shm)?$")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_dead_temporaries(path: Path) -> list[Path]:
    """Delete ``.NAME.PID.new`` files (and their ``-wal``/``-shm``) and creation locks left beside
    ``path`` by processes that no longer run (a killed import or merge); returns what was removed."""
    removed = []
    with contextlib.suppress(OSError):
        fd = _try_lock(_lock_name(path)) if _lock_name(path).exists() else None
        if fd is not None:  # a creation lock nobody holds: its creator died
            _lock_name(path).unlink()
            os.close(fd)
            removed.append(_lock_name(path))
        for entry in path.parent.iterdir():
            match = _TEMPORARY.match(entry.name)
            if match and match["name"] == path.name and not _alive(int(match["pid"])):
                with contextlib.suppress(OSError):
                    entry.unlink()
                    removed.append(entry)
    return removed


def _remove_with_side_files(path: Path) -> None:
    for p in (path, *(Path(f"{path}{s}") for s in _SIDE_FILES)):
        with contextlib.suppress(OSError):
            p.unlink()


_HELD_CREATION_LOCKS: set[Path] = set()


def _lock_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.creating")


def _try_lock(lock: Path) -> int | None:
    """An open descriptor holding ``lock`` exclusively (flock), or ``None`` if another process has it.

    The kernel drops the lock when its holder dies, so a killed creator never blocks the next one;
    the inode check makes removing the file after use safe against a waiter holding the old inode.
    """
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    try:
        same = os.stat(lock).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        same = False
    if not same:
        os.close(fd)
        return None
    return fd


@contextlib.contextmanager
def _creation_lock(path: Path) -> Iterator[None]:
    """Hold ``.NAME.creating`` while ``path`` is being created; another process waits for it (up to
    the lock wait, then a one-line :class:`ResourceError`). Re-entrant within a process."""
    key = path.resolve()
    if key in _HELD_CREATION_LOCKS:
        yield
        return
    lock = _lock_name(path)
    deadline = time.monotonic() + busy_timeout_s()
    try:
        while (fd := _try_lock(lock)) is None:
            if time.monotonic() > deadline:
                holders = lock_holders(lock)
                raise ResourceError(f"{path}: being created by {', '.join(holders) or 'another process'}; "
                                    f"waited {busy_timeout_s():g} s — try again when it has finished")
            time.sleep(0.05)
    except OSError as error:
        raise ResourceError(permission_problem(path, writing=True) or
                            f"{path}: cannot create it ({error.strerror})") from None
    _HELD_CREATION_LOCKS.add(key)
    try:
        yield
    finally:
        _HELD_CREATION_LOCKS.discard(key)
        lock.unlink(missing_ok=True)
        os.close(fd)


def _build(tmp: Path, *, site: str, floor: str, declination_deg: float) -> Survey:
    """A new, open survey at ``tmp`` (schema, one site, one floor)."""
    _remove_with_side_files(tmp)
    conn = _connect(tmp, readonly=False, create=True)
    try:
        conn.execute("PRAGMA journal_mode = WAL")
        migrate(conn, 0, program_version=__version__)
        survey = Survey(tmp, conn, readonly=False, reconnect=lambda: _connect(tmp, readonly=False),
                        private=True)
        survey.add_site(site, declination_deg=declination_deg)
        survey.add_floor(floor)
    except BaseException:
        conn.close()
        _remove_with_side_files(tmp)
        raise
    return survey


def _place(tmp: Path, path: Path, *, overwrite: bool) -> None:
    """Move the closed, fully written ``tmp`` onto ``path``; without ``overwrite`` only if ``path``
    is still absent (a hard link fails on an existing name, so a rival's file is never replaced)."""
    if Path(f"{tmp}-wal").exists() and Path(f"{tmp}-wal").stat().st_size:
        raise ResourceError(disk_full_message(path))  # the write-back did not finish
    taken = UserInputError(f"{path}: was created by another process meanwhile; nothing was written "
                           "— run the command again to add to that file")
    with _creation_lock(path):
        if path.exists() and not overwrite:
            raise taken
        for suffix in _SIDE_FILES:  # a stale -wal would be replayed onto the new file
            Path(f"{path}{suffix}").unlink(missing_ok=True)
        if overwrite:
            os.replace(tmp, path)
            return
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise taken from None
        except OSError:  # a file system without hard links; the creation lock keeps rivals out
            os.replace(tmp, path)
            return
        tmp.unlink()


def _check_folder(path: Path) -> None:
    if not path.parent.is_dir():
        raise UserInputError(f"{path.parent}: no such folder")
    problem = permission_problem(path, writing=True)
    if problem:
        raise ResourceError(problem)


def create_survey(path: str | os.PathLike, *, site: str = "site", floor: str = "floor",
                  declination_deg: float = 0.0, overwrite: bool = False) -> Survey:
    """Create a new survey file with one site and one floor, and open it.

    The file is built under a temporary name in the same folder and moved into place only when
    complete, so ``path`` never holds a half-made survey; without ``overwrite`` an existing file
    (also one another process creates meanwhile) is never replaced.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise UserInputError(f"{path}: already exists")
    _check_folder(path)
    tmp = _temporary_name(path)
    with explained(path):
        survey = _build(tmp, site=site, floor=floor, declination_deg=declination_deg)
        try:
            survey.close()
            _place(tmp, path, overwrite=overwrite)
        finally:
            _remove_with_side_files(tmp)
    return open_survey(path)


@contextlib.contextmanager
def damage_as_user_error(path: str | os.PathLike) -> Iterator[None]:
    """Turn SQLite errors met while working on ``path`` into one clear line: disk full,
    permission, lock (naming the holder) or damage (see :mod:`db.diagnose`)."""
    with explained(path):
        yield


@contextlib.contextmanager
def new_survey_in_place(path: str | os.PathLike, *, site: str = "site", floor: str = "floor",
                        declination_deg: float = 0.0) -> Iterator[Survey]:
    """A NEW survey built under a temporary name, filled in one transaction, placed at ``path``
    only when the block succeeds and only if ``path`` is still absent (never replaced)."""
    path = Path(path)
    if path.exists():
        raise UserInputError(f"{path}: already exists (this writes a new file; choose another name)")
    _check_folder(path)
    tmp = _temporary_name(path)
    with explained(path):
        survey = _build(tmp, site=site, floor=floor, declination_deg=declination_deg)
    try:
        with explained(path):
            with survey.transaction():
                yield survey
            survey.close()
            _place(tmp, path, overwrite=False)
    except ResourceError as error:
        if "disk full" in str(error):  # say it of the file the user named, not of the temporary one
            raise ResourceError(disk_full_message(path)) from None
        raise
    finally:
        with contextlib.suppress(Exception):
            survey.conn.close()
        _remove_with_side_files(tmp)


@contextlib.contextmanager
def writing_survey(path: str | os.PathLike, *, site: str = "site", floor: str = "floor") -> Iterator[Survey]:
    """A survey to write a batch into, all or nothing.

    An existing file is opened and the whole block runs in one transaction (rolled back on error).
    A new file is built under a temporary name and placed only when the block succeeds, so a
    failed import never leaves a file behind; a second process creating the same file meanwhile
    waits for the first and then writes into the file the first one made.
    """
    path = Path(path)
    if not path.exists():
        _check_folder(path)
        with _creation_lock(path):
            if not path.exists():
                with new_survey_in_place(path, site=site, floor=floor) as survey:
                    yield survey
                return
    with open_survey(path) as survey, damage_as_user_error(path), survey.transaction():
        yield survey


__all__ = ["BUSY_TIMEOUT_MS", "create_survey", "damage_as_user_error", "lock_holders", "new_survey_in_place",
           "open_survey", "remove_dead_temporaries", "writing_survey"]
