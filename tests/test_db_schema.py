"""The survey file: creation, migrations from every older version, refusal of foreign/newer files."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from helpers import digest, jpeg

import db.schema as schema
from db import APPLICATION_ID, SCHEMA_VERSION, NewCapture, create_survey, open_survey
from db.check import check_survey
from db.repository import _connect
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera


def sidecars(path: Path) -> list[Path]:
    return [p for p in (Path(f"{path}-wal"), Path(f"{path}-shm")) if p.exists()]


def test_new_file_has_application_id_version_and_wal(tmp_path):
    path = tmp_path / "a.survey"
    with create_survey(path, site="HQ", floor="F2") as survey:
        meta = survey.meta()
        assert meta["schema_version"] == str(SCHEMA_VERSION)
        assert meta["application"] == "surveyor"
        assert survey.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert survey.conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        assert [s["name"] for s in survey.sites()] == ["HQ"]
        assert [f["name"] for f in survey.floors()] == ["F2"]
    header = schema.read_header(path)
    assert header.application_id == APPLICATION_ID
    assert header.user_version == SCHEMA_VERSION
    assert not list(tmp_path.glob(".*.tmp"))


def test_create_refuses_to_overwrite(tmp_path):
    path = tmp_path / "a.survey"
    path.write_bytes(b"precious")
    with pytest.raises(UserInputError, match="already exists"):
        create_survey(path)
    assert path.read_bytes() == b"precious"


def _file_at_version(path: Path, version: int) -> None:
    """A survey file as Surveyor schema ``version`` wrote it, with the data that version could hold."""
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    schema.migrate(conn, 0, to_version=version, program_version="0.0.test")
    conn.execute("INSERT INTO sites(name) VALUES ('old site')")
    conn.execute("INSERT INTO floors(site_id, name) VALUES (1, 'old floor')")
    cam = paper_camera()
    conn.execute("INSERT INTO cameras(name, model, width, height, fx, fy, cx, cy, dist) "
                 "VALUES ('cam', 'OPENCV', ?, ?, ?, ?, ?, ?, '[0,0,0,0,0]')",
                 (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy))
    data = jpeg(1)
    if version < 4:  # schema 4 moved the bytes to image_data
        conn.execute("INSERT INTO images(sha256, format, width, height, size_bytes, data) "
                     "VALUES (?, 'jpeg', 64, 48, ?, ?)", (hashlib.sha256(data).hexdigest(), len(data), data))
    else:
        conn.execute("INSERT INTO images(sha256, format, width, height, size_bytes) "
                     "VALUES (?, 'jpeg', 64, 48, ?)", (hashlib.sha256(data).hexdigest(), len(data)))
        conn.execute("INSERT INTO image_data(image_id, data) VALUES (1, ?)", (data,))
    conn.execute("INSERT INTO captures(name, role, floor_id, camera_id, image_id, x, y, z, rotation_wc, "
                 "captured_at) VALUES ('old.jpg', 'reference', 1, 1, 1, 1.0, 2.0, 1.5, ?, 'then')",
                 (str(look_rotation(0.5).tolist()),))
    conn.close()


@pytest.mark.parametrize("version", range(1, SCHEMA_VERSION))
def test_migrates_from_every_older_version(tmp_path, version):
    path = tmp_path / f"v{version}.survey"
    _file_at_version(path, version)
    assert schema.read_header(path).user_version == version
    with open_survey(path) as survey:
        assert survey.meta()["schema_version"] == str(SCHEMA_VERSION)
        assert survey.meta()["created_with"] == "0.0.test"
        (capture,) = survey.captures()
        assert capture.name == "old.jpg"
        np.testing.assert_allclose(capture.position, [1.0, 2.0, 1.5])
        assert survey.image_bytes(capture.id) == jpeg(1)
        # Tables added by later migrations work.
        survey.put_features(capture.id, "orb", b"features")
        survey.add_run("evaluate", {"k": 3})
        assert check_survey(survey).ok, check_survey(survey).problems
    assert schema.read_header(path).user_version == SCHEMA_VERSION


def test_readonly_open_of_older_file_asks_for_upgrade_and_writes_nothing(tmp_path):
    path = tmp_path / "v1.survey"
    _file_at_version(path, 1)
    before = digest(path)
    with pytest.raises(UserInputError, match="db upgrade"):
        open_survey(path, readonly=True)
    assert digest(path) == before


def test_failed_migration_rolls_back_to_the_old_version(tmp_path, monkeypatch):
    path = tmp_path / "v2.survey"
    _file_at_version(path, 2)
    broken = (*schema.MIGRATIONS[:2], ("CREATE TABLE runs_new (id INTEGER)", "THIS IS NOT SQL"))
    monkeypatch.setattr(schema, "MIGRATIONS", broken)
    conn = sqlite3.connect(path, isolation_level=None)
    with pytest.raises(sqlite3.OperationalError):
        schema.migrate(conn, 2, to_version=3, program_version="x")
    assert conn.execute("PRAGMA user_version").fetchone()[0] == 2
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert "runs_new" not in tables
    conn.close()


def test_newer_version_is_refused_and_untouched(tmp_path):
    path = tmp_path / "future.survey"
    create_survey(path).close()
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.execute("UPDATE meta SET value=? WHERE key='schema_version'", (str(SCHEMA_VERSION + 1),))
    conn.close()
    before = digest(path)
    for readonly in (False, True):
        with pytest.raises(UserInputError, match="newer Surveyor"):
            open_survey(path, readonly=readonly)
    assert digest(path) == before
    assert not sidecars(path)


def test_newer_version_only_in_an_uncheckpointed_wal_is_refused(tmp_path):
    path = tmp_path / "future.survey"
    create_survey(path).close()
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("PRAGMA wal_autocheckpoint = 0")
    writer.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    # Keep the WAL: a second connection holds it open while we try.
    assert schema.read_header(path).user_version == SCHEMA_VERSION
    before = digest(path)
    with pytest.raises(UserInputError, match="newer Surveyor"):
        open_survey(path)
    assert digest(path) == before
    writer.close()


@pytest.mark.parametrize("kind", ["text", "empty", "foreign", "truncated", "short_header"])
def test_foreign_and_broken_files_are_refused_and_untouched(tmp_path, kind):
    path = tmp_path / "x.survey"
    if kind == "text":
        path.write_text("image,x,y,z\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "short_header":
        path.write_bytes(schema.SQLITE_MAGIC + b"\x10\x00")
    elif kind == "foreign":
        conn = sqlite3.connect(path)
        conn.execute("CREATE TABLE t (a)")
        conn.commit()
        conn.close()
    else:
        with create_survey(path) as survey:
            cam = survey.add_camera(paper_camera(), name="c")
            for i in range(5):
                survey.add_capture(NewCapture(f"{i}.jpg", jpeg(i, (200, 300)), cam, [i, 0, 1.5],
                                              look_rotation(0.1 * i)))
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    before = path.read_bytes()
    expected = {"text": "not an SQLite", "empty": "not an SQLite", "short_header": "not an SQLite",
                "foreign": "another application", "truncated": "truncated"}[kind]
    with pytest.raises(UserInputError, match=expected):
        open_survey(path)
    assert path.read_bytes() == before
    assert not sidecars(path)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(UserInputError, match="no such survey file"):
        open_survey(tmp_path / "nope.survey")


def test_readonly_survey_refuses_writes(tmp_path):
    path = tmp_path / "a.survey"
    create_survey(path).close()
    with open_survey(path, readonly=True) as survey, pytest.raises(UserInputError, match="read-only"):
        survey.add_grid_point("A", 0, 0)


def test_connection_settings(tmp_path):
    path = tmp_path / "a.survey"
    create_survey(path).close()
    conn = _connect(path, readonly=False)
    assert conn.execute("PRAGMA busy_timeout").fetchone()[0] >= 5000
    assert conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    conn.close()
