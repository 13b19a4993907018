"""What the CLI commands share: output options checked before any work, progress on the
terminal, opening a survey for a run.

``--json OUT``, ``--plot OUT.png`` and the report's ``OUT.html`` are validated up front (a folder,
a missing folder, a read-only folder, an extension nothing can write), so bad options exit 2
before the survey is read, and a run is recorded only after its outputs are written.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Collection
from pathlib import Path

from db import Survey, open_survey
from surveyor.errors import UserInputError
from surveyor.fileio import check_output_file, write_text_atomic
from surveyor.progress import Progress

#: Extensions OpenCV writes (the plots are drawn with OpenCV).
PLOT_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def open_for_run(path: Path) -> Survey:
    """Open a survey for a run: writable (feature cache, runs) when possible; a read-only file
    (a shared data set) is used as it is."""
    writable = os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)
    return open_survey(path, readonly=path.exists() and not writable)


def check_output(path: Path | None, option: str, suffixes: Collection[str] | None = None) -> None:
    """Refuse an output path that cannot be written (:func:`surveyor.fileio.check_output_file`: a
    folder, a missing or read-only folder) or, with ``suffixes``, has an extension outside them.
    ``None`` (option not given) passes."""
    if path is None:
        return
    try:
        check_output_file(path)
    except UserInputError as error:
        raise UserInputError(f"{option} {error}") from None
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise UserInputError(f"{option} {path}: unsupported file type {path.suffix or '(none)'!r}; "
                             f"use {', '.join(suffixes)}")


def write_text(path: Path, text: str) -> None:
    """Write an output file atomically (its folder was checked by :func:`check_output`)."""
    try:
        write_text_atomic(path, text)
    except OSError as error:
        raise UserInputError(f"{path}: cannot write ({error.strerror or error})") from None


def terminal_progress(style: str = "bar") -> Progress:
    """Coarse progress on stderr when it is a terminal (quiet in scripts and tests)."""
    if not sys.stderr.isatty():
        return Progress()
    last = [-1]

    def show(fraction: float, message: str) -> None:
        step = int(fraction * (100 if style == "percent" else 20))
        if step == last[0]:
            return
        last[0] = step
        if style == "percent":
            print(f"\r[{step:3d} %] {message[:60]:<60}", end="", file=sys.stderr, flush=True)
        else:
            print(f"\r[{'#' * step}{'.' * (20 - step)}] {message[:60]:<60}", end="", file=sys.stderr)
        if fraction >= 1.0:
            print(file=sys.stderr)

    return Progress(show)
