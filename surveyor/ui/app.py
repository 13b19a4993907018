"""Start the workstation: QApplication, settings, project, devices, main window."""

from __future__ import annotations

import ctypes.util
import logging
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

from surveyor.errors import UserInputError

log = logging.getLogger(__name__)


#: The system libraries Qt's xcb platform plugin needs beyond a bare X client (Qt ≥ 6.5), and the
#: Debian/Ubuntu package that brings each.
XCB_LIBRARIES = {"xcb-cursor": "libxcb-cursor0"}


def platform_plugin_problem(
    env: Mapping[str, str] | None = None,
    platform: str = sys.platform,
    find_library: Callable[[str], str | None] = ctypes.util.find_library,
) -> str | None:
    """Why Qt's window platform plugin would abort at start, as a hint naming the package to
    install; ``None`` when it should load (or another platform than X11 is used)."""
    env = os.environ if env is None else env
    chosen = env.get("QT_QPA_PLATFORM", "")
    if not platform.startswith("linux") or (chosen and not chosen.startswith("xcb")):
        return None
    if not chosen and env.get("WAYLAND_DISPLAY") and not env.get("DISPLAY"):
        return None
    if not env.get("DISPLAY"):
        return (
            "no X display: set DISPLAY (or run under xvfb-run), or use QT_QPA_PLATFORM=offscreen "
            "for --screenshot"
        )
    missing = [package for library, package in XCB_LIBRARIES.items() if find_library(library) is None]
    if missing:
        return (
            f"Qt's X11 platform plugin needs the system package {', '.join(missing)}: "
            f"sudo apt-get install {' '.join(missing)} (Debian/Ubuntu)"
        )
    return None


def make_application():
    """The QApplication (created once), with pyqtgraph set up for readable plots."""
    import pyqtgraph as pg
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("Surveyor")
    app.setOrganizationName("Surveyor")
    pg.setConfigOptions(antialias=True, background="w", foreground="k", imageAxisOrder="row-major")
    return app


def build_window(
    *, settings_dir: Path, demo: bool = False, options: dict | None = None, synchronous: bool = False
):
    """Assemble a :class:`~surveyor.ui.main_window.MainWindow` with its services (not shown).

    Parameters
    ----------
    settings_dir:
        Settings, window layout and log file location (a tmp folder in tests).
    demo:
        Use the virtual building and virtual devices whatever the settings say.
    options:
        Start-up overrides, e.g. ``{"camera_size": (320, 240)}`` for fast tests.
    """
    from surveyor.ui.context import AppContext, SettingsModel
    from surveyor.ui.devices import DeviceHub
    from surveyor.ui.main_window import MainWindow
    from surveyor.ui.project import ProjectModel
    from surveyor.ui.settings import SettingsStore

    store = SettingsStore(settings_dir)
    try:
        settings = store.load()
    except UserInputError as error:
        # A broken settings file must not lock the user out: start on defaults and say so.
        log.warning("%s — using default settings", error)
        from surveyor.ui.settings import AppSettings

        settings = AppSettings()
    settings_model = SettingsModel(store, settings)
    project = ProjectModel()
    devices = DeviceHub(settings_model, demo=demo, options=options or {})
    context = AppContext(
        settings_model, project, devices, demo=demo, synchronous=synchronous, options=options or {}
    )
    window = MainWindow(context, settings_dir)
    devices.setParent(window)
    project.setParent(window)
    return window


def run_gui(
    db: Path | None = None,
    demo: bool = False,
    screenshot_dir: Path | None = None,
    config_dir: Path | None = None,
) -> int:
    """The ``surveyor gui`` command; returns the exit code."""
    from surveyor.ui.settings import default_settings_dir

    problem = platform_plugin_problem()
    if problem is not None:
        print(f"surveyor gui: {problem}", file=sys.stderr)
        return 2
    app = make_application()
    settings_dir = Path(config_dir) if config_dir else default_settings_dir()
    if screenshot_dir is not None:
        from surveyor.ui.screenshots import write_screenshots

        written = write_screenshots(Path(screenshot_dir), settings_dir=settings_dir, db=db)
        for path in written:
            print(path)
        return 0
    window = build_window(settings_dir=settings_dir, demo=demo)
    window.show()
    if db is not None:
        db = Path(db)
        if db.exists():
            window.open_project(db)
        else:
            window.create_project(db, demo_site=demo)
    elif demo:
        window.start_demo()
    window.context.devices.start()
    return app.exec()
