"""Coverage: what is missing or poor, how complete the survey is, whether it localizes, and whether
it meets the survey's acceptance targets.

Coverage is :func:`surveyor.workflows.coverage.floor_coverage` of the open floor; the
localizability check is :func:`surveyor.workflows.localizability.check_localizability` (the
survey's stored solver settings, the floor's references) on the tab's worker. Its result is kept
in the project file, so it is on screen again after a restart. The report is
:func:`surveyor.workflows.report.write_html_report`, next to the project file.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, QUrl
from PySide6.QtGui import QDesktopServices
from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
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

from db import open_survey
from surveyor.errors import UserInputError
from surveyor.geometry.methods import METHODS
from surveyor.progress import Progress
from surveyor.survey.coverage import CoverageReport
from surveyor.survey.localizability import LocalizabilityReport
from surveyor.ui.check_result import CheckResult
from surveyor.ui.context import AppContext
from surveyor.ui.messages import ask
from surveyor.ui.plan_view import PlanView
from surveyor.ui.plots import CdfPlot
from surveyor.ui.tabs.base import ProgressRow, Tab, vertical_scroll
from surveyor.workflows.acceptance import Targets, point_gaps
from surveyor.workflows.coverage import floor_coverage
from surveyor.workflows.distributed import parse_cluster
from surveyor.workflows.localizability import check_localizability
from surveyor.workflows.report import write_html_report
from surveyor.workflows.settings import params_json, solver_params

log = logging.getLogger(__name__)

#: The project setting stored: the method the survey's settings choose.
PROJECT_METHOD = "project setting"
#: Below this fraction of good targets the check is asked for first: its numbers would describe
#: a survey that is not there yet.
SPARSE_FRACTION = 0.5


def run_check(
    path: Path, floor_id: int | None, overrides: dict, progress: Progress | None = None, cluster: str = ""
) -> tuple[CheckResult, LocalizabilityReport]:
    """The worker's job: the check on its own connection to the project file (on Dask when the
    settings' ``cluster`` says so)."""
    with open_survey(path) as survey:
        run = check_localizability(survey, floor_id=floor_id, progress=progress,
                                   cluster=parse_cluster(cluster), **overrides)
    return CheckResult.from_report(run.report, params_json(run.params)), run.report


def acceptance_text(coverage: CoverageReport | None, check: CheckResult | None, targets: Targets) -> str:
    """``coverage 87 % good (target ≥ 95 %): FAIL · leave-one-out 90 % 0.21 m (≤ 0.30 m): PASS``."""
    parts = []
    if coverage is not None:
        verdict = "PASS" if targets.coverage_passes(coverage) else "FAIL"
        parts.append(
            f"coverage {100 * coverage.complete:.0f} % good (target ≥ {100 * targets.good_fraction:.0f} %): "
            f"{verdict}"
        )
    if check is None:
        parts.append("leave-one-out: not run yet")
    else:
        value = check.p90_3d_m()
        verdict = "PASS" if targets.p90_passes(value) else "FAIL"
        shown = f"{value:.2f} m" if math.isfinite(value) else "∞"
        parts.append(f"leave-one-out 90 % {shown} (target ≤ {targets.p90_m:.2f} m): {verdict}")
    return " · ".join(parts)


class CoverageTab(Tab):
    """Roses per point, gaps list (double-click: capture it), completeness, localizability, targets."""

    def __init__(self, context: AppContext) -> None:
        super().__init__(context, "coverageTab")
        self.project = context.project
        self.coverage: CoverageReport | None = None
        self.check: CheckResult | None = None
        self.localizability = None  # the fresh LocalizabilityReport (the report's tables), if any
        self.last_report: Path | None = None
        self.confirm = lambda text: ask(self, text)

        self.view = PlanView(title="Coverage: 8 sectors per point (grey missing, orange poor, green good)")
        self.cdf = CdfPlot("Leave-one-out error CDF")
        self.cdf.setMinimumHeight(120)
        self.completeness = QProgressBar(objectName="completeness")
        self.completeness.setRange(0, 1000)
        self.completeness.setFormat("%p % complete")
        self.summary = QLabel("no project", objectName="coverageSummary")
        self.summary.setWordWrap(True)
        self.gaps = QListWidget(objectName="gapList")
        self.gaps.setMinimumHeight(80)
        self.gaps.itemDoubleClicked.connect(self._gap_activated)
        self.acceptance = QLabel("", objectName="acceptanceLabel")
        self.acceptance.setWordWrap(True)
        self.acceptance.setMargin(4)
        side = QWidget()
        side_layout = QVBoxLayout(side)
        side_layout.addWidget(self.completeness)
        side_layout.addWidget(self.summary)
        side_layout.addWidget(self._targets_box())
        side_layout.addWidget(self.acceptance)
        side_layout.addWidget(QLabel("Gaps and poor captures, per point (double-click to capture)"))
        side_layout.addWidget(self.gaps, 2)
        side_layout.addWidget(self._check_box(), 3)
        scroll = vertical_scroll(side)
        scroll.setMinimumWidth(380)
        # The plan and the CDF share the left column, so both show on a 1280×720 screen.
        left = QSplitter(Qt.Orientation.Vertical)
        left.addWidget(self.view)
        left.addWidget(self.cdf)
        left.setSizes([620, 300])
        splitter = QSplitter(Qt.Orientation.Horizontal)
        splitter.addWidget(left)
        splitter.addWidget(scroll)
        splitter.setSizes([800, 480])
        QVBoxLayout(self).addWidget(splitter)

        self.runner.succeeded.connect(self._on_check)
        self.runner.failed.connect(lambda error: self.error("Localizability check", error))
        self._stale = True
        self.project.points_changed.connect(self.refresh)
        self.project.captures_changed.connect(self._captures_changed)
        self.project.changed.connect(self._project_changed)
        self._project_changed()

    def _targets_box(self) -> QGroupBox:
        settings = self.context.settings.value
        box = QGroupBox("Acceptance targets")
        row = QHBoxLayout(box)
        self.target_good = QSpinBox(objectName="targetGood", minimum=1, maximum=100, suffix=" % good")
        self.target_good.setValue(round(100 * settings.target_good_fraction))
        self.target_p90 = QDoubleSpinBox(
            objectName="targetP90", decimals=2, minimum=0.01, maximum=50.0, singleStep=0.05, suffix=" m"
        )
        self.target_p90.setValue(settings.target_p90_m)
        row.addWidget(QLabel("coverage ≥"))
        row.addWidget(self.target_good)
        row.addWidget(QLabel("LOO 90 % ≤"))
        row.addWidget(self.target_p90)
        self.target_good.valueChanged.connect(self._targets_changed)
        self.target_p90.valueChanged.connect(self._targets_changed)
        return box

    def _check_box(self) -> QGroupBox:
        check = QGroupBox("Localizability check (leave one point out, the survey's solver settings)")
        layout = QVBoxLayout(check)
        row = QHBoxLayout()
        self.method = QComboBox(objectName="checkMethod")
        self.method.addItems([PROJECT_METHOD, *METHODS])
        self.run_button = QPushButton("Run check (Ctrl+R)", objectName="runCheck")
        self.run_button.setShortcut("Ctrl+R")
        self.run_button.clicked.connect(self.run_check)
        # Fewer keypoints make the check faster on a large survey (and a little less accurate).
        self.max_features = QSpinBox(
            objectName="checkFeatures", minimum=0, maximum=8000, singleStep=100, suffix=" features"
        )
        self.max_features.setSpecialValueText("project features")
        row.addWidget(self.method)
        row.addWidget(self.max_features)
        row.addWidget(self.run_button)
        layout.addLayout(row)
        layout.addWidget(ProgressRow(self.runner))
        self.check_label = QLabel("not run yet", objectName="checkSummary")
        self.check_label.setWordWrap(True)
        layout.addWidget(self.check_label)
        buttons = QHBoxLayout()
        write = QPushButton("Write HTML report", objectName="writeReport")
        write.clicked.connect(self.write_report)
        self.open_report_button = QPushButton("Open report", objectName="openReport")
        self.open_report_button.setEnabled(False)
        self.open_report_button.clicked.connect(self.open_report)
        buttons.addWidget(write)
        buttons.addWidget(self.open_report_button)
        layout.addLayout(buttons)
        return check

    # -- state -----------------------------------------------------------------------------
    def _project_changed(self) -> None:
        """Nothing of the previous project stays on screen; the new one's last check comes back."""
        self.localizability = None
        self.last_report = None
        self.open_report_button.setEnabled(False)
        self.check = self.project.last_check()
        self._show_check()
        self.refresh()
        if self.project.path is not None and self.report_path().exists():
            self.last_report = self.report_path()
            self.open_report_button.setEnabled(True)

    def _captures_changed(self, _capture=None) -> None:
        # Recomputed when shown: while surveying, the Capture tab is in front.
        self._stale = True
        if self.isVisible():
            self.refresh()

    def showEvent(self, event) -> None:
        if self._stale:
            self.refresh()
        super().showEvent(event)

    def _targets_changed(self) -> None:
        settings = self.context.settings
        value = settings.value
        value.target_good_fraction = self.target_good.value() / 100.0
        value.target_p90_m = self.target_p90.value()
        try:
            settings.replace(value)
        except (UserInputError, OSError) as error:
            log.warning("targets not saved: %s", error)
        self._show_acceptance()

    def targets(self) -> Targets:
        """The operator's acceptance targets as set in the spin boxes (kept in the settings)."""
        return Targets(self.target_good.value() / 100.0, self.target_p90.value())

    def _show_acceptance(self) -> None:
        if self.coverage is None:
            self.acceptance.setText("")
            self.acceptance.setStyleSheet("")
            return
        text = acceptance_text(self.coverage, self.check, self.targets())
        self.acceptance.setText(text)
        failed = "FAIL" in text or "not run" in text
        self.acceptance.setStyleSheet(f"background: {'#ffb3b3' if failed else '#c8f0c8'}; color: black")

    # -- coverage ------------------------------------------------------------------------
    def refresh(self) -> None:
        """Recompute coverage of the open floor (cheap: no images are read)."""
        self._stale = False
        store = self.project.store
        self.view.clear_roses()
        self.view.set_points([])
        if store is None:
            self.coverage = None
            self.completeness.setValue(0)
            self.summary.setText("no project")
            self.gaps.clear()
            self._show_acceptance()
            return
        try:
            floor = floor_coverage(store, self.project.floor_id)
        except UserInputError as error:
            self.error("Coverage", error)
            return
        self.coverage = floor.report
        points = floor.points
        self.view.set_points(points, labels=True)
        states = {
            (label, h): state.value
            for label in self.coverage.points
            for h, state in zip(self.coverage.headings, self.coverage.rose(label), strict=True)
        }
        self.view.set_roses(states, points)
        if self.context.devices.building is not None:
            self.view.set_walls(self.context.devices.building.wall_segments())
        if points:
            xy = floor.plan.positions()[:, :2]
            lo, hi = xy.min(axis=0) - 0.8, xy.max(axis=0) + 0.8
            self.view.focus((lo[0], hi[0]), (lo[1], hi[1]))
        self.completeness.setValue(round(self.coverage.complete * 1000))
        self.summary.setText(self.coverage.summary())
        self._fill_gaps(self.coverage)
        self._show_acceptance()

    def _fill_gaps(self, coverage: CoverageReport) -> None:
        """One row per point that is not done: which headings are missing, which poor and why."""
        self.gaps.clear()
        for gaps in point_gaps(coverage):
            if gaps.done:
                continue
            item = QListWidgetItem(f"{gaps.label}: {gaps.text()}")
            first = gaps.missing[0] if gaps.missing else gaps.poor[0][0]  # missing shots first
            item.setData(Qt.ItemDataRole.UserRole, (gaps.label, first))
            if not gaps.missing:
                item.setForeground(Qt.GlobalColor.darkYellow)
            self.gaps.addItem(item)

    def _gap_activated(self, item: QListWidgetItem) -> None:
        label, heading = item.data(Qt.ItemDataRole.UserRole)
        self.request_capture.emit(label, int(heading))

    # -- localizability ------------------------------------------------------------------
    def overrides(self) -> dict:
        """What the operator chose over the survey's stored solver settings."""
        method = self.method.currentText()
        return {
            "method": None if method == PROJECT_METHOD else method,
            "max_features": self.max_features.value() or None,
        }

    def run_check(self) -> None:
        try:
            store = self.project.require()
            solver_params(store, **self.overrides())  # a bad stored setting is said before the worker
        except UserInputError as error:
            self.error("Localizability check", error)
            return
        if self.coverage is not None and self.coverage.complete < SPARSE_FRACTION:
            question = (
                f"The survey is only {100 * self.coverage.complete:.0f} % complete: the check would "
                "judge the references that are there, not the survey. Run it anyway?"
            )
            if not self.confirm(question):
                return
        self.runner.submit(
            run_check, Path(store.path), self.project.floor_id, self.overrides(), name="localizability check",
            cluster=self.context.settings.value.cluster,
        )

    def _on_check(self, outcome: tuple[CheckResult, LocalizabilityReport]) -> None:
        result, self.localizability = outcome
        self.check = result
        try:
            self.project.store_check(result)
        except (UserInputError, OSError) as error:
            log.warning("check result not stored: %s", error)
        self._show_check()
        log.info("localizability: %s", self.check_label.text())

    def _show_check(self) -> None:
        check = self.check
        if check is None:
            self.check_label.setText("not run yet")
            self.view.set_error_arrows(np.zeros((0, 2)), np.zeros((0, 2)))
            self.cdf.set_errors({})
            self._show_acceptance()
            return
        when = f" (stored {check.created_at[:16].replace('T', ' ')})" if check.created_at else ""
        self.check_label.setText(check.text() + when)
        ok = check.localized
        self.view.set_error_arrows(check.truths[ok, :2], check.estimates[ok, :2])
        e3, e2 = check.errors()
        self.cdf.set_errors({f"{check.method} 3D": e3, f"{check.method} 2D": e2})
        self._show_acceptance()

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
                coverage=self.coverage,
                localizability=self.localizability,
                plan_png=_png(self.view),
                cdf_png=_png(self.cdf) if self.check is not None else None,
                targets=self.targets(),
                p90_m=self.check.p90_3d_m() if self.check is not None else None,
            )
        except (UserInputError, OSError) as error:
            self.error("HTML report", error)
            return None
        log.info("wrote %s", path)
        self.last_report = path
        self.open_report_button.setEnabled(True)
        self.open_report_button.setToolTip(str(path))
        return path

    def open_report(self) -> None:
        """Show the last written report in the system's browser."""
        if self.last_report is None or not self.last_report.exists():
            self.error("Open report", "write the report first")
            return
        if not QDesktopServices.openUrl(QUrl.fromLocalFile(str(self.last_report))):
            self.error("Open report", f"no program opens {self.last_report}: open it in a browser")


def _png(widget: QWidget) -> bytes:
    """The widget as PNG bytes (for the report)."""
    from PySide6.QtCore import QBuffer, QByteArray, QIODevice

    data = QByteArray()
    buffer = QBuffer(data)
    buffer.open(QIODevice.OpenModeFlag.WriteOnly)
    widget.grab().save(buffer, "PNG")
    buffer.close()
    return bytes(data)
