"""Deleting a capture (issue 10): soft, in the project file (schema 7, ``captures.deleted_at``),
restorable, never a current capture anywhere, composing with the retake history; the migration
from a schema-6 file; ``surveyor db delete|restore|deleted``."""

from __future__ import annotations

import hashlib
import sqlite3

import numpy as np
import pytest
from helpers import digest, jpeg, run, shot

import db.schema as schema
from db import create_survey, open_survey
from db.check import check_survey
from db.colmap import export_colmap
from db.csvio import export_csv
from db.kapture import export_kapture
from db.localization import load_references
from db.merge import merge_surveys
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.workflows.capture import delete_capture, deleted_captures, restore_capture
from surveyor.workflows.coverage import floor_coverage


@pytest.fixture
def survey_path(tmp_path):
    """P1 h1 shot twice (``old`` replaced by the retake ``new``), P1 h2 and P2 h1 once, one query."""
    path = tmp_path / "d.survey"
    with create_survey(path, site="HQ", floor="F1") as survey:
        cam = survey.add_camera(paper_camera(), name="cam")
        survey.add_grid_point("P1", 1.0, 2.0, 1.5)
        survey.add_grid_point("P2", 3.0, 2.0, 1.5)
        for i, (name, heading, point) in enumerate(
                [("old.jpg", 1, "P1"), ("new.jpg", 1, "P1"), ("h2.jpg", 2, "P1"), ("p2.jpg", 1, "P2")]):
            survey.add_capture(shot(name, cam, i, heading=heading, point=point, spread_m=0.1))
        survey.add_capture(shot("q.jpg", cam, 6, heading=None, point=None, role="query", spread_m=0.1))
    return path


def names(captures) -> list[str]:
    return sorted(c.name for c in captures)


def test_a_deleted_retake_leaves_its_slot_empty_and_the_old_shot_history(survey_path):
    with open_survey(survey_path) as survey:
        new = survey.capture_by_name("new.jpg")
        deleted = delete_capture(survey, "new.jpg")
        assert deleted.id == new.id and deleted.deleted_at is None  # as it was before
        assert names(survey.captures("reference")) == ["h2.jpg", "p2.jpg"]  # old.jpg NOT resurrected
        assert survey.capture_by_name("old.jpg").replaced_by == new.id
        assert survey.capture(new.id).deleted_at is not None
        assert names(deleted_captures(survey)) == ["new.jpg"]
        assert "new.jpg" not in names(survey.captures(history=True))
        everything = names(survey.captures(history=True, deleted=True))
        assert everything == ["h2.jpg", "new.jpg", "old.jpg", "p2.jpg", "q.jpg"]  # nothing left the file
        coverage = floor_coverage(survey).report
        assert [s.value for s in coverage.rose("P1")][:2] == ["missing", "good"]
        assert check_survey(survey).ok, check_survey(survey).problems
        # The slot is free: a new shot there is a fresh reference, not a retake of anything.
        fresh = survey.add_capture(shot("fresh.jpg", new.camera_id, 9, spread_m=0.1))
        assert survey.retaken(fresh) == [] and survey.capture(new.id).replaced_by is None
        # …and the deleted one cannot be restored over it: the message names the current one.
        with pytest.raises(UserInputError, match=r"fresh\.jpg is the reference"):
            restore_capture(survey, new.id)
        delete_capture(survey, fresh)
        restored = restore_capture(survey, "new.jpg")
        assert restored.deleted_at is None and restored.replaced_by is None
        assert names(survey.captures("reference")) == ["h2.jpg", "new.jpg", "p2.jpg"]
    with open_survey(survey_path, readonly=True) as survey:  # stored, not only in the connection
        assert names(survey.captures("reference")) == ["h2.jpg", "new.jpg", "p2.jpg"]


def test_delete_and_retake_undo_compose(survey_path):
    with open_survey(survey_path) as survey:
        old, new = survey.capture_by_name("old.jpg"), survey.capture_by_name("new.jpg")
        survey.delete_capture(new.id)
        with pytest.raises(UserInputError, match="is deleted"):
            survey.make_current_reference(new.id)
        survey.restore_capture(new.id)  # undo the delete …
        assert survey.make_current_reference(old.id) == new.id  # … then undo the retake
        assert [c.name for c in survey.captures("reference") if c.heading == 1 and c.point_label == "P1"] \
            == ["old.jpg"]
        # A deleted history shot is no longer offered by the retake history.
        survey.delete_capture(new.id)
        assert survey.retaken(old.id) == []
        survey.restore_capture(new.id)  # back as the history it was, not as a second reference
        assert survey.capture(new.id).replaced_by == old.id
        assert [c.name for c in survey.retaken(old.id)] == ["new.jpg"]


def test_refusals_are_one_clear_line(survey_path):
    with open_survey(survey_path) as survey:
        with pytest.raises(UserInputError, match=r"no capture named 'nope\.jpg'"):
            delete_capture(survey, "nope.jpg")
        with pytest.raises(UserInputError, match="no capture 999"):
            delete_capture(survey, 999)
        with pytest.raises(UserInputError, match="is not deleted"):
            restore_capture(survey, "h2.jpg")
        delete_capture(survey, "h2.jpg")
        with pytest.raises(UserInputError, match="already deleted"):
            delete_capture(survey, "h2.jpg")


def test_deleted_captures_leave_exports_references_and_the_feature_cache(survey_path, tmp_path):
    with open_survey(survey_path) as survey:
        delete_capture(survey, "p2.jpg")
        delete_capture(survey, "q.jpg")
        csv = export_csv(survey, tmp_path / "csv").read_text()
        assert "p2.jpg" not in csv and "q.jpg" not in csv and "h2.jpg" in csv
        assert export_colmap(survey, tmp_path / "colmap") == 2
        assert "p2.jpg" not in (tmp_path / "colmap" / "images.txt").read_text()
        assert export_kapture(survey, tmp_path / "kapture") == {"mapping": 2, "query": 0}
        views, _ = load_references(survey, ["orb"], max_features=50)
        assert sorted(v.name for v in views) == ["h2.jpg", "new.jpg"]
        # The feature cache is filled for the current references only.
        keys = [r[0] for r in survey.conn.execute("SELECT DISTINCT detector FROM features")]
        cached = {cid for key in keys for cid in survey.features_for(key)}
        assert keys and cached == {v.id for v in views}


def test_merge_carries_deleted_captures_as_deleted(survey_path, tmp_path):
    with open_survey(survey_path) as survey:
        delete_capture(survey, "new.jpg")
    out = tmp_path / "merged.survey"
    report = merge_surveys(out, [survey_path])
    assert report.deleted == 1 and report.captures == 5
    with open_survey(out) as merged:
        assert names(merged.captures("reference")) == ["h2.jpg", "p2.jpg"]  # old.jpg stays history
        assert names(merged.deleted_captures()) == ["new.jpg"]
        restore_capture(merged, "new.jpg")
        assert names(merged.captures("reference")) == ["h2.jpg", "new.jpg", "p2.jpg"]


def _schema_6_file_with_a_retake(path) -> None:
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    schema.migrate(conn, 0, to_version=6, program_version="0.0.six")
    conn.execute("INSERT INTO sites(name) VALUES ('s')")
    conn.execute("INSERT INTO floors(site_id, name) VALUES (1, 'f')")
    cam = paper_camera()
    conn.execute("INSERT INTO cameras(name, model, width, height, fx, fy, cx, cy, dist) "
                 "VALUES ('cam', 'OPENCV', ?, ?, ?, ?, ?, ?, '[0,0,0,0,0]')",
                 (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy))
    conn.execute("INSERT INTO grid_points(floor_id, label, planned_x, planned_y, planned_z) "
                 "VALUES (1, 'P1', 1, 2, 1.5)")
    for i in (1, 2):
        data = jpeg(i)
        conn.execute("INSERT INTO images(sha256, format, width, height, size_bytes) "
                     "VALUES (?, 'jpeg', 64, 48, ?)", (hashlib.sha256(data).hexdigest(), len(data)))
        conn.execute("INSERT INTO image_data(image_id, data) VALUES (?, ?)", (i, data))
        conn.execute("INSERT INTO captures(name, role, floor_id, point_id, heading, camera_id, image_id, "
                     "x, y, z, rotation_wc, captured_at) "
                     "VALUES (?, 'reference', 1, 1, 1, 1, ?, 1, 2, 1.5, ?, 'then')",
                     (f"s{i}.jpg", i, str(look_rotation(0.5).tolist())))
        if i == 1:
            conn.execute("UPDATE captures SET replaced_by = 1 WHERE id = 1")  # leave the index slot
    conn.execute("UPDATE captures SET replaced_by = 2 WHERE id = 1")
    conn.close()


def test_migration_from_schema_6_keeps_the_current_reference_and_allows_deleting(tmp_path):
    path = tmp_path / "six.survey"
    _schema_6_file_with_a_retake(path)
    assert schema.read_header(path).user_version == 6
    with open_survey(path) as survey:
        assert survey.meta()["schema_version"] == "7"
        assert names(survey.captures("reference")) == ["s2.jpg"]
        assert all(c.deleted_at is None for c in survey.captures(history=True))
        delete_capture(survey, "s2.jpg")
        assert survey.captures("reference") == []  # s1.jpg stays history
        cam = survey.cameras()[0].id
        # The index lets a new shot take the free slot.
        survey.add_capture(shot("s3.jpg", cam, 3, spread_m=0.1))
        assert names(survey.captures("reference")) == ["s3.jpg"]
        assert check_survey(survey).ok, check_survey(survey).problems


def test_a_program_reading_schema_6_refuses_a_schema_7_file_untouched(tmp_path, monkeypatch):
    path = tmp_path / "seven.survey"
    create_survey(path).close()
    assert schema.read_header(path).user_version == 7
    before = digest(path)
    monkeypatch.setattr(schema, "SCHEMA_VERSION", 6)
    for readonly in (False, True):
        message = r"newer Surveyor \(schema version 7, this program reads up to 6\)"
        with pytest.raises(UserInputError, match=message):
            open_survey(path, readonly=readonly)
    assert digest(path) == before


def test_cli_delete_list_and_restore(survey_path, capsys):
    code, out, err = run(capsys, "db", "delete", str(survey_path), "new.jpg", "q.jpg")
    assert code == 0 and "deleted new.jpg (reference, point P1 heading 1" in out, err
    code, out, _ = run(capsys, "db", "deleted", str(survey_path))
    assert code == 0 and "new.jpg" in out and "q.jpg" in out and "2 deleted capture(s)" in out
    code, out, _ = run(capsys, "db", "info", str(survey_path))
    assert "2 references, 0 queries, 2 deleted" in out
    # All or nothing: one unknown name and nothing is restored.
    code, _, err = run(capsys, "db", "restore", str(survey_path), "q.jpg", "nope.jpg")
    assert code == 2 and "no capture named 'nope.jpg'" in err and len(err.strip().splitlines()) == 1
    with open_survey(survey_path, readonly=True) as survey:
        assert len(survey.deleted_captures()) == 2
    code, out, _ = run(capsys, "db", "restore", str(survey_path), "q.jpg")
    assert code == 0 and "restored q.jpg" in out and ": current" in out
    with open_survey(survey_path, readonly=True) as survey:
        assert names(survey.deleted_captures()) == ["new.jpg"]
        assert np.isfinite(survey.capture_by_name("q.jpg").position).all()
        counts = survey.counts()  # what `db info` and the GUI's project summary read
        assert counts["deleted"] == 1 and counts["references"] == len(survey.captures("reference"))
