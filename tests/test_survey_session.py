"""The capture session: targets, readings, checks at the shutter, records, retakes, thumbnails."""

import math

import cv2
import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.survey.coverage import compute_coverage
from surveyor.survey.plan import GridPlan, GridPoint, heading_yaw
from surveyor.survey.position import FloorReferences, RangeReading, ReferencePlane
from surveyor.survey.quality import Verdict
from surveyor.survey.session import CaptureSession, resume_done
from surveyor.survey.walk import Target

HALL = FloorReferences([
    ReferencePlane("west", "x", 0.0), ReferencePlane("east", "x", 10.0),
    ReferencePlane("south", "y", 0.0), ReferencePlane("north", "y", 6.0),
])
PLAN = GridPlan([GridPoint("P01", 3.2, 2.4), GridPoint("P02", 6.8, 2.4)])


def textured(seed=0):
    rng = np.random.default_rng(seed)
    img = np.zeros((342, 456), np.float64)
    for cell in (2, 8, 32):
        small = rng.uniform(0, 255, size=(342 // cell + 1, 456 // cell + 1))
        img += np.kron(small, np.ones((cell, cell)))[:342, :456] / 3
    return cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)


IMAGE = textured()


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def make_session(**kwargs):
    stored = []

    def store(record):
        stored.append(record)
        return len(stored)

    clock = Clock()
    session = CaptureSession(PLAN, HALL, store=store, clock=clock, **kwargs)
    return session, stored, clock


def measure(session, x, y, z=1.5):
    session.add_range_reading(RangeReading("west", "-x", x))
    session.add_range_reading(RangeReading("south", "-y", y))
    session.add_range_reading(RangeReading("floor", "-z", z))


def hold(session, heading, clock, error_deg=0.0):
    """A steady attitude for ``heading`` (plus ``error_deg`` of yaw) over the last second."""
    R = look_rotation(heading_yaw(heading) + math.radians(error_deg))
    for dt in (0.6, 0.4, 0.2, 0.0):
        session.add_attitude(R, clock.t - dt)


def test_good_capture_is_stored_and_moves_on_keeping_readings():
    session, stored, clock = make_session()
    assert session.target == Target("P01", 1)
    measure(session, 3.21, 2.39)
    hold(session, 1, clock)
    outcome = session.capture(IMAGE)
    assert outcome.stored and outcome.capture_id == 1 and outcome.assessment.verdict == Verdict.PASS
    record = stored[0]
    assert record.name == "P01_h1.jpg" and (record.point_label, record.heading) == ("P01", 1)
    np.testing.assert_allclose(record.position, [3.21, 2.39, 1.5])
    np.testing.assert_allclose(record.planned, [3.2, 2.4, 1.5])
    assert record.position_sigma_m[0] == pytest.approx(1.5e-3 + 3.21 * 5e-5)
    assert record.quality["verdict"] == "pass" and record.quality["forced"] is False
    assert len(record.rangefinder["readings"]) == 3
    assert cv2.imdecode(np.frombuffer(record.image_bytes, np.uint8), cv2.IMREAD_COLOR).shape == IMAGE.shape
    assert record.thumbnail.shape[1] == 160
    assert record.summary(7).capture_id == 7
    # Same point, next heading: the readings stay (the tripod did not move).
    assert outcome.next_target == session.target == Target("P01", 2)
    assert len(session.range_readings) == 3
    assert session.thumbnails()[0] is record.thumbnail and session.thumbnails()[1] is None


def test_failed_checks_block_unless_forced():
    session, stored, clock = make_session()
    measure(session, 3.2, 2.4)
    hold(session, 1, clock, error_deg=25.0)  # pointing at heading 1 ½
    outcome = session.capture(IMAGE)
    assert not outcome.stored and stored == [] and session.target == Target("P01", 1)
    assert "heading off" in outcome.assessment.report.reasons
    forced = session.capture(IMAGE, force=True)
    assert forced.stored and stored[0].forced and stored[0].verdict == Verdict.FAIL
    assert stored[0].quality["forced"] is True


def test_stale_and_missing_readings():
    session, _, clock = make_session()
    hold(session, 1, clock)
    report = session.assess(IMAGE).report
    assert "no rangefinder reading" in report.reasons and report.verdict == Verdict.FAIL
    measure(session, 3.2, 2.4)
    clock.t += 200.0
    hold(session, 1, clock)
    assert "stale rangefinder" in session.assess().report.reasons
    measure(session, 3.2, 2.4)
    clock.t += 5.0  # the phone stopped sending
    assert "stale phone" in session.assess().report.reasons
    # Only x and y measured: height from the plan is not enough when the rangefinder is required.
    session.clear_range_readings()
    session.add_range_reading(RangeReading("west", "-x", 3.2))
    session.add_range_reading(RangeReading("south", "-y", 2.4))
    hold(session, 1, clock)
    check = session.assess().report.get("readings")
    assert check.verdict == Verdict.FAIL and "z taken from the plan" in check.message


def test_without_rangefinder_the_plan_is_used_with_a_warning():
    session, stored, clock = make_session(require_rangefinder=False)
    hold(session, 1, clock)
    outcome = session.capture(IMAGE)
    assert outcome.stored and outcome.assessment.verdict == Verdict.WARN
    np.testing.assert_allclose(stored[0].position, [3.2, 2.4, 1.5])


def test_position_off_plan_and_contradicting_readings():
    session, _, clock = make_session()
    hold(session, 1, clock)
    measure(session, 3.3, 2.4)  # 10 cm east of the plan: a warning
    assert session.assess().report.get("position").verdict == Verdict.WARN
    measure(session, 4.2, 2.4)  # a metre off: contradicts the plan
    report = session.assess().report
    assert report.get("readings").verdict == Verdict.FAIL and "readings contradict" in report.reasons


def test_bad_readings_are_refused_on_arrival():
    session, _, clock = make_session()
    with pytest.raises(UserInputError, match="not a number"):
        session.add_range_reading(RangeReading("west", "-x", math.nan))
    with pytest.raises(UserInputError):
        session.add_range_reading(RangeReading("west", "+y", 2.0))
    with pytest.raises(UserInputError):
        session.add_attitude(np.full((3, 3), np.nan), clock.t)
    assert session.range_readings == []
    # Typed-in values get the current time.
    reading = session.add_range_reading(RangeReading("west", "-x", 3.2))
    assert reading.timestamp == clock.t


def test_no_attitude_cannot_be_labelled_even_forced():
    session, stored, _ = make_session()
    measure(session, 3.2, 2.4)
    with pytest.raises(UserInputError, match="no phone attitude"):
        session.capture(IMAGE, force=True)
    assert stored == []
    with pytest.raises(UserInputError):
        session.capture(np.zeros((4, 4), np.uint8))


def test_store_failure_changes_nothing():
    def broken(record):
        raise OSError("disk full")

    clock = Clock()
    session = CaptureSession(PLAN, HALL, store=broken, clock=clock)
    measure(session, 3.2, 2.4)
    hold(session, 1, clock)
    with pytest.raises(OSError):
        session.capture(IMAGE)
    assert session.target == Target("P01", 1) and session.done == set()
    assert session.thumbnails("P01") == [None] * 8


def test_moving_to_another_point_drops_readings_and_retake_renames():
    session, stored, clock = make_session()
    measure(session, 3.2, 2.4)
    hold(session, 1, clock)
    session.capture(IMAGE)
    session.jump_to("P02")
    assert session.target == Target("P02", 1) and session.range_readings == []
    assert [p.name for p, _, _ in session.suggested_readings()] == ["east", "south", "floor"]
    target = session.retake("P01", 1)
    assert target == Target("P01", 1) and Target("P01", 1) not in session.done
    measure(session, 3.2, 2.4)
    hold(session, 1, clock)
    session.capture(IMAGE)
    assert [r.name for r in stored] == ["P01_h1.jpg", "P01_h1_r2.jpg"]


def test_whole_survey_reaches_full_coverage_and_resumes():
    session, stored, clock = make_session()
    while session.target is not None:
        target = session.target
        if not session.range_readings:
            point = session.point
            measure(session, point.x, point.y)
        clock.t += 2.0  # turned to the heading and held it for longer than the hold window
        hold(session, target.heading, clock)
        assert session.capture(IMAGE).stored
    assert len(stored) == 16 and session.remaining() == 0
    with pytest.raises(UserInputError, match="nothing left"):
        session.assess()
    coverage = compute_coverage(PLAN, [r.summary(i) for i, r in enumerate(stored)])
    assert coverage.complete == 1.0
    # Resuming after the first 10 captures starts at the 11th target.
    done = resume_done([r.summary() for r in stored[:10]], PLAN)
    resumed = CaptureSession(PLAN, HALL, done=done, existing_names={r.name for r in stored})
    assert resumed.target == Target("P02", 3)
    resumed.set_thumbnail("P02", 1, IMAGE)
    assert resumed.thumbnails("P02")[0].shape[1] == 160


def test_skip_and_steadiness_from_samples():
    session, _, clock = make_session()
    assert session.skip() == Target("P01", 2)
    R = look_rotation(0.0)
    session.add_attitude(R, clock.t - 0.5)
    session.add_attitude(look_rotation(math.radians(4.0)), clock.t)
    assert session.steadiness_deg() == pytest.approx(2.0, abs=0.05)
    session.add_attitude(R, clock.t, spread_rad=math.radians(0.3))  # the source's own figure wins
    assert session.steadiness_deg() == pytest.approx(0.3)
    empty = CaptureSession(GridPlan(), HALL)
    assert empty.target is None and empty.skip() is None and empty.thumbnails() == [None] * 8


def test_live_status_and_db_fields():
    session, stored, clock = make_session()
    live = session.live()
    assert live.target == Target("P01", 1) and math.isnan(live.yaw_deg) and live.phone_age_s is None
    assert live.heading_verdict == Verdict.FAIL
    session.retake("P01", 5)  # heading 5 looks along −X: yaw ±180°
    measure(session, 3.2, 2.4)
    clock.t += 3.0
    session.add_attitude(look_rotation(math.radians(-177.0)), clock.t - 0.1)
    live = session.live()
    assert live.target_yaw_deg == pytest.approx(180.0)
    assert live.heading_error_deg == pytest.approx(3.0)  # wrapped, not 357°
    assert live.heading_verdict == Verdict.PASS
    assert live.phone_age_s == pytest.approx(0.1) and live.rangefinder_age_s == pytest.approx(3.0)
    session.add_attitude(look_rotation(math.radians(-177.0)), clock.t)
    session.capture(IMAGE)
    fields = stored[0].new_capture_fields()
    assert fields["name"] == "P01_h5.jpg" and fields["heading"] == 5 and fields["image"][:2] == b"\xff\xd8"
    assert fields["quality"]["verdict"] == "pass"


def test_readings_from_another_thread_while_assessing():
    import threading

    session, _, clock = make_session()
    measure(session, 3.2, 2.4)
    R = look_rotation(0.0)
    errors = []

    def feed():
        try:
            for _ in range(3000):
                session.add_attitude(R, clock.t)
                session.add_range_reading(RangeReading("west", "-x", 3.2, clock.t))
        except Exception as error:  # surfaced below: a thread's exception would otherwise vanish
            errors.append(error)

    thread = threading.Thread(target=feed)
    thread.start()
    try:
        for _ in range(30):
            assert session.assess().report.get("heading").verdict == Verdict.PASS
    finally:
        thread.join()
    assert errors == []
