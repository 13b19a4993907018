"""The project file owns the domain (issue 9): reference planes and settings as schema (merged),
a retake replaces the reference, plan placement without the image, thumbnails, the last check;
and its contents are checked (issue 13 item 10): hand-edited JSON and numbers give one clear line."""

from __future__ import annotations

import sqlite3
import subprocess
import sys

import cv2
import numpy as np
import pytest
from helpers import jpeg

import db.schema as schema
from db import NewCapture, ResultRow, create_survey, open_survey
from db.check import check_survey, require_sound
from db.merge import merge_surveys
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.survey.position import FloorReferences, ReferencePlane


def shot(
    name: str, cam: int, seed: int, point: str | None = "P1", heading: int | None = 1, **kw
) -> NewCapture:
    return NewCapture(
        name=name,
        image=jpeg(seed),
        camera_id=cam,
        position=[1.0, 2.0, 1.5],
        rotation_wc=look_rotation(0.2 * seed),
        point_label=point,
        heading=heading,
        **kw,
    )


@pytest.fixture
def survey_path(tmp_path):
    path = tmp_path / "a.survey"
    with create_survey(path, site="HQ", floor="F1") as survey:
        cam = survey.add_camera(paper_camera(), name="cam")
        survey.add_grid_point("P1", 1.0, 2.0, 1.5)
        survey.add_capture(shot("P1_h1.jpg", cam, 1))
    return path


def test_a_retake_replaces_the_reference_and_keeps_the_old_one_as_history(survey_path):
    with open_survey(survey_path) as survey:
        cam = survey.cameras()[0].id
        new_id = survey.add_capture(shot("P1_h1_r2.jpg", cam, 2))
        survey.add_capture(shot("P1_h2.jpg", cam, 3, heading=2))
        current = survey.captures("reference")
        assert sorted(c.name for c in current) == ["P1_h1_r2.jpg", "P1_h2.jpg"]
        assert [c.name for c in survey.retaken(new_id)] == ["P1_h1.jpg"]
        assert len(survey.captures(history=True)) == 3
        assert survey.counts()["references"] == 2 and survey.counts()["retaken"] == 1
        # One current reference per point and heading is a schema rule, not only an API habit.
        with pytest.raises(sqlite3.IntegrityError), survey.transaction():
            survey.conn.execute("UPDATE captures SET replaced_by=NULL")
        assert check_survey(survey).ok


def test_reference_planes_and_settings_are_tables_and_survive_merge(tmp_path, survey_path):
    planes = FloorReferences(
        [ReferencePlane("west", "x", 0.0, (0.0, 5.0)), ReferencePlane("north", "y", 7.5)]
    )
    with open_survey(survey_path) as survey:
        survey.set_reference_planes(survey.default_floor_id(), planes)
        survey.set_setting("localizer", {"features": "sift", "k": 4})
    other = tmp_path / "b.survey"
    with create_survey(other, site="HQ", floor="F1") as survey:
        survey.set_reference_planes(
            survey.default_floor_id(), FloorReferences([ReferencePlane("east", "x", 9.0)])
        )
    merge_surveys(tmp_path / "m.survey", [survey_path, other])
    with open_survey(tmp_path / "m.survey", readonly=True) as merged:
        stored = merged.reference_planes(merged.default_floor_id())
        assert sorted(stored.planes) == ["east", "floor", "north", "west"]
        assert stored.planes["west"].extent_m == (0.0, 5.0)
        assert merged.setting("localizer") == {"features": "sift", "k": 4}
        # The GUI's key before schema 5 reads the table.
        assert merged.setting(f"reference_planes:floor{merged.default_floor_id()}") == stored.to_dict()


def test_merge_reports_settings_that_differ(tmp_path, survey_path):
    other = tmp_path / "b.survey"
    with create_survey(other, site="HQ", floor="F1") as survey:
        survey.set_setting("localizer", {"features": "orb"})
    with open_survey(survey_path) as survey:
        survey.set_setting("localizer", {"features": "sift"})
    with pytest.raises(UserInputError, match="setting 'localizer'"):
        merge_surveys(tmp_path / "m.survey", [survey_path, other])
    assert not (tmp_path / "m.survey").exists()
    merge_surveys(tmp_path / "m.survey", [survey_path, other], rename=True)
    with open_survey(tmp_path / "m.survey", readonly=True) as merged:
        assert merged.setting("localizer") == {"features": "sift"}


def test_migration_5_moves_planes_and_settings_and_demotes_duplicate_references(tmp_path):
    path = tmp_path / "v4.survey"
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    schema.migrate(conn, 0, to_version=4, program_version="0.0.test")
    conn.executescript("""
        INSERT INTO sites(name) VALUES ('s'); INSERT INTO floors(site_id, name) VALUES (1, 'f');
        INSERT INTO cameras(name, model, width, height, fx, fy, cx, cy, dist)
            VALUES ('c', 'OPENCV', 64, 48, 50, 50, 32, 24, '[0,0,0,0,0]');
        INSERT INTO grid_points(floor_id, label, planned_x, planned_y, planned_z) VALUES (1, 'd', 1, 2, 1.5);
        INSERT INTO images(sha256, format, width, height, size_bytes) VALUES ('x', 'jpeg', 64, 48, 1);
        INSERT INTO image_data(image_id, data) VALUES (1, x'00');
        INSERT INTO meta(key, value) VALUES ('setting:localizer', '{"features":"sift"}'),
            ('setting:reference_planes:floor1',
             '{"planes":[{"name":"w","axis":"x","coordinate_m":1.5,"extent_m":null},{"name":"bad","axis":"q"}]}');
    """)
    for name in ("d_h2.jpg", "d_h2_r2.jpg"):
        conn.execute(
            "INSERT INTO captures(name, role, floor_id, point_id, heading, camera_id, image_id, x, y, z, "
            "rotation_wc, captured_at) VALUES (?, 'reference', 1, 1, 2, 1, 1, 1, 2, 1.5, "
            "'[[1,0,0],[0,1,0],[0,0,1]]', 'then')",
            (name,),
        )
    conn.close()
    with open_survey(path) as survey:
        assert [c.name for c in survey.captures()] == ["d_h2_r2.jpg"]
        assert survey.setting("localizer") == {"features": "sift"}
        assert list(survey.reference_planes(1).planes) == ["w", "floor"]
        assert not [k for k in survey.meta() if k.startswith("setting:")]


def test_plan_placement_changes_without_rewriting_the_image(survey_path):
    plan = cv2.imencode(".png", np.full((400, 600, 3), 200, np.uint8))[1].tobytes()
    with open_survey(survey_path) as survey:
        floor = survey.default_floor_id()
        survey.set_floor_plan(floor, plan, scale_px_per_m=20.0)
        images = survey.counts()["images"]
        survey.set_floor_placement(floor, scale_px_per_m=25.0, origin_px=(10, 20), rotation_deg=5)
        (row,) = [f for f in survey.floors() if f["id"] == floor]
        assert (row["scale_px_per_m"], row["origin_px_x"], row["origin_px_y"], row["rotation_deg"]) == (
            25.0,
            10.0,
            20.0,
            5.0,
        )
        assert survey.floor_plan(floor) == plan and survey.counts()["images"] == images
        with pytest.raises(UserInputError, match="positive"):
            survey.set_floor_placement(floor, scale_px_per_m=float("nan"))


def test_thumbnails_are_made_once_and_stored(survey_path):
    with open_survey(survey_path) as survey:
        big = survey.add_capture(
            NewCapture(
                name="big.jpg",
                image=cv2.imencode(
                    ".jpg", np.random.default_rng(1).integers(0, 255, (480, 640, 3), dtype=np.uint8)
                )[1].tobytes(),
                camera_id=survey.cameras()[0].id,
                position=[0, 0, 1],
                rotation_wc=np.eye(3),
            )
        )
        thumb = survey.thumbnail(big)
        assert max(cv2.imdecode(np.frombuffer(thumb, np.uint8), cv2.IMREAD_COLOR).shape[:2]) == 160
        assert survey.thumbnail(big) == thumb
        assert survey.conn.execute("SELECT count(*) FROM thumbnails").fetchone()[0] == 1
    with open_survey(survey_path, readonly=True) as survey:
        assert survey.thumbnail(big) == thumb


def test_latest_run_is_the_last_check(survey_path):
    with open_survey(survey_path) as survey:
        assert survey.latest_run("localizability") is None
        survey.add_run("localizability", {"k": 3}, [ResultRow("a", "tds", None)])
        survey.add_run("localizability", {"k": 4}, [ResultRow("b", "tds", [1, 2, 3], [1, 2, 3])])
        run, rows = survey.latest_run("localizability")
        assert run["params"] == {"k": 4} and [r["query"] for r in rows] == ["b"]


@pytest.mark.parametrize(
    ("sql", "message"),
    [
        ("UPDATE captures SET rotation_wc='[[1,0'", "rotation_wc is not valid JSON"),
        ("UPDATE captures SET rangefinder='[]'", "rangefinder is not a JSON object"),
        ("UPDATE captures SET quality='{'", "quality is not valid JSON"),
        ("UPDATE cameras SET dist='abc'", "camera 1: dist is not valid JSON"),
        ("UPDATE cameras SET fx=0", "focal lengths must be positive"),
        ("DELETE FROM images", "its image row is missing"),
        ("INSERT INTO settings VALUES ('localizer', '{')", "setting 'localizer' is not valid JSON"),
    ],
)
def test_hand_edited_contents_give_one_clear_line_and_fail_db_check(survey_path, sql, message):
    conn = sqlite3.connect(survey_path, isolation_level=None)
    conn.execute(sql)
    conn.close()
    with open_survey(survey_path, readonly=True) as survey:
        with pytest.raises(UserInputError, match=message) as caught:
            survey.captures()
            survey.cameras()
            survey.setting("localizer")
        assert "\n" not in str(caught.value) and "db check" in str(caught.value)
        report = check_survey(survey)
        assert not report.ok
        with pytest.raises(UserInputError, match="damaged survey file"):
            require_sound(survey)


def test_db_check_names_every_bad_json_column_and_number(survey_path):
    conn = sqlite3.connect(survey_path, isolation_level=None)
    conn.execute("UPDATE captures SET rangefinder='{'")  # db check said "ok" for this before
    conn.execute("UPDATE grid_points SET planned_x='far'")
    conn.execute("INSERT INTO runs(kind, created_at, program_version, params) VALUES ('x', 'now', '0', '[')")
    conn.close()
    with open_survey(survey_path, readonly=True) as survey:
        problems = check_survey(survey).problems
    assert any("rangefinder" in p for p in problems)
    assert any("grid point" in p and "not finite" in p for p in problems)
    assert any("runs row" in p and "params" in p for p in problems)


def test_merge_refuses_an_input_db_check_calls_malformed(tmp_path, survey_path):
    conn = sqlite3.connect(survey_path, isolation_level=None)
    conn.execute("UPDATE captures SET rangefinder='{'")
    conn.close()
    with pytest.raises(UserInputError, match="damaged survey file"):
        merge_surveys(tmp_path / "m.survey", [survey_path])
    assert not (tmp_path / "m.survey").exists()


@pytest.mark.parametrize("name", ["../x.jpg", "/etc/x.jpg", "a\\b.jpg", "x\x1b[2J.jpg", "sub/../x.jpg", ""])
def test_a_name_that_could_become_a_path_never_enters_a_survey(survey_path, name):
    with open_survey(survey_path) as survey:
        with pytest.raises(UserInputError, match="refused"):
            survey.add_capture(shot(name, survey.cameras()[0].id, 9, point=None, heading=None))
        assert len(survey.captures(history=True)) == 1


def test_a_header_claiming_gigapixels_is_refused_before_decoding(survey_path):
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 60000, 60000, 8, 0, 0, 0, 0)
    png = (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 10**6))
        + chunk(b"IEND", b"")
    )
    with (
        open_survey(survey_path) as survey,
        pytest.raises(UserInputError, match=r"60000 × 60000 pixels .* larger than the 120 MP limit"),
    ):
        survey.add_capture(
            NewCapture(name="bomb.png", image=png, camera_id=1, position=[0, 0, 0], rotation_wc=np.eye(3))
        )


def test_decoding_a_broken_jpeg_prints_nothing_from_the_libraries(tmp_path):
    good = jpeg(4, (240, 320))
    (tmp_path / "cut.jpg").write_bytes(good[: len(good) * 2 // 3])  # libjpeg: "Premature end of JPEG file"
    code = (
        "import sys\nfrom surveyor.errors import UserInputError\nfrom surveyor.fileio import read_image\n"
        "try:\n    read_image(sys.argv[1])\nexcept UserInputError as e:\n    print(e)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "cut.jpg")], capture_output=True, text=True
    )
    assert done.returncode == 0 and done.stderr == ""
    raw = subprocess.run(
        [sys.executable, "-c", "import cv2, sys; cv2.imread(sys.argv[1])", str(tmp_path / "cut.jpg")],
        capture_output=True,
        text=True,
    )
    assert raw.stderr  # without the silencing, the library does print (so the test can fail)


def test_merge_says_when_another_teams_reference_becomes_history(tmp_path, survey_path):
    other = tmp_path / "b.survey"
    with create_survey(other, site="HQ", floor="F1") as survey:
        cam = survey.add_camera(paper_camera(), name="cam")
        survey.add_grid_point("P1", 1.0, 2.0, 1.5)
        survey.add_capture(shot("team_b.jpg", cam, 7))
    report = merge_surveys(tmp_path / "m.survey", [survey_path, other])
    assert len(report.replaced) == 1 and "'team_b.jpg'" in report.replaced[0]
    with open_survey(tmp_path / "m.survey", readonly=True) as merged:
        assert [c.name for c in merged.captures("reference")] == ["team_b.jpg"]
        assert len(merged.captures(history=True)) == 2


def test_missing_image_bytes_and_text_positions_are_damage_not_crashes(tmp_path, survey_path):
    conn = sqlite3.connect(survey_path, isolation_level=None)
    conn.execute("DELETE FROM image_data")
    conn.execute("UPDATE grid_points SET planned_x='far'")
    conn.close()
    with open_survey(survey_path, readonly=True) as survey:
        with pytest.raises(UserInputError, match="its image bytes are missing"):
            survey.image_bytes(survey.captures()[0].id)
        with pytest.raises(UserInputError, match="position is not numbers"):
            survey.grid_points()
    with pytest.raises(UserInputError, match="damaged survey file"):
        merge_surveys(tmp_path / "m.survey", [survey_path])


def _calibration_with_views():
    from calib_wizard.store import CalibrationData, CalibrationView

    rng = np.random.default_rng(3)
    views = [
        CalibrationView(name=f"v{k}.png", used=k < 2, error_px=0.2 + k, rvec=rng.normal(size=3),
                        tvec_mm=rng.normal(size=3) * 100, corner_ids=np.array([0, 1, 5, 7]),
                        corners=rng.uniform(0, 600, (4, 2)), residuals=rng.normal(size=(4, 2)) * 0.1,
                        rejected_corners=(2, 3))
        for k in range(3)
    ]
    return CalibrationData(camera=paper_camera(), lens_model="pinhole", distortion_model="k1k2p1p2",
                           rms=0.3, used=["v0.png", "v1.png"], rejected={"v2.png": "blurred"},
                           board=(9, 6), square_mm=30.0, std={"k1": 0.01}, views=views)


def test_merge_keeps_each_calibration_views_evidence(tmp_path, survey_path):
    with open_survey(survey_path) as survey:
        cid = survey.store_calibration(_calibration_with_views(), camera_id=survey.cameras()[0].id,
                                       apply_to_camera=False)
        original = survey.calibration_data(cid)
    merged = tmp_path / "m.survey"
    merge_surveys(merged, [survey_path])
    with open_survey(merged, readonly=True) as survey:
        (record,) = survey.calibrations()
        copy = survey.calibration_data(record.id)
    assert copy.distortion_model == "k1k2p1p2" and copy.std == {"k1": 0.01}
    assert [v.name for v in copy.views] == [v.name for v in original.views]
    for a, b in zip(copy.views, original.views, strict=True):
        assert a.used == b.used and a.rejected_corners == b.rejected_corners
        np.testing.assert_array_equal(a.corner_ids, b.corner_ids)
        np.testing.assert_allclose(a.corners, b.corners)
        np.testing.assert_allclose(a.residuals, b.residuals)
        np.testing.assert_allclose(a.rvec, b.rvec)
        np.testing.assert_allclose(a.tvec_mm, b.tvec_mm)


@pytest.mark.parametrize(
    ("sql", "message"),
    [
        ("UPDATE calibration_views SET corners='{' WHERE name='v0.png'", "corners is not a JSON array"),
        ("UPDATE calibration_views SET corners='[[1, 2]]' WHERE name='v0.png'", "4 corner ids, 1 corners"),
        ("UPDATE calibration_views SET residuals='[[\"x\", 1]]' WHERE name='v1.png'", "not finite"),
        ("UPDATE calibration_views SET rvec='[1, 2]' WHERE name='v1.png'", "rvec is not three"),
        ("UPDATE calibration_views SET corner_ids='[0, -1, 5, 7]' WHERE name='v1.png'", "corner numbers"),
    ],
)
def test_db_check_validates_the_calibration_views(survey_path, sql, message):
    with open_survey(survey_path) as survey:
        survey.store_calibration(_calibration_with_views(), camera_id=survey.cameras()[0].id,
                                 apply_to_camera=False)
        assert check_survey(survey).ok
    conn = sqlite3.connect(survey_path, isolation_level=None)
    conn.execute(sql)
    conn.close()
    with open_survey(survey_path, readonly=True) as survey:
        problems = check_survey(survey).problems
    assert any("calibration" in p and message in p for p in problems), problems
    assert len(problems) == 1, problems
