"""Commit, retake, delete and restore a capture (the Capture tab, ``surveyor db delete``, any
front end driving a capture session).

:func:`commit_capture` is the session's quality checks and the write in one call: the
:class:`~surveyor.survey.session.CaptureSession` decides (checks pass, or the operator forced
it), the capture goes into the project file in one transaction (image, labels, the phone's
samples, the camera's active calibration). It touches no widget, so it runs on a worker thread
with that thread's own connection to the file. A retake is a new capture of the same point and
heading: the project file keeps the newest as the reference and the earlier one as history only
(:meth:`db.Survey.retaken`), so coverage and the localizability check both see one reference.

:func:`delete_capture` deletes softly: the capture stays in the file (restorable with
:func:`restore_capture`, listed by :func:`deleted_captures`) but is no current capture anywhere —
not a reference for localization, coverage or the check, not in exports or merges as current.
Deleting a retake leaves its point and heading without a reference: the shot it replaced stays
history (bring it back with :meth:`db.Survey.make_current_reference`, or undo the retake).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from db import Capture, NewCapture, SensorSample, Survey
from surveyor.errors import UserInputError
from surveyor.survey.session import CaptureOutcome, CaptureRecord, CaptureSession
from surveyor.survey.walk import Target


def commit_capture(survey: Survey, session: CaptureSession, image: np.ndarray, *, camera_id: int,
                   now: float | None = None, force: bool = False, floor_id: int | None = None,
                   source: str = "", samples: Sequence[SensorSample] = ()) -> CaptureOutcome:
    """Check the shot of the session's current target and, unless a check failed (and not
    ``force``), store it in ``survey``; the session then moves to the next target.

    Parameters
    ----------
    image:
        The still, H×W×3 BGR uint8.
    camera_id:
        The survey's camera it was taken with (its active calibration is recorded with it).
    now:
        The shutter time on the devices' clock (s); default the session's clock.
    samples:
        The phone's raw samples of the hold window, stored with the capture.

    Raises
    ------
    UserInputError
        No target, no phone attitude or position, or a malformed image (nothing stored).
    """
    active = survey.active_calibration(camera_id)

    def store(record: CaptureRecord) -> int:
        return survey.add_capture(NewCapture(
            **record.new_capture_fields(),  # type: ignore[arg-type]
            camera_id=camera_id, calibration_id=None if active is None else active.id,
            floor_id=floor_id, source=source, sensor_samples=list(samples)))

    previous, session.store = session.store, store
    try:
        return session.capture(image, now=now, force=force)
    finally:
        session.store = previous


@dataclass(frozen=True)
class Retake:
    """The target to shoot again and the reference the next shot will replace (``None``: none yet)."""

    target: Target
    replaces: Capture | None


def retake(survey: Survey, session: CaptureSession, label: str, heading: int,
           floor_id: int | None = None) -> Retake:
    """Make ``label``/``heading`` the session's target again; the next :func:`commit_capture`
    replaces its current reference (kept as history by the project file)."""
    target = session.retake(label, heading)
    current = [c for c in survey.captures("reference") if c.point_label == label and c.heading == heading
               and (floor_id is None or c.floor_id == floor_id)]
    return Retake(target, current[-1] if current else None)


def find_capture(survey: Survey, which: int | str) -> Capture:
    """The capture of id ``which`` (an int, or a string of digits) or of name ``which``.

    Raises
    ------
    UserInputError
        No capture of that id or name.
    """
    if isinstance(which, int) or which.isdigit():
        try:
            return survey.capture(int(which))
        except KeyError:
            if isinstance(which, int):
                raise UserInputError(f"{survey.path}: no capture {which}") from None
    found = survey.capture_by_name(str(which))
    if found is None:
        raise UserInputError(f"{survey.path}: no capture named {which!r}")
    return found


def describe_capture(capture: Capture) -> str:
    """``a_h3.jpg (reference, point a heading 3, good, taken 2026-…)`` — what a confirmation names."""
    where = (f"point {capture.point_label} heading {capture.heading}"
             if capture.point_label is not None and capture.heading is not None else "no grid point")
    verdict = capture.quality.get("verdict")
    return (f"{capture.name} ({capture.role}, {where}{f', {verdict}' if verdict else ''}, "
            f"taken {capture.captured_at})")


def delete_capture(survey: Survey, which: int | str) -> Capture:
    """Delete the capture ``which`` (id or name) softly; returns it as it was before.

    Raises
    ------
    UserInputError
        No such capture, or deleted already.
    """
    capture = find_capture(survey, which)
    survey.delete_capture(capture.id)
    return capture


def restore_capture(survey: Survey, which: int | str) -> Capture:
    """Bring a deleted capture back as it was (current, or history of a retake); returns it restored.

    Raises
    ------
    UserInputError
        No such capture, it is not deleted, or its point and heading has another current reference
        now (the message names it; nothing is displaced).
    """
    capture = find_capture(survey, which)
    survey.restore_capture(capture.id)
    return survey.capture(capture.id)


def deleted_captures(survey: Survey) -> list[Capture]:
    """The deleted captures of the file, oldest id first."""
    return survey.deleted_captures()
