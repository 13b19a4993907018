"""What every tab is given (by injection, never through a global): settings, project, devices.

The project and the devices are typed by the Protocols below (what the tabs use of
:class:`~surveyor.ui.project.ProjectModel` and :class:`~surveyor.ui.devices.DeviceHub`), so a tab
never probes a service with ``hasattr``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from PySide6.QtCore import QObject, Signal, SignalInstance
from PySide6.QtGui import QUndoStack

from surveyor.ui.settings import AppSettings, SettingsStore


class SettingsModel(QObject):
    """The current :class:`AppSettings`, persisted through a :class:`SettingsStore`."""

    changed = Signal(object)

    def __init__(self, store: SettingsStore, settings: AppSettings, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.store = store
        self.value = settings

    def replace(self, settings: AppSettings) -> None:
        settings.validate()
        self.value = settings
        self.store.save(settings)
        self.changed.emit(settings)


class ProjectService(Protocol):
    """The open project as the tabs see it (:class:`~surveyor.ui.project.ProjectModel`)."""

    changed: SignalInstance
    points_changed: SignalInstance
    captures_changed: SignalInstance
    cameras_changed: SignalInstance
    checks_changed: SignalInstance
    store: Any  # db.Survey or None
    path: Path | None
    floor_id: int | None

    @property
    def is_open(self) -> bool: ...
    def require(self) -> Any: ...
    def open(self, path: Path) -> None: ...
    def create(self, path: Path, *, demo_site: bool = False) -> None: ...
    def save_as(self, path: Path) -> None: ...
    def close(self) -> None: ...
    def grid_plan(self) -> Any: ...
    def floor(self) -> dict | None: ...
    def captures(self, role: str | None = None) -> list: ...
    def captures_at(self, label: str, role: str = "reference") -> list: ...
    def add_points(self, points: Iterable) -> None: ...
    def update_point(self, label: str, /, **changes: Any) -> None: ...
    def remove_point(self, label: str) -> None: ...
    def references(self, default: Any = None) -> Any: ...
    def set_references(self, references: Any) -> None: ...
    def add_capture(self, new_capture: Any) -> int: ...
    def capture_committed(self, capture_id: int) -> None: ...
    def make_current_reference(self, capture_id: int) -> None: ...
    def floor_plan(self) -> tuple[np.ndarray | None, Any]: ...
    def set_floor_plan(self, image: np.ndarray, plan: Any) -> None: ...
    def set_floor_placement(self, plan: Any) -> None: ...
    def last_check(self) -> Any: ...
    def store_check(self, report: Any) -> None: ...


class DeviceService(Protocol):
    """The open devices as the tabs see them (:class:`~surveyor.ui.devices.DeviceHub`)."""

    status_changed: SignalInstance
    samples: SignalInstance
    distance: SignalInstance
    pressed: SignalInstance
    started: SignalInstance
    reading_text: SignalInstance
    devices: dict[str, Any]
    operator: Any
    building: Any
    camera_model: Any
    references: Any
    clock: Callable[[], float]
    last_frame: np.ndarray | None
    last_attitude: np.ndarray | None

    def url_for(self, kind: str) -> str: ...
    def start(self) -> None: ...
    def close_all(self) -> None: ...
    def get(self, kind: str) -> Any: ...
    def bind_status(self, status_bar: Any) -> None: ...
    def note_frame(self, fps: float) -> None: ...
    def age_s(self, timestamp: float) -> float: ...
    def press(self, key: str) -> bool: ...


@dataclass
class AppContext:
    """Services shared by the tabs.

    Attributes
    ----------
    settings:
        The settings model.
    project:
        The open project.
    devices:
        The device hub.
    undo:
        One undo stack for the window: plan edits, point deletes, capture retakes (Ctrl+Z / Ctrl+Y).
    demo:
        The virtual building drives the devices and the operator walks to each target by itself.
    synchronous:
        Run background tasks inline (tests of the logic paths only).
    options:
        Free-form start-up overrides (e.g. ``{"camera_size": (320, 240)}`` in tests).
    """

    settings: SettingsModel
    project: ProjectService
    devices: DeviceService
    undo: QUndoStack = field(default_factory=QUndoStack)
    demo: bool = False
    synchronous: bool = False
    options: dict = field(default_factory=dict)
