"""What every tab is given (by injection, never through a global): settings, project, devices."""

from __future__ import annotations

from dataclasses import dataclass, field

from PySide6.QtCore import QObject, Signal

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


@dataclass
class AppContext:
    """Services shared by the tabs.

    Attributes
    ----------
    settings:
        The settings model.
    project:
        The open project (``surveyor.ui.project.ProjectModel``).
    devices:
        The device hub (``surveyor.ui.devices.DeviceHub``).
    demo:
        The virtual building drives the devices and the operator walks to each target by itself.
    synchronous:
        Run background tasks inline (tests of the logic paths only).
    options:
        Free-form start-up overrides (e.g. ``{"camera_size": (320, 240)}`` in tests).
    """

    settings: SettingsModel
    project: object
    devices: object
    demo: bool = False
    synchronous: bool = False
    options: dict = field(default_factory=dict)
