"""Position from rangefinder readings: walls, floor, offsets, accuracy, plan contradictions."""

import math

import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.survey.position import (
    FloorReferences,
    RangefinderSetup,
    RangeReading,
    ReferencePlane,
    coordinate_from_reading,
    expected_distance_m,
    position_from_readings,
    rangefinder_accuracy_m,
    suggested_readings,
)
from surveyor.survey.quality import Verdict

# A 10 m × 6 m hall: west wall x = 0, east x = 10, south y = 0, north y = 6, floor z = 0.
HALL = FloorReferences([
    ReferencePlane("west", "x", 0.0), ReferencePlane("east", "x", 10.0),
    ReferencePlane("south", "y", 0.0), ReferencePlane("north", "y", 6.0),
])
TRUE = np.array([3.2, 2.4, 1.5])


def readings_for(point, setup=None):
    """Exact readings from ``point`` to the east wall, the south wall and the floor."""
    setup = setup or RangefinderSetup()
    return [RangeReading(plane, direction, expected_distance_m(point, HALL[plane], direction, setup))
            for plane, direction in (("east", "+x"), ("south", "-y"), ("floor", "-z"))]


def test_single_reading_signs():
    assert coordinate_from_reading(RangeReading("east", "+x", 6.8), HALL).value_m == pytest.approx(3.2)
    assert coordinate_from_reading(RangeReading("west", "-x", 3.2), HALL).value_m == pytest.approx(3.2)
    assert coordinate_from_reading(RangeReading("north", "+y", 3.6), HALL).value_m == pytest.approx(2.4)
    down = RangeReading("floor", "-z", 1.4)
    floor = coordinate_from_reading(down, HALL, RangefinderSetup(vertical_offset_m=0.1))
    assert floor.value_m == pytest.approx(1.5)
    # The camera centre 5 cm behind the rangefinder's edge: farther from the wall.
    setup = RangefinderSetup(horizontal_offset_m=0.05)
    east = RangeReading("east", "+x", 6.75)
    assert coordinate_from_reading(east, HALL, setup).value_m == pytest.approx(3.2)
    per_reading = RangeReading("east", "+x", 6.7, offset_m=0.1)
    assert coordinate_from_reading(per_reading, HALL, setup).value_m == pytest.approx(3.2)


def test_two_walls_and_height_with_accuracy():
    setup = RangefinderSetup(horizontal_offset_m=0.03, vertical_offset_m=-0.02)
    fix = position_from_readings(readings_for(TRUE, setup), HALL, setup, planned=TRUE)
    np.testing.assert_allclose(fix.position, TRUE, atol=1e-12)
    assert fix.sources == ("rangefinder",) * 3 and fix.fully_measured and not fix.issues
    # East wall 6.77 m away: 1.5 mm + 6.77 m · 5e-5.
    assert fix.sigma_m[0] == pytest.approx(1.5e-3 + 6.77 * 5e-5)
    assert fix.sigma_m[2] == pytest.approx(float(rangefinder_accuracy_m(1.52)))
    np.testing.assert_allclose(fix.deviation_m, 0.0, atol=1e-12)
    assert fix.check().verdict == Verdict.PASS


def test_noisy_readings_stay_within_accuracy():
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(200):
        exact = readings_for(TRUE)
        noisy = [RangeReading(r.plane, r.direction,
                              r.distance_m + rng.normal(0, float(rangefinder_accuracy_m(r.distance_m))))
                 for r in exact]
        fix = position_from_readings(noisy, HALL)
        errors.append((fix.position - TRUE) / fix.sigma_m)
    z = np.array(errors)
    assert np.all(np.abs(z.mean(axis=0)) < 0.3) and np.all(np.abs(z.std(axis=0) - 1) < 0.2)


def test_two_walls_on_one_axis_average_and_disagreement_is_flagged():
    south = RangeReading("south", "-y", 2.4)
    both = [RangeReading("east", "+x", 6.8), RangeReading("west", "-x", 3.2), south]
    fix = position_from_readings(both, HALL, planned=TRUE)
    assert fix.position[0] == pytest.approx(3.2)
    # Inverse-variance weighting: the combined σ is below the better reading's.
    assert fix.sigma_m[0] < float(rangefinder_accuracy_m(3.2))
    assert fix.sources[2] == "planned" and fix.check().verdict == Verdict.WARN
    bad = [RangeReading("east", "+x", 6.7), RangeReading("west", "-x", 3.2), south]
    fix = position_from_readings(bad, HALL, planned=TRUE)
    assert any("disagree on x by 10.0 cm" in issue for issue in fix.issues)
    assert fix.check().verdict == Verdict.FAIL


def test_reading_contradicting_the_plan_is_flagged():
    # Someone walked through the beam: the "east wall" reading is 2 m short.
    readings = readings_for(TRUE)
    readings[0] = RangeReading("east", "+x", readings[0].distance_m - 2.0)
    fix = position_from_readings(readings, HALL, planned=TRUE)
    assert len(fix.issues) == 1 and "'east'" in fix.issues[0] and "+200 cm" in fix.issues[0]
    assert fix.horizontal_deviation_m == pytest.approx(2.0)
    check = fix.check()
    assert check.verdict == Verdict.FAIL and check.reason == "readings contradict"


@pytest.mark.parametrize(("reading", "message"), [
    (RangeReading("east", "+x", math.nan), "not a number"),
    (RangeReading("east", "+x", -1.0), "positive"),
    (RangeReading("east", "+x", 0.0), "positive"),
    (RangeReading("east", "+x", 80.0), "beyond"),
    (RangeReading("east", "+y", 3.0), "cannot hit"),
    (RangeReading("kitchen", "+x", 3.0), "no reference plane"),
    (RangeReading("east", "x", 3.0), "direction"),
])
def test_bad_readings_are_user_errors(reading, message):
    with pytest.raises(UserInputError, match=message):
        position_from_readings([reading], HALL, planned=TRUE)


def test_missing_axis_without_plan_is_an_error_and_planned_must_be_finite():
    with pytest.raises(UserInputError, match="no reading gives y"):
        position_from_readings([RangeReading("east", "+x", 6.8)], HALL)
    with pytest.raises(UserInputError):
        position_from_readings([], HALL, planned=[0, math.nan, 0])
    fix = position_from_readings([], HALL, planned=TRUE)
    np.testing.assert_allclose(fix.position, TRUE)
    assert fix.uncertainty_m == 0.0 and fix.sources == ("planned",) * 3


def test_references_validation_and_round_trip():
    with pytest.raises(UserInputError, match="duplicate"):
        FloorReferences([ReferencePlane("a", "x", 0), ReferencePlane("a", "y", 1)])
    with pytest.raises(UserInputError):
        ReferencePlane("a", "w", 0.0)
    with pytest.raises(UserInputError):
        ReferencePlane("a", "x", math.inf)
    with pytest.raises(UserInputError):
        RangefinderSetup(plan_tolerance_m=math.nan)
    restored = FloorReferences.from_dict(HALL.to_dict())
    assert restored.planes == HALL.planes
    with pytest.raises(UserInputError):
        FloorReferences.from_dict({"planes": [{"name": "a"}]})
    fix = position_from_readings(readings_for(TRUE), HALL, planned=TRUE)
    again = [RangeReading.from_dict(r) for r in fix.to_dict()["readings"]]
    assert again == [f.reading for f in fix.fixes]


def test_suggested_readings_pick_the_nearest_plane_in_front():
    suggestions = suggested_readings(TRUE, HALL)
    assert [(p.name, d) for p, d, _ in suggestions] == [("west", "-x"), ("south", "-y"), ("floor", "-z")]
    assert [dist for _, _, dist in suggestions] == pytest.approx([3.2, 2.4, 1.5])
    with_ceiling = FloorReferences([*HALL.planes.values(), ReferencePlane("ceiling", "z", 2.8)])
    assert suggested_readings(TRUE, with_ceiling)[2][0].name == "floor"
    assert expected_distance_m(TRUE, HALL["east"], "-x") < 0  # the wall is behind that beam


def test_wall_extents_limit_suggestions_on_an_l_shaped_floor():
    # A corridor (y 0…3, walls at y = 0 and 3 only for x < 20) opening into a hall (y −6…9).
    floor = FloorReferences([
        ReferencePlane("corridor south", "y", 0.0, (0.0, 20.0)),
        ReferencePlane("corridor north", "y", 3.0, (0.0, 20.0)),
        ReferencePlane("hall south", "y", -6.0, (20.0, 32.0)),
        ReferencePlane("corridor end", "x", 0.0), ReferencePlane("hall east", "x", 32.0),
    ])
    in_corridor = suggested_readings([5.0, 1.0, 1.5], floor)
    assert in_corridor[1][0].name == "corridor south"
    in_hall = suggested_readings([25.0, 1.0, 1.5], floor)
    assert in_hall[1][0].name == "hall south" and in_hall[1][2] == pytest.approx(7.0)
    assert FloorReferences.from_dict(floor.to_dict()).planes == floor.planes
    with pytest.raises(UserInputError):
        ReferencePlane("bad", "x", 0.0, (5.0, 1.0))
    # In the hall, a reading "to the corridor's south wall" cannot be right.
    wrong = [RangeReading("corridor south", "-y", 1.0), RangeReading("hall east", "+x", 7.0)]
    fix = position_from_readings(wrong, floor, planned=[25.0, 1.0, 1.5])
    assert any("does not reach" in issue for issue in fix.issues)
    assert fix.check().verdict == Verdict.FAIL
