"""A small editor for a floor's reference planes: the walls (at a known x or y) and the floor the
rangefinder measures to, stored in the project file.

The table is a thin view of :class:`~surveyor.survey.position.FloorReferences`: every edit builds
a new one (validated: names unique, axes x/y/z, finite coordinates, extents min < max) and
writes it through the :class:`~surveyor.ui.project.ProjectModel`; a refused edit shows why and
the table goes back to what is stored.
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import Signal
from PySide6.QtGui import QUndoStack
from PySide6.QtWidgets import (
    QAbstractItemView,
    QHBoxLayout,
    QHeaderView,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from surveyor.errors import UserInputError
from surveyor.survey.position import FloorReferences, ReferencePlane
from surveyor.ui.context import ProjectService
from surveyor.ui.undo import SetReferences

COLUMNS = ("name", "axis", "at (m)", "from (m)", "to (m)")


def _number(text: str, what: str) -> float:
    try:
        return float(text.replace(",", "."))
    except ValueError:
        raise UserInputError(f"{what}: {text!r} is not a number of metres") from None


def planes_from_rows(rows: list[list[str]]) -> FloorReferences:
    """``FloorReferences`` from the table's text rows ``[name, axis, at, from, to]``
    (``from``/``to`` empty: the wall reaches everywhere). Raises :class:`UserInputError`."""
    planes = []
    for name, axis, at, lo, hi in rows:
        label = f"plane {name.strip() or '?'}"
        extent = None
        if lo.strip() or hi.strip():
            extent = (_number(lo, f"{label} from"), _number(hi, f"{label} to"))
        planes.append(ReferencePlane(name.strip(), axis.strip().lower(), _number(at, f"{label} at"), extent))
    return FloorReferences(planes)


def planes_to_rows(references: FloorReferences) -> list[list[str]]:
    rows = []
    for p in references.planes.values():
        lo, hi = ("", "") if p.extent_m is None else (f"{p.extent_m[0]:g}", f"{p.extent_m[1]:g}")
        rows.append([p.name, p.axis, f"{p.coordinate_m:g}", lo, hi])
    return rows


class ReferencePlanesEditor(QWidget):
    """Edit the floor's reference planes; ``project`` is the window's ``ProjectModel``.

    ``default()`` (e.g. the virtual building's planes in the demo, known once the devices are
    open) is shown while the project stores none of its own.
    """

    #: A refused edit: (title, message) for the tab's error display.
    refused = Signal(str, str)

    def __init__(self, project: ProjectService, default: Callable[[], FloorReferences | None] = lambda: None,
                 undo: QUndoStack | None = None, parent=None) -> None:
        super().__init__(parent)
        self.project = project
        self.default = default
        self.undo = undo
        self._filling = False
        self.table = QTableWidget(0, len(COLUMNS), objectName="referencePlanes")
        self.table.setHorizontalHeaderLabels(COLUMNS)
        header = self.table.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        header.setSectionResizeMode(0, QHeaderView.ResizeMode.Stretch)  # names are the long ones
        self.table.verticalHeader().setVisible(False)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setToolTip("Walls perpendicular to x or y at a known coordinate, and the floor (axis z). "
                              "from/to: where along the other axis the wall stands (empty: everywhere).")
        self.table.itemChanged.connect(self._edited)
        add = QPushButton("Add wall", objectName="addPlane")
        add.clicked.connect(self.add_wall)
        remove = QPushButton("Remove", objectName="removePlane")
        remove.clicked.connect(self.remove_selected)
        buttons = QHBoxLayout()
        buttons.addWidget(add)
        buttons.addWidget(remove)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.table)
        layout.addLayout(buttons)
        project.points_changed.connect(self.reload)  # opened, closed, or the planes stored
        self.reload()

    def references(self) -> FloorReferences | None:
        return self.project.references(default=self.default())

    def reload(self) -> None:
        references = self.references()
        rows = planes_to_rows(references) if references is not None else []
        self._filling = True
        self.table.setRowCount(len(rows))
        for r, row in enumerate(rows):
            for c, text in enumerate(row):
                self.table.setItem(r, c, QTableWidgetItem(text))
        self._filling = False

    def _rows(self) -> list[list[str]]:
        return [[(self.table.item(r, c).text() if self.table.item(r, c) else "") for c in range(len(COLUMNS))]
                for r in range(self.table.rowCount())]

    def _store(self, rows: list[list[str]]) -> None:
        before = self.project.references()  # the stored ones (None: the default was shown)
        try:
            after = planes_from_rows(rows)
            self.project.set_references(after)
        except UserInputError as error:
            self.refused.emit("Reference planes", str(error))
            self.reload()
            return
        if self.undo is not None:
            self.undo.push(SetReferences(self.project, before, after, self._refused_undo))
        self.reload()

    def _refused_undo(self, title: str, error: BaseException) -> None:
        self.refused.emit(title, str(error))

    def _edited(self, _item) -> None:
        if not self._filling:
            self._store(self._rows())

    def add_wall(self) -> None:
        """Append a wall ``wall N`` perpendicular to x at 0 m, to be edited in place."""
        rows = self._rows()
        names = {row[0] for row in rows}
        n = 1
        while f"wall {n}" in names:
            n += 1
        self._store([*rows, [f"wall {n}", "x", "0", "", ""]])

    def remove_selected(self) -> None:
        selected = {index.row() for index in self.table.selectionModel().selectedRows()}
        if selected:
            self._store([row for r, row in enumerate(self._rows()) if r not in selected])
