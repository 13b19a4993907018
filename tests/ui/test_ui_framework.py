"""The GUI framework: the worker adapter, settings, the main window's life cycle (offscreen)."""

from __future__ import annotations

import gc
import json
import threading

import numpy as np
import pytest
from PySide6.QtCore import QElapsedTimer, QTimer

from surveyor.errors import UserInputError
from surveyor.progress import Progress
from surveyor.qt.worker import TaskRunner
from surveyor.ui.settings import AppSettings, SettingsStore


def gated(gate: threading.Event, *, progress: Progress) -> str:
    """A long job: reports progress until ``gate`` opens (or it is cancelled)."""
    step = 0
    while not gate.wait(0.005):
        step += 1
        progress(min(step / 1000, 1.0), f"step {step}")
    return "finished"


def crunch(gate: threading.Event, *, progress: Progress) -> int:
    """A CPU-bound long job (SVDs) that checks for cancellation between steps."""
    rng = np.random.default_rng(0)
    steps = 0
    while not gate.is_set():
        np.linalg.svd(rng.normal(size=(150, 150)))
        steps += 1
        progress(min(steps / 1000, 1.0), f"step {steps}")
    return steps


def add(a: int, b: int, *, progress: Progress) -> int:
    progress(0.5, "adding")
    return a + b


def boom(*, progress: Progress) -> None:
    raise UserInputError("the plan has no points")


# -- worker -----------------------------------------------------------------------------------
def test_runner_delivers_result_and_progress_on_main_thread(qtbot):
    runner = TaskRunner()
    seen: list[tuple[float, str, bool]] = []
    main = threading.current_thread()
    runner.progressed.connect(lambda f, m: seen.append((f, m, threading.current_thread() is main)))
    with qtbot.waitSignal(runner.succeeded, timeout=5000) as blocker:
        runner.submit(add, 2, 3)
    assert blocker.args == [5]
    qtbot.waitUntil(lambda: bool(seen))
    assert seen[0][:2] == (0.5, "adding") and all(s[2] for s in seen)
    assert not runner.is_running()
    assert runner.shutdown()


def test_runner_synchronous_switch_runs_inline(qtbot):
    runner = TaskRunner(synchronous=True)
    results = []
    runner.succeeded.connect(results.append)
    runner.submit(add, 1, 1)
    assert results == [2]  # no event loop needed


def test_runner_reports_errors_as_values(qtbot):
    runner = TaskRunner()
    with qtbot.waitSignal(runner.failed, timeout=5000) as blocker:
        runner.submit(boom)
    assert isinstance(blocker.args[0], UserInputError)
    runner.shutdown()


def test_runner_cancels_cooperatively_and_drops_stale_results(qtbot):
    runner = TaskRunner()
    gate = threading.Event()
    outcomes = []
    runner.succeeded.connect(outcomes.append)
    runner.cancelled.connect(lambda: outcomes.append("cancelled"))
    runner.submit(gated, gate, name="slow")
    qtbot.waitUntil(lambda: runner._pool.activeThreadCount() == 1)
    # A second submit supersedes the first: only the new result arrives.
    with qtbot.waitSignal(runner.succeeded, timeout=5000):
        runner.submit(add, 20, 22)
    assert outcomes == [42]
    assert runner.shutdown()
    assert not runner.busy()


def test_event_loop_keeps_turning_while_a_long_job_runs(qtbot):
    runner = TaskRunner()
    gate = threading.Event()
    gaps: list[int] = []
    clock = QElapsedTimer()
    timer = QTimer()
    timer.setInterval(10)
    timer.timeout.connect(lambda: gaps.append(clock.restart()))
    gc.collect()  # earlier tests' garbage must not be collected in the middle of the measurement
    runner.submit(crunch, gate)
    qtbot.waitUntil(lambda: runner._pool.activeThreadCount() == 1)
    clock.start()
    timer.start()
    qtbot.waitUntil(lambda: len(gaps) >= 50, timeout=5000)
    timer.stop()
    gate.set()
    with qtbot.waitSignal(runner.succeeded, timeout=5000) as blocker:
        pass
    assert blocker.args[0] > 0  # the job really ran while the timer was measured
    # A job on the GUI thread would stall the timer for the whole job (seconds). One late tick is
    # allowed: on a loaded two-core machine the OS itself sometimes deschedules us for ~0.1 s.
    late = [g for g in gaps if g >= 100]
    assert len(late) <= 1 and max(gaps) < 300, gaps
    assert sorted(gaps)[len(gaps) // 2] < 30, gaps
    runner.shutdown()


# -- settings -----------------------------------------------------------------------------------
def test_settings_round_trip_atomically(tmp_path):
    store = SettingsStore(tmp_path)
    settings = store.load()
    assert settings == AppSettings()
    settings.heading_tolerance_deg = 7.5
    settings.add_recent(tmp_path / "a.survey")
    store.save(settings)
    assert store.load() == settings
    assert [p.name for p in tmp_path.iterdir()] == ["settings.json"]  # no temp file left behind


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({"heading_tolerance": 5}, "unknown setting"),
        ({"heading_tolerance_deg": "five"}, "wrong type"),
        ({"version": 99}, "newer"),
        ({"length_unit": "ft"}, "length unit"),
    ],
)
def test_settings_reject_bad_files(tmp_path, content, message):
    (tmp_path / "settings.json").write_text(json.dumps(content))
    with pytest.raises(UserInputError, match=message):
        SettingsStore(tmp_path).load()


# -- main window --------------------------------------------------------------------------------
@pytest.fixture
def window(make_window):
    return make_window()


def test_window_creates_project_and_remembers_it(window, tmp_path, qtbot):
    path = tmp_path / "site.survey"
    assert window.create_project(path)
    assert "site.survey" in window.windowTitle()
    assert window.context.settings.value.recent_files == [str(path.resolve())]
    window.close_project()
    assert "no project" in window.windowTitle()
    assert window.open_project(path)


def test_window_refuses_foreign_file_with_a_readable_dialog(window, tmp_path, qtbot):
    from PySide6.QtWidgets import QMessageBox

    bad = tmp_path / "notes.survey"
    bad.write_text("not a database")
    assert not window.open_project(bad)
    qtbot.waitUntil(lambda: window.findChild(QMessageBox, "errorDialog") is not None)
    box = window.findChild(QMessageBox, "errorDialog")
    assert "Traceback" not in box.text() and box.text()
    box.close()


def test_close_with_job_running_asks_cancels_and_waits(window, qtbot, caplog):
    import logging

    gate = threading.Event()  # never opened: only cancellation ends the job
    runner = window.tabs.widget(0).runner
    asked = []
    window.confirm = lambda text: asked.append(text) or False
    runner.submit(gated, gate, name="long job")
    qtbot.waitUntil(lambda: runner._pool.activeThreadCount() == 1)
    window.close()
    assert asked and "long job" in asked[0]
    assert runner.is_running()  # refused: the job goes on
    window.confirm = lambda text: True
    shown: list[str] = []
    window.statusBar().messageChanged.connect(shown.append)
    with caplog.at_level(logging.INFO, logger="surveyor"):
        assert window.close()
    assert any(text.startswith("Stopping long job") for text in shown)  # said while it waits
    assert any("stopping long job" in r.getMessage() for r in caplog.records)
    assert not runner.busy()
    assert all(r._pool.activeThreadCount() == 0 for r in window.runners())


def test_window_layout_is_kept_in_the_tmp_settings_folder(window, tmp_path):
    window.tabs.setCurrentIndex(2)
    window.close()
    assert (tmp_path / "config" / "layout.ini").exists()
