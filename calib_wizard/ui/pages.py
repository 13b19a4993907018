"""The wizard's pages: thin views over :class:`~calib_wizard.ui.wizard.CalibrationWizard` (the
controller) and its :class:`~calib_wizard.session.CalibrationSession`. A page reads the session,
shows it, and hands every user action to the controller; none runs long work itself."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from PySide6.QtCore import Qt
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QListWidget,
    QListWidgetItem,
    QMessageBox,
    QProgressBar,
    QPushButton,
    QRadioButton,
    QSpinBox,
    QVBoxLayout,
    QWidget,
    QWizardPage,
)

from calib_wizard.board import Board
from calib_wizard.ui.results import CalibrationResultsWidget
from calib_wizard.ui.widgets import (
    BoardDiagram,
    ChecklistView,
    CoverageMap,
    ImageView,
    QualityBars,
    draw_corners,
)
from surveyor.errors import SurveyorError, UserInputError

if TYPE_CHECKING:
    from calib_wizard.ui.wizard import CalibrationWizard

MODEL_LABELS = {

    "auto": "automatic (k3 and tangential only where significant)",
    "k1k2": "radial k1 k2",
    "k1k2p1p2": "radial k1 k2 + tangential",
    "k1k2k3": "radial k1 k2 k3",
    "k1k2p1p2k3": "radial k1 k2 k3 + tangential",
    "fisheye": "fisheye (equidistant k1…k4)",
}


class BoardPage(QWizardPage):
    def __init__(self, wizard: CalibrationWizard) -> None:
        super().__init__()
        self._wizard = wizard
        self.setTitle("The checkerboard")
        self.setSubTitle("Count the INNER corners (where four squares meet), not the squares. "
                         "The paper's board of 13×9 squares of 15 mm is 12×8 inner corners.")
        board = wizard.session.board
        self.cols = QSpinBox(minimum=3, maximum=60, value=board.cols)
        self.rows = QSpinBox(minimum=3, maximum=60, value=board.rows)
        self.square = QDoubleSpinBox(minimum=0.1, maximum=1000.0, decimals=2, value=board.square_mm,
                                     suffix=" mm")
        self.count_squares = QCheckBox("I counted squares (convert to inner corners)")
        self.charuco = QCheckBox("ChArUco board (ArUco markers in the white squares: partial views count)")
        self.charuco.setChecked(board.is_charuco)
        self.marker = QDoubleSpinBox(minimum=0.1, maximum=1000.0, decimals=2, suffix=" mm",
                                     value=board.marker_mm or 0.75 * board.square_mm)
        self.marker.setEnabled(board.is_charuco)
        self.charuco.toggled.connect(self.marker.setEnabled)
        self.model = QComboBox()
        for key, label in MODEL_LABELS.items():
            self.model.addItem(label, key)
        self.model.setCurrentIndex(list(MODEL_LABELS).index(wizard.session.options.model))
        self.diagram = BoardDiagram()
        form = QFormLayout()
        form.addRow("inner corners across", self.cols)
        form.addRow("inner corners down", self.rows)
        form.addRow("square side", self.square)
        form.addRow("", self.count_squares)
        form.addRow("", self.charuco)
        form.addRow("marker side", self.marker)
        form.addRow("lens model", self.model)
        form_holder = QVBoxLayout()
        form_holder.addLayout(form)
        form_holder.addStretch(1)
        layout = QHBoxLayout(self)
        layout.addLayout(form_holder)
        layout.addWidget(self.diagram, 1)
        for spin in (self.cols, self.rows, self.square):
            spin.valueChanged.connect(self._update)
        self.count_squares.toggled.connect(self._on_squares_toggled)
        self._update()

    def board(self) -> Board:
        """The board entered (raises UserInputError for an impossible one)."""
        if self.charuco.isChecked():
            return Board(self.cols.value(), self.rows.value(), self.square.value(), kind="charuco",
                         marker_mm=self.marker.value())
        return Board(self.cols.value(), self.rows.value(), self.square.value())

    def _on_squares_toggled(self, squares: bool) -> None:
        # The spin boxes keep meaning "inner corners"; converting shifts them by one.
        shift = -1 if squares else 1
        self.cols.setValue(self.cols.value() + shift)
        self.rows.setValue(self.rows.value() + shift)

    def _update(self) -> None:
        try:
            self.diagram.set_board(self.board())
        except UserInputError:
            self.diagram.set_board(None)

    def validatePage(self) -> bool:
        try:
            self._wizard.set_board(self.board(), model=self.model.currentData())
        except UserInputError as error:
            QMessageBox.warning(self, "Board", str(error))
            return False
        return True


class SourcePage(QWizardPage):
    def __init__(self, wizard: CalibrationWizard) -> None:
        super().__init__()
        self._wizard = wizard
        self.setTitle("Where the images come from")
        self.live = QRadioButton("Live camera")
        self.folder = QRadioButton("A folder of images")
        group = QButtonGroup(self)
        group.addButton(self.live)
        group.addButton(self.folder)
        self.camera_url = QLineEdit(wizard.camera_url or "opencv:0")
        self.camera_url.setToolTip("opencv:0, file:DIR or virtual: (the devices layer)")
        self.path = QLineEdit()
        self.path.setPlaceholderText("folder with the calibration photos")
        browse = QPushButton("Browse…")
        browse.clicked.connect(self._browse)
        grid = QGridLayout(self)
        grid.addWidget(self.live, 0, 0)
        grid.addWidget(self.camera_url, 0, 1, 1, 2)
        grid.addWidget(self.folder, 1, 0)
        grid.addWidget(self.path, 1, 1)
        grid.addWidget(browse, 1, 2)
        self.folder.setChecked(wizard.camera is None and wizard.camera_url is None)
        self.live.setChecked(not self.folder.isChecked())
        for widget in (self.path, self.camera_url):
            widget.textChanged.connect(self.completeChanged)
        self.live.toggled.connect(self.completeChanged)

    def _browse(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Calibration images")
        if folder:
            self.path.setText(folder)
            self.folder.setChecked(True)

    def isComplete(self) -> bool:
        if self.folder.isChecked():
            return Path(self.path.text().strip()).is_dir()
        return bool(self.camera_url.text().strip()) or self._wizard.camera is not None

    def validatePage(self) -> bool:
        try:
            if self.folder.isChecked():
                self._wizard.use_folder(Path(self.path.text().strip()))
            else:
                self._wizard.use_camera(self.camera_url.text().strip())
        except (SurveyorError, ImportError, OSError) as error:
            # ImportError: the devices layer has no camera backend for this URL in this install.
            QMessageBox.warning(self, "Source", str(error))
            return False
        return True


class CapturePage(QWizardPage):
    def __init__(self, wizard: CalibrationWizard) -> None:
        super().__init__()
        self._wizard = wizard
        self.setTitle("Capture the board")
        self.setSubTitle("Follow the hint: board at the four corners and the centre, seen from the front, "
                         "left, right, above and below, tilted no more than 45°.")
        self.preview = ImageView("no image yet")
        self.coverage = CoverageMap()
        self.bars = QualityBars()
        self.checklist = ChecklistView()
        self.hint = QLabel()
        self.hint.setWordWrap(True)
        self.hint.setStyleSheet("font-weight: bold;")
        self.status = QLabel()
        self.status.setWordWrap(True)
        self.progress = QProgressBar()
        self.progress.setVisible(False)
        self.views = QListWidget()
        self.views.currentItemChanged.connect(self._show_selected)
        self.capture_button = QPushButton("Capture (Space)")
        self.capture_button.clicked.connect(wizard.capture)
        self.auto = QCheckBox("capture automatically when the board is still and the view is new")
        self.allow_sub_board = QCheckBox("calibrate with the board size I entered (a part of the board)")
        self.allow_sub_board.setVisible(False)
        self.allow_sub_board.toggled.connect(wizard.set_allow_sub_board)
        self.remove_button = QPushButton("Remove view")
        self.remove_button.clicked.connect(self._remove_selected)
        QShortcut(QKeySequence(Qt.Key.Key_Space), self, activated=wizard.capture)

        right = QVBoxLayout()
        right.addWidget(QLabel("coverage of the image"))
        right.addWidget(self.coverage, 1)
        right.addWidget(self.bars)
        right.addWidget(QLabel("the paper's pattern"))
        right.addWidget(self.checklist, 2)
        left = QVBoxLayout()
        left.addWidget(self.preview, 3)
        buttons = QHBoxLayout()
        buttons.addWidget(self.capture_button)
        buttons.addWidget(self.auto, 1)
        buttons.addWidget(self.remove_button)
        left.addLayout(buttons)
        left.addWidget(self.hint)
        left.addWidget(self.progress)
        left.addWidget(self.status)
        left.addWidget(self.allow_sub_board)
        left.addWidget(self.views, 1)
        layout = QHBoxLayout(self)
        layout.addLayout(left, 3)
        layout.addLayout(right, 2)

    def initializePage(self) -> None:
        live = self._wizard.live
        self.capture_button.setVisible(live)
        self.auto.setVisible(live)
        self.refresh()

    def cleanupPage(self) -> None:  # going back: stop the camera, keep nothing half-done
        self._wizard.stop_source()

    def refresh(self) -> None:
        """Redraw everything from the session."""
        session = self._wizard.session
        self.coverage.set_grid(session.coverage())
        self.bars.set_values(session.bars())
        self.checklist.set_items(session.checklist())
        self.hint.setText(session.hint())
        selected = self.views.currentItem()
        current = selected.data(Qt.ItemDataRole.UserRole) if selected is not None else None
        self.views.blockSignals(True)
        self.views.clear()
        for view in session.views.values():
            d = view.detection
            if d.found:
                q = view.quality
                seen = q.direction if q is None or q.direction in ("above", "below") else f"the {q.direction}"
                text = (f"✔ {d.name}: {q.position}, seen from {seen}, tilt {q.tilt_deg:.0f}°"
                        + (" — adds nothing new" if view.redundant else "") if q else f"✔ {d.name}")
            else:
                text = f"✘ {d.name}: {d.reason}"
            item = QListWidgetItem(text)
            item.setData(Qt.ItemDataRole.UserRole, d.name)
            self.views.addItem(item)
            if d.name == current:
                self.views.setCurrentItem(item)
        self.views.blockSignals(False)
        state = session.readiness()
        n = len(session.usable_views())
        text = f"{n} usable view(s) of {len(session.views)}. "
        text += "Ready: press Next to calibrate." if state.ready else "Not ready: " + "; ".join(state.reasons)
        mismatch = session.mismatch()
        if mismatch is not None and mismatch.message() not in text:
            text += f"\nCheck the board size: {mismatch.message()}."
        self.allow_sub_board.setVisible(mismatch is not None and mismatch.sub_board)
        self.status.setText(text)
        self.completeChanged.emit()

    def _show_selected(self, item: QListWidgetItem | None, _previous=None) -> None:
        if item is None or self._wizard.live:
            return
        name = item.data(Qt.ItemDataRole.UserRole)
        session = self._wizard.session
        try:
            gray = session.gray(name)
        except (OSError, UserInputError):
            self.preview.set_image(None, f"{name}: not readable")
            return
        self.preview.set_image(draw_corners(gray, session.views[name].detection.corners, session.board))

    def _remove_selected(self) -> None:
        item = self.views.currentItem()
        if item is not None:
            self._wizard.remove_view(item.data(Qt.ItemDataRole.UserRole))

    def isComplete(self) -> bool:
        return self._wizard.session.readiness().ready and not self._wizard.detecting


class CalibratePage(QWizardPage):
    def __init__(self, wizard: CalibrationWizard) -> None:
        super().__init__()
        self._wizard = wizard
        self.setTitle("Calibrating")
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.message = QLabel()
        self.message.setWordWrap(True)
        self.cancel_button = QPushButton("Cancel calibration")
        self.cancel_button.clicked.connect(wizard.work.cancel)
        layout = QVBoxLayout(self)
        layout.addWidget(self.progress)
        layout.addWidget(self.message)
        layout.addWidget(self.cancel_button)
        layout.addStretch(1)

    def initializePage(self) -> None:
        self._wizard.pause_preview()
        self._wizard.start_calibration()

    def cleanupPage(self) -> None:  # back to the capture page
        self._wizard.work.cancel()
        self._wizard.resume_preview()

    def isComplete(self) -> bool:
        return self._wizard.session.result is not None


class ResultsPage(QWizardPage):
    def __init__(self, wizard: CalibrationWizard) -> None:
        super().__init__()
        self._wizard = wizard
        self.setTitle("Result")
        self.results = CalibrationResultsWidget()
        self.results.drop_requested.connect(wizard.drop_and_recalibrate)
        self.busy = QLabel()
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.results)
        layout.addWidget(self.busy)

    def initializePage(self) -> None:
        self.show_result()

    def show_result(self) -> None:
        result = self._wizard.session.result
        if result is not None:
            self.results.set_result(result, self._wizard.load_gray)
            self.busy.setText("")
        self.completeChanged.emit()

    def isComplete(self) -> bool:
        return self._wizard.session.result is not None and not self._wizard.work.is_running()


class SavePage(QWizardPage):
    def __init__(self, wizard: CalibrationWizard) -> None:
        super().__init__()
        self._wizard = wizard
        self.setTitle("Save")
        self.setFinalPage(True)
        self.camera_name = QLineEdit("camera")
        self.to_project = QCheckBox("save into the project file (with all views)")
        self.exports: dict[str, tuple[QCheckBox, QLineEdit]] = {}
        form = QFormLayout(self)
        form.addRow("camera name", self.camera_name)
        form.addRow("", self.to_project)
        for key, label in (("json", "JSON (surveyor calibrate format)"), ("yaml", "OpenCV YAML"),
                           ("ros", "ROS camera_info YAML")):
            box, path = QCheckBox(label), QLineEdit()
            path.setPlaceholderText("file path")
            row = QHBoxLayout()
            row.addWidget(box)
            row.addWidget(path, 1)
            holder = QWidget()
            holder.setLayout(row)
            form.addRow(holder)
            self.exports[key] = (box, path)
        self.verdict = QLabel()
        self.verdict.setWordWrap(True)
        form.addRow(self.verdict)

    def initializePage(self) -> None:
        has_project = self._wizard.project is not None
        self.to_project.setEnabled(has_project)
        self.to_project.setChecked(has_project)
        if not has_project:
            self.to_project.setText("save into the project file (no project open)")
        result = self._wizard.session.result
        if result is not None:
            self.verdict.setText(
                f"Mean view error {result.mean_error:.3f} px: "
                + ("accepted." if result.accepted else f"NOT accepted (bar {result.acceptance_px:g} px); "
                   "saving is still possible.")
            )

    def export_paths(self) -> dict[str, Path]:
        return {key: Path(path.text().strip()) for key, (box, path) in self.exports.items()
                if box.isChecked() and path.text().strip()}


