"""The calibration wizard's controller: board → source → capture → calibrate → results → save.

The pages (:mod:`calib_wizard.ui.pages`) are thin views over one
:class:`~calib_wizard.session.CalibrationSession`; this class owns the session, the camera and the
workers, and every page hands user actions to it. Detection,
preliminary and final calibration run on :class:`~surveyor.qt.worker.TaskRunner` workers (the
GUI never blocks; results for an older state of the session are dropped by its generation
counter). Accepting commits one calibration to the project file and writes the chosen exports;
cancelling writes nothing.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
from PySide6.QtCore import QTimer, Signal
from PySide6.QtWidgets import (
    QMessageBox,
    QWidget,
    QWizard,
)

from calib_wizard import io
from calib_wizard.board import Board
from calib_wizard.calibrate import CalibrationResult, calibrate
from calib_wizard.detect import Detection, detect_board
from calib_wizard.session import CalibrationSession, detect_files, preliminary_calibration
from calib_wizard.ui.pages import BoardPage, CalibratePage, CapturePage, ResultsPage, SavePage, SourcePage
from calib_wizard.ui.widgets import draw_corners
from surveyor.errors import SurveyorError, UserInputError
from surveyor.progress import Progress
from surveyor.qt.worker import TaskRunner

#: Live preview period, ms.
PREVIEW_MS = 120
#: Auto capture: the board counts as still when its corners moved less than this (px, mean).
STILL_PX = 1.0


def read_preview(camera, board: Board, *, progress: Progress | None = None) -> tuple[np.ndarray, Detection]:
    """One live frame and a fast detection in it (runs on the preview worker)."""
    frame = camera.read_frame(timeout_s=1.0)
    image = frame.image
    return image, detect_board(image, board, name="preview", probe=False, fast=True)


class CalibrationWizard(QWizard):
    """Guided checkerboard calibration.

    Parameters
    ----------
    project:
        An open :class:`db.Survey` (or the path of a ``*.survey`` file) to save into on accept, or
        ``None`` (exports only).
    camera_source:
        A camera of the devices layer (``read_frame()``), a device URL such as ``"opencv:0"``, or
        ``None`` (the source page offers both a camera URL and a folder).
    parent:
        Parent widget.
    board:
        Initial board (default: the paper's 12×8 inner corners, 15 mm).
    synchronous:
        Run the workers inline (tests that want no threads).

    Signals
    -------
    calibration_saved(int):
        The project calibration id after a successful accept.
    """

    calibration_saved = Signal(int)
    PAGE_BOARD, PAGE_SOURCE, PAGE_CAPTURE, PAGE_CALIBRATE, PAGE_RESULTS, PAGE_SAVE = range(6)

    def __init__(self, project=None, camera_source=None, parent: QWidget | None = None, *,
                 board: Board | None = None, synchronous: bool = False) -> None:
        super().__init__(parent)
        self.setWindowTitle("Camera calibration")
        self.setWizardStyle(QWizard.WizardStyle.ClassicStyle)
        self.setOption(QWizard.WizardOption.NoBackButtonOnLastPage, False)
        self.resize(1100, 780)
        self.project = project
        self.session = CalibrationSession(board or Board(12, 8, 15.0))
        is_url = isinstance(camera_source, str)
        self.camera = None if is_url else camera_source
        self.camera_url = camera_source if is_url else None
        self._owns_camera = False
        self.live = False  # the capture page shows the live camera (else a folder's views)
        self.detecting = False
        self.work = TaskRunner(self, synchronous=synchronous)  # detection and calibration
        self.prelim = TaskRunner(self, synchronous=synchronous)
        self.preview_runner = TaskRunner(self, synchronous=synchronous)
        self._last_preview: tuple[np.ndarray, Detection] | None = None
        self._previous_corners: np.ndarray | None = None
        self._timer = QTimer(self)
        self._timer.setInterval(PREVIEW_MS)
        self._timer.timeout.connect(self._tick)

        self.board_page = BoardPage(self)
        self.source_page = SourcePage(self)
        self.capture_page = CapturePage(self)
        self.calibrate_page = CalibratePage(self)
        self.results_page = ResultsPage(self)
        self.save_page = SavePage(self)
        for page_id, page in enumerate((self.board_page, self.source_page, self.capture_page,
                                        self.calibrate_page, self.results_page, self.save_page)):
            self.setPage(page_id, page)

        self._work_kind = ""  # what self.work is doing: "detect" or "calibrate"
        self.work.progressed.connect(self._on_progress)
        self.work.succeeded.connect(self._on_work_done)
        self.work.failed.connect(self._on_work_failed)
        self.work.cancelled.connect(self._on_work_cancelled)
        self.prelim.succeeded.connect(self._on_preliminary)
        self.preview_runner.succeeded.connect(self._on_preview)
        self.preview_runner.failed.connect(self._on_preview_failed)

    # -- board and source --------------------------------------------------------------------------
    def set_board(self, board: Board, model: str = "auto") -> None:
        if board != self.session.board:
            self.session.clear()
        self.session.set_board(board)
        self.session.set_model(model)

    def set_allow_sub_board(self, allowed: bool) -> None:
        """Calibrate with the entered board although the images show a larger one."""
        self.session.allow_sub_board = bool(allowed)
        self.capture_page.refresh()

    def use_folder(self, folder: Path) -> None:
        """Detect the board in every image of ``folder`` (on the worker)."""
        self.stop_source()
        self.live = False
        self.session.clear()
        self.detecting = True
        self.capture_page.progress.setVisible(True)
        self.capture_page.progress.setValue(0)
        self._work_kind = "detect"
        self.work.submit(detect_files, [folder], self.session.board, name="detect")

    def use_camera(self, url: str) -> None:
        """Open the camera (if given as a URL) and start the live preview."""
        self.session.clear()
        if self.camera is None or (url and url != self.camera_url and self._owns_camera):
            from surveyor.devices.registry import open_device  # the devices layer, when present

            self.stop_source()
            self.camera = open_device("camera", url)
            self.camera_url, self._owns_camera = url, True
        self.live = True
        self.resume_preview()

    def pause_preview(self) -> None:
        """Stop reading the camera (the capture page is not shown)."""
        self._timer.stop()
        self.preview_runner.cancel()
        self._last_preview = None

    def resume_preview(self) -> None:
        if self.live and self.camera is not None:
            self._timer.start()

    def stop_source(self) -> None:
        self.pause_preview()
        if self._owns_camera and self.camera is not None:
            self.camera.close()
            self.camera, self._owns_camera = None, False

    def _on_work_done(self, value) -> None:
        if self._work_kind == "detect":
            self.detecting = False
            self.capture_page.progress.setVisible(False)
            self.session.add_detections(value)
            self._after_change()
        else:
            self._on_calibrated(value)

    def _on_work_failed(self, error: object) -> None:
        if self._work_kind == "detect":
            self.detecting = False
            self.capture_page.progress.setVisible(False)
            self.capture_page.status.setText(f"Detection failed: {error}")
            self.capture_page.completeChanged.emit()
        else:
            self.calibrate_page.message.setText(f"Calibration failed: {error}")
            self.results_page.busy.setText(f"Calibration failed: {error}")
            self.results_page.completeChanged.emit()

    def _on_work_cancelled(self) -> None:
        if self._work_kind == "detect":
            self.detecting = False
            self.capture_page.progress.setVisible(False)
            self.capture_page.status.setText("Detection cancelled.")
        else:
            self.calibrate_page.message.setText("Cancelled. Go back to change the views, or calibrate again.")

    # -- live capture ----------------------------------------------------------------------------------
    def _tick(self) -> None:
        if self.live and self.camera is not None and not self.preview_runner.is_running():
            self.preview_runner.submit(read_preview, self.camera, self.session.board, name="preview")

    def _on_preview(self, value: tuple[np.ndarray, Detection]) -> None:
        image, detection = value
        self._last_preview = value
        view = self.session.assess(detection)
        self.capture_page.preview.set_image(draw_corners(image, detection.corners, self.session.board))
        still = (detection.found and self._previous_corners is not None
                 and float(np.abs(detection.corners - self._previous_corners).mean()) < STILL_PX)
        self._previous_corners = detection.corners if detection.found else None
        if detection.found and view.redundant:
            self.capture_page.hint.setText("This view adds nothing new: move or tilt the board. "
                                           + self.session.hint())
        elif not detection.found:
            self.capture_page.hint.setText(f"Board not seen. {self.session.hint()}")
        if still and not view.redundant and self.capture_page.auto.isChecked():
            self.capture()

    def _on_preview_failed(self, error: object) -> None:
        self.capture_page.status.setText(f"Camera: {error}")

    @property
    def preview_detection(self) -> Detection | None:
        """The detection in the latest live frame not yet captured (None without one)."""
        return self._last_preview[1] if self._last_preview is not None else None

    def capture(self) -> None:
        """Keep the latest live frame as a view (button, Space, or auto capture)."""
        if self._last_preview is None or not self.live:
            return
        image, preview = self._last_preview
        self._last_preview = None
        # The preview detection already ran on this full frame and refined its corners at full
        # resolution (on the worker); keeping it avoids blocking the GUI with a second detection.
        self.session.add_detection(replace(preview, name=self.session.next_capture_name()), image=image)
        self._after_change()

    def remove_view(self, name: str) -> None:
        self.session.remove_view(name)
        self._after_change()

    def _after_change(self) -> None:
        self.capture_page.refresh()
        session = self.session
        generation = session.generation
        self.prelim.submit(_tagged, generation, preliminary_calibration, session.detections(), session.board,
                           frozenset(session.excluded), name="preliminary")

    def _on_preliminary(self, tagged: tuple[int, CalibrationResult | None]) -> None:
        generation, result = tagged
        if self.session.set_preliminary(result, generation):
            # Poses (direction, tilt) are better with the preliminary intrinsics.
            for view in self.session.views.values():
                if view.detection.found:
                    view.quality = self.session.assess(view.detection).quality
            self.capture_page.refresh()

    # -- calibration -----------------------------------------------------------------------------------
    def start_calibration(self) -> None:
        session = self.session
        self.calibrate_page.progress.setValue(0)
        self.calibrate_page.message.setText("calibrating…")
        self._work_kind = "calibrate"
        self.work.submit(_tagged, session.generation, calibrate, session.detections(), session.board,
                         session.calibration_options(), name="calibrate")

    def _on_progress(self, fraction: float, message: str) -> None:
        bar = self.capture_page.progress if self.detecting else self.calibrate_page.progress
        bar.setValue(round(100 * fraction))
        if not self.detecting:
            self.calibrate_page.message.setText(message)

    def _on_calibrated(self, tagged: tuple[int, CalibrationResult]) -> None:
        generation, result = tagged
        if self.session.set_result(result, generation):
            self.calibrate_page.progress.setValue(100)
            self.calibrate_page.message.setText(
                f"done: RMS {result.rms:.3f} px over {len(result.used)} views. Press Next.")
            self.calibrate_page.completeChanged.emit()
            if self.currentId() == self.PAGE_RESULTS:
                self.results_page.show_result()
            elif self.currentId() == self.PAGE_CALIBRATE:
                self.next()

    def drop_and_recalibrate(self, name: str) -> None:
        """Leave ``name`` out and calibrate again (results page)."""
        self.session.set_excluded(name, True)
        self.results_page.busy.setText(f"recalibrating without {name}…")
        self.results_page.completeChanged.emit()
        self.start_calibration()

    def load_gray(self, name: str) -> np.ndarray | None:
        try:
            return self.session.gray(name)
        except (OSError, UserInputError, KeyError):
            return None

    # -- accept / reject ---------------------------------------------------------------------------------
    def accept(self) -> None:
        """Commit one calibration to the project (if any) and write the chosen exports."""
        result = self.session.result
        if result is None:
            return
        try:
            camera_name = self.save_page.camera_name.text().strip() or "camera"
            for key, path in self.save_page.export_paths().items():
                if key == "ros":
                    io.write_ros_yaml(result, path, camera_name=camera_name)
                else:
                    {"json": io.write_json, "yaml": io.write_opencv_yaml}[key](result, path)
            if self.project is not None and self.save_page.to_project.isChecked():
                if isinstance(self.project, str | os.PathLike):
                    from db import open_survey

                    with open_survey(self.project) as survey:
                        calibration_id = self.session.commit(survey, camera_name=camera_name)
                else:
                    calibration_id = self.session.commit(self.project, camera_name=camera_name)
                self.calibration_saved.emit(calibration_id)
        except (SurveyorError, OSError) as error:
            QMessageBox.warning(self, "Save", str(error))
            return
        self._shutdown()
        super().accept()

    def reject(self) -> None:
        self._shutdown()
        super().reject()

    def _shutdown(self) -> None:
        self.stop_source()
        for runner in (self.work, self.prelim, self.preview_runner):
            runner.shutdown()

    def closeEvent(self, event) -> None:
        self._shutdown()
        super().closeEvent(event)


def _tagged(generation: int, fn, *args, progress: Progress | None = None):
    """Run ``fn(*args, progress=…)`` and return ``(generation, result)`` so stale results drop."""
    return generation, fn(*args, progress=progress)

