"""``surveyor gui --demo --screenshot DIR``: drive the demo into a realistic state, grab each tab.

The script does what a newcomer does (docs/gui.md): the paper's block is laid out on a drawn plan
of the virtual building, part of it surveyed with the virtual devices (one shot deliberately off
heading, so the coverage shows a poor capture), the localizability check run, and a batch of
queries localized with every method. Settings live in a temporary folder: the user's are never
touched. Everything runs on a manual device clock, so it takes about a minute and is repeatable.
"""

from __future__ import annotations

import logging
import math
import tempfile
import time
from pathlib import Path

log = logging.getLogger(__name__)

#: Tab object name → PNG file name.
SHOTS = (
    ("siteTab", "site.png"),
    ("captureTab", "capture.png"),
    ("sensorsTab", "sensors.png"),
    ("coverageTab", "coverage.png"),
    ("localizationTab", "localization.png"),
)
#: The 3×3 corner of the block that the screenshots' survey covers (x 33.3…34.5 m, all three rows).
SURVEYED = ("d", "e", "f", "g", "h", "i", "j", "k", "l")
QUERY_POINTS = ("e", "h")
CAMERA_SIZE = (640, 480)


def _pump(app, seconds: float = 0.3) -> None:
    """Let the event loop run (paint, deliver queued signals) for a moment."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        app.processEvents()
        time.sleep(0.01)


def write_screenshots(
    out_dir: Path, *, settings_dir: Path | None = None, db: Path | None = None
) -> list[Path]:
    """Write one PNG per tab into ``out_dir``; returns their paths."""
    from surveyor.devices.clock import ManualClock
    from surveyor.ui.app import build_window, make_application
    from surveyor.ui.demo_world import plan_image

    app = make_application()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="surveyor-screens-"))
    clock = ManualClock()
    window = build_window(
        settings_dir=Path(settings_dir) if settings_dir else work / "config",
        demo=True,
        options={"camera_size": CAMERA_SIZE, "clock": clock},
        synchronous=True,
    )
    window.confirm = lambda text: True
    window.tab_by_name["coverageTab"].confirm = lambda text: True  # the demo survey is partial on purpose
    # The screen's size (run under Xvfb at 1280×720 or 1920×1080 to see those), never below the
    # window's minimum.
    screen = window.screen().availableGeometry()
    hint = window.minimumSizeHint()
    window.resize(max(screen.width(), hint.width()), max(screen.height(), hint.height()))
    window.show()
    project = Path(db) if db else work / "demo-hall.survey"
    if not window.create_project(project, demo_site=True):
        raise RuntimeError(f"cannot create the demo project {project}")
    devices = window.context.devices
    devices.start()
    _pump(app)

    # Site & plan: the drawn plan of the building, placed in metres.
    image, floor_plan = plan_image(devices.building)
    window.context.project.set_floor_plan(image, floor_plan)
    site = window.tab_by_name["siteTab"]
    site.select("k")
    site.view.focus((27.0, 41.5), (-7.0, 7.0))
    _survey_corner(app, window, clock)
    _check_and_localize(window)
    written = _grab_tabs(app, window, clock, out_dir)
    window.close()
    return written


def _survey_corner(app, window, clock) -> None:
    """Survey a 3×3 corner of the block; one shot is taken off heading (a poor capture)."""
    from surveyor.geometry.attitude import look_rotation
    from surveyor.survey.plan import heading_yaw

    devices = window.context.devices
    capture = window.tab_by_name["captureTab"]
    for n, label in enumerate(SURVEYED):
        # The last point is left half done, as when the operator is at work there.
        for heading in range(1, 9 if label != SURVEYED[-1] else 6):
            capture.jump_to(label, heading)
            if n == 2 and heading == 4:
                # The operator turns too far: the heading check fails → poor in the coverage.
                _, C = devices.operator.get()
                devices.operator.set(look_rotation(heading_yaw(heading) + math.radians(14.0)), C)
                clock.advance(1.2)
                capture.shoot_anyway()  # the check blocks it; the operator stores it anyway
            else:
                capture.shoot()
            app.processEvents()
    for _ in range(20):  # the Sensors tab's buffers fill from the devices' poll
        clock.advance(0.1)
        _pump(app, 0.05)


def _check_and_localize(window) -> None:
    """The localizability check and its report, then a batch of queries with every method."""
    from surveyor.ui import jobs

    devices = window.context.devices
    coverage = window.tab_by_name["coverageTab"]
    window.show_tab("coverageTab")
    coverage.max_features.setValue(1000)
    coverage.run_check()
    coverage.write_report()
    localization = window.tab_by_name["localizationTab"]
    localization.method.setCurrentText("all methods")
    queries = jobs.virtual_queries(
        devices.building, QUERY_POINTS, seed=11, camera=devices.camera_model, headings=(1, 3, 5, 7)
    )
    localization.set_queries(queries)
    localization.localize()
    localization.query_list.setCurrentRow(1)
    window.show_tab("localizationTab")


def _grab_tabs(app, window, clock, out_dir: Path) -> list[Path]:
    capture = window.tab_by_name["captureTab"]
    localization = window.tab_by_name["localizationTab"]
    written = []
    for name, file_name in SHOTS:
        window.show_tab(name)
        if name == "captureTab":
            capture.jump_to(SURVEYED[-1], 6)
            clock.advance(1.2)
            _pump(app, 1.0)
        if name == "localizationTab":
            localization.views.setCurrentIndex(0)
            _pump(app, 0.3)
            path = out_dir / "localization.png"
            window.grab().save(str(path))
            written.append(path)
            localization.views.setCurrentIndex(1)
            file_name = "localization-batch.png"
        _pump(app, 0.5)
        path = out_dir / file_name
        window.grab().save(str(path))
        written.append(path)
    return written
