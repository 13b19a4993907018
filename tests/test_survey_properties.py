"""Property tests of the survey core: round trips and invariants over generated input."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from surveyor.survey.plan import FloorPlan, GridPlan, GridPoint, angle_difference, nearest_heading
from surveyor.survey.walk import WalkOrder

finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False)
label_text = st.text(alphabet=st.characters(whitelist_categories=("L", "N"), whitelist_characters="-_ "),
                     min_size=1, max_size=8).map(str.strip).filter(bool)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(label_text, finite, finite, finite), max_size=12, unique_by=lambda t: t[0]))
def test_csv_round_trip_keeps_labels_and_positions(rows):
    plan = GridPlan(GridPoint(label, x, y, z, "dense") for label, x, y, z in rows)
    loaded = GridPlan.from_csv(plan.to_csv())
    assert loaded.labels == plan.labels
    np.testing.assert_allclose(loaded.positions(), plan.positions(), atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(scale=st.floats(0.5, 500), u0=finite, v0=finite, rotation=st.floats(-10, 10),
       mirror=st.booleans(), points=st.lists(st.tuples(finite, finite), min_size=1, max_size=8))
def test_floor_plan_pixel_world_round_trip_and_scale(scale, u0, v0, rotation, mirror, points):
    plan = FloorPlan((1000, 800), scale, (u0, v0), rotation, mirror)
    xy = np.array(points)
    uv = plan.world_to_pixel(xy)
    np.testing.assert_allclose(plan.pixel_to_world(uv), xy, atol=1e-6 * (1 + np.abs(xy).max()))
    # A metre on the floor is `scale` pixels in any direction.
    step = plan.world_to_pixel(xy[0] + [math.cos(rotation), math.sin(rotation)]) - uv[0]
    assert math.hypot(*step) == pytest.approx(scale, rel=1e-6, abs=1e-6)


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_angle_difference_is_the_shortest_turn(a, b):
    d = angle_difference(a, b)
    assert -math.pi <= d < math.pi
    assert math.isclose(math.cos(d), math.cos(a - b), abs_tol=1e-6)
    assert math.isclose(math.sin(d), math.sin(a - b), abs_tol=1e-6)


@given(st.floats(-1e3, 1e3))
def test_nearest_heading_is_within_22_5_degrees(yaw):
    h = nearest_heading(yaw)
    assert abs(angle_difference(yaw, math.radians(45 * (h - 1)))) <= math.radians(22.5) + 1e-9


KINDS = st.sampled_from(["dense", "corridor", "manual"])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 6), st.integers(0, 6), KINDS),
                max_size=20, unique_by=lambda t: (t[0], t[1])))
def test_walk_visits_every_target_once(cells):
    plan = GridPlan(GridPoint(f"p{i}_{j}", i * 0.6, j * 0.6, kind=kind) for i, j, kind in cells)
    order = WalkOrder(plan)
    assert len(order.targets) == len(set(order.targets)) == 8 * len(plan)
    # Shooting whatever comes next visits every target exactly once, in walking order.
    shot = []
    while (target := order.next_target(set(shot))) is not None:
        shot.append(target)
    assert tuple(shot) == order.targets
