"""Opening and creating survey files (the connection settings live here)."""

from __future__ import annotations

import contextlib
import os
import sqlite3
import tempfile
from collections.abc import Iterator
from pathlib import Path

from db.schema import APPLICATION_ID, SCHEMA_VERSION, check_openable, migrate, read_header, refuse_newer
from db.survey import Survey
from surveyor import __version__
from surveyor.errors import UserInputError

BUSY_TIMEOUT_MS = 15000


def _connect(path: Path, *, readonly: bool) -> sqlite3.Connection:
    uri = path.resolve().as_uri() + ("?mode=ro" if readonly else "?mode=rw")
    # isolation_level=None: no implicit transactions; Survey.transaction() is the only way to write.
    conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=BUSY_TIMEOUT_MS / 1000,
                           check_same_thread=False)
    conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
    conn.execute("PRAGMA foreign_keys = ON")
    if not readonly:
        # NORMAL is durable against a killed process in WAL mode (only power loss can drop the last
        # commits), and much faster than FULL for a capture loop.
        conn.execute("PRAGMA synchronous = NORMAL")
    return conn


def _stored_version(conn: sqlite3.Connection) -> int:
    (user_version,) = conn.execute("PRAGMA user_version").fetchone()
    return int(user_version)


def open_survey(path: str | os.PathLike, *, readonly: bool = False) -> Survey:
    """Open an existing survey file, upgrading an older schema (unless ``readonly``).

    A file that is missing, not SQLite, truncated, not a survey, or from a newer Surveyor is refused
    with :class:`UserInputError` before any connection touches it.
    """
    path = Path(path)
    check_openable(path, read_header(path))
    try:
        # The header may lag behind a WAL that was never checkpointed: ask SQLite itself, read-only,
        # before anything can write.
        probe = _connect(path, readonly=True)
        try:
            version = _stored_version(probe)
            (app_id,) = probe.execute("PRAGMA application_id").fetchone()
        finally:
            probe.close()
        refuse_newer(path, version)
        if (app_id & 0xFFFFFFFF) != APPLICATION_ID:
            raise UserInputError(f"{path}: not a survey file (an SQLite database of another application)")
        if readonly and version < SCHEMA_VERSION:
            raise UserInputError(
                f"{path}: written by an older Surveyor (schema {version} < {SCHEMA_VERSION}); "
                f"run `surveyor db upgrade {path}` first")
        conn = _connect(path, readonly=readonly)
        if not readonly:
            conn.execute("PRAGMA journal_mode = WAL")
            version = _stored_version(conn)
            refuse_newer(path, version)
            if version < SCHEMA_VERSION:
                migrate(conn, version, program_version=__version__)
        survey = Survey(path, conn, readonly=readonly)
        survey.meta()  # fails early on a damaged schema
        return survey
    except sqlite3.DatabaseError as error:
        raise UserInputError(f"{path}: damaged survey file ({error})") from None


def create_survey(path: str | os.PathLike, *, site: str = "site", floor: str = "floor",
                  declination_deg: float = 0.0, overwrite: bool = False) -> Survey:
    """Create a new survey file with one site and one floor, and open it.

    The file is built under a temporary name in the same folder and moved into place with
    :func:`os.replace`, so ``path`` never holds a half-made survey.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise UserInputError(f"{path}: already exists")
    if not path.parent.is_dir():
        raise UserInputError(f"{path.parent}: no such folder")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a survey is a normal user file
    try:
        conn = sqlite3.connect(tmp, isolation_level=None)
        try:
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute("PRAGMA foreign_keys = ON")
            migrate(conn, 0, program_version=__version__)
            survey = Survey(tmp, conn, readonly=False)
            survey.add_site(site, declination_deg=declination_deg)
            survey.add_floor(floor)
        finally:
            conn.close()  # the last connection checkpoints and removes the WAL
        for suffix in ("-wal", "-shm"):
            Path(str(path) + suffix).unlink(missing_ok=True)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        for suffix in ("-wal", "-shm"):
            Path(str(tmp) + suffix).unlink(missing_ok=True)
        raise
    return open_survey(path)


@contextlib.contextmanager
def damage_as_user_error(path: str | os.PathLike) -> Iterator[None]:
    """Turn SQLite's "malformed/not a database" errors met while working on ``path`` into one clear
    :class:`UserInputError` (a damaged file is the user's data problem, not a crash)."""
    try:
        yield
    except sqlite3.DatabaseError as error:
        if isinstance(error, sqlite3.ProgrammingError | sqlite3.InterfaceError):
            raise
        raise UserInputError(f"{path}: damaged survey file ({error})") from None



@contextlib.contextmanager
def new_survey_in_place(path: str | os.PathLike, *, site: str = "site", floor: str = "floor",
                        declination_deg: float = 0.0) -> Iterator[Survey]:
    """A new survey built under a temporary name, filled in one transaction, moved onto ``path``
    only when the block succeeds (an existing ``path`` is replaced then, never before)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.new")
    survey = create_survey(tmp, site=site, floor=floor, declination_deg=declination_deg, overwrite=True)
    try:
        with survey.transaction():
            yield survey
        survey.close()
        os.replace(tmp, path)
    except BaseException:
        survey.close()
        for p in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
            p.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def writing_survey(path: str | os.PathLike, *, site: str = "site", floor: str = "floor") -> Iterator[Survey]:
    """A survey to write a batch into, all or nothing.

    An existing file is opened and the whole block runs in one transaction (rolled back on error).
    A new file is built under a temporary name and moved into place only when the block succeeds,
    so a failed import never leaves a file behind.
    """
    path = Path(path)
    if path.exists():
        with open_survey(path) as survey, survey.transaction():
            yield survey
        return
    with new_survey_in_place(path, site=site, floor=floor) as survey:
        yield survey
