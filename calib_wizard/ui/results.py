"""The results view: per-view error bars (click one to see that view with its residuals), the
parameter table with ±σ, the undistortion preview, the cross-validation and projection-uncertainty
maps, the board poses around the camera, notes and rejections, and "drop this view and
recalibrate". Shows a fresh or a stored calibration."""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF, Qt, Signal
from PySide6.QtWidgets import (
    QAbstractItemView,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QListWidget,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from calib_wizard.calibrate import CalibrationResult, undistort_image
from calib_wizard.ui.views3d import ExtrinsicsView, heat_map
from calib_wizard.ui.widgets import ImageView, draw_corners

#: Residual vectors are drawn this many times longer than they are.
RESIDUAL_SCALE = 40.0
ImageLoader = Callable[[str], np.ndarray | None]

_PARAMETERS = (("fx", "px"), ("fy", "px"), ("cx", "px"), ("cy", "px"), ("k1", ""), ("k2", ""), ("p1", ""),
               ("p2", ""), ("k3", ""))


class CalibrationResultsWidget(QWidget):
    """Everything about one calibration.

    Parameters
    ----------
    result:
        The calibration to show (or ``None``; see :meth:`set_result`).
    image_loader:
        ``name -> grey image`` (or ``None`` if unavailable), to show a view.
    allow_drop:
        Offer "drop this view and recalibrate" (emits :attr:`drop_requested`).

    Signals
    -------
    drop_requested(str):
        The user wants the named view left out and the camera recalibrated.
    view_selected(str):
        A view was selected (bar click or list).
    """

    drop_requested = Signal(str)
    view_selected = Signal(str)

    def __init__(self, result: CalibrationResult | None = None, image_loader: ImageLoader | None = None,
                 *, allow_drop: bool = True, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._result: CalibrationResult | None = None
        self._loader = image_loader
        self._names: list[str] = []
        self.selected: str | None = None

        self.summary = QLabel()
        self.summary.setWordWrap(True)
        self.summary.setTextFormat(Qt.TextFormat.RichText)

        self.plot = self._error_plot()
        self._bars: pg.BarGraphItem | None = None
        self._line = pg.InfiniteLine(angle=0, pen=pg.mkPen("#d04040", style=Qt.PenStyle.DashLine))
        self.plot.addItem(self._line)

        self.table = QTableWidget(len(_PARAMETERS), 2)
        self.table.setHorizontalHeaderLabels(["value", "± σ"])
        self.table.setVerticalHeaderLabels([name for name, _ in _PARAMETERS])
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.table.verticalHeader().setDefaultSectionSize(22)
        self.table.setMinimumWidth(250)

        self.view_image = ImageView("click a bar to see the view with its residuals")
        self.undistorted = ImageView("undistortion preview")
        self.cross = ImageView("cross-validation")
        self.cross.setMinimumSize(160, 120)
        self.cross_label = QLabel()
        self.cross_label.setWordWrap(True)
        self.uncertainty = ImageView("projection uncertainty")
        self.uncertainty.setMinimumSize(160, 120)
        self.uncertainty_label = QLabel()
        self.uncertainty_label.setWordWrap(True)
        self.extrinsics = ExtrinsicsView()
        self.extrinsics.setMinimumSize(160, 120)
        self.view_label = QLabel()
        self.drop_button = QPushButton("Drop this view and recalibrate")
        self.drop_button.setEnabled(False)
        self.drop_button.setVisible(allow_drop)
        self.drop_button.clicked.connect(self._on_drop)
        self.notes = QListWidget()
        self.notes.setMinimumHeight(60)

        top = QHBoxLayout()
        top.addWidget(self.plot, 3)
        top.addWidget(self.table, 2)
        images = QGridLayout()
        view_box = QGroupBox("view and residuals")
        view_layout = QVBoxLayout(view_box)
        view_layout.addWidget(self.view_image)
        row = QHBoxLayout()
        row.addWidget(self.view_label, 1)
        row.addWidget(self.drop_button)
        view_layout.addLayout(row)
        undist_box = QGroupBox("undistorted")
        QVBoxLayout(undist_box).addWidget(self.undistorted)
        self.maps = QTabWidget()
        self.maps.addTab(_captioned(self.uncertainty, self.uncertainty_label), "uncertainty (px)")
        self.maps.addTab(_captioned(self.cross, self.cross_label), "two halves (px)")
        self.maps.addTab(self.extrinsics, "board poses")
        images.addWidget(view_box, 0, 0)
        images.addWidget(undist_box, 0, 1)
        images.addWidget(self.maps, 0, 2)
        notes_box = QGroupBox("model choice and rejected views")
        QVBoxLayout(notes_box).addWidget(self.notes)
        layout = QVBoxLayout(self)
        layout.addWidget(self.summary)
        layout.addLayout(top, 3)
        layout.addLayout(images, 4)
        layout.addWidget(notes_box, 1)
        if result is not None:
            self.set_result(result, image_loader)

    def _error_plot(self) -> pg.PlotWidget:
        """The per-view error bar chart (clicking a bar selects that view)."""
        plot = pg.PlotWidget(background="w")
        plot.setMinimumHeight(170)
        plot.setLabel("left", "RMS error (px)")
        plot.getAxis("left").enableAutoSIPrefix(False)  # "px", not "px (x0.001)"
        plot.setLabel("bottom", "view (click a bar)")
        plot.showGrid(y=True, alpha=0.3)
        plot.setMouseEnabled(x=False, y=False)
        plot.hideButtons()
        plot.scene().sigMouseClicked.connect(self._on_plot_clicked)
        return plot

    # -- content ---------------------------------------------------------------------------------
    def result(self) -> CalibrationResult | None:
        return self._result

    def set_result(self, result: CalibrationResult, image_loader: ImageLoader | None = None) -> None:
        """Show ``result``; select its worst view."""
        self._result = result
        if image_loader is not None:
            self._loader = image_loader
        self._names = list(result.per_view_error)
        errors = np.array([result.per_view_error[n] for n in self._names])
        verdict = ("<b style='color:#1a7f1a'>accepted</b>" if result.accepted
                   else f"<b style='color:#a02020'>not accepted</b> (bar {result.acceptance_px:g} px)")
        self.summary.setText(
            f"<b>{len(self._names)} views used</b>, {len(result.rejected)} rejected · model "
            f"<b>{result.model}</b> · RMS <b>{result.rms:.3f} px</b> · mean view error "
            f"<b>{result.mean_error:.3f} px</b>: {verdict} · "
            f"image {result.image_size[0]}×{result.image_size[1]}"
        )
        if self._bars is not None:
            self.plot.removeItem(self._bars)
        self._bars = pg.BarGraphItem(x=np.arange(len(errors)), height=errors, width=0.7,
                                     brushes=[pg.mkBrush("#4a7ebb")] * len(errors))
        self.plot.addItem(self._bars)
        self._line.setValue(result.mean_error if len(errors) else 0.0)
        axis = self.plot.getAxis("bottom")
        step = max(1, len(self._names) // 12)
        axis.setTicks([[(i, _short(n)) for i, n in enumerate(self._names) if i % step == 0]])
        self.plot.setXRange(-0.6, max(len(errors) - 0.4, 0.6), padding=0)
        self.plot.setYRange(0, max(float(errors.max()) * 1.15 if len(errors) else 1.0, 0.05), padding=0)
        self._fill_table(result)
        self._fill_cross(result)
        self._fill_uncertainty(result)
        self.extrinsics.set_result(result)
        self.notes.clear()
        self.notes.addItems(result.notes)
        self.notes.addItems([f"rejected {name}: {reason}" for name, reason in result.rejected.items()])
        if self._names:
            self.select_view(self._names[int(np.argmax(errors))])

    def _fill_table(self, result: CalibrationResult) -> None:
        dist = list(result.dist)
        names = ("k1", "k2", "k3", "k4") if result.is_fisheye else ("k1", "k2", "p1", "p2", "k3")
        values = {"fx": result.fx, "fy": result.fy, "cx": result.cx, "cy": result.cy}
        values.update(dict(zip(names, dist, strict=False)))
        for row, (name, unit) in enumerate(_PARAMETERS):
            value = values.get(name)
            text = "—" if value is None else (f"{value:.3f} {unit}".strip() if unit else f"{value:+.6f}")
            sigma = result.std.get(name)
            fixed = sigma is not None and sigma == 0.0 and value == 0.0
            sigma_text = "fixed" if fixed else ("—" if sigma is None else
                                                (f"{sigma:.3f}" if unit else f"{sigma:.6f}"))
            self.table.setItem(row, 0, QTableWidgetItem(text))
            self.table.setItem(row, 1, QTableWidgetItem(sigma_text))

    def _fill_cross(self, result: CalibrationResult) -> None:
        cv = result.cross_validation
        if cv is None:
            self.cross.set_image(None, "not computed (too few views)")
            self.cross_label.setText("")
            return
        self.cross.set_image(heat_map(cv.grid, result.image_size, cv.p95_px))
        self.cross_label.setText(f"median {cv.median_px:.2f} px, 95 % {cv.p95_px:.2f} px, "
                                 f"max {cv.max_px:.2f} px (yellow = 95 %)")

    def _fill_uncertainty(self, result: CalibrationResult) -> None:
        uncertainty = result.uncertainty
        if uncertainty is None:
            self.uncertainty.set_image(None, "not computed (a stored or imported calibration)")
            self.uncertainty_label.setText("")
            return
        top = float(np.percentile(uncertainty.grid, 95))
        self.uncertainty.set_image(heat_map(uncertainty.grid, result.image_size, top))
        region, sigma = uncertainty.least_certain()
        self.uncertainty_label.setText(
            f"σ of a projected point: median {uncertainty.median_px:.2f} px, "
            f"max {uncertainty.max_px:.2f} px; least certain: {region} (±{sigma:.2f} px) — add views there")

    # -- selection --------------------------------------------------------------------------------
    def view_names(self) -> list[str]:
        return list(self._names)

    def bar_scene_pos(self, name: str) -> QPointF:
        """Scene position of the middle of ``name``'s bar (what a click there hits)."""
        index = self._names.index(name)
        height = self._result.per_view_error[name] if self._result else 0.0
        return self.plot.plotItem.vb.mapViewToScene(QPointF(index, height / 2))

    def _on_plot_clicked(self, event) -> None:
        if not self._names:
            return
        point = self.plot.plotItem.vb.mapSceneToView(event.scenePos())
        index = round(point.x())
        if 0 <= index < len(self._names):
            name = self._names[index]
            if 0 <= point.y() <= self._result.per_view_error[name]:
                self.select_view(name)

    def select_view(self, name: str) -> None:
        """Show view ``name`` with its detected corners and residual vectors (×40)."""
        result = self._result
        if result is None or name not in result.per_view_error:
            return
        self.selected = name
        if self._bars is not None:
            brushes = [pg.mkBrush("#d08020" if n == name else "#4a7ebb") for n in self._names]
            self._bars.setOpts(brushes=brushes)
        gray = self._loader(name) if self._loader is not None else None
        has_pose = result.has_residuals(name)
        text = f"{name}: {result.per_view_error[name]:.3f} px"
        if gray is None:
            self.view_image.set_image(None, f"{name}: image not available")
            self.undistorted.set_image(None, "undistortion preview")
        else:
            if has_pose:
                overlay = draw_corners(gray, result.image_points[name], result.board,
                                       residuals=result.residuals(name), scale=RESIDUAL_SCALE)
                text += f" · red: residuals ×{RESIDUAL_SCALE:g}"
            else:
                overlay = gray
            self.view_image.set_image(overlay)
            self.undistorted.set_image(undistort_image(gray, result))
        self.view_label.setText(text)
        self.extrinsics.select(name)
        self.drop_button.setEnabled(len(self._names) > 3)
        self.view_selected.emit(name)

    def _on_drop(self) -> None:
        if self.selected is not None:
            self.drop_requested.emit(self.selected)


def _captioned(image: QWidget, caption: QLabel) -> QWidget:
    holder = QWidget()
    layout = QVBoxLayout(holder)
    layout.setContentsMargins(2, 2, 2, 2)
    layout.addWidget(image, 1)
    layout.addWidget(caption)
    return holder


def _short(name: str, limit: int = 10) -> str:
    stem = name.rsplit(".", 1)[0]
    return stem if len(stem) <= limit else "…" + stem[-(limit - 1):]


def results_from_project(survey, calibration_id: int,
                         parent: QWidget | None = None) -> CalibrationResultsWidget:
    """A read-only results widget for a calibration stored in a project file."""
    from calib_wizard.store import load_calibration

    result, images = load_calibration(survey, calibration_id)
    encoded = dict(images)

    def load(name: str) -> np.ndarray | None:
        data = encoded.get(name)
        return None if data is None else cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)

    return CalibrationResultsWidget(result, load, allow_drop=False, parent=parent)
