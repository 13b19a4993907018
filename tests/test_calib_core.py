"""The calibration core against published results, a synthetic camera and bad input."""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib_wizard import io
from calib_wizard.board import Board, parse_size
from calib_wizard.calibrate import CalibrationOptions, calibrate
from calib_wizard.detect import Detection, detect_board, detect_images, list_images, suggest_board_size
from calib_wizard.synthetic import Renderer, paper_poses
from surveyor.errors import UserInputError
from surveyor.geometry.camera import paper_camera

CALIB = Path(__file__).resolve().parents[2] / "shared" / "data" / "calib"
needs_data = pytest.mark.skipif(not CALIB.is_dir(), reason=f"shared calibration images not at {CALIB}")
BOARD = Board(9, 6, 30.0)

# Published values (shared/data/calib/README.md).
OPENCV_LEFT = {"rms": 0.196334638034, "fx": 532.80992189, "fy": 532.93346422, "cx": 342.4952186,
               "cy": 233.8879292}
BOUGUET_LEFT = {"fx": 533.00371, "fy": 533.15260, "cx": 341.58612, "cy": 234.25940}
BOUGUET_RIGHT = {"fx": 536.98262, "fy": 536.56938, "cx": 326.47209, "cy": 249.33257}


@pytest.fixture(scope="module")
def left_detections():
    if not CALIB.is_dir():
        pytest.skip(f"shared calibration images not at {CALIB}")
    return detect_images(list_images([CALIB / "opencv_left"]), BOARD, time_limit_s=None)


@pytest.fixture(scope="module")
def right_detections():
    if not CALIB.is_dir():
        pytest.skip(f"shared calibration images not at {CALIB}")
    return detect_images(list_images([CALIB / "opencv_right"]), BOARD, time_limit_s=None)


@pytest.fixture(scope="module")
def left_result(left_detections):
    return calibrate(left_detections, BOARD)


def test_opencv_left_matches_opencv_published(left_result):
    result = left_result
    assert len(result.used) == 13 and not result.rejected
    # At or below OpenCV's own regression figure on the same images, intrinsics within 1 px of
    # both OpenCV's and Bouguet's published values.
    assert result.rms <= OPENCV_LEFT["rms"]
    for published in (OPENCV_LEFT, BOUGUET_LEFT):
        for key in ("fx", "fy", "cx", "cy"):
            assert abs(getattr(result, key) - published[key]) < 1.0, (key, published)
    assert result.accepted and result.mean_error < 0.5
    # k3 is not significant on these 13 views (Bouguet fixes it to 0 too); tangential is.
    assert result.model == "k1k2p1p2"
    assert any("k3 left out" in note for note in result.notes)
    assert result.dist[4] == 0.0
    # Every σ is reported and small (≈0.4 px on the focal lengths).
    assert 0.1 < result.std["fx"] < 1.0 and result.relative_std()["fx"] < 0.002


def test_opencv_right_matches_bouguet(right_detections):
    result = calibrate(right_detections, BOARD)
    assert len(result.used) == 13 and not result.rejected
    # Bouguet publishes no pixel error for this camera: the left one's OpenCV figure is the bar.
    assert result.rms <= OPENCV_LEFT["rms"]
    for key in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(result, key) - BOUGUET_RIGHT[key]) < 1.0, key


def test_both_detectors_are_needed_and_used(left_detections):
    assert all(d.found for d in left_detections)
    assert {d.method for d in left_detections} <= {"sb", "classic"}
    gray = np.zeros((480, 640), np.uint8)
    assert not detect_board(gray, BOARD).found


def test_order_never_changes_the_result(left_detections, left_result):
    shuffled = list(left_detections)
    random.Random(3).shuffle(shuffled)
    again = calibrate(shuffled, BOARD)
    np.testing.assert_array_equal(again.camera_matrix, left_result.camera_matrix)
    assert again.per_view_error == left_result.per_view_error


def test_cross_validation_of_two_halves(left_result):
    cv = left_result.cross_validation
    assert cv is not None and len(cv.halves[0]) + len(cv.halves[1]) == 13
    assert not set(cv.halves[0]) & set(cv.halves[1])
    # The halves agree to a fraction of a pixel over the image on this good set.
    assert 0.0 < cv.median_px < 1.0 and cv.grid.shape[1] == len(cv.grid_x)


def test_outlier_view_is_rejected_with_reason(left_detections):
    spoiled = []
    rng = np.random.default_rng(0)
    for d in left_detections:
        if d.name == "left07.jpg":  # 3 px of noise on one view's corners
            d = Detection(d.name, d.corners + rng.normal(0, 3.0, d.corners.shape).astype(np.float32),
                          d.image_size, d.method)
        spoiled.append(d)
    result = calibrate(spoiled, BOARD)
    assert "left07.jpg" in result.rejected and "outlier" in result.rejected["left07.jpg"]
    assert len(result.used) == 12
    kept = calibrate(spoiled, BOARD, CalibrationOptions(reject_outliers=False))
    assert "left07.jpg" in kept.used


def test_user_dropped_view_is_reported(left_detections):
    result = calibrate(left_detections, BOARD, CalibrationOptions(exclude=frozenset({"left01.jpg"})))
    assert result.rejected == {"left01.jpg": "dropped by the user"} and len(result.used) == 12


def test_fixed_models_and_fisheye_run(left_detections):
    full = calibrate(left_detections, BOARD, CalibrationOptions(model="k1k2p1p2k3", cross_validate=False))
    assert full.dist[4] != 0.0 and full.std["k3"] > 0
    fisheye = calibrate(left_detections, BOARD, CalibrationOptions(model="fisheye", cross_validate=False))
    assert fisheye.is_fisheye and len(fisheye.dist) == 4 and fisheye.rms < 0.3
    # The pinhole result feeds the rest of Surveyor as a CameraModel; a fisheye one cannot.
    camera = full.camera_model()
    np.testing.assert_array_equal(camera.K, full.camera_matrix)
    assert camera.size == (640, 480) and camera.dist == tuple(full.dist)
    with pytest.raises(ValueError):
        fisheye.camera_model()


def test_synthetic_camera_recovered_within_0_2_percent():
    # The paper's Table 1 lens (strong k3, tiny tangential terms) at 640×480.
    camera = paper_camera().scaled(640, 480)
    board = Board(9, 6, 25.0)
    rng = np.random.default_rng(7)
    renderer = Renderer(camera, board)
    detections = []
    for name, rvec, tvec in paper_poses(camera, board, rng=rng):
        detections.append(detect_board(renderer.render(rvec, tvec, rng=rng), board, name=name, probe=False))
    assert sum(d.found for d in detections) >= 22
    result = calibrate(detections, board)
    for key in ("fx", "fy", "cx", "cy"):
        truth = getattr(camera, key)
        assert abs(getattr(result, key) - truth) / truth < 0.002, key
    assert result.rms < 0.2
    # Forward selection finds both the large k3 and the small tangential terms.
    assert result.model == "k1k2p1p2k3"
    np.testing.assert_allclose(result.dist, camera.dist, atol=0.02)


def test_wrong_board_size_gives_the_suggestion(left_detections):
    wrong = Board(7, 6, 30.0)
    # Six images keep it quick: a failing classic search at the wrong size is the slow part.
    detections = detect_images(list_images([CALIB / "opencv_left"])[:6], wrong, time_limit_s=20)
    message = suggest_board_size(detections, wrong)
    assert message is not None
    assert message.startswith("these images show 9×6 inner corners (10×7 squares) (in ")
    assert " of 6 images); you entered 7×6" in message
    assert suggest_board_size(left_detections, BOARD) is None


def test_folder_without_board_and_corrupt_images(tmp_path):
    blank = tmp_path / "blank"
    blank.mkdir()
    cv2.imwrite(str(blank / "wall.png"), np.full((120, 160), 128, np.uint8))
    (blank / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 this is not really a jpeg")
    detections = detect_images(list_images([blank]), BOARD, time_limit_s=10, workers=1)
    reasons = {d.name: d.reason for d in detections}
    assert reasons["broken.jpg"].startswith("not a readable image")
    assert reasons["wall.png"].startswith("board not found")
    with pytest.raises(UserInputError, match="need at least 3 views"):
        calibrate(detections, BOARD)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UserInputError, match="no images found"):
        list_images([empty])


@needs_data
def test_time_limit_gives_up_and_keeps_going(tmp_path):
    # Blurred noise keeps both detectors busy for seconds (≈3 CPU-s at 2000×1500, measured; a
    # board image takes ≈0.1 s): the worker is killed at the limit, replaced, and the next image
    # is still detected.
    rng = np.random.default_rng(0)
    noise = cv2.GaussianBlur((rng.random((1500, 2000)) * 255).astype(np.uint8), (0, 0), 1.5)
    cv2.imwrite(str(tmp_path / "a_noise.png"), noise)
    shutil.copy(CALIB / "opencv_left" / "left01.jpg", tmp_path / "b_board.jpg")
    detections = detect_images(list_images([tmp_path]), BOARD, time_limit_s=1.5, workers=1)
    assert detections[0].reason == "detector gave up after 1.5 s"
    assert detections[1].found


@needs_data
def test_corrupt_image_among_good_ones_is_skipped_with_reason(left_detections, tmp_path):
    for name in ("left01.jpg", "left02.jpg", "left03.jpg"):
        shutil.copy(CALIB / "opencv_left" / name, tmp_path / name)
    data = (CALIB / "opencv_left" / "left04.jpg").read_bytes()
    (tmp_path / "left04.jpg").write_bytes(data[: len(data) // 8])  # truncated
    detections = detect_images(list_images([tmp_path]), BOARD, time_limit_s=None)
    result = calibrate(detections, BOARD, CalibrationOptions(cross_validate=False))
    assert result.used == ["left01.jpg", "left02.jpg", "left03.jpg"]
    assert result.rejected["left04.jpg"].startswith(("not a readable image", "board not found"))


def test_board_model_and_sizes():
    assert Board.from_squares(13, 9, 15).pattern_size == (12, 8)
    assert BOARD.describe() == "9×6 inner corners (10×7 squares), 30 mm"
    assert parse_size("12x8") == (12, 8) and parse_size("9×6") == (9, 6)
    assert BOARD.object_points()[1, 0] == 30.0 and BOARD.object_points()[9, 1] == 30.0
    with pytest.raises(UserInputError):
        parse_size("twelve")
    with pytest.raises(UserInputError):
        Board(2, 6, 30)
    with pytest.raises(UserInputError):
        Board(9, 6, -1)


def test_exports_round_trip(left_result, tmp_path):
    result = left_result
    io.write_json(result, tmp_path / "c.json")
    data = json.loads((tmp_path / "c.json").read_text())
    for key in ("image_size", "corners", "square_mm", "camera_matrix", "fx", "fy", "cx", "cy", "dist", "rms",
                "mean_error", "per_view_error", "used", "rejected", "std_intrinsics", "accepted"):
        assert key in data, key
    assert data["corners"] == [9, 6] and data["image_size"] == [640, 480] and data["accepted"] is True
    io.write_opencv_yaml(result, tmp_path / "c.yaml")
    io.write_ros_yaml(result, tmp_path / "ros.yaml")
    for name in ("c.json", "c.yaml", "ros.yaml"):
        back = io.load(tmp_path / name)
        np.testing.assert_allclose(back.camera_matrix, result.camera_matrix, rtol=1e-12)
        np.testing.assert_allclose(back.dist, result.dist, atol=1e-15)
        assert back.image_size == result.image_size
    json_back = io.load(tmp_path / "c.json")
    np.testing.assert_allclose(json_back.residuals("left01.jpg"), result.residuals("left01.jpg"), atol=1e-4)
    assert io.load(tmp_path / "c.yaml").board == BOARD
    (tmp_path / "junk.txt").write_text("hello")
    with pytest.raises(UserInputError):
        io.load(tmp_path / "junk.txt")


def test_ros_reader_accepts_ross_own_layout():
    text = """# written by camera_calibration
image_width: 640
image_height: 480
camera_name: "narrow_stereo"
camera_matrix:
  rows: 3
  cols: 3
  data: [533.1, 0.0, 342.5,
         0.0, 533.2, 233.8,
         0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.29, 0.10, 0.001, -0.0001, 0.0]
"""
    result = io.from_ros_yaml(text)
    assert result.image_size == (640, 480) and result.fy == 533.2 and result.dist[0] == -0.29


def test_save_into_project_file(left_result, tmp_path):
    from calib_wizard.store import load_calibration, save_calibration
    from db import create_survey

    images = [(name, (CALIB / "opencv_left" / name).read_bytes()) for name in left_result.used[:2]]
    with create_survey(tmp_path / "p.survey") as survey:
        calibration_id = save_calibration(survey, left_result, images, camera_name="left")
        back, stored = load_calibration(survey, calibration_id)
    assert [name for name, _ in stored] == left_result.used[:2]
    assert back.fx == pytest.approx(left_result.fx) and back.board == BOARD
    assert back.per_view_error == pytest.approx(left_result.per_view_error)


@needs_data
def test_cancel_stops_detection_and_kills_its_workers():
    import multiprocessing

    from surveyor.progress import Cancelled, Progress

    def cancel_after_first(fraction: float, message: str) -> None:
        if fraction > 0:
            progress.cancel()

    progress = Progress(cancel_after_first)
    with pytest.raises(Cancelled):
        detect_images(list_images([CALIB / "opencv_left"]), BOARD, time_limit_s=20, workers=2,
                      progress=progress)
    assert multiprocessing.active_children() == []


def test_calibration_is_cancellable(left_detections):
    from surveyor.progress import Cancelled, Progress

    progress = Progress()
    progress.cancel()
    with pytest.raises(Cancelled):
        calibrate(left_detections, BOARD, progress=progress)
