"""Site & plan: the floor-plan image, its scale and axes, and the grid points to survey.

The tab edits a :class:`~surveyor.survey.plan.GridPlan` and a
:class:`~surveyor.survey.plan.FloorPlan` (pure, validated) and writes them through the
:class:`~surveyor.ui.project.ProjectModel`. Clicks on the plan mean what the chosen tool says:
select a point, add one, or set the scale / origin / +X axis of the plan image.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
from PySide6.QtCore import QAbstractTableModel, QModelIndex, Qt, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QAbstractItemView,
    QButtonGroup,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QSpinBox,
    QSplitter,
    QTableView,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from surveyor.errors import UserInputError
from surveyor.fileio import read_image
from surveyor.survey.plan import (
    CSV_COLUMNS,
    DENSE_SPACING_M,
    FloorPlan,
    GridPlan,
    GridPoint,
    axis_rotation,
    rectangular_block,
)
from surveyor.ui.context import AppContext
from surveyor.ui.messages import ask
from surveyor.ui.plan_view import PlanView
from surveyor.ui.references_editor import ReferencePlanesEditor
from surveyor.ui.tabs.base import Tab, vertical_scroll
from surveyor.ui.undo import AddPoints, EditPoint, MovePlan, PlacePlan, RemovePoints

log = logging.getLogger(__name__)

TOOLS = ("select", "add", "scale", "origin", "axis")


class PointTableModel(QAbstractTableModel):
    """The grid plan as an editable table (label, x, y, z in metres, kind)."""

    edit_requested = Signal(str, dict)  # label, {field: value}

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.points: list[GridPoint] = []

    def set_points(self, points) -> None:
        self.beginResetModel()
        self.points = list(points)
        self.endResetModel()

    def rowCount(self, parent=QModelIndex()) -> int:  # noqa: B008 (Qt signature)
        return 0 if parent.isValid() else len(self.points)

    def columnCount(self, parent=QModelIndex()) -> int:  # noqa: B008
        return len(CSV_COLUMNS)

    def headerData(self, section, orientation, role=Qt.ItemDataRole.DisplayRole):
        if role == Qt.ItemDataRole.DisplayRole and orientation == Qt.Orientation.Horizontal:
            name = CSV_COLUMNS[section]
            return f"{name} (m)" if name in ("x", "y", "z") else name
        return None

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        if not index.isValid():
            return None
        point = self.points[index.row()]
        name = CSV_COLUMNS[index.column()]
        value = getattr(point, name)
        if role == Qt.ItemDataRole.DisplayRole:
            return f"{value:.3f}" if isinstance(value, float) else value
        if role == Qt.ItemDataRole.EditRole:
            return value
        return None

    def flags(self, index):
        return super().flags(index) | Qt.ItemFlag.ItemIsEditable

    def setData(self, index, value, role=Qt.ItemDataRole.EditRole) -> bool:
        if role != Qt.ItemDataRole.EditRole or not index.isValid():
            return False
        name = CSV_COLUMNS[index.column()]
        self.edit_requested.emit(self.points[index.row()].label, {name: value})
        return True


class SiteTab(Tab):
    """Lay out the survey: plan image, scale, origin and axes, grid points, CSV."""

    def __init__(self, context: AppContext) -> None:
        super().__init__(context, "siteTab")
        self.project = context.project
        self.plan = GridPlan()
        self.plan_image: np.ndarray | None = None
        self.floor_plan: FloorPlan | None = None
        self.selected: str | None = None
        self._scale_clicks: list[np.ndarray] = []
        self.undo = context.undo
        #: Asked before a point is removed; tests replace it (``lambda text: True``).
        self.confirm = lambda text: ask(self, text)

        self.view = PlanView(title="Floor plan (click: per the tool on the right)")
        self.view.clicked.connect(self._on_plan_click)
        boxes = (self._image_box(), self._tool_box(), self._block_box())
        self.planes = ReferencePlanesEditor(self.project, lambda: context.devices.references, context.undo)
        self.planes.refused.connect(self.error)
        # The demo's walls and planes come with its devices.
        context.devices.started.connect(self.reload)
        context.devices.started.connect(self.planes.reload)
        self.lists = QTabWidget(objectName="siteLists")
        self.lists.addTab(self._points_page(), "Grid points")
        self.lists.addTab(self.planes, "Reference planes")
        self._lay_out(boxes)

        self.project.points_changed.connect(self.reload)
        self.runner.succeeded.connect(self._image_loaded)
        self.runner.failed.connect(lambda error: self.error("Plan image", error))
        self.reload()

    def _image_box(self) -> QGroupBox:
        """The floor plan image and its calibration."""
        image_box = QGroupBox("Floor plan image")
        image_layout = QGridLayout(image_box)
        load = QPushButton("Load plan image…")
        load.clicked.connect(self._load_image_dialog)
        self.scale_distance = QDoubleSpinBox(
            objectName="scaleDistance", decimals=3, minimum=0.01, maximum=1000.0, value=10.0, suffix=" m"
        )
        self.plan_info = QLabel("no plan image")
        self.plan_info.setWordWrap(True)
        image_layout.addWidget(load, 0, 0, 1, 2)
        image_layout.addWidget(QLabel("Scale distance between the two clicks"), 1, 0)
        image_layout.addWidget(self.scale_distance, 1, 1)
        image_layout.addWidget(self.plan_info, 2, 0, 1, 2)
        return image_box

    def _tool_box(self) -> QGroupBox:
        """What a click on the plan does."""
        tool_box = QGroupBox("Click on the plan to…")
        tool_layout = QGridLayout(tool_box)
        self.tools = QButtonGroup(self)
        labels = {
            "select": "Select point (S)",
            "add": "Add point (A)",
            "scale": "Scale: 2 clicks",
            "origin": "Set origin",
            "axis": "Point on +X axis",
        }
        for i, tool in enumerate(TOOLS):
            button = QPushButton(labels[tool], checkable=True, objectName=f"tool_{tool}")
            if tool in ("select", "add"):
                button.setShortcut(tool[0].upper())
            self.tools.addButton(button, i)
            tool_layout.addWidget(button, i // 2, i % 2)
        self.tools.button(0).setChecked(True)
        return tool_box

    def _block_box(self) -> QGroupBox:
        """A rectangular block of points, or the paper's."""
        block_box = QGroupBox("Add a rectangular block")
        block_form = QFormLayout(block_box)
        self.block_x = QDoubleSpinBox(objectName="blockX", decimals=3, minimum=-1e4, maximum=1e4, suffix=" m")
        self.block_y = QDoubleSpinBox(objectName="blockY", decimals=3, minimum=-1e4, maximum=1e4, suffix=" m")
        self.block_nx = QSpinBox(objectName="blockNx", minimum=1, maximum=200, value=8)
        self.block_ny = QSpinBox(objectName="blockNy", minimum=1, maximum=200, value=3)
        self.block_spacing = QDoubleSpinBox(
            objectName="blockSpacing",
            decimals=3,
            minimum=0.05,
            maximum=100.0,
            value=DENSE_SPACING_M,
            suffix=" m",
        )
        self.block_prefix = QLabel("labels P01, P02, … (or a…x for the paper block)")
        origin_row = QHBoxLayout()
        origin_row.addWidget(self.block_x)
        origin_row.addWidget(self.block_y)
        count_row = QHBoxLayout()
        count_row.addWidget(self.block_nx, 1)
        count_row.addWidget(QLabel("×"), 0)
        count_row.addWidget(self.block_ny, 1)
        block_form.addRow("First point x, y", origin_row)
        block_form.addRow("Points along x × y", count_row)
        block_form.addRow("Spacing", self.block_spacing)
        add_block = QPushButton("Add block", objectName="addBlock")
        add_block.clicked.connect(self.add_block)
        self.add_paper = QPushButton("Add the paper's 24-point block (a…x)", objectName="addPaperBlock")
        self.add_paper.clicked.connect(self.add_paper_block)
        block_form.addRow(add_block)
        block_form.addRow(self.add_paper)
        return block_box

    def _points_page(self) -> QWidget:
        """The grid-point table with remove and CSV import / export."""
        self.table_model = PointTableModel(self)
        self.table_model.edit_requested.connect(self.edit_point)
        self.table = QTableView(objectName="pointTable")
        self.table.setModel(self.table_model)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.table.verticalHeader().setVisible(False)
        # The highlighted row is the selection, however it got there (click, arrow keys, Tab).
        self.table.selectionModel().currentRowChanged.connect(self._row_changed)
        csv_row = QHBoxLayout()
        import_csv = QPushButton("Import CSV…")
        import_csv.clicked.connect(self._import_dialog)
        export_csv = QPushButton("Export CSV…")
        export_csv.clicked.connect(self._export_dialog)
        remove_point = QPushButton("Remove point (Del)", objectName="removePoint")
        delete = QShortcut(QKeySequence(Qt.Key.Key_Delete), self)
        delete.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
        delete.activated.connect(self.remove_selected)
        remove_point.clicked.connect(self.remove_selected)
        csv_row.addWidget(remove_point)
        csv_row.addWidget(import_csv)
        csv_row.addWidget(export_csv)
        self.count_label = QLabel("0 points", objectName="pointCount")
        points_page = QWidget()
        points_layout = QVBoxLayout(points_page)
        points_layout.setContentsMargins(0, 0, 0, 0)
        points_layout.addWidget(self.count_label)
        points_layout.addWidget(self.table, 1)
        points_layout.addLayout(csv_row)
        return points_page

    def _lay_out(self, panels: tuple[QWidget, ...]) -> None:
        """The layout boxes scroll on a small screen; the point table keeps the rest of the height."""
        boxes = QWidget()
        boxes_layout = QVBoxLayout(boxes)
        boxes_layout.setContentsMargins(0, 0, 0, 0)
        for widget in panels:
            boxes_layout.addWidget(widget)
        scroll = vertical_scroll(boxes)
        scroll.setMinimumHeight(120)
        side = QSplitter(Qt.Orientation.Vertical)
        side.addWidget(scroll)
        side.addWidget(self.lists)
        side.setSizes([330, 400])
        splitter = QSplitter(Qt.Orientation.Horizontal)
        splitter.addWidget(self.view)
        splitter.addWidget(side)
        splitter.setStretchFactor(0, 3)
        splitter.setStretchFactor(1, 1)
        splitter.setSizes([900, 420])
        layout = QVBoxLayout(self)
        layout.addWidget(splitter)

    # -- model sync ----------------------------------------------------------------------
    def reload(self) -> None:
        """Re-read points and plan image from the project."""
        self.plan = self.project.grid_plan()
        self.plan_image, self.floor_plan = self.project.floor_plan()
        self._redraw()

    def _redraw(self) -> None:
        points = self.plan.points
        self.table_model.set_points(points)
        self.count_label.setText(f"{len(points)} points · {len(points) * 8} views to capture")
        self.view.set_points(points)
        self._show_image()
        building = self.context.devices.building
        if building is not None:
            self.view.set_walls(building.wall_segments())
        selected = self.plan.get(self.selected) if self.selected in self.plan else None
        self.view.set_selected(selected)

    def _show_image(self) -> None:
        if self.plan_image is None:
            self.plan_info.setText("no plan image (the grid is drawn in metres anyway)")
            self.view.set_plan_image(None)
            return
        rgb = cv2.cvtColor(self.plan_image, cv2.COLOR_BGR2RGB)
        plan = self.floor_plan or self._uncalibrated()
        self.view.set_plan_image(rgb, plan.pixel_to_world)
        if self.floor_plan is None:
            self.plan_info.setText(
                "not scaled yet: pick “Scale: 2 clicks”, click both ends of a known distance"
            )
        else:
            d = self.floor_plan.to_dict()
            self.plan_info.setText(
                f"{d['scale_px_per_m']:.1f} px/m · origin at pixel "
                f"({d['origin_px'][0]:.0f}, {d['origin_px'][1]:.0f}) · "
                f"+X at {d['rotation_deg']:.1f}°"
            )

    def _uncalibrated(self) -> FloorPlan:
        """Until scaled, show the image at 100 px per metre with its bottom-left corner at (0, 0)."""
        h, w = self.plan_image.shape[:2]
        return FloorPlan((w, h), 100.0, (0.0, float(h)))

    # -- clicks ----------------------------------------------------------------------------
    def tool(self) -> str:
        return TOOLS[max(self.tools.checkedId(), 0)]

    def set_tool(self, tool: str) -> None:
        self.tools.button(TOOLS.index(tool)).setChecked(True)

    def _on_plan_click(self, x: float, y: float) -> None:
        try:
            self._apply_click(self.tool(), x, y)
        except UserInputError as error:
            self.error("Plan", error)

    def _apply_click(self, tool: str, x: float, y: float) -> None:
        if tool == "select":
            point = self.plan.nearest(x, y, max_distance_m=1.0)
            self.select(point.label if point else None)
        elif tool == "add":
            point = GridPlan(self.plan.points).add_at(x, y)  # validated label / coordinates first
            self.project.add_points([point])
            self.undo.push(AddPoints(self.project, [point], self.error))
            self.select(point.label)
        else:
            if self.plan_image is None:
                raise UserInputError("load a plan image first")
            current = self.floor_plan or self._uncalibrated()
            uv = current.world_to_pixel((x, y))
            self._calibrate_click(tool, uv, current)

    def _calibrate_click(self, tool: str, uv: np.ndarray, current: FloorPlan) -> None:
        if tool == "scale":
            self._scale_clicks.append(uv)
            if len(self._scale_clicks) < 2:
                self.plan_info.setText("scale: now click the other end of the known distance")
                return
            p1, p2 = self._scale_clicks
            self._scale_clicks = []
            self.set_tool("select")  # done: the next click selects again
            new = FloorPlan.from_clicks(
                current.image_size, p1, p2, self.scale_distance.value(), origin_px=current.origin_px
            )
            new = FloorPlan(
                new.image_size, new.scale_px_per_m, new.origin_px, current.rotation_rad, current.mirror
            )
        elif tool == "origin":
            self.set_tool("select")
            new = FloorPlan(
                current.image_size,
                current.scale_px_per_m,
                (float(uv[0]), float(uv[1])),
                current.rotation_rad,
                current.mirror,
            )
        else:  # axis
            self.set_tool("select")
            rotation = axis_rotation(current.origin_px, uv)
            new = FloorPlan(
                current.image_size, current.scale_px_per_m, current.origin_px, rotation, current.mirror
            )
        text = {"scale": "scale the plan", "origin": "set the plan origin"}.get(tool, "set the +X axis")
        self.project.set_floor_placement(new)  # the stored image stays: no re-encoding per click
        self.undo.push(MovePlan(self.project, current, new, text, self.error))

    def _place(self, image: np.ndarray, plan: FloorPlan, text: str) -> None:
        """Store the plan image and its placement, undoably."""
        before = (
            self.plan_image,
            self.floor_plan or (self._uncalibrated() if self.plan_image is not None else None),
        )
        self.project.set_floor_plan(image, plan)
        self.undo.push(PlacePlan(self.project, before, (image, plan), text, self.error))

    def _row_changed(self, current: QModelIndex, _previous: QModelIndex) -> None:
        if current.isValid() and current.row() < len(self.table_model.points):
            self.select(self.table_model.points[current.row()].label)

    def select(self, label: str | None) -> None:
        self.selected = label
        point = self.plan.get(label) if label in self.plan else None
        self.view.set_selected(point)

    # -- actions ---------------------------------------------------------------------------
    def add_block(self) -> None:
        try:
            start = len(self.plan) + 1
            from surveyor.survey.plan import make_labels

            labels = make_labels(self.block_nx.value() * self.block_ny.value(), prefix="P", start=start)
            points = rectangular_block(
                (self.block_x.value(), self.block_y.value()),
                self.block_nx.value(),
                self.block_ny.value(),
                self.block_spacing.value(),
                labels=labels,
            )
            self._add(points)
        except UserInputError as error:
            self.error("Add block", error)

    def add_paper_block(self) -> None:
        """The paper's 24-point 0.6 m block; in the virtual building at its place in the hall."""
        try:
            from surveyor.sim.building import VirtualBuilding

            self._add(VirtualBuilding.dense_block())
        except UserInputError as error:
            self.error("Add block", error)

    def _add(self, points) -> None:
        GridPlan(self.plan.points).extend(points)  # all labels free?  raises before writing
        self.project.add_points(points)
        self.undo.push(AddPoints(self.project, list(points), self.error))
        log.info("added %d grid points", len(points))

    def edit_point(self, label: str, changes: dict) -> None:
        before = self.plan.get(label)
        try:
            self.project.update_point(label, **changes)
        except UserInputError as error:
            self.error("Edit point", error)
            self.reload()
            return
        after = self.plan.get(changes.get("label", label))
        self.undo.push(EditPoint(self.project, before, after, self.error))

    def remove_selected(self) -> None:
        """Remove the highlighted point, after asking (refused, with the reason, while it has
        captures); Edit ▸ Undo brings it back."""
        label = self.selected
        if label is None or label not in self.plan:
            self.error("Remove point", "select a point first (tool Select, or highlight its row)")
            return
        point = self.plan.get(label)
        if not self.confirm(
            f"Remove grid point {label} at ({point.x:.3f}, {point.y:.3f}) m? (Ctrl+Z undoes it)"
        ):
            return
        try:
            self.project.remove_point(label)
        except UserInputError as error:
            self.error("Remove point", error)
            return
        self.undo.push(RemovePoints(self.project, [point], self.error))
        log.info("removed grid point %s", label)
        self.selected = None

    def import_csv(self, path: Path) -> None:
        try:
            self._add(GridPlan.load_csv(path).points)
        except UserInputError as error:
            self.error("Import CSV", error)

    def export_csv(self, path: Path) -> None:
        try:
            self.plan.save_csv(path)
            log.info("wrote %s", path)
        except OSError as error:
            self.error("Export CSV", error)

    def load_image(self, path: Path) -> None:
        """Decode the plan image on the tab's worker (a large scan takes a while), then store it."""
        try:
            self.project.require()
        except UserInputError as error:
            self.error("Plan image", error)
            return
        self.runner.submit(_read_plan_image, Path(path), name="loading the plan image")

    def _image_loaded(self, image: np.ndarray) -> None:
        try:
            h, w = image.shape[:2]
            self._place(image, FloorPlan((w, h), 100.0, (0.0, float(h))), "load the plan image")
        except UserInputError as error:
            self.error("Plan image", error)

    def _load_image_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self, "Floor plan image", "", "Images (*.png *.jpg *.jpeg *.bmp)"
        )
        if path:
            self.load_image(Path(path))

    def _import_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Import grid points", "", "CSV (*.csv)")
        if path:
            self.import_csv(Path(path))

    def _export_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export grid points", "grid.csv", "CSV (*.csv)")
        if path:
            self.export_csv(Path(path))


def _read_plan_image(path: Path, progress=None) -> np.ndarray:
    """The worker's job: decode a plan image (BGR)."""
    return read_image(path)
