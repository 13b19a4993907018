"""The open project as a Qt model: the :class:`db.Survey`, its grid plan, and change signals.

Tabs never hold their own copy of the project: they read from this model and write through it,
and listen to its signals to refresh. Every write goes straight to the project file (a capture
is one transaction), so there is never unsaved state.
"""

from __future__ import annotations

import logging
from pathlib import Path

from PySide6.QtCore import QObject, Signal

from surveyor.errors import UserInputError

log = logging.getLogger(__name__)


class ProjectModel(QObject):
    """The project file currently open in the window (or none).

    Signals
    -------
    changed():
        A project was opened, created or closed.
    points_changed():
        The grid plan or the floor plan changed.
    captures_changed(object):
        A capture was added; the argument is its :class:`db.Capture` (``None`` for a bulk change).
    """

    changed = Signal()
    points_changed = Signal()
    captures_changed = Signal(object)

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.store = None  # db.Survey
        self.path: Path | None = None
        self.floor_id: int | None = None

    # -- life cycle ----------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self.store is not None

    def require(self):
        """The open :class:`db.Survey`; :class:`UserInputError` when no project is open."""
        if self.store is None:
            raise UserInputError("open or create a project first (File ▸ New project…)")
        return self.store

    def open(self, path: Path) -> None:
        from db import open_survey

        store = open_survey(path)
        self._set(store, Path(path))

    def create(self, path: Path, *, demo_site: bool = False) -> None:
        """Create ``path``; with ``demo_site`` it gets the virtual building's plan and 24-point block."""
        from db import create_survey

        store = create_survey(path, site="virtual building" if demo_site else "site")
        try:
            if demo_site:
                from surveyor.ui.demo_world import populate_demo_project

                populate_demo_project(store)
        except BaseException:
            store.close()
            raise
        self._set(store, Path(path))

    def _set(self, store, path: Path) -> None:
        self.close()
        self.store, self.path = store, path
        self.floor_id = store.default_floor_id()
        log.info("opened %s (%s)", path, ", ".join(f"{k} {v}" for k, v in store.counts().items() if v))
        self.changed.emit()
        self.points_changed.emit()
        self.captures_changed.emit(None)

    def close(self) -> None:
        if self.store is not None:
            self.store.close()
            self.store, self.path, self.floor_id = None, None, None
            self.changed.emit()
            self.points_changed.emit()
            self.captures_changed.emit(None)

    # -- reading -------------------------------------------------------------------------
    def grid_plan(self):
        """The floor's planned points as a :class:`~surveyor.survey.plan.GridPlan` (empty if none)."""
        from surveyor.survey.plan import GridPlan, GridPoint

        if self.store is None:
            return GridPlan()
        return GridPlan(GridPoint(r.label, *map(float, r.planned), kind=r.kind)
                        for r in self.store.grid_points(self.floor_id))

    def floor(self) -> dict | None:
        if self.store is None:
            return None
        return next((f for f in self.store.floors() if f["id"] == self.floor_id), None)

    def captures(self, role: str | None = None) -> list:
        return [] if self.store is None else self.store.captures(role)

    # -- writing -------------------------------------------------------------------------
    def add_points(self, points) -> None:
        """Store new planned points (all or none)."""
        self.require().add_grid_points(list(points), floor_id=self.floor_id)
        self.points_changed.emit()

    def add_capture(self, new_capture) -> int:
        """Commit one capture (one transaction) and tell the tabs."""
        store = self.require()
        capture_id = store.add_capture(new_capture)
        self.captures_changed.emit(store.capture(capture_id))
        return capture_id
