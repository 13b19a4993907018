"""``surveyor db copy``: a survey as ONE consistent file to hand on.

SQLite's online backup copies the file page by page from one read snapshot, so the copy holds
every committed change (also those still in the ``-wal`` of a running or killed writer) and nothing
half-written; it is built under a temporary name, ``fsync``ed, and placed only if the target is
still absent (or, for the GUI's Save As with ``overwrite``, renamed over it).
"""

from __future__ import annotations

import os
from pathlib import Path

from db import writeback
from db.diagnose import explained
from db.opening import _connect, _place, _remove_with_side_files, _temporary_name, open_survey
from surveyor.errors import ResourceError, UserInputError


def copy_survey(path: str | os.PathLike, out: str | os.PathLike, *, overwrite: bool = False) -> int:
    """Copy the survey ``path`` to the new file ``out``; returns its size in bytes. ``overwrite``
    replaces an existing ``out`` atomically, unless a program has it open.

    Raises
    ------
    UserInputError
        ``out`` exists (without ``overwrite``) or is ``path``, its folder is missing, or ``path``
        is not a sound survey; :class:`~surveyor.errors.ResourceError` for disk full / permission /
        lock, or an ``out`` that is open elsewhere.
    """
    path, out = Path(path), Path(out)
    if out.exists() and out.resolve() == path.resolve():
        raise UserInputError(f"{out}: is the survey being copied; choose another name")
    if out.exists() and not overwrite:
        raise UserInputError(f"{out}: already exists (db copy writes a new file; choose another name)")
    if out.exists() and (writeback.open_here(out) or writeback.others_have_it_open(out)):
        raise ResourceError(f"{out}: is open in another program; close it there first")
    if not out.parent.is_dir():
        raise UserInputError(f"{out.parent}: no such folder")
    tmp = _temporary_name(out)
    with open_survey(path, readonly=True) as survey, explained(out):
        try:
            _remove_with_side_files(tmp)
            target = _connect(tmp, readonly=False, create=True)
            try:
                survey.conn.backup(target)
                target.execute("PRAGMA journal_mode = WAL")  # as every survey file (the backup keeps it)
                (result,) = target.execute("PRAGMA quick_check").fetchone()
            finally:
                target.close()
            if result != "ok":
                raise UserInputError(f"{path}: the copy does not pass SQLite's check ({result}); "
                                     f"run `surveyor db check {path}`")
            writeback.fsync_path(tmp)
            _place(tmp, out, overwrite=overwrite)
            writeback.fsync_path(out.parent)
        finally:
            _remove_with_side_files(tmp)
    return out.stat().st_size
