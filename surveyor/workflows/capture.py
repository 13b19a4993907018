"""Commit a capture and retake one (the Capture tab; any front end driving a capture session).

:func:`commit_capture` is the session's quality checks and the write in one call: the
:class:`~surveyor.survey.session.CaptureSession` decides (checks pass, or the operator forced
it), the capture goes into the project file in one transaction (image, labels, the phone's
samples, the camera's active calibration). It touches no widget, so it runs on a worker thread
with that thread's own connection to the file. A retake is a new capture of the same point and
heading: the project file keeps the newest as the reference and the earlier one as history only
(:meth:`db.Survey.retaken`), so coverage and the localizability check both see one reference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from db import Capture, NewCapture, SensorSample, Survey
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
