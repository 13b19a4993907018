"""Commit a capture (checks + one transaction) and retake it: the project file keeps one reference
per point and heading, and coverage and the localizability inputs both see that one."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from db import create_survey, open_survey
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.survey.coverage import CellState
from surveyor.survey.plan import GridPlan, GridPoint, heading_yaw
from surveyor.survey.position import FloorReferences, RangeReading, ReferencePlane
from surveyor.survey.session import CaptureSession
from surveyor.workflows.capture import commit_capture, retake
from surveyor.workflows.coverage import floor_coverage

HALL = FloorReferences([ReferencePlane("west", "x", 0.0), ReferencePlane("east", "x", 10.0),
                        ReferencePlane("south", "y", 0.0), ReferencePlane("north", "y", 6.0)])
PLAN = GridPlan([GridPoint("P01", 3.2, 2.4), GridPoint("P02", 6.8, 2.4)])


def textured(seed: int) -> np.ndarray:
    """A camera-like textured frame (passes the blur and exposure checks)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((342, 456))
    for cell in (2, 8, 32):
        small = rng.uniform(0, 255, size=(342 // cell + 1, 456 // cell + 1))
        img += np.kron(small, np.ones((cell, cell)))[:342, :456] / 3
    return cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)


@pytest.fixture
def setup(tmp_path):
    path = tmp_path / "cap.survey"
    survey = create_survey(path, site="hall", floor="ground")
    survey.add_grid_points(PLAN)
    camera_id = survey.add_camera(paper_camera().scaled(456, 342), name="cam")
    clock = [1000.0]
    session = CaptureSession(PLAN, HALL, clock=lambda: clock[0])
    yield survey, session, camera_id, clock
    survey.close()


def ready(session: CaptureSession, clock: list[float], heading: int, x: float = 3.21) -> None:
    """Rangefinder readings at the point and a steady phone attitude for ``heading``."""
    clock[0] += 5.0
    for plane, direction, d in (("west", "-x", x), ("south", "-y", 2.39), ("floor", "-z", 1.5)):
        session.add_range_reading(RangeReading(plane, direction, d))
    for dt in (0.6, 0.4, 0.2, 0.0):
        session.add_attitude(look_rotation(heading_yaw(heading)), clock[0] - dt)


def test_commit_stores_one_capture_with_its_labels_and_moves_on(setup):
    survey, session, camera_id, clock = setup
    ready(session, clock, 1)
    outcome = commit_capture(survey, session, textured(0), camera_id=camera_id, source="virtual:")
    assert outcome.stored and session.target.heading == 2
    stored = survey.capture(outcome.capture_id)
    assert (stored.point_label, stored.heading, stored.source) == ("P01", 1, "virtual:")
    np.testing.assert_allclose(stored.position, [3.21, 2.39, 1.5])
    assert stored.quality["verdict"] == "pass" and session.store is None  # the session is left as it was


def test_a_failed_check_stores_nothing_unless_forced(setup):
    survey, session, camera_id, clock = setup
    ready(session, clock, 1)
    session.add_attitude(look_rotation(heading_yaw(1) + math.radians(40)), clock[0])  # off heading
    for dt in (0.3, 0.1):
        session.add_attitude(look_rotation(heading_yaw(1) + math.radians(40)), clock[0] - dt)
    outcome = commit_capture(survey, session, textured(1), camera_id=camera_id)
    assert not outcome.stored and survey.captures("reference") == []
    forced = commit_capture(survey, session, textured(1), camera_id=camera_id, force=True)
    assert forced.stored and survey.capture(forced.capture_id).quality["forced"] is True


def test_no_attitude_is_one_clear_error_and_nothing_is_written(setup):
    survey, session, camera_id, _clock = setup
    for plane, direction, d in (("west", "-x", 3.21), ("south", "-y", 2.39), ("floor", "-z", 1.5)):
        session.add_range_reading(RangeReading(plane, direction, d))
    with pytest.raises(UserInputError, match="no phone attitude"):
        commit_capture(survey, session, textured(2), camera_id=camera_id)
    assert survey.captures() == []


def test_retake_replaces_the_reference_and_keeps_the_old_one_as_history(setup):
    survey, session, camera_id, clock = setup
    ready(session, clock, 1)
    first = commit_capture(survey, session, textured(3), camera_id=camera_id).capture_id
    again = retake(survey, session, "P01", 1)
    assert session.target == again.target and again.replaces is not None and again.replaces.id == first
    ready(session, clock, 1, x=3.19)
    second = commit_capture(survey, session, textured(4), camera_id=camera_id).capture_id
    current = [c for c in survey.captures("reference") if (c.point_label, c.heading) == ("P01", 1)]
    assert [c.id for c in current] == [second]  # one row per point and heading
    assert [c.id for c in survey.retaken(second)] == [first]
    assert floor_coverage(survey).report.cell("P01", 1).state == CellState.GOOD
    with open_survey(survey.path, readonly=True) as other:  # what the localizability check reads
        assert [c.id for c in other.captures("reference")] == [second]
