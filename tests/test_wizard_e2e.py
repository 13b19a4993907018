"""The calibration wizard driven end to end (pytest-qt, offscreen) on the shared images."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import QWizard

from calib_wizard.board import Board
from calib_wizard.synthetic import Renderer, paper_poses
from calib_wizard.ui import CalibrationWizard, results_from_project
from surveyor.devices.base import Frame
from surveyor.geometry.camera import CameraModel

pytestmark = pytest.mark.gui
CALIB = Path(__file__).resolve().parents[2] / "shared" / "data" / "calib"
needs_data = pytest.mark.skipif(not CALIB.is_dir(), reason=f"shared calibration images not at {CALIB}")
BOARD = Board(9, 6, 30.0)
#: Set to a folder (e.g. docs/screenshots) to keep the results-page screenshot there.
SCREENSHOT_DIR = os.environ.get("CALIB_SCREENSHOT_DIR")


@pytest.fixture
def survey(tmp_path):
    from db import create_survey

    with create_survey(tmp_path / "project.survey") as project:
        yield project


def _to_capture_page(qtbot, wizard: CalibrationWizard, folder: Path, board: Board = BOARD) -> None:
    wizard.show()
    page = wizard.board_page
    page.cols.setValue(board.cols)
    page.rows.setValue(board.rows)
    page.square.setValue(board.square_mm)
    wizard.next()
    assert wizard.currentId() == wizard.PAGE_SOURCE
    wizard.source_page.folder.setChecked(True)
    wizard.source_page.path.setText(str(folder))
    assert wizard.source_page.isComplete()
    wizard.next()
    assert wizard.currentId() == wizard.PAGE_CAPTURE
    qtbot.waitUntil(lambda: not wizard.detecting, timeout=60000)


@needs_data
def test_wizard_end_to_end_on_the_shared_images(qtbot, survey, tmp_path):
    wizard = CalibrationWizard(project=survey, board=BOARD)
    qtbot.addWidget(wizard)
    out_dir = Path(SCREENSHOT_DIR) if SCREENSHOT_DIR else tmp_path
    out_dir.mkdir(parents=True, exist_ok=True)
    wizard.resize(1280, 900)
    wizard.show()
    assert wizard.grab().save(str(out_dir / "calib_board.png"))
    _to_capture_page(qtbot, wizard, CALIB / "opencv_left")
    qtbot.waitUntil(wizard.capture_page.isComplete, timeout=30000)
    session = wizard.session
    assert len(session.usable_views()) == 13
    assert wizard.button(QWizard.WizardButton.NextButton).isEnabled()
    assert wizard.capture_page.status.text().startswith("13 usable view(s) of 13. Ready")
    assert wizard.capture_page.coverage.grid().sum() == 13 * BOARD.n_corners
    assert wizard.capture_page.checklist.count() == 11
    wizard.capture_page.views.setCurrentRow(1)
    assert wizard.capture_page.preview.has_image()
    assert wizard.grab().save(str(out_dir / "calib_capture.png"))

    # Calibration runs on the worker: the event loop keeps turning meanwhile.
    ticks = []
    timer = QTimer()
    timer.timeout.connect(lambda: ticks.append(wizard.currentId()))
    timer.start(5)
    wizard.next()  # calibrate page: moves on by itself when done
    qtbot.waitUntil(lambda: wizard.currentId() == wizard.PAGE_RESULTS, timeout=60000)
    timer.stop()
    assert wizard.PAGE_CALIBRATE in ticks
    results = wizard.results_page.results
    result = session.result
    assert len(results.view_names()) == 13 and result.rms <= 0.1963  # OpenCV's published RMS
    assert results.table.item(0, 0).text() == f"{result.fx:.3f} px"
    assert results.table.item(0, 1).text() == f"{result.std['fx']:.3f}"

    # The projection-uncertainty map and the board poses around the camera.
    assert results.uncertainty.has_image()
    assert "least certain:" in results.uncertainty_label.text()
    assert results.extrinsics.board_count() == 13
    width, height = results.extrinsics.picture_extent()
    assert width > 100 and height > 100  # mm: the boards are drawn, spread around the camera

    # Click a bar: that view is shown with its residual vectors.
    name = results.view_names()[2]
    position = results.plot.mapFromScene(results.bar_scene_pos(name))
    qtbot.mouseClick(results.plot.viewport(), Qt.MouseButton.LeftButton, pos=position)
    assert results.selected == name
    assert results.view_image.has_image() and results.undistorted.has_image()
    assert "residuals ×40" in results.view_label.text()

    shot = wizard.grab()
    assert shot.width() >= 1200 and shot.height() >= 850
    assert shot.save(str(out_dir / "calib_results.png"))

    # Drop the selected view and recalibrate.
    results.drop_button.click()
    qtbot.waitUntil(lambda: session.result is not None and len(session.result.used) == 12, timeout=30000)
    qtbot.waitUntil(wizard.results_page.isComplete, timeout=10000)
    assert session.result.rejected == {name: "dropped by the user"}
    assert results.view_names() == session.result.used

    wizard.next()
    assert wizard.currentId() == wizard.PAGE_SAVE
    for key, file_name in (("json", "left.json"), ("ros", "left_ros.yaml")):
        box, path = wizard.save_page.exports[key]
        box.setChecked(True)
        path.setText(str(tmp_path / file_name))
    wizard.save_page.camera_name.setText("left")
    with qtbot.waitSignal(wizard.calibration_saved, timeout=10000) as saved:
        wizard.button(QWizard.WizardButton.FinishButton).click()
    calibration_id = saved.args[0]
    record = survey.calibration(calibration_id)
    assert len(record.used) == 12 and record.rejected == {name: "dropped by the user"}
    assert len(survey.calibration_images(calibration_id)) == 13
    assert (tmp_path / "left.json").exists()
    assert "camera_name: left" in (tmp_path / "left_ros.yaml").read_text()

    # The stored calibration opens in the same results view.
    stored = results_from_project(survey, calibration_id)
    qtbot.addWidget(stored)
    assert stored.view_names() == record.used and stored.view_image.has_image()


@needs_data
def test_cancel_leaves_nothing(qtbot, survey, tmp_path):
    for name in ("left01.jpg", "left02.jpg", "left03.jpg", "left04.jpg"):
        shutil.copy(CALIB / "opencv_left" / name, tmp_path / name)
    wizard = CalibrationWizard(project=survey)
    qtbot.addWidget(wizard)
    _to_capture_page(qtbot, wizard, tmp_path)
    assert len(wizard.session.views) == 4
    wizard.reject()
    assert survey.calibrations() == [] and survey.counts().get("images", 0) == 0


@needs_data
def test_too_few_views_keep_calibrate_disabled_with_the_reason(qtbot, tmp_path):
    for name in ("left01.jpg", "left02.jpg", "left03.jpg"):
        shutil.copy(CALIB / "opencv_left" / name, tmp_path / name)
    wizard = CalibrationWizard()
    qtbot.addWidget(wizard)
    _to_capture_page(qtbot, wizard, tmp_path)
    qtbot.waitUntil(lambda: wizard.session.preliminary is not None, timeout=20000)
    assert not wizard.capture_page.isComplete()
    assert not wizard.button(QWizard.WizardButton.NextButton).isEnabled()
    assert "need at least 10 views with the board found, have 3" in wizard.capture_page.status.text()


@needs_data
def test_a_sub_board_is_named_on_the_detection_page(qtbot):
    # The same message as `surveyor calibrate --corners 7x6`, before calibrating.
    wizard = CalibrationWizard(board=Board(7, 6, 30.0))
    qtbot.addWidget(wizard)
    _to_capture_page(qtbot, wizard, CALIB / "opencv_left", board=Board(7, 6, 30.0))
    status = wizard.capture_page.status.text()
    assert "these images show 9×6 inner corners (10×7 squares) (in " in status
    assert "you entered 7×6" in status and "enter 9×6 on the board page" in status
    assert not wizard.capture_page.isComplete()
    assert not wizard.button(QWizard.WizardButton.NextButton).isEnabled()
    page = wizard.capture_page
    assert page.allow_sub_board.isVisibleTo(wizard)
    page.allow_sub_board.setChecked(True)  # going on with the part: no longer a blocking reason
    qtbot.waitUntil(lambda: wizard.session.preliminary is not None, timeout=20000)
    assert "enter 9×6" not in page.status.text() and "Check the board size" in page.status.text()


def test_folder_without_board_says_so(qtbot, tmp_path):
    cv2.imwrite(str(tmp_path / "wall.png"), np.full((240, 320), 90, np.uint8))
    (tmp_path / "broken.jpg").write_bytes(b"not an image")
    wizard = CalibrationWizard(board=BOARD)
    qtbot.addWidget(wizard)
    _to_capture_page(qtbot, wizard, tmp_path)
    status = wizard.capture_page.status.text()
    assert "the board was not found in any image" in status
    texts = [wizard.capture_page.views.item(i).text() for i in range(wizard.capture_page.views.count())]
    assert any("broken.jpg: not a readable image" in t for t in texts)


class _FakeCamera:
    """A camera of the devices Protocol showing the paper's poses, each held for a few frames."""

    def __init__(self) -> None:
        self.camera = CameraModel(640, 480, 520.0, 520.0, 320.0, 240.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
        self.board = Board(9, 6, 25.0)
        rng = np.random.default_rng(5)
        renderer = Renderer(self.camera, self.board)
        poses = paper_poses(self.camera, self.board, rng=rng)[::2]  # 13 distinct views are plenty
        self.frames = [renderer.render(r, t, rng=rng) for _, r, t in poses]
        self.count = 0

    def read_frame(self, timeout_s: float = 1.0) -> Frame:
        image = self.frames[(self.count // 3) % len(self.frames)]
        self.count += 1
        return Frame(image, float(self.count))

    def close(self) -> None:
        pass


def test_live_camera_auto_capture(qtbot):
    camera = _FakeCamera()
    wizard = CalibrationWizard(camera_source=camera, board=camera.board)
    qtbot.addWidget(wizard)
    wizard.show()
    wizard.next()
    wizard.source_page.live.setChecked(True)
    wizard.next()
    assert wizard.currentId() == wizard.PAGE_CAPTURE
    wizard.capture_page.auto.setChecked(True)
    qtbot.waitUntil(lambda: len(wizard.session.usable_views()) >= 4, timeout=30000)
    qualities = wizard.session.qualities()
    assert len({(q.position, q.direction) for q in qualities}) >= 4  # auto capture skips repeats
    assert wizard.capture_page.preview.has_image()
    wizard.reject()


@needs_data
def test_live_source_through_the_devices_registry_with_space_to_capture(qtbot):
    wizard = CalibrationWizard(camera_source=f"file:{CALIB / 'opencv_left'}", board=BOARD)
    qtbot.addWidget(wizard)
    wizard.show()
    wizard.next()
    assert wizard.source_page.live.isChecked()
    wizard.next()
    assert wizard.currentId() == wizard.PAGE_CAPTURE and wizard.camera is not None
    for n in range(1, 4):
        qtbot.waitUntil(lambda: wizard.preview_detection is not None and wizard.preview_detection.found,
                        timeout=20000)
        qtbot.keyClick(wizard.capture_page, Qt.Key.Key_Space)
        assert len(wizard.session.views) == n
    assert list(wizard.session.views) == ["view001.png", "view002.png", "view003.png"]
    assert all(v.image is not None and v.detection.found for v in wizard.session.views.values())
    wizard.reject()
    assert wizard.camera is None  # the wizard closed the camera it opened


def test_charuco_board_from_the_board_page(qtbot, tmp_path):
    # Rendered ChArUco views, a third of each covered: partial views are usable views.
    camera = CameraModel(640, 480, 520.0, 520.0, 320.0, 240.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
    board = Board(9, 6, 25.0, kind="charuco")
    renderer = Renderer(camera, board)
    rng = np.random.default_rng(2)
    for name, rvec, tvec in paper_poses(camera, board, rng=rng, fill=0.6)[:8]:
        image = renderer.render(rvec, tvec, rng=rng)
        image[:, : image.shape[1] // 3] = 128
        cv2.imwrite(str(tmp_path / f"{name}.png"), image)
    wizard = CalibrationWizard()
    qtbot.addWidget(wizard)
    wizard.board_page.charuco.setChecked(True)
    wizard.board_page.marker.setValue(0.75 * board.square_mm)
    _to_capture_page(qtbot, wizard, tmp_path, board=board)
    assert wizard.session.board == board
    usable = wizard.session.usable_views()
    assert len(usable) >= 6
    assert all(v.detection.method == "charuco" for v in usable)
    assert sum(len(v.detection.corners) < board.n_corners for v in usable) >= 3
    assert wizard.capture_page.coverage.grid().sum() == sum(len(v.detection.corners) for v in usable)
