"""The main window: menus, tabs (each its own small widget), docks, status bar.

The window only assembles and routes; every tab owns its own model and background runner. It
knows three things about a tab: its title, its :class:`~surveyor.qt.worker.TaskRunner` objects
(to cancel them at close) and an optional ``shutdown()``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from PySide6.QtCore import QByteArray, Qt, Signal
from PySide6.QtGui import QAction, QCloseEvent, QKeySequence
from PySide6.QtWidgets import (
    QApplication,
    QFileDialog,
    QMainWindow,
    QMenu,
    QMessageBox,
    QTabWidget,
)

from surveyor.errors import UserInputError
from surveyor.qt.worker import TaskRunner
from surveyor.ui.context import AppContext
from surveyor.ui.log_dock import LogDock
from surveyor.ui.messages import ExceptionGuard, ask, show_error
from surveyor.ui.settings import layout_settings
from surveyor.ui.shortcuts import show_shortcuts
from surveyor.ui.status import DeviceStatusBar
from surveyor.ui.tabs.base import Tab

log = logging.getLogger(__name__)

PROJECT_FILTER = "Survey projects (*.survey);;All files (*)"


class MainWindow(QMainWindow):
    """The Surveyor workstation.

    Parameters
    ----------
    context:
        Settings, project and devices (see :class:`~surveyor.ui.context.AppContext`).
    settings_dir:
        Where ``layout.ini`` (window geometry, dock state) and ``surveyor.log`` live.
    tab_factories:
        ``[(title, factory(context) -> Tab), …]``; the default is the five survey tabs.
    """

    #: Emitted after the tabs were told about a newly opened / created / closed project.
    project_changed = Signal()

    def __init__(
        self,
        context: AppContext,
        settings_dir: Path,
        tab_factories: list[tuple[str, Callable[[AppContext], Tab]]] | None = None,
    ) -> None:
        super().__init__()
        self.setObjectName("mainWindow")
        self.exception_guard = ExceptionGuard(self)
        self.exception_guard.install()
        self.context = context
        self.settings_dir = Path(settings_dir)
        #: Asked before closing with work running; tests replace it (``lambda text: True``).
        self.confirm: Callable[[str], bool] = self._ask
        self.setStatusBar(DeviceStatusBar(self))
        self.log_dock = LogDock(self.settings_dir / "surveyor.log", self)
        self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, self.log_dock)
        self.tabs = QTabWidget(self)
        self.tabs.setObjectName("tabs")
        self.tabs.setDocumentMode(True)
        self.setCentralWidget(self.tabs)
        if tab_factories is None:
            from surveyor.ui.tabs import default_tabs

            tab_factories = default_tabs()
        self.tab_by_name: dict[str, Tab] = {}
        for title, factory in tab_factories:
            widget = factory(context)
            self.tabs.addTab(widget, title)
            self.tab_by_name[widget.objectName() or title] = widget
            widget.request_tab.connect(self.show_tab)
            widget.request_capture.connect(self.capture_at)
        self._build_menus()
        context.project.changed.connect(self._update_title)
        # Undo commands refer to the project they were made in.
        context.project.changed.connect(context.undo.clear)
        context.devices.bind_status(self.statusBar())
        self._restore_layout()
        self._update_title()
        self._closing = False

    # -- menus ---------------------------------------------------------------------------
    def _action(
        self,
        menu: QMenu,
        text: str,
        slot: Callable[..., object],
        shortcut: QKeySequence | QKeySequence.StandardKey | str | None = None,
        name: str = "",
    ) -> QAction:
        action = QAction(text, self)
        if shortcut is not None:
            action.setShortcut(QKeySequence(shortcut))
        if name:
            action.setObjectName(name)
        action.triggered.connect(slot)
        menu.addAction(action)
        return action

    def _build_menus(self) -> None:
        bar = self.menuBar()
        file_menu = bar.addMenu("&File")
        self._action(
            file_menu, "&New project…", self.new_project_dialog, QKeySequence.StandardKey.New, "actionNew"
        )
        self._action(
            file_menu, "&Open project…", self.open_project_dialog, QKeySequence.StandardKey.Open, "actionOpen"
        )
        self.recent_menu = file_menu.addMenu("Open &recent")
        self.recent_menu.aboutToShow.connect(self._fill_recent)
        self._fill_recent()
        self._action(
            file_menu, "Save &as…", self.save_as_dialog, QKeySequence.StandardKey.SaveAs, "actionSaveAs"
        )
        self._action(file_menu, "&Close project", self.close_project, "Ctrl+W", "actionCloseProject")
        file_menu.addSeparator()
        # StandardKey.Preferences is empty on Linux desktops: Ctrl+, everywhere.
        self._action(file_menu, "&Settings…", self.open_settings, "Ctrl+,", "actionSettings")
        file_menu.addSeparator()
        self._action(file_menu, "&Quit", self.close, QKeySequence.StandardKey.Quit, "actionQuit")

        edit = bar.addMenu("&Edit")
        undo = self.context.undo.createUndoAction(self, "&Undo")
        undo.setShortcut(QKeySequence.StandardKey.Undo)
        undo.setObjectName("actionUndo")
        redo = self.context.undo.createRedoAction(self, "&Redo")
        redo.setShortcuts([QKeySequence("Ctrl+Shift+Z"), QKeySequence("Ctrl+Y")])
        redo.setObjectName("actionRedo")
        edit.addAction(undo)
        edit.addAction(redo)
        edit.addSeparator()
        self._action(
            edit, "&Delete selected shot… (Del on Capture)", self._delete_shot, None, "actionEditDeleteShot"
        )

        tools = bar.addMenu("&Tools")
        self._action(tools, "&Calibrate camera…", self.open_calibration, "Ctrl+K", "actionCalibrate")
        self._action(tools, "Cameras and &active calibration…", self.open_cameras, None, "actionCameras")
        self._action(tools, "Reconnect &devices", self.context.devices.start, "Ctrl+D", "actionDevices")

        view = bar.addMenu("&View")
        for index in range(self.tabs.count()):
            # Alt+1…5 switch tabs with one hand (Ctrl+digits clash with the plan view's zoom).
            self._action(
                view,
                self.tabs.tabText(index),
                lambda _=False, i=index: self.tabs.setCurrentIndex(i),
                f"Alt+{index + 1}",
            )
        view.addSeparator()
        view.addAction(self.log_dock.toggleViewAction())

        help_menu = bar.addMenu("&Help")
        self._action(help_menu, "&Keyboard shortcuts…", lambda: show_shortcuts(self), "F1", "actionShortcuts")
        self._action(help_menu, "&About Surveyor", self._about, None, "actionAbout")

    def _delete_shot(self) -> None:
        """Edit ▸ Delete selected shot: the Capture tab's selected thumbnail (it asks first)."""
        self.show_tab("captureTab")
        self.tab_by_name["captureTab"].deleter.delete_selected()

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        recent = self.context.settings.value.recent_files
        for path in recent:
            action = self.recent_menu.addAction(path)
            action.triggered.connect(lambda _=False, p=path: self.open_project(Path(p)))
        self.recent_menu.setEnabled(bool(recent))

    # -- project -------------------------------------------------------------------------
    def new_project_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "New survey project", "", PROJECT_FILTER)
        if path:
            if not path.endswith(".survey"):
                path += ".survey"
            self.create_project(Path(path))

    def save_as_dialog(self) -> None:
        if not self.context.project.is_open:
            show_error(self, "Save as", "open or create a project first (File ▸ New project…)")
            return
        path, _ = QFileDialog.getSaveFileName(self, "Save the project as", "", PROJECT_FILTER)
        if path:
            self.save_project_as(Path(path if path.endswith(".survey") else path + ".survey"))

    def save_project_as(self, path: Path) -> bool:
        """Copy the open project to ``path`` and continue in the copy."""
        return self._with_project(lambda: self.context.project.save_as(path), path, "Cannot save the project")

    def _about(self) -> None:
        from surveyor import __version__

        QMessageBox.about(
            self,
            "About Surveyor",
            f"Surveyor {__version__}: survey a building with a camera, a rangefinder and a phone, "
            "and prove that it localizes.",
        )

    def open_project_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Open survey project", "", PROJECT_FILTER)
        if path:
            self.open_project(Path(path))

    def create_project(self, path: Path, *, demo_site: bool = False) -> bool:
        """Create a new project file at ``path`` and open it; ``False`` (after a dialog) on error."""
        return self._with_project(
            lambda: self.context.project.create(path, demo_site=demo_site), path, "Cannot create the project"
        )

    def open_project(self, path: Path) -> bool:
        """Open ``path``; a foreign or newer file gives a readable dialog and ``False``."""
        return self._with_project(lambda: self.context.project.open(path), path, "Cannot open the project")

    def _with_project(self, action: Callable[[], None], path: Path, title: str) -> bool:
        if not self._stop_all_work("Opening another project stops the running work. Continue?"):
            return False
        try:
            action()
        except Exception as error:  # an unreadable file of any kind: one dialog, the detail in the log
            show_error(self, title, error)
            return False
        settings = self.context.settings
        settings.value.add_recent(path)
        try:
            settings.replace(settings.value)
        except (UserInputError, OSError) as error:
            log.warning("could not save the recent-file list: %s", error)
        log.info("project %s", path)
        self.project_changed.emit()
        return True

    def close_project(self) -> None:
        if self._stop_all_work("Closing the project stops the running work. Continue?"):
            self.context.project.close()
            self.project_changed.emit()

    def _update_title(self) -> None:
        path = self.context.project.path
        name = Path(path).name if path else "no project"
        demo = " — demo (virtual building)" if self.context.demo else ""
        # There is never unsaved state: every capture is committed the moment it is taken.
        self.setWindowTitle(f"{name} — Surveyor{demo}")

    # -- dialogs -------------------------------------------------------------------------
    def open_settings(self) -> None:
        from surveyor.ui.settings_dialog import SettingsDialog

        dialog = SettingsDialog(self.context.settings.value, self)
        dialog.accepted_settings.connect(self._apply_settings)
        dialog.open()

    def _apply_settings(self, settings) -> None:
        old = self.context.settings.value
        try:
            self.context.settings.replace(settings)
        except (UserInputError, OSError) as error:
            show_error(self, "Settings not saved", error)
            return
        devices = self.context.devices
        urls = ("camera_url", "rangefinder_url", "phone_url", "trigger_url", "declination_deg")
        if devices.devices and any(getattr(old, k) != getattr(settings, k) for k in urls):
            devices.start()  # reopen with the new URLs / declination

    def open_calibration(self) -> None:
        """The calibration wizard (saves into the open project on accept, if one is open)."""
        try:
            from calib_wizard.ui import CalibrationWizard
        except ImportError as error:
            show_error(self, "Calibration", f"The calibration wizard is not available ({error}).")
            return
        devices = self.context.devices
        camera = devices.get("camera")
        if camera is not None and devices.url_for("camera").startswith("virtual:"):
            camera = None  # the virtual building shows no checkerboard: calibrate from a folder
        wizard = CalibrationWizard(
            project=self.context.project.store,
            camera_source=camera,
            parent=self,
            synchronous=self.context.synchronous,
        )
        wizard.setObjectName("calibrationWizard")
        wizard.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        wizard.calibration_saved.connect(self._calibration_saved)
        wizard.open()

    def _calibration_saved(self, calibration_id: int) -> None:
        log.info("calibration %d saved to the project", calibration_id)
        self.context.project.cameras_changed.emit()

    def capture_at(self, label: str, heading: int) -> None:
        """Show the Capture tab aimed at grid point ``label``, heading 1…8 (from the gaps list)."""
        from surveyor.ui.tabs.capture import CaptureTab

        capture = self.tab_by_name.get("captureTab")
        if isinstance(capture, CaptureTab):
            capture.jump_to(label, heading)
            self.tabs.setCurrentWidget(capture)

    def start_demo(self) -> bool:
        """Open (or create) the demo project in the settings folder: the virtual building's block."""
        path = self.settings_dir / "demo.survey"
        self.settings_dir.mkdir(parents=True, exist_ok=True)
        if path.exists():
            return self.open_project(path)
        return self.create_project(path, demo_site=True)

    def open_cameras(self) -> None:
        from surveyor.ui.cameras_dialog import CamerasDialog

        try:
            store = self.context.project.require()
        except UserInputError as error:
            show_error(self, "Cameras", error)
            return
        dialog = CamerasDialog(store, self)
        dialog.activated.connect(self.context.project.cameras_changed.emit)
        dialog.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        dialog.open()

    def show_tab(self, name: str) -> None:
        widget = self.tab_by_name.get(name)
        if widget is not None:
            self.tabs.setCurrentWidget(widget)

    # -- running work --------------------------------------------------------------------
    def runners(self) -> list[TaskRunner]:
        return [runner for tab in self.tab_by_name.values() for runner in tab.runners()]

    def busy(self) -> bool:
        return any(runner.busy() for runner in self.runners())

    def _stop_all_work(self, question: str) -> bool:
        running = [r for r in self.runners() if r.is_running()]
        if not running:
            return True
        names = ", ".join(sorted({r.name for r in running}))
        if not self.confirm(f"{question}\n\nRunning: {names}"):
            return False
        # A solver step can take seconds to reach its next cancellation check: say so meanwhile.
        log.info("stopping %s…", names)
        self.statusBar().showMessage(f"Stopping {names}… (waiting for the current step to finish)")
        QApplication.setOverrideCursor(Qt.CursorShape.WaitCursor)
        QApplication.processEvents()
        try:
            for runner in running:
                runner.cancel()
            for runner in running:
                runner.wait()
        finally:
            QApplication.restoreOverrideCursor()
            self.statusBar().clearMessage()
        QApplication.processEvents()  # deliver the "cancelled" signals to the tabs
        return True

    def _ask(self, text: str) -> bool:
        return ask(self, text)

    def closeEvent(self, event: QCloseEvent) -> None:
        if not self._stop_all_work("Work is still running. Stop it and quit?"):
            event.ignore()
            return
        self._closing = True
        for tab in self.tab_by_name.values():
            tab.shutdown()
        for runner in self.runners():
            runner.shutdown()
        self.context.devices.close_all()
        self.statusBar().stop()
        self._save_layout()
        self.context.undo.clear()
        self.context.project.close()
        self.log_dock.detach()
        self.exception_guard.uninstall()
        event.accept()

    # -- layout ----------------------------------------------------------------------------
    def _restore_layout(self) -> None:
        store = layout_settings(self.settings_dir)
        geometry = store.value("geometry")
        if isinstance(geometry, QByteArray):
            self.restoreGeometry(geometry)
        else:
            screen = self.screen().availableGeometry()
            self.resize(min(1400, screen.width()), min(900, screen.height()))
        state = store.value("state")
        if isinstance(state, QByteArray):
            self.restoreState(state)
        else:
            self.resizeDocks([self.log_dock], [80], Qt.Orientation.Vertical)
        tab = store.value("tab")
        if tab is not None:
            self.tabs.setCurrentIndex(int(tab))

    def _save_layout(self) -> None:
        store = layout_settings(self.settings_dir)
        store.setValue("geometry", self.saveGeometry())
        store.setValue("state", self.saveState())
        store.setValue("tab", self.tabs.currentIndex())
        store.sync()
