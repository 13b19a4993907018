"""``surveyor import/export/db``: end to end through the command line, and bad input → exit 2."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest
from helpers import digest, jpeg, run

from db import SCHEMA_VERSION, NewCapture, create_survey, open_survey
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera


@pytest.fixture
def survey_file(tmp_path):
    path = tmp_path / "s.survey"
    with create_survey(path, site="HQ", floor="F1") as survey:
        cam = survey.add_camera(paper_camera(), name="cam")
        survey.add_grid_point("P1", 0, 0)
        for i in range(4):
            survey.add_capture(NewCapture(f"c{i}.jpg", jpeg(i, (300, 400)), cam, [i, 0, 1.5],
                                          look_rotation(i), point_label="P1", heading=i + 1))
    return path


def test_import_info_check_export_reimport(capsys, tmp_path, colmap_model):
    model_dir, images = colmap_model
    code, out, err = run(capsys, "import", "colmap", model_dir, "--images", images,
                         "--db", tmp_path / "a.survey")
    assert code == 0, err
    assert "imported 5 images, 5 camera(s)" in out and "units" in out
    code, out, _ = run(capsys, "db", "info", tmp_path / "a.survey", "--json", tmp_path / "info.json")
    assert code == 0 and "captures: 5 (5 references" in out
    info = json.loads((tmp_path / "info.json").read_text())
    assert info["counts"]["calibrations"] == 5 and info["meta"]["schema_version"] == str(SCHEMA_VERSION)
    code, out, _ = run(capsys, "db", "check", tmp_path / "a.survey")
    assert code == 0 and ": ok" in out
    code, out, err = run(capsys, "export", "colmap", "--db", tmp_path / "a.survey", tmp_path / "out")
    assert code == 0, err
    code, _, err = run(capsys, "import", "colmap", tmp_path / "out", "--images", tmp_path / "out" / "images",
                       "--db", tmp_path / "b.survey")
    assert code == 0, err
    code, _, err = run(capsys, "export", "csv", "--db", tmp_path / "b.survey", tmp_path / "csv")
    assert code == 0, err
    code, _, err = run(capsys, "import", "csv", tmp_path / "csv" / "poses.csv", "--intrinsics",
                       tmp_path / "csv" / "intrinsics-colmap-1.json", "--db", tmp_path / "c.survey")
    assert code == 0, err
    with open_survey(tmp_path / "a.survey", readonly=True) as a, open_survey(tmp_path / "c.survey") as c:
        for capture in a.captures():
            other = c.capture_by_name(capture.name)
            np.testing.assert_allclose(other.position, capture.position, atol=1e-9, rtol=0)
            np.testing.assert_allclose(other.rotation_wc, capture.rotation_wc, atol=1e-9, rtol=0)


def test_bad_survey_files_exit_2_with_one_line(capsys, tmp_path, survey_file):
    text = tmp_path / "notes.survey"
    text.write_text("hello")
    truncated = tmp_path / "cut.survey"
    truncated.write_bytes(survey_file.read_bytes()[:8192])
    foreign = tmp_path / "other.sqlite"
    conn = sqlite3.connect(foreign)
    conn.execute("CREATE TABLE x (a)")
    conn.commit()
    conn.close()
    cases = ((text, "not an SQLite database"), (truncated, "truncated"),
             (foreign, "another application"), (tmp_path / "none.survey", "no such survey file"))
    for path, message in cases:
        before = path.read_bytes() if path.exists() else None
        for argv in (("db", "info", path), ("db", "check", path),
                     ("export", "csv", "--db", path, tmp_path / "o"),
                     ("evaluate", "--db", path, "--leave-one-out")):
            code, _, err = run(capsys, *argv)
            assert code == 2, (argv, err)
            assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert (path.read_bytes() if path.exists() else None) == before
    assert not (tmp_path / "o").exists()


def test_check_finds_a_corrupted_image_and_a_damaged_btree(capsys, tmp_path, survey_file):
    data = bytearray(survey_file.read_bytes())
    with open_survey(survey_file, readonly=True) as survey:
        blob = survey.image_bytes(1)
    at = data.find(blob[1000:1064])
    assert at > 0
    data[at:at + 64] = bytes(64)  # silent bit rot inside an image
    rotten = tmp_path / "rot.survey"
    rotten.write_bytes(bytes(data))
    code, out, err = run(capsys, "db", "check", rotten)
    assert code == 2 and "do not match their SHA-256" in err + out
    assert len(err.strip().splitlines()) == 1

    page_size = 4096
    smashed = bytearray(survey_file.read_bytes())
    for page in range(1, len(smashed) // page_size):
        smashed[page * page_size:page * page_size + 16] = b"\xde\xad\xbe\xef" * 4
    broken = tmp_path / "smashed.survey"
    broken.write_bytes(bytes(smashed))
    before = digest(broken)
    code, out, err = run(capsys, "db", "check", broken)
    assert code == 2 and "damaged survey file" in err and "Traceback" not in err
    assert digest(broken) == before


def test_bad_imports_exit_2_and_leave_the_target_untouched(capsys, tmp_path, survey_file, colmap_model):
    model_dir, images = colmap_model
    (images / "b.jpg").write_bytes(b"not an image at all")
    before = digest(survey_file)
    code, _, err = run(capsys, "import", "colmap", model_dir, "--images", images, "--db", survey_file)
    assert code == 2 and "b.jpg" in err and "does not decode" in err
    assert digest(survey_file) == before

    (tmp_path / "ok.jpg").write_bytes(jpeg(1))
    intr = tmp_path / "cam.json"
    intr.write_text(json.dumps({"image_size": [64, 48], "fx": 50, "fy": 50, "cx": 32, "cy": 24,
                                "dist": [0] * 5}))
    cases = {
        "image,x,y\nok.jpg,1,2\n": "missing column(s) z",
        "image,x,y,z,roll,pitch,yaw\nok.jpg,1,a,3,0,0,0\n": "not a number",
        "image,x,y,z,roll,pitch,yaw\nok.jpg,1,2,3,0,0,0\nok.jpg,1,2,3,0,0,0\n": "duplicate image name",
        "image,x,y,z,roll,pitch,yaw\nc0.jpg,1,2,3,0,0,0\n": "already holds captures named c0.jpg",
    }
    (tmp_path / "c0.jpg").write_bytes(jpeg(0))
    for text, message in cases.items():
        (tmp_path / "p.csv").write_text(text)
        for target in (survey_file, tmp_path / "new.survey"):
            code, _, err = run(capsys, "import", "csv", tmp_path / "p.csv", "--intrinsics", intr,
                               "--db", target)
            if target.name == "new.survey" and "already holds" in message:
                assert code == 0
                target.unlink()
                continue
            assert code == 2 and message in err, err
        assert digest(survey_file) == before
        assert not (tmp_path / "new.survey").exists()
    code, _, err = run(capsys, "import", "csv", tmp_path / "p.csv", "--intrinsics", tmp_path / "nope.yaml",
                       "--db", survey_file)
    assert code == 2 and "no such intrinsics file" in err


def test_merge_command_reports_conflicts(capsys, tmp_path, survey_file):
    other = tmp_path / "team2.survey"
    with create_survey(other, site="HQ", floor="F1") as survey:
        cam = survey.add_camera(paper_camera(), name="cam")
        survey.add_grid_point("P1", 9, 9)
        survey.add_capture(NewCapture("t2.jpg", jpeg(50), cam, [9, 9, 1.5], look_rotation(0),
                                      point_label="P1"))
    code, _, err = run(capsys, "db", "merge", tmp_path / "m.survey", survey_file, other)
    assert code == 2 and "grid point 'P1'" in err and "nothing written" in err
    assert not (tmp_path / "m.survey").exists()
    code, out, err = run(capsys, "db", "merge", tmp_path / "m.survey", survey_file, other, "--rename")
    assert code == 0, err
    assert "5 captures" in out and "P1@team2" in out
    code, out, _ = run(capsys, "db", "check", tmp_path / "m.survey")
    assert code == 0
    code, _, err = run(capsys, "db", "merge", survey_file, other)
    assert code == 2 and "already exists" in err


def test_upgrade_command(capsys, tmp_path):
    from test_db_schema import _file_at_version

    path = tmp_path / "old.survey"
    _file_at_version(path, 1)
    code, _, err = run(capsys, "db", "info", path)
    assert code == 2 and "db upgrade" in err
    code, out, _ = run(capsys, "db", "upgrade", path)
    assert code == 0 and f"schema {SCHEMA_VERSION}" in out
    code, out, _ = run(capsys, "db", "info", path)
    assert code == 0
