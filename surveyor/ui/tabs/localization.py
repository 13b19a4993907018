"""Localization: localize query images against the project's references, one or a whole batch.

The tab's model is :class:`LocalizationModel` (parameters, queries, the last results); the
localizer is built and run on the tab's worker by the pure jobs in :mod:`surveyor.ui.jobs`.
"""

from __future__ import annotations

import contextlib
import csv
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QSize, Qt
from PySide6.QtGui import QIcon
from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSpinBox,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from surveyor.errors import UserInputError
from surveyor.geometry.features import DETECTORS
from surveyor.geometry.methods import DEFAULT_METHOD, METHODS
from surveyor.geometry.pipeline import LocalizerParams
from surveyor.geometry.relpose import ESTIMATORS
from surveyor.survey.evaluation import collect, position_errors
from surveyor.ui import jobs
from surveyor.ui.context import AppContext
from surveyor.ui.images import thumbnail_pixmap, to_pixmap
from surveyor.ui.plan_view import PlanView
from surveyor.ui.plots import METHOD_COLOURS, CdfPlot, SideView
from surveyor.ui.settings import format_length
from surveyor.ui.tabs.base import ProgressRow, Tab
from surveyor.workflows.localize import Query, read_query_csv, read_query_folder, read_query_images
from surveyor.workflows.settings import solver_params

log = logging.getLogger(__name__)

ALL_METHODS = "all methods"
THUMB = QSize(128, 96)


def _plan_segments(origins: np.ndarray, directions: np.ndarray, length_m: float) -> np.ndarray:
    """``(2N, 2)`` plan end points of rays (``origins``, ``directions``: ``(N, 3)`` metres) of
    ``length_m`` along their floor-projected directions, as :meth:`PlanView.set_lines` draws them."""
    xy = np.asarray(directions, dtype=np.float64).reshape(-1, 3)[:, :2]
    norms = np.linalg.norm(xy, axis=1, keepdims=True)
    unit = np.divide(xy, norms, out=np.zeros_like(xy), where=norms > 1e-12)
    start = np.asarray(origins, dtype=np.float64).reshape(-1, 3)[:, :2]
    out = np.empty((2 * len(start), 2))
    out[0::2], out[1::2] = start, start + length_m * unit
    return out


@dataclass
class LocalizationModel:
    """What the tab shows: the parameters, the queries and the results (pure state)."""

    params: LocalizerParams = field(default_factory=LocalizerParams)
    methods: tuple[str, ...] = (DEFAULT_METHOD,)
    queries: list[Query] = field(default_factory=list)
    results: list[dict] = field(default_factory=list)  # per query: {method: LocalizationResult}
    localizer: object | None = None
    localizer_key: tuple | None = None  # (params, reference count) the localizer was built for

    def evaluation(self):
        """An :class:`~surveyor.survey.evaluation.Evaluation` of the queries that have a truth."""
        rows = [(q, r) for q, r in zip(self.queries, self.results, strict=False) if q.truth is not None]
        if not rows:
            return None
        return collect(
            [q.name for q, _ in rows], [q.truth for q, _ in rows], [r for _, r in rows], self.params.method
        )


class LocalizationTab(Tab):
    """Query images → retrieved references, lines, estimate, timings; batch CDF and table."""

    def __init__(self, context: AppContext) -> None:
        super().__init__(context, "localizationTab")
        self.model = LocalizationModel()
        self._pending: str | None = None  # what runs after the localizer is built

        self.result_label = QLabel("no result yet", objectName="resultLabel")
        self.result_label.setWordWrap(True)
        self.result_label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.thumbs = QListWidget(objectName="retrievedList")
        self.thumbs.setViewMode(QListWidget.ViewMode.IconMode)
        self.thumbs.setIconSize(THUMB)
        self.thumbs.setFlow(QListWidget.Flow.LeftToRight)
        self.thumbs.setWrapping(False)
        self.thumbs.setFixedHeight(THUMB.height() + 48)
        left = QWidget()
        left_layout = QVBoxLayout(left)
        left_layout.addWidget(self._inputs_box(), 1)
        left_layout.addWidget(self._solver_box())
        left_layout.addWidget(QLabel("Result"))
        left_layout.addWidget(self.result_label)
        self.view = PlanView(
            title="★ estimate (○ uncertainty) · ■ references · lines (solid: used) · × truth"
        )
        # PlanView draws every line dashed; the used ones are drawn again, solid, right beneath
        # (same pen colour), so they read as solid and the unused stay dashed.
        self.used_lines = pg.PlotDataItem(pen=pg.mkPen("#8040c0", width=2.5), connect="pairs")
        self.used_lines.setZValue(-1)
        self.view.addItem(self.used_lines)
        self.side = SideView()
        self.cdf = CdfPlot("Batch: error CDF per method (solid 3D, dashed 2D)")
        self.table = QTableWidget(objectName="methodTable")
        self.table.setColumnCount(8)
        self.table.setHorizontalHeaderLabels(
            [
                "method",
                "n",
                "fail",
                "mean 3D (m)",
                "median 3D (m)",
                "90 % 3D (m)",
                "median 2D (m)",
                "ms/query",
            ]
        )
        self.table.verticalHeader().setVisible(False)
        self.views = QTabWidget(objectName="localizationViews")
        single = QWidget()
        single_layout = QVBoxLayout(single)
        single_split = QSplitter(Qt.Orientation.Horizontal)
        single_split.addWidget(self.view)
        single_split.addWidget(self.side)
        single_split.setSizes([600, 400])
        single_layout.addWidget(single_split, 1)
        single_layout.addWidget(QLabel("Retrieved references (inliers)"))
        single_layout.addWidget(self.thumbs)
        self.views.addTab(single, "Query")
        self.views.addTab(self._batch_page(), "Batch")

        splitter = QSplitter(Qt.Orientation.Horizontal)
        splitter.addWidget(left)
        splitter.addWidget(self.views)
        splitter.setSizes([380, 1000])
        QVBoxLayout(self).addWidget(splitter)

        self.runner.succeeded.connect(self._on_result)
        self.runner.failed.connect(lambda error: self.error("Localization", error))
        context.project.captures_changed.connect(self._invalidate)
        context.project.changed.connect(self._project_changed)

    def _inputs_box(self) -> QGroupBox:
        """Where the queries come from, and their list."""
        inputs = QGroupBox("Queries")
        inputs_layout = QVBoxLayout(inputs)
        buttons = QHBoxLayout()
        for text, slot in (
            ("Images…", self._open_images),
            ("Folder…", self._open_folder),
            ("CSV with truth…", self._open_csv),
            ("Live camera", self.grab_live),
        ):
            button = QPushButton(text)
            button.clicked.connect(slot)
            buttons.addWidget(button)
        inputs_layout.addLayout(buttons)
        self.query_list = QListWidget(objectName="queryList")
        self.query_list.currentRowChanged.connect(self.show_result)
        inputs_layout.addWidget(self.query_list)

        return inputs

    def _solver_box(self) -> QGroupBox:
        """The solver controls (they start at the survey's stored settings) and *Localize*."""
        params = QGroupBox("Solver")
        form = QFormLayout(params)
        self.method = QComboBox(objectName="method")
        self.method.addItems([*METHODS, ALL_METHODS])
        self.method.setCurrentText(DEFAULT_METHOD)
        self.k = QSpinBox(objectName="k", minimum=1, maximum=20, value=3)
        self.threshold = QDoubleSpinBox(
            objectName="threshold", decimals=2, minimum=0.01, maximum=10.0, value=0.3, suffix=" m"
        )
        self.features = QComboBox(objectName="features")
        self.features.addItems(list(DETECTORS))
        self.pose = QComboBox(objectName="pose")
        self.pose.addItems(list(ESTIMATORS))
        form.addRow("Method", self.method)
        form.addRow("k (references)", self.k)
        form.addRow("tds threshold", self.threshold)
        form.addRow("Features (pose)", self.features)
        form.addRow("Pose estimator", self.pose)
        self.run_button = QPushButton("Localize all queries (Ctrl+L)", objectName="localizeButton")
        self.run_button.setShortcut("Ctrl+L")
        self.run_button.clicked.connect(self.localize)
        form.addRow(self.run_button)
        self.prepare_button = QPushButton("Prepare for users", objectName="prepareButton")
        self.prepare_button.setToolTip(
            "Make now and keep in the project file what a first query would wait for: features, "
            "retrieval index, uncertainty calibration, reference structures (surveyor prepare)"
        )
        self.prepare_button.clicked.connect(self.prepare)
        form.addRow(self.prepare_button)
        self.progress_row = ProgressRow(self.runner)
        form.addRow(self.progress_row)

        return params

    def _batch_page(self) -> QWidget:
        """The batch CDF, the method table and the exports."""
        batch = QWidget()
        batch_layout = QVBoxLayout(batch)
        batch_layout.addWidget(self.cdf, 2)
        batch_layout.addWidget(self.table, 1)
        export = QHBoxLayout()
        for text, slot in (
            ("Export CSV…", self._export_csv_dialog),
            ("Export PNG…", self._export_png_dialog),
        ):
            button = QPushButton(text)
            button.clicked.connect(slot)
            export.addWidget(button)
        export.addStretch(1)
        batch_layout.addLayout(export)
        return batch

    # -- parameters ----------------------------------------------------------------------
    def overrides(self) -> dict:
        """The solver controls, over the survey's stored settings (they start at those)."""
        method = self.method.currentText()
        return {
            "method": None if method == ALL_METHODS else method,
            "k": self.k.value(),
            "threshold_m": self.threshold.value(),
            "features": self.features.currentText(),
            "pose": self.pose.currentText(),
        }

    def params(self) -> LocalizerParams:
        """The parameters the localizer runs with: the survey's stored settings, then the controls."""
        store = self.context.project.store
        if store is None:
            method = self.overrides()["method"] or DEFAULT_METHOD
            return replace(LocalizerParams(), **{**self.overrides(), "method": method}).validated()
        return solver_params(store, **self.overrides())

    def _show_stored_settings(self) -> None:
        """Set the controls to the open survey's stored solver settings (what the CLI uses)."""
        store = self.context.project.store
        try:
            params = solver_params(store) if store is not None else LocalizerParams()
        except UserInputError as error:
            self.error("Solver settings", error)
            return
        self.method.setCurrentText(params.method)
        self.k.setValue(params.k)
        self.threshold.setValue(params.threshold_m)
        self.features.setCurrentText(params.features)
        self.pose.setCurrentText(params.pose)

    def methods(self) -> tuple[str, ...]:
        method = self.method.currentText()
        return tuple(METHODS) if method == ALL_METHODS else (method,)

    def _invalidate(self, _capture=None) -> None:
        self.model.localizer = None
        self.model.localizer_key = None

    def _project_changed(self) -> None:
        """Nothing of the previous project stays on screen: queries, results, drawings, tables."""
        self._invalidate()
        self._show_stored_settings()
        self.set_queries([])
        self.result_label.setText("no result yet")
        self.thumbs.clear()
        self.view.clear_results()
        self.used_lines.clear()
        self.side.set_scene(np.zeros((0, 3)), np.zeros((0, 3)), None, None)
        self.show_batch()

    # -- queries ---------------------------------------------------------------------------
    def set_queries(self, queries: list[Query]) -> None:
        self.model.queries = list(queries)
        self.model.results = []
        self.query_list.clear()
        for query in queries:
            item = QListWidgetItem(QIcon(to_pixmap(query.image, THUMB)), query.name)
            self.query_list.addItem(item)
        self.query_list.setIconSize(QSize(64, 48))
        self.result_label.setText(f"{len(queries)} queries loaded — press Localize")

    def _load(self, loader, *args) -> None:
        try:
            self.set_queries(loader(*args))
        except UserInputError as error:
            self.error("Open queries", error)

    def _open_images(self) -> None:
        paths, _ = QFileDialog.getOpenFileNames(self, "Query images", "", "Images (*.png *.jpg *.jpeg *.bmp)")
        if paths:
            self._load(read_query_images, [Path(p) for p in paths])

    def _open_folder(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Folder of query images")
        if folder:
            self._load(read_query_folder, Path(folder))

    def _open_csv(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self, "Queries with ground truth", "", "CSV (image,x,y,z) (*.csv)"
        )
        if path:
            self._load(read_query_csv, Path(path))

    def grab_live(self) -> None:
        """Use the current live camera frame (the Capture tab's preview) as a query."""
        frame = self.context.devices.last_frame
        if frame is None:
            self.error("Live camera", "no live frame yet: the camera is not streaming")
            return
        prior = self.context.devices.last_attitude
        self.set_queries(
            [*self.model.queries, Query(f"live_{len(self.model.queries) + 1}.png", frame, None, prior)]
        )

    # -- running ---------------------------------------------------------------------------
    def localize(self) -> None:
        """Build the localizer if needed (in the background), then localize every query."""
        try:
            params = self.params()
            if not self.model.queries:
                raise UserInputError("open query images first (or a CSV with ground truth)")
            path = self.context.project.require().path
        except UserInputError as error:
            self.error("Localization", error)
            return
        key = (params, len(self.context.project.captures("reference")))
        if self.model.localizer is None or self.model.localizer_key != key:
            self._pending = "localize"
            self.model.localizer_key = key
            self.model.params = params
            self.runner.submit(
                jobs.build_localizer, Path(path), name="loading references", **self.overrides()
            )
            return
        self._run_queries()

    def prepare(self) -> None:
        """``surveyor prepare`` on the project, in the background (the summary goes to the result)."""
        try:
            self.params()
            path = self.context.project.require().path
        except UserInputError as error:
            self.error("Prepare for users", error)
            return
        self._pending = "prepare"
        self.runner.submit(jobs.prepare, Path(path), name="preparing for users", **self.overrides())

    def _run_queries(self) -> None:
        self._pending = "results"
        self.runner.submit(
            jobs.localize_queries,
            self.model.localizer,
            list(self.model.queries),
            self.methods(),
            name="localizing",
        )

    def _on_result(self, result) -> None:
        if self._pending == "prepare":
            self.model.localizer = None  # the next localization loads what is now in the file
            self.result_label.setText(
                f"Prepared for users: {result.n_references} references, {result.structures_computed} "
                f"reference structures made now, {result.structures_known} kept in the file"
            )
            return
        if self._pending == "localize":
            self.model.localizer = result
            self._run_queries()
            return
        self.model.results = [query.results for query in result]
        self.show_batch()
        row = max(self.query_list.currentRow(), 0)
        self.query_list.setCurrentRow(row)
        self.show_result(row)

    # -- showing ---------------------------------------------------------------------------
    def current_result(self, row: int | None = None):
        """The shown query's result for the chosen method (or the default method)."""
        row = self.query_list.currentRow() if row is None else row
        if not 0 <= row < len(self.model.results):
            return None
        per_method = self.model.results[row]
        return per_method.get(self.model.params.method) or next(iter(per_method.values()))

    def show_result(self, row: int) -> None:
        result = self.current_result(row)
        if result is None:
            return
        query = self.model.queries[row]
        unit = self.context.settings.value.length_unit
        if result.ok:
            p = result.position
            text = (
                f"<b>{result.query}</b>: x = {format_length(p[0], unit)}, y = {format_length(p[1], unit)}, "
                f"z = {format_length(p[2], unit)}<br>"
                f"method {result.method} (used {result.method_used})"
            )
            if math.isfinite(result.residual_m):
                text += f", line residual {result.residual_m:.3f} m"
            if math.isfinite(result.uncertainty_m):
                text += f", uncertainty {result.uncertainty_m:.2f} m (the circle on the plan)"
            if query.truth is not None:
                e3, e2 = position_errors(p, query.truth)
                text += f"<br>error {e3[0]:.3f} m (3D), {e2[0]:.3f} m (2D)"
        else:
            text = f"<b>{result.query}</b>: not localized — {result.error}"
        timings = " · ".join(f"{k} {v:.0f} ms" for k, v in result.timings_ms.items())
        self.result_label.setText(f"{text}<br>timings: {timings}")
        self._draw(result, query)

    def _draw(self, result, query) -> None:
        # Every retrieved reference is drawn; a ray only where its pair has a pose (the solver's
        # PairLine): fused leaves the pairs unposed when its PnP structures agree.
        rays = {line.ref_id: line for line in result.lines}
        origins = np.array([r.position for r in result.retrieved], dtype=np.float64).reshape(-1, 3)
        directions = np.array([rays[r.id].direction if r.id in rays else np.zeros(3)
                               for r in result.retrieved], dtype=np.float64).reshape(-1, 3)
        used = np.array([r.id in rays and bool(rays[r.id].used) for r in result.retrieved], dtype=bool)
        estimate = None if result.position is None else np.asarray(result.position, dtype=np.float64)
        # Long enough to pass the estimate, so a line's miss (its residual) shows.
        length = (
            1.2 * float(np.max(np.linalg.norm(estimate[:2] - origins[:, :2], axis=1)))
            if len(origins) and estimate is not None
            else 1.0
        )
        length = max(length, 0.1)
        self.view.set_lines(origins[:, :2], directions[:, :2], length_m=length)
        self.used_lines.setData(*_plan_segments(origins[used], directions[used], length).T)
        per_method = self.model.results[self.query_list.currentRow()] if self.model.results else {}
        estimates = {m: r.position for m, r in per_method.items() if r.ok}
        self.view.set_estimates(estimates, METHOD_COLOURS, None if query.truth is None else query.truth)
        self.view.set_uncertainty(estimate, result.uncertainty_m if estimate is not None else None)
        self.side.set_scene(origins, directions, estimate, query.truth, length_m=length)
        self._fit(origins, estimate, query.truth)
        self.thumbs.clear()
        store = self.context.project.store
        for ref in result.retrieved:
            icon = QIcon()
            if store is not None and isinstance(ref.id, int):
                with contextlib.suppress(KeyError):  # a reference deleted since: no thumbnail
                    icon = QIcon(thumbnail_pixmap(store, ref.id, THUMB))
            mark = "" if ref.used else " (not used)"
            self.thumbs.addItem(QListWidgetItem(icon, f"{ref.name}\n{ref.inliers} inliers{mark}"))

    def _fit(self, refs, estimate, truth) -> None:
        pts = [refs[:, :2]] + [np.asarray(p)[:2].reshape(1, 2) for p in (estimate, truth) if p is not None]
        xy = np.vstack(pts) if pts else np.zeros((0, 2))
        if len(xy):
            lo, hi = xy.min(axis=0) - 1.0, xy.max(axis=0) + 1.0
            self.view.focus((lo[0], hi[0]), (lo[1], hi[1]))

    def show_batch(self) -> None:
        evaluation = self.model.evaluation()
        if evaluation is None:
            self.table.setRowCount(0)
            self.cdf.set_errors({})
            return
        summaries = evaluation.summaries()
        errors = {}
        for method in evaluation.estimates:
            e3, e2 = evaluation.errors(method)
            errors[f"{method} 3D"] = e3
            errors[f"{method} 2D"] = e2
        self.cdf.set_errors(errors)
        self.table.setRowCount(len(summaries))
        for row, (method, s) in enumerate(summaries.items()):
            values = [method, s.n, s.failures, s.mean_3d, s.median_3d, s.p90_3d, s.median_2d, s.mean_ms]
            for col, value in enumerate(values):
                text = (
                    f"{value:.3f}"
                    if isinstance(value, float) and col < 7
                    else (f"{value:.0f}" if isinstance(value, float) else str(value))
                )
                if isinstance(value, float) and not math.isfinite(value):
                    text = "–"
                self.table.setItem(row, col, QTableWidgetItem(text))
        self.table.resizeColumnsToContents()

    # -- export ----------------------------------------------------------------------------
    def export_csv(self, path: Path) -> None:
        """Per query and method: estimate, truth and errors (metres), total time (ms)."""
        with open(path, "w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(
                [
                    "query",
                    "method",
                    "x",
                    "y",
                    "z",
                    "truth_x",
                    "truth_y",
                    "truth_z",
                    "error_3d_m",
                    "error_2d_m",
                    "total_ms",
                    "error",
                ]
            )
            for query, per_method in zip(self.model.queries, self.model.results, strict=False):
                for method, r in per_method.items():
                    p = r.position if r.ok else [math.nan] * 3
                    t = query.truth if query.truth is not None else [math.nan] * 3
                    e3, e2 = position_errors(p, t)
                    writer.writerow(
                        [
                            query.name,
                            method,
                            *map(float, p),
                            *map(float, t),
                            e3[0],
                            e2[0],
                            r.timings_ms.get("total", math.nan),
                            r.error or "",
                        ]
                    )
        log.info("wrote %s", path)

    def export_png(self, path: Path) -> None:
        self.cdf.grab().save(str(path))
        log.info("wrote %s", path)

    def _export_csv_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export results", "localization.csv", "CSV (*.csv)")
        if path:
            self.export_csv(Path(path))

    def _export_png_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export CDF plot", "localization_cdf.png", "PNG (*.png)")
        if path:
            self.export_png(Path(path))
