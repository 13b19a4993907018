"""The open project as a Qt model: the :class:`db.Survey`, its grid plan, and change signals.

Tabs never hold their own copy of the project: they read from this model and write through it,
and listen to its signals to refresh. Every write goes straight to the project file (a capture
is one transaction), so there is never unsaved state.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import cv2
import numpy as np
from PySide6.QtCore import QObject, Signal

from db import create_survey, open_survey
from db.copying import copy_survey
from surveyor.errors import UserInputError
from surveyor.survey.plan import FloorPlan, GridPlan, GridPoint
from surveyor.survey.position import FloorReferences
from surveyor.ui.check_result import CHECK_RUN_KIND, CheckResult
from surveyor.workflows.capture import delete_capture, restore_capture

log = logging.getLogger(__name__)


def _plan_of(store, floor_id: int | None) -> GridPlan:
    return GridPlan(
        GridPoint(r.label, *map(float, r.planned), kind=r.kind) for r in store.grid_points(floor_id)
    )


class ProjectModel(QObject):
    """The project file currently open in the window (or none).

    Signals
    -------
    changed():
        A project was opened, created or closed.
    points_changed():
        The grid plan or the floor plan changed.
    captures_changed(object):
        A capture was added or made current; the argument is its :class:`db.Capture` (``None`` for
        a bulk change: a project opened or closed, a capture deleted or restored).
    cameras_changed():
        A camera or calibration was added or made active.
    checks_changed():
        A localizability check result was stored.
    """

    changed = Signal()
    points_changed = Signal()
    captures_changed = Signal(object)
    cameras_changed = Signal()
    checks_changed = Signal()

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.store = None  # db.Survey
        self.path: Path | None = None
        self.floor_id: int | None = None
        self._plan_cache = None  # (encoded bytes, decoded BGR image) of the floor plan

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
        """Open ``path``; a file whose grid plan the survey code refuses is not opened at all (the
        previous project stays closed and nothing half-read reaches the tabs)."""
        store = open_survey(path)
        try:
            _plan_of(store, store.default_floor_id())
        except UserInputError as error:
            store.close()
            raise UserInputError(f"{path}: its grid points cannot be read: {error}") from error
        except BaseException:
            store.close()
            raise
        self._set(store, Path(path))

    def create(self, path: Path, *, demo_site: bool = False) -> None:
        """Create ``path``; with ``demo_site`` it gets the virtual building's plan and 24-point block."""
        store = create_survey(path, site="virtual building" if demo_site else "site")
        try:
            if demo_site:
                from surveyor.ui.demo_world import populate_demo_project

                populate_demo_project(store)
        except BaseException:
            store.close()
            raise
        self._set(store, Path(path))

    def save_as(self, path: Path) -> None:
        """Copy the open project to ``path`` (``db copy``'s consistent backup, fsynced and renamed
        into place) and open the copy."""
        self.require()
        path = Path(path)
        if path.resolve() == Path(self.path or "").resolve():
            raise UserInputError(f"{path} is the open project: choose another file name")
        copy_survey(Path(self.path or ""), path, overwrite=True)
        self._set(open_survey(path), path)

    def _set(self, store, path: Path) -> None:
        self.close()
        self.store, self.path = store, path
        self.floor_id = store.default_floor_id()
        log.info("opened %s (%s)", path, ", ".join(f"{k} {v}" for k, v in store.counts().items() if v))
        self.changed.emit()
        self.points_changed.emit()
        self.captures_changed.emit(None)

    def close(self) -> None:
        self._plan_cache = None
        if self.store is not None:
            self.store.close()
            self.store, self.path, self.floor_id = None, None, None
            self.changed.emit()
            self.points_changed.emit()
            self.captures_changed.emit(None)

    # -- reading -------------------------------------------------------------------------
    def grid_plan(self):
        """The floor's planned points as a :class:`~surveyor.survey.plan.GridPlan` (empty if none)."""
        if self.store is None:
            return GridPlan()
        return _plan_of(self.store, self.floor_id)

    def floor(self) -> dict | None:
        if self.store is None:
            return None
        return next((f for f in self.store.floors() if f["id"] == self.floor_id), None)

    def captures(self, role: str | None = None) -> list:
        return [] if self.store is None else self.store.captures(role)

    def captures_at(self, label: str, role: str = "reference") -> list:
        """The current captures at this floor's grid point ``label`` (one SQL query)."""
        return [] if self.store is None else self.store.captures(role, point=(self.floor_id, label))

    # -- writing -------------------------------------------------------------------------
    def add_points(self, points) -> None:
        """Store new planned points (all or none)."""
        self.require().add_grid_points(list(points), floor_id=self.floor_id)
        self.points_changed.emit()

    def update_point(self, label: str, /, **changes) -> None:
        """Change a stored point's label / planned coordinates / kind (validated by the plan first)."""
        plan = self.grid_plan()
        plan.update(label, **changes)  # raises UserInputError for a bad value or a duplicate label
        self.require().update_grid_point(label, floor_id=self.floor_id, **changes)
        self.points_changed.emit()

    def remove_point(self, label: str) -> None:
        """Delete a planned point (refused while it has captures)."""
        self.require().remove_grid_point(label, floor_id=self.floor_id)
        self.points_changed.emit()

    # -- reference planes ----------------------------------------------------------------
    def _references_key(self) -> str:
        return f"reference_planes:floor{self.floor_id}"

    def references(self, default=None):
        """The floor's reference planes (:class:`~surveyor.survey.position.FloorReferences`) stored
        in the project, else ``default`` (the demo passes the virtual building's)."""
        if self.store is None:
            return default
        data = self.store.setting(self._references_key())
        return default if data is None else FloorReferences.from_dict(data)

    def set_references(self, references) -> None:
        """Store the floor's reference planes (walls at a known x or y, the floor height)."""
        self.require().set_setting(self._references_key(), references.to_dict())
        self.points_changed.emit()

    def add_capture(self, new_capture) -> int:
        """Commit one capture (one transaction) and tell the tabs."""
        capture_id = self.require().add_capture(new_capture)
        self.capture_committed(capture_id)
        return capture_id

    def capture_committed(self, capture_id: int) -> None:
        """Tell the tabs about a capture written to the project (e.g. by ``workflows.capture``)."""
        self.captures_changed.emit(self.require().capture(capture_id))

    def make_current_reference(self, capture_id: int) -> None:
        """Make a reference a retake replaced current again (the retake kept as its history):
        undo and redo of a retake."""
        store = self.require()
        store.make_current_reference(capture_id)
        self.captures_changed.emit(store.capture(capture_id))

    def delete_capture(self, capture_id: int):
        """Delete a capture softly (``workflows.capture.delete_capture``: kept in the file as deleted,
        no longer a current capture anywhere) and tell the tabs; returns it as it was."""
        capture = delete_capture(self.require(), capture_id)
        self.captures_changed.emit(None)
        return capture

    def restore_capture(self, capture_id: int):
        """Bring a deleted capture back (undo of a delete; refused, with the reason, when its point
        and heading has another reference now) and tell the tabs; returns it restored."""
        capture = restore_capture(self.require(), capture_id)
        self.captures_changed.emit(None)
        return capture

    # -- floor plan ------------------------------------------------------------------------
    def floor_plan(self):
        """``(image BGR ndarray or None, FloorPlan or None)`` of the current floor."""
        floor = self.floor()
        if floor is None:
            return None, None
        data = self.store.floor_plan(self.floor_id)
        if data is None:
            return None, None
        # Decoding a large plan on every points_changed would be wasteful: keep the last one.
        if self._plan_cache is None or self._plan_cache[0] != data:
            self._plan_cache = (data, cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR))
        image = self._plan_cache[1]
        if image is None or not floor.get("scale_px_per_m"):
            return image, None
        plan = FloorPlan(
            (image.shape[1], image.shape[0]),
            float(floor["scale_px_per_m"]),
            (float(floor["origin_px_x"]), float(floor["origin_px_y"])),
            math.radians(float(floor["rotation_deg"])),
        )
        return image, plan

    def set_floor_plan(self, image, plan) -> None:
        """Store ``image`` (BGR) placed by ``plan`` (a :class:`~surveyor.survey.plan.FloorPlan`) as the
        floor's plan (PNG inside the project file)."""
        store = self.require()
        placement = _placement(plan)
        ok, encoded = cv2.imencode(".png", image)
        if not ok:
            raise UserInputError("cannot encode the floor-plan image")
        store.set_floor_plan(self.floor_id, encoded.tobytes(), **placement)
        self._plan_cache = None
        self.points_changed.emit()

    def set_floor_placement(self, plan) -> None:
        """Place the stored plan image by ``plan`` (scale, origin, +X direction) without re-encoding
        or rewriting the image: a scale/origin/axis click costs one small UPDATE."""
        self.require().set_floor_placement(self.floor_id, **_placement(plan))
        self.points_changed.emit()

    # -- stored check results ------------------------------------------------------------------
    def last_check(self) -> CheckResult | None:
        """The newest localizability check stored in the project (shown again after a restart)."""
        if self.store is None:
            return None
        runs = self.store.runs(CHECK_RUN_KIND)
        if not runs:
            return None
        return CheckResult.from_run(runs[-1], self.store.results(runs[-1]["id"]))

    def store_check(self, result: CheckResult) -> None:
        """Keep ``result`` with the survey (one run row and one result row per reference)."""
        store = self.require()
        store.add_run(CHECK_RUN_KIND, result.params, result.result_rows(), summary=result.summary_dict())
        self.checks_changed.emit()


def _placement(plan) -> dict:
    """The store's placement arguments of a :class:`~surveyor.survey.plan.FloorPlan`."""
    if plan.mirror:
        raise UserInputError("mirrored floor plans cannot be stored yet: flip the image instead")
    return {
        "scale_px_per_m": plan.scale_px_per_m,
        "origin_px": plan.origin_px,
        "rotation_deg": math.degrees(plan.rotation_rad),
    }
