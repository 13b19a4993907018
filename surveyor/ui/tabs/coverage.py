"""Coverage: what is missing or poor, how complete the survey is, and whether it localizes.

Coverage comes from :func:`surveyor.survey.coverage.compute_coverage` over the project's
captures; the localizability check is :func:`surveyor.survey.localizability.run_localizability`
run on the tab's worker (progress + cancel). An HTML report is written next to the project file.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QProgressBar,
    QPushButton,
    QSpinBox,
    QSplitter,
    QVBoxLayout,
    QWidget,
)

from surveyor.errors import UserInputError
from surveyor.geometry.methods import DEFAULT_METHOD, METHODS
from surveyor.geometry.pipeline import LocalizerParams
from surveyor.survey.coverage import CaptureSummary, compute_coverage
from surveyor.ui import jobs
from surveyor.ui.context import AppContext
from surveyor.ui.plan_view import PlanView
from surveyor.ui.plots import CdfPlot
from surveyor.ui.report import write_html_report
from surveyor.ui.tabs.base import ProgressRow, Tab

log = logging.getLogger(__name__)


class CoverageTab(Tab):
    """Roses per point, gaps list (double-click: capture it), completeness, localizability."""

    #: Ask the Capture tab to shoot ``(label, heading)``.
    request_capture = Signal(str, int)

    def __init__(self, context: AppContext) -> None:
        super().__init__(context, "coverageTab")
        self.project = context.project
        self.report = None  # CoverageReport
        self.localizability = None  # LocalizabilityReport
        self.plan = None

        self.view = PlanView(title="Coverage: 8 sectors per point (grey missing, orange poor, green good)")
        self.completeness = QProgressBar(objectName="completeness")
        self.completeness.setRange(0, 1000)
        self.completeness.setFormat("%p % complete")
        self.summary = QLabel("no project", objectName="coverageSummary")
        self.summary.setWordWrap(True)
        self.gaps = QListWidget(objectName="gapList")
        self.gaps.itemDoubleClicked.connect(self._gap_activated)

        check = QGroupBox("Localizability check (leave one point out, same solver)")
        check_layout = QVBoxLayout(check)
        row = QHBoxLayout()
        self.method = QComboBox(objectName="checkMethod")
        self.method.addItems(list(METHODS))
        self.method.setCurrentText(DEFAULT_METHOD)
        self.run_button = QPushButton("Run check (Ctrl+R)", objectName="runCheck")
        self.run_button.setShortcut("Ctrl+R")
        self.run_button.clicked.connect(self.run_check)
        # Fewer keypoints make the check faster on a large survey (and a little less accurate).
        self.max_features = QSpinBox(
            objectName="checkFeatures",
            minimum=100,
            maximum=8000,
            singleStep=100,
            value=2000,
            suffix=" features",
        )
        row.addWidget(QLabel("Method"))
        row.addWidget(self.method)
        row.addWidget(self.max_features)
        row.addWidget(self.run_button)
        check_layout.addLayout(row)
        self.progress_row = ProgressRow(self.runner)
        check_layout.addWidget(self.progress_row)
        self.check_label = QLabel("not run yet", objectName="checkSummary")
        self.check_label.setWordWrap(True)
        check_layout.addWidget(self.check_label)
        self.cdf = CdfPlot("Leave-one-out error CDF")
        self.cdf.setMinimumHeight(220)
        check_layout.addWidget(self.cdf)
        report_button = QPushButton("Write HTML report", objectName="writeReport")
        report_button.clicked.connect(self.write_report)
        check_layout.addWidget(report_button)

        side = QWidget()
        side_layout = QVBoxLayout(side)
        side_layout.addWidget(self.completeness)
        side_layout.addWidget(self.summary)
        side_layout.addWidget(QLabel("Gaps and poor captures (double-click to capture)"))
        side_layout.addWidget(self.gaps, 2)
        side_layout.addWidget(check, 3)
        splitter = QSplitter(Qt.Orientation.Horizontal)
        splitter.addWidget(self.view)
        splitter.addWidget(side)
        splitter.setSizes([850, 500])
        QVBoxLayout(self).addWidget(splitter)

        self.runner.succeeded.connect(self._on_check)
        self.runner.failed.connect(lambda error: self.error("Localizability check", error))
        self._stale = True
        self.project.points_changed.connect(self.refresh)
        self.project.captures_changed.connect(self._captures_changed)
        self.refresh()

    def _captures_changed(self, _capture=None) -> None:
        # Recomputed when shown: while surveying, the Capture tab is in front.
        self._stale = True
        if self.isVisible():
            self.refresh()

    def showEvent(self, event) -> None:
        if self._stale:
            self.refresh()
        super().showEvent(event)

    # -- coverage ------------------------------------------------------------------------
    def refresh(self) -> None:
        """Recompute coverage from the project's captures (cheap: no images are read)."""
        self._stale = False
        self.plan = self.project.grid_plan()
        captures = self.project.captures("reference")
        summaries = [CaptureSummary.from_quality(c.point_label, c.heading, c.quality, c.id) for c in captures]
        try:
            self.report = compute_coverage(self.plan, summaries)
        except UserInputError as error:
            self.error("Coverage", error)
            return
        points = self.plan.points
        self.view.set_points(points, labels=True)
        states = {
            (label, h): state.value
            for label in self.report.points
            for h, state in zip(self.report.headings, self.report.rose(label), strict=True)
        }
        self.view.set_roses(states, points)
        walls = getattr(self.context.devices, "building", None)
        if walls is not None:
            self.view.set_walls(walls.wall_segments())
        if points:
            xy = self.plan.positions()[:, :2]
            lo, hi = xy.min(axis=0) - 0.8, xy.max(axis=0) + 0.8
            self.view.focus((lo[0], hi[0]), (lo[1], hi[1]))
        self.completeness.setValue(round(self.report.complete * 1000))
        self.summary.setText(self.report.summary())
        self._fill_gaps()

    def _fill_gaps(self) -> None:
        self.gaps.clear()
        for target in self.report.missing:
            item = QListWidgetItem(f"{target.label} heading {target.heading}: missing")
            item.setData(Qt.ItemDataRole.UserRole, (target.label, target.heading))
            self.gaps.addItem(item)
        for cell in self.report.poor:
            target = cell.target
            item = QListWidgetItem(
                f"{target.label} heading {target.heading}: poor — {', '.join(cell.reasons)}"
            )
            item.setData(Qt.ItemDataRole.UserRole, (target.label, target.heading))
            item.setForeground(Qt.GlobalColor.darkYellow)
            self.gaps.addItem(item)

    def _gap_activated(self, item: QListWidgetItem) -> None:
        label, heading = item.data(Qt.ItemDataRole.UserRole)
        self.request_capture.emit(label, int(heading))

    # -- localizability ------------------------------------------------------------------
    def run_check(self) -> None:
        try:
            path = self.project.require().path
        except UserInputError as error:
            self.error("Localizability check", error)
            return
        params = LocalizerParams(method=self.method.currentText(), max_features=self.max_features.value())
        self.runner.submit(jobs.localizability, Path(path), params, name="localizability check")

    def _on_check(self, report) -> None:
        self.localizability = report
        s = report.summary()
        self.check_label.setText(
            f"{report.method}: mean {s.mean_3d:.3f} m, median {s.median_3d:.3f} m, 90 % {s.p90_3d:.3f} m "
            f"(3D) over {s.n} references, {s.failures} not localized"
        )
        truths = np.array([e.truth for e in report.entries]).reshape(-1, 3)
        vectors = report.error_vectors()
        ok = np.isfinite(vectors).all(axis=1)
        self.view.set_error_arrows(truths[ok, :2], truths[ok, :2] + vectors[ok, :2])
        e3, e2 = report.evaluation.errors(report.method)
        errors = {f"{report.method} 3D": e3, f"{report.method} 2D": e2}
        self.cdf.set_errors(errors)
        log.info("localizability: %s", self.check_label.text())

    # -- report --------------------------------------------------------------------------
    def report_path(self) -> Path:
        path = Path(self.project.require().path)
        return path.with_name(path.stem + "-report.html")

    def write_report(self) -> Path | None:
        """Write the HTML report next to the project file; returns its path."""
        try:
            path = self.report_path()
            write_html_report(
                path,
                project=path.stem,
                coverage=self.report,
                localizability=self.localizability,
                plan_png=_png(self.view),
                cdf_png=_png(self.cdf) if self.localizability else None,
            )
        except (UserInputError, OSError) as error:
            self.error("HTML report", error)
            return None
        log.info("wrote %s", path)
        self.check_label.setText(f"{self.check_label.text()}\nreport: {path}")
        return path


def _png(widget: QWidget) -> bytes:
    """The widget as PNG bytes (for the report)."""
    from PySide6.QtCore import QBuffer, QByteArray, QIODevice

    data = QByteArray()
    buffer = QBuffer(data)
    buffer.open(QIODevice.OpenModeFlag.WriteOnly)
    widget.grab().save(buffer, "PNG")
    buffer.close()
    return bytes(data)
