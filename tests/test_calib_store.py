"""Calibrations in the project file: the record type, per-view corners and residuals, fisheye."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from calib_wizard.board import Board
from calib_wizard.calibrate import CalibrationOptions, calibrate
from calib_wizard.detect import Detection, detect_board
from calib_wizard.store import load_calibration, save_calibration, to_calibration_data
from calib_wizard.synthetic import Renderer, paper_poses
from db import create_survey, open_survey
from surveyor.geometry.camera import paper_camera

BOARD = Board(12, 8, 15.0)


@pytest.fixture(scope="module")
def detections():
    camera = paper_camera()
    renderer = Renderer(camera, BOARD)
    rng = np.random.default_rng(3)
    found = [detect_board(renderer.render(r, t, rng=rng), BOARD, name=f"{name}.png", probe=False)
             for name, r, t in paper_poses(camera, BOARD, rng=rng)[:12]]
    spoiled = found[2]
    corners = spoiled.corners.copy()
    corners[7] += (3.0, 0.0)  # one bad corner: dropped, the view stays
    found[2] = Detection(spoiled.name, corners, spoiled.image_size, spoiled.method)
    found.append(Detection("blank.png", None, camera.size, reason="board not found"))
    return found


def test_views_corners_and_residuals_come_back(detections, tmp_path):
    result = calibrate(detections, BOARD, CalibrationOptions(cross_validate=False))
    assert result.rejected_corners == {detections[2].name: [7]}
    png = cv2.imencode(".png", np.full((8, 8), 200, np.uint8))[1].tobytes()
    with create_survey(tmp_path / "p.survey") as survey:
        calibration_id = save_calibration(survey, result, [("a.png", png)], camera_name="cam")
    with open_survey(tmp_path / "p.survey", readonly=True) as survey:
        back, images = load_calibration(survey, calibration_id)
        data = survey.calibration_data(calibration_id)
    assert images == [("a.png", png)]
    assert data.lens_model == "pinhole" and data.distortion_model == result.model
    assert {v.name for v in data.views if not v.used} == {"blank.png"}
    assert back.used == result.used and back.model == result.model
    assert back.std == pytest.approx(result.std)
    for name in result.used:
        np.testing.assert_allclose(back.image_points[name], result.image_points[name], atol=1e-4)
        np.testing.assert_array_equal(back.ids(name), result.ids(name))
        np.testing.assert_allclose(back.residuals(name), result.residuals(name), atol=1e-4)
    assert back.rejected_corners == result.rejected_corners
    assert 7 not in back.ids(detections[2].name)
    # The uncertainty map is recomputed from the stored evidence.
    assert back.uncertainty is not None
    np.testing.assert_allclose(back.uncertainty.grid, result.uncertainty.grid, rtol=1e-3)


def test_fisheye_calibrations_are_stored_too(detections, tmp_path):
    result = calibrate(detections, BOARD, CalibrationOptions(model="fisheye", cross_validate=False))
    with create_survey(tmp_path / "f.survey") as survey:
        calibration_id = save_calibration(survey, result, camera_name="wide")
        back, _ = load_calibration(survey, calibration_id)
        camera = survey.cameras()[0]
    assert back.is_fisheye and back.model == "fisheye" and len(back.dist) == 4
    np.testing.assert_allclose(back.camera_matrix, result.camera_matrix)
    np.testing.assert_allclose(back.dist, result.dist)
    assert camera.model == "OPENCV_FISHEYE"  # never mistaken for OpenCV's pinhole model
    name = result.used[0]
    np.testing.assert_allclose(back.residuals(name), result.residuals(name), atol=1e-4)


def test_a_fisheye_result_does_not_replace_a_pinhole_cameras_intrinsics(detections, tmp_path):
    pinhole = calibrate(detections, BOARD, CalibrationOptions(cross_validate=False))
    fisheye = calibrate(detections, BOARD, CalibrationOptions(model="fisheye", cross_validate=False))
    with create_survey(tmp_path / "g.survey") as survey:
        save_calibration(survey, pinhole, camera_name="cam")
        camera_id = survey.cameras()[0].id
        save_calibration(survey, fisheye, camera_id=camera_id)
        assert survey.camera(camera_id).dist == tuple(float(v) for v in pinhole.dist)
        assert len(survey.calibrations(camera_id)) == 2


def test_record_type_replaces_the_keywords(detections):
    result = calibrate(detections, BOARD, CalibrationOptions(cross_validate=False))
    data = to_calibration_data(result)
    assert data.camera.fx == result.fx and data.board == (12, 8) and data.board_kind == "checkerboard"
    assert [v.name for v in data.views if v.used] == result.used
    assert all(len(v.corners) == len(v.corner_ids) == len(v.residuals) for v in data.views if v.used)


def test_calibrate_command_stores_the_views(tmp_path, capsys):
    from surveyor.cli import main

    calib = Path(__file__).resolve().parents[2] / "shared" / "data" / "calib" / "opencv_left"
    if not calib.is_dir():
        pytest.skip(f"shared calibration images not at {calib}")
    db_path = tmp_path / "p.survey"
    assert main(["calibrate", str(calib), "--corners", "9x6", "--square", "30", "--quiet", "--model",
                 "fisheye", "--db", str(db_path)]) == 0
    with open_survey(db_path, readonly=True) as survey:
        data = survey.calibration_data(1)
    assert data.lens_model == "fisheye" and len([v for v in data.views if v.used]) == 13
    assert all(v.corners.shape == (54, 2) for v in data.views)


def test_calibrate_refuses_a_project_file_db_check_calls_malformed(tmp_path, capsys):
    import sqlite3

    from surveyor.cli import main

    db_path = tmp_path / "p.survey"
    create_survey(db_path).close()
    conn = sqlite3.connect(db_path, isolation_level=None)
    conn.execute("INSERT INTO settings VALUES ('localizer', '{')")  # a hand edit db check names
    conn.close()
    before = db_path.read_bytes()
    image = tmp_path / "board.png"
    cv2.imwrite(str(image), np.full((60, 80), 255, np.uint8))
    args = ["calibrate", str(image), "--corners", "9x6", "--square", "30", "--quiet", "--db", str(db_path)]
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2 and "damaged survey file" in err and "db check" in err
    assert len(err.strip().splitlines()) == 1
    assert db_path.read_bytes() == before
