"""The building-scale listing paths (issue 14) give what the full capture objects give.

Coverage reads a lean query (:meth:`db.Survey.coverage_rows`) instead of every :class:`Capture`;
``captures()`` lists lazily decoded captures (:mod:`db.listing`). Both must stay equal to the full
path: same rows, same order, same quality dicts, the same coverage, the same damage errors.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
import sqlite3

import numpy as np
import pytest
from helpers import jpeg

from db import Capture, NewCapture, create_survey, open_survey
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.survey.coverage import CaptureSummary, CellState, compute_coverage
from surveyor.workflows.coverage import floor_coverage, grid_plan


@pytest.fixture
def mixed(tmp_path):
    """Two floors; passes, warnings, failures with reasons; a retake; a deleted shot; a query; a
    reference stored without a floor; a shot at an unplanned heading of another floor's point."""
    path = tmp_path / "mixed.survey"
    qualities = [{"verdict": "pass"}, {"verdict": "fail", "reasons": ["blurred"]}, {},
                 {"verdict": "warn", "reasons": "heading off"}, {"verdict": "pass", "blur": 150.0}]
    with create_survey(path, site="hall", floor="ground") as survey:
        ground = survey.default_floor_id()
        upper = survey.add_floor("upper", level=1)
        camera = survey.add_camera(paper_camera().scaled(64, 48), name="cam")
        for floor in (ground, upper):
            survey.add_grid_point("a", 0.0, 0.0, floor_id=floor)
            survey.add_grid_point("b", 1.0, 0.0, floor_id=floor)
        shots = [(ground, "a", h) for h in range(1, 9)] + [(ground, "b", 3), (ground, "b", 3),
                                                           (upper, "a", 1), (upper, "b", 5)]
        ids = []
        for i, (floor, label, heading) in enumerate(shots):
            ids.append(survey.add_capture(NewCapture(
                name=f"{floor}_{label}_h{heading}_{i}.jpg", image=jpeg(i), camera_id=camera,
                position=[0.1 * i, 0.2, 1.5], rotation_wc=look_rotation(np.radians(45 * (heading - 1))),
                floor_id=floor, point_label=label, heading=heading, quality=qualities[i % len(qualities)],
                rangefinder={"x": float(i)})))
        survey.delete_capture(ids[4])
        for role, name in (("reference", "loose.jpg"), ("query", "q.jpg")):
            survey.add_capture(NewCapture(name=name, image=jpeg(50 + len(name)), camera_id=camera,
                                          position=[1.0, 2.0, 3.0], rotation_wc=look_rotation(0.3),
                                          role=role, quality={"verdict": "fail"}))
    return path, ground, upper


def _full_summaries(survey, floor_id):
    """The coverage input as it was read before the lean query: from the full capture objects."""
    return [CaptureSummary.from_quality(c.point_label, c.heading, c.quality, c.id)
            for c in survey.captures("reference") if c.floor_id in (floor_id, None)]


def test_coverage_rows_and_coverage_equal_the_full_objects(mixed):
    path, ground, upper = mixed
    with open_survey(path, readonly=True) as survey:
        for floor in (ground, upper):
            full = [(c.id, c.point_label, c.heading, c.quality)
                    for c in survey.captures("reference") if c.floor_id in (floor, None)]
            assert survey.coverage_rows(floor) == full and len(full) >= 3
            expected = compute_coverage(grid_plan(survey, floor), _full_summaries(survey, floor))
            report = floor_coverage(survey, floor).report
            assert report.cells == expected.cells and report.unplanned == expected.unplanned
            assert report.to_json() == expected.to_json()
        down = floor_coverage(survey, ground).report
        retake = down.cell("b", 3)  # the retake decides; the shot it replaced is history
        shots = [c.id for c in survey.captures(history=True) if c.point_label == "b" and c.heading == 3]
        assert retake.attempts == 1 and len(shots) == 2 and retake.capture.capture_id == max(shots)
        assert down.count(CellState.POOR) >= 1 and down.count(CellState.GOOD) >= 1
        assert [u.point for u in down.unplanned] == [None]  # the reference stored without a floor


def test_listing_arrays_are_each_capture_s_own(mixed):
    path, _ground, _upper = mixed
    with open_survey(path, readonly=True) as survey:
        first, second = survey.captures(), survey.captures()
        single = [survey.capture(c.id) for c in first]
        for a, b, c in zip(first, second, single, strict=True):
            assert a.id == b.id == c.id and a.name == b.name == c.name
            assert a.position.shape == (3,) and a.rotation_wc.shape == (3, 3)
            assert a.position.flags.c_contiguous and a.rotation_wc.flags.c_contiguous  # as OpenCV needs
            assert np.array_equal(a.position, c.position) and np.array_equal(a.rotation_wc, c.rotation_wc)
            assert a.quality == c.quality and a.rangefinder == c.rangefinder and a.euler_deg == c.euler_deg
        first[0].position[:] = 99.0
        first[0].rotation_wc[:] = 0.0
        assert not np.any(first[1].position == 99.0) and np.any(first[1].rotation_wc)
        assert np.array_equal(survey.captures()[0].position, single[0].position)


@pytest.mark.parametrize(("sql", "message"), [
    ("UPDATE captures SET quality='{'", "quality is not valid JSON"),
    ("UPDATE captures SET quality='[]'", "quality is not a JSON object"),
    ("DELETE FROM images", "its image row is missing"),
])
def test_coverage_names_a_damaged_capture_like_the_listing(mixed, sql, message):
    path, ground, _upper = mixed
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("PRAGMA foreign_keys = OFF")
    conn.execute(sql)
    conn.close()
    with open_survey(path, readonly=True) as survey:
        with pytest.raises(UserInputError, match=message) as listing:
            survey.captures()
        with pytest.raises(UserInputError, match=message) as coverage:
            floor_coverage(survey, ground)
        assert str(coverage.value) == str(listing.value)


_FIELDS = ("id", "name", "role", "floor_id", "point_id", "point_label", "heading", "camera_id",
           "calibration_id", "image_id", "position", "rotation_wc", "euler_deg", "rangefinder", "quality",
           "operator", "captured_at", "source", "image_sha256", "image_format", "image_size_bytes", "width",
           "height", "replaced_by", "deleted_at")


def _same(lazy, full):
    """Every field of a listed capture equals the one built the full way (same types too)."""
    assert dataclasses.fields(lazy) == dataclasses.fields(full)
    assert tuple(f.name for f in dataclasses.fields(full)) == _FIELDS
    for name in _FIELDS:
        a, b = getattr(lazy, name), getattr(full, name)
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and a.flags.c_contiguous, name
            assert np.array_equal(a, b), name
        else:
            assert type(a) is type(b) and a == b, name


def test_the_lazy_listing_equals_the_full_one_for_every_query(mixed):
    """captures() with every option, capture(), capture_by_name(), retaken(), deleted_captures():
    the same rows, order and values as the full build (the eager path kept for damaged files)."""
    path, _ground, _upper = mixed
    with open_survey(path, readonly=True) as survey:
        listings = {
            "current": (survey.captures(), "WHERE c.replaced_by IS NULL AND c.deleted_at IS NULL", ()),
            "references": (survey.captures("reference"), "WHERE c.replaced_by IS NULL AND "
                           "c.deleted_at IS NULL AND c.role=?", ("reference",)),
            "queries": (survey.captures("query"), "WHERE c.replaced_by IS NULL AND c.deleted_at IS NULL "
                        "AND c.role=?", ("query",)),
            "history": (survey.captures(history=True), "WHERE c.deleted_at IS NULL", ()),
            "everything": (survey.captures(history=True, deleted=True), "", ()),
            "deleted": (survey.deleted_captures(), "WHERE c.deleted_at IS NOT NULL", ()),
        }
        for what, (listed, where, params) in listings.items():
            full = survey._build_captures(where, params)
            assert [c.id for c in listed] == [c.id for c in full] and full, what
            for lazy, eager in zip(listed, full, strict=True):
                assert isinstance(lazy, Capture) and type(eager) is Capture
                _same(lazy, eager)
        everything = listings["everything"][0]
        assert {c.role for c in everything} == {"reference", "query"}
        assert any(c.replaced_by for c in everything) and any(c.deleted_at for c in everything)
        assert len(everything) > len(listings["history"][0]) > len(listings["current"][0])
        for c in everything:
            _same(survey.capture(c.id), c)
            _same(survey.capture_by_name(c.name), c)
        retake = next(c for c in everything if c.replaced_by is not None)
        _same(survey.retaken(retake.replaced_by)[0], survey._build_captures("WHERE c.id=?", (retake.id,))[0])


def test_captures_at_a_point_are_that_floor_s_current_ones(mixed):
    """``captures(point=(floor, label))``: what filtering the whole listing gives, per floor (the
    same label on two floors never mixes); retaken and deleted shots stay out unless asked for."""
    path, ground, upper = mixed
    with open_survey(path, readonly=True) as survey:
        for floor in (ground, upper, None):
            for label in ("a", "b", "nowhere"):
                want = [c.id for c in survey.captures("reference")
                        if c.floor_id == floor and c.point_label == label]
                got = survey.captures("reference", point=(floor, label))
                assert [c.id for c in got] == want, (floor, label)
        assert len(survey.captures("reference", point=(ground, "a"))) == 7  # one of its 8 deleted
        assert len(survey.captures("reference", point=(ground, "a"), deleted=True)) == 8
        assert [c.heading for c in survey.captures("reference", point=(upper, "a"))] == [1]
        assert len(survey.captures("reference", point=(ground, "b"), history=True)) == 2


def test_a_listed_capture_is_a_plain_record(mixed):
    """Decoded without the file (closed, or in another process), a value set before the decode is
    kept, repr and pickling show every field."""
    path, _ground, _upper = mixed
    with open_survey(path, readonly=True) as survey:
        listed = survey.captures()
        full = survey._build_captures("WHERE c.replaced_by IS NULL AND c.deleted_at IS NULL", ())
    changed = listed[1]
    changed.quality = {"verdict": "mine"}  # before anything of it was decoded
    changed.heading = 7
    assert changed.quality == {"verdict": "mine"} and changed.heading == 7
    assert np.array_equal(changed.position, full[1].position) and changed.rangefinder == full[1].rangefinder
    assert changed.quality == {"verdict": "mine"}  # the decode did not overwrite it
    for lazy, eager in zip(listed[2:], full[2:], strict=True):  # the file is closed
        _same(pickle.loads(pickle.dumps(lazy)), eager)
        _same(copy.copy(lazy), eager)
    assert repr(listed[0]).startswith("Capture(id=") and "quality=" in repr(listed[0])
    assert repr(listed[0]) == repr(full[0])
    with pytest.raises(AttributeError):
        _ = listed[0].no_such_field


@pytest.mark.parametrize(("sql", "message"), [
    ("UPDATE captures SET rotation_wc='[1,2]' WHERE id=3", "capture 3 .*the pose is not 3 numbers"),
    ("UPDATE captures SET rotation_wc='[[1,0,0],[0,1,0],[0,0,' WHERE id=3",
     "capture 3 .*rotation_wc is not valid"),
    ("UPDATE captures SET x='east' WHERE id=3", "capture 3 .*the pose is not 3 numbers"),
    ("UPDATE captures SET rangefinder=' {\"x\": 1}' WHERE id=3", None),  # valid JSON: listed the full way
    ("UPDATE captures SET rotation_wc='[[1,0,0],[0,1,0],[0,0,2,3]]' WHERE id=3", "later"),
    ("UPDATE captures SET rotation_wc='[[1,0,0]]' WHERE id=3", "later"),
    ("UPDATE captures SET rotation_wc='[[1,0,0],[0,1,0],[0,0,\"one\"]]' WHERE id=3", "later"),
])
def test_a_damaged_pose_is_named(mixed, sql, message):
    """The listing names a damaged pose at once, as the full build does, except a rotation whose
    brackets are closed but whose inside is not 3×3 numbers (the listing does not parse the poses):
    that one is named, with the same one-line error, when its pose is first read."""
    path, _ground, _upper = mixed
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute(sql)
    conn.close()
    with open_survey(path, readonly=True) as survey:
        if message is None:
            assert survey.captures()[2].rangefinder == {"x": 1}
        elif message != "later":
            with pytest.raises(UserInputError, match=f"damaged survey file \\({message}"):
                survey.captures()
        else:
            listed = {c.id: c for c in survey.captures()}
            assert listed[3].point_label == "a" and listed[2].rotation_wc.shape == (3, 3)
            with pytest.raises(UserInputError, match=r"damaged survey file \(capture 3 .*the pose is not 3"):
                _ = listed[3].position
