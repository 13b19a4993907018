"""The one UI conftest: every test here drives real widgets on the offscreen platform.

- Qt warnings fail a test (the offscreen platform's notice about size hints is not ours).
- :func:`make_window` builds the real main window (demo devices, small renders, a manual device
  clock, settings in the test's tmp folder); :func:`window` is one such window.
- One thread-leak check for every test: no Python thread started by it may outlive it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import pytest

pytest.importorskip("pytestqt")

UI_MARKS = (
    pytest.mark.gui,
    pytest.mark.qt_log_level_fail("WARNING"),
    pytest.mark.qt_log_ignore("propagateSizeHints"),
)


def pytest_collection_modifyitems(config, items) -> None:
    here = Path(__file__).parent
    for item in items:
        if here in Path(item.fspath).parents:
            for mark in UI_MARKS:
                item.add_marker(mark)


@pytest.fixture(autouse=True)
def no_leaked_ui_threads():
    """Fails a test that leaves a Python thread of its own running (3 s grace)."""
    from polling import poll

    before = set(threading.enumerate())

    def leaked() -> list[threading.Thread]:
        return [
            t
            for t in threading.enumerate()
            if t not in before and t.is_alive() and not isinstance(t, threading._DummyThread)
        ]

    yield
    assert poll(lambda: not leaked(), 3.0), leaked()


@pytest.fixture
def make_window(qtbot, tmp_path) -> Callable:
    """``make_window(settings_dir=None, size=(1300, 850), **options)`` → a shown MainWindow."""
    from surveyor.devices.clock import ManualClock
    from surveyor.ui.app import build_window, make_application

    make_application()
    windows = []

    def make(settings_dir: Path | None = None, size: tuple[int, int] = (1300, 850), **options):
        merged = {"camera_size": (240, 180), "clock": ManualClock(), "preview": False, **options}
        win = build_window(settings_dir=settings_dir or tmp_path / "config", demo=True, options=merged)
        qtbot.addWidget(win)
        win.confirm = lambda text: True
        for tab in win.tab_by_name.values():
            if hasattr(tab, "confirm"):
                tab.confirm = lambda text: True
        win.resize(*size)
        win.show()
        windows.append(win)
        return win

    yield make
    for win in windows:
        win.close()


@pytest.fixture
def window(make_window):
    return make_window()


def _place_plan_by_clicks(site) -> dict:
    """Scale, origin and axis of the Site tab's loaded 400×300 plan placed by clicks as a user
    would: (50, 250)–(250, 250) px is 5 m, the origin at (50, 250), +X straight up the image.
    Returns the placement (40 px/m, rotated 90°)."""
    site.set_tool("scale")
    site.scale_distance.setValue(5.0)
    world = site.floor_plan.pixel_to_world
    site.view.click_at(*world((50.0, 250.0)))
    site.view.click_at(*world((250.0, 250.0)))
    site.set_tool("origin")
    site.view.click_at(*site.floor_plan.pixel_to_world((50.0, 250.0)))
    site.set_tool("axis")
    site.view.click_at(*site.floor_plan.pixel_to_world((50.0, 50.0)))
    return site.floor_plan.to_dict()


@pytest.fixture
def place_plan_by_clicks() -> Callable:
    """:func:`_place_plan_by_clicks` for tests that place a plan and go on from there."""
    return _place_plan_by_clicks
