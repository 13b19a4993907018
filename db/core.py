"""Shared by every part of the repository: value helpers and :class:`SurveyBase` (connection,
transactions, meta)."""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import os
import sqlite3
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Self

import cv2
import numpy as np
import sqlite_utils

from db import writeback
from db.diagnose import explain
from surveyor.errors import ResourceError, UserInputError
from surveyor.fileio import decode_image

_IMAGE_MAGIC = (
    (b"\xff\xd8\xff", "jpeg"),
    (b"\x89PNG\r\n\x1a\n", "png"),
    (b"II*\x00", "tiff"),
    (b"MM\x00*", "tiff"),
    (b"BM", "bmp"),
)


def utc_now() -> str:
    """The current time as ISO 8601 UTC with milliseconds (how times are stored)."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds")


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def probe_image(data: bytes, name: str = "image") -> tuple[str, int, int]:
    """Decode ``data`` to prove it is an image; return ``(format, width, height)``.

    Raises
    ------
    UserInputError
        The bytes do not decode as an image, or it is larger than the decoded-size cap
        (:func:`surveyor.fileio.decode_image`).
    """
    image = decode_image(data, name, cv2.IMREAD_GRAYSCALE)
    fmt = next((f for magic, f in _IMAGE_MAGIC if data.startswith(magic)), None)
    if fmt is None:
        fmt = "webp" if data[8:12] == b"WEBP" else "other"
    return fmt, int(image.shape[1]), int(image.shape[0])


def validate_pose(position, rotation_wc, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Check a pose label: finite ``C_w`` (3,) and a proper rotation ``R_wc`` (3, 3) within 1e-6."""
    C = np.asarray(position, dtype=np.float64).reshape(-1)
    R = np.asarray(rotation_wc, dtype=np.float64)
    if C.shape != (3,) or not np.isfinite(C).all():
        raise UserInputError(f"{name}: position must be 3 finite numbers, got {position!r}")
    if R.shape != (3, 3) or not np.isfinite(R).all():
        raise UserInputError(f"{name}: rotation must be a finite 3×3 matrix")
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise UserInputError(f"{name}: rotation is not a proper rotation matrix")
    return C, R


#: Default size up to which every commit is written back into the file (``SURVEYOR_WRITE_BACK_MB``).
WRITE_BACK_EVERY_COMMIT_MB = 32.0


def write_back_every_commit_bytes() -> float:
    """Up to this file size every commit is written back (:meth:`SurveyBase.write_back`)."""
    try:
        value = float(os.environ.get("SURVEYOR_WRITE_BACK_MB", WRITE_BACK_EVERY_COMMIT_MB))
    except ValueError:
        value = WRITE_BACK_EVERY_COMMIT_MB
    return value * 2**20 if value == value and value >= 0 else WRITE_BACK_EVERY_COMMIT_MB * 2**20


def damaged(path: Path | str, what: str) -> UserInputError:
    """The one-line error for a survey file whose contents are broken (hand-edited or damaged)."""
    return UserInputError(
        f"{path}: damaged survey file ({what}); `surveyor db check {path}` lists every problem")


_JSON_KINDS: dict[type, str] = {dict: "object", list: "array"}


def decode_json(raw, what: str, path: Path | str, kind: type = dict):
    """``json.loads(raw)`` of a stored column, which must be a JSON ``kind`` (dict or list);
    anything else is :func:`damaged` naming ``what`` (e.g. ``"capture 5 (P01_h1.jpg): quality"``)."""
    try:
        value = json.loads(raw)
    except (TypeError, ValueError):
        raise damaged(path, f"{what} is not valid JSON") from None
    if not isinstance(value, kind):
        raise damaged(path, f"{what} is not a JSON {_JSON_KINDS.get(kind, kind.__name__)}")
    return value


def _opt_float(value) -> float | None:
    """``float(value)``, keeping ``None`` (numpy scalars do not all bind as SQLite values)."""
    return None if value is None else float(value)


def _json(value) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False, default=_json_default)


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


class SurveyBase:
    """The connection, transactions, meta and settings of an open survey file.

    The aggregates (:mod:`db.sites`, :mod:`db.captures`, …) add their methods as mixins;
    :class:`db.Survey` combines them.
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, *, readonly: bool,
                 reconnect: Callable[[], sqlite3.Connection] | None = None, private: bool = False) -> None:
        """``reconnect`` opens a new connection to ``path`` (``None``: the file cannot be written,
        so nothing is written back); ``private``: a temporary file being built, which nobody
        copies, written back in place."""
        self.path = path
        self.readonly = readonly
        self.conn = conn
        self.db = sqlite_utils.Database(conn, execute_plugins=False)
        self._depth = 0
        self._closed = False
        self._reconnect = reconnect
        self._private = private
        self._key = writeback.register(path)
        self._last_write_back = (0.0, 0.0)  # (when it ended, how long it took), monotonic seconds

    # -- lifecycle -------------------------------------------------------------------------------
    def close(self) -> None:
        """Write the last changes back into the file (see :meth:`write_back`) and close it.

        Raises
        ------
        ResourceError
            The disk filled during the write-back: the changes are committed and safe in the
            ``-wal`` file beside the survey (the message says so); the connection is closed anyway.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self.write_back(report=not self.readonly)
        finally:
            self.conn.close()
            writeback.unregister(self._key)

    def write_back(self, *, report: bool = False) -> bool:
        """Move committed changes from the ``-wal`` into the survey file itself, so the file alone
        holds them (a copy of just the ``.survey`` is complete), ATOMICALLY: a new file is written
        beside it and renamed over it, never a page changed in place (:mod:`db.writeback` says
        why). Done only when no other connection has the file open; otherwise the changes stay in
        the ``-wal`` for the last connection's close (or the next open) and this returns ``False``.

        A failure is raised only with ``report`` (at close); after a commit it is left for the
        close to retry, because the commit itself succeeded.
        """
        if self._reconnect is None or writeback.wal_is_empty(self.path):
            return False
        if self._private:
            return self._checkpoint_in_place(report)
        started = time.monotonic()
        try:
            with writeback.folder_lock(self.path, exclusive=True, wait_s=2.0) as held:
                if not held or writeback.others_have_it_open(self.path):
                    return False
                try:
                    writeback.replace_with_snapshot(self.conn, self.path)
                except writeback.NotReplaceable:
                    return False
                # SQLite sees that this connection's file was moved and closes it without writing
                # anything back or deleting the -wal. The new connection reads the new file plus
                # the -wal, whose frames are that file's pages already; its checkpoint rewrites them
                # unchanged (page 1 with an equally valid header) and empties the -wal.
                old, self.conn = self.conn, None  # type: ignore[assignment]
                old.close()
                writeback.unregister(self._key)
                self.conn = self._reconnect()
                self.db = sqlite_utils.Database(self.conn, execute_plugins=False)
                self.conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
                self._key = writeback.register(self.path)
        except (OSError, sqlite3.Error) as error:
            if self.conn is None:  # closed the old one, reopening failed
                self.conn = sqlite3.connect(":memory:")
                self._closed = True
            if not report:
                return False
            self._raise_write_back_failure(error)
        self._last_write_back = (time.monotonic(), time.monotonic() - started)
        return True

    def _checkpoint_in_place(self, report: bool) -> bool:
        try:
            self.conn.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()
        except sqlite3.OperationalError as error:
            if report:
                self._raise_write_back_failure(error)
            return False
        return True

    def _raise_write_back_failure(self, error: BaseException) -> None:
        problem = explain(self.path, error)
        if "disk full" in str(problem):
            raise ResourceError(
                f"{self.path}: disk full while writing the last changes back into the file; they "
                f"are committed and safe in {self.path.name}-wal beside it (keep the two files "
                f"together) — free some space, then run `surveyor db check {self.path}`") from None
        raise problem from None

    def _write_back_after_commit(self) -> None:
        """After each commit while the file is at most :func:`write_back_every_commit_bytes`; above
        that, when the time since the last write-back is ten times what it took (a replacement
        costs a copy of the whole file), and always at close."""
        try:
            size = os.stat(self.path).st_size
        except OSError:
            return
        ended, took = self._last_write_back
        if size <= write_back_every_commit_bytes() or time.monotonic() - ended >= 10 * took:
            self.write_back()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[Self]:
        """One write transaction (``BEGIN IMMEDIATE``); nested calls join the outer one."""
        if self.readonly:
            raise UserInputError(f"{self.path}: opened read-only")
        if self._depth:
            self._depth += 1
            try:
                yield self
            finally:
                self._depth -= 1
            return
        self.conn.execute("BEGIN IMMEDIATE")
        self._depth = 1
        try:
            yield self
        except BaseException:
            self._depth = 0
            if self.conn.in_transaction:
                self.conn.execute("ROLLBACK")
            raise
        self._depth = 0
        self.conn.execute("COMMIT")
        self._write_back_after_commit()

    def _rows(self, sql: str, params: Sequence | Mapping = ()) -> list[dict]:
        cursor = self.conn.execute(sql, params)
        keys = [d[0] for d in cursor.description]
        return [dict(zip(keys, row, strict=True)) for row in cursor]

    def _insert(self, table: str, row: Mapping[str, object]) -> int:
        """Insert one row into ``table``; its id."""
        marks = ", ".join("?" * len(row))
        cursor = self.conn.execute(f"INSERT INTO {table} ({', '.join(row)}) VALUES ({marks})",
                                   tuple(row.values()))
        if cursor.lastrowid is None:
            raise sqlite3.DatabaseError(f"no row id from an insert into {table}")
        return cursor.lastrowid

    def _update(self, table: str, row_id: int, changes: Mapping[str, object]) -> None:
        """Set ``changes`` (column → value) on the row ``row_id`` of ``table``."""
        assignments = ", ".join(f"{column}=?" for column in changes)
        self.conn.execute(f"UPDATE {table} SET {assignments} WHERE id=?", (*changes.values(), row_id))

    def _scalar(self, sql: str, params: Sequence = ()):
        row = self.conn.execute(sql, params).fetchone()
        return None if row is None else row[0]

    # -- meta ------------------------------------------------------------------------------------
    def meta(self) -> dict[str, str]:
        """The ``meta`` table: ``application``, ``schema_version``, ``program_version``, ``created_with``."""
        return dict(self.conn.execute("SELECT key, value FROM meta").fetchall())

    def counts(self) -> dict[str, int]:
        """Rows per table (sites, floors, cameras, calibrations, grid_points, captures, …)."""
        tables = ("sites", "floors", "cameras", "calibrations", "calibration_images", "grid_points",
                  "captures", "images", "sensor_samples", "features", "runs", "results")
        counts = {t: int(self._scalar(f"SELECT count(*) FROM {t}")) for t in tables}
        # A retaken or deleted reference is history: only current ones count as references.
        counts["references"] = int(self._scalar(
            "SELECT count(*) FROM captures WHERE role='reference' AND replaced_by IS NULL"
            " AND deleted_at IS NULL"))
        counts["queries"] = int(self._scalar(
            "SELECT count(*) FROM captures WHERE role='query' AND deleted_at IS NULL"))
        counts["deleted"] = int(self._scalar("SELECT count(*) FROM captures WHERE deleted_at IS NOT NULL"))
        counts["retaken"] = int(self._scalar("SELECT count(*) FROM captures WHERE replaced_by IS NOT NULL"))
        counts["reference_planes"] = int(self._scalar("SELECT count(*) FROM reference_planes"))
        return counts
