"""End to end through the real window (offscreen): plan → virtual survey by key presses →
coverage 100 % → localizability check → localize a query, reading the results from the widgets.

The survey is a 3 × 3 block of the paper's 0.6 m spacing around the paper block's point k (where
the query is taken) × 8 headings = 72 captures — enough for the retrieval index (≥ 40 references)
and for every step below, at a third of the paper block's 192 shots. Rendered at 240×180 on a
manual device clock (the virtual operator arrives and holds still at once). Each step prints its
wall and CPU time.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from PySide6.QtCore import QElapsedTimer, Qt, QTimer
from PySide6.QtWidgets import QPushButton

pytestmark = pytest.mark.slow


def test_survey_end_to_end(make_window, tmp_path, qtbot):
    """The steps in order, in one test: each needs the survey of the one before."""
    session = {"window": make_window(size=(1400, 900)), "tmp": tmp_path}
    for step in (
        step_1_create_project_and_lay_out_the_block,
        step_2_virtual_survey_by_key_presses,
        step_3_coverage_reaches_100_percent,
        step_4_localizability_check_runs_in_the_background,
        step_5_localize_a_query_and_read_the_result,
    ):
        wall, cpu = time.perf_counter(), time.process_time()
        step(session, qtbot)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"{step.__name__}: {wall:.1f} s wall, {cpu:.1f} s CPU")


#: The block: 3 × 3 points, 0.6 m apart, centred on the paper block's k at (34.5, 0.0) m.
BLOCK_NX, BLOCK_NY, SHOTS = 3, 3, 72


def step_1_create_project_and_lay_out_the_block(session, qtbot):
    window = session["window"]
    assert window.create_project(session["tmp"] / "hall.survey")
    site = window.tab_by_name["siteTab"]
    window.show_tab("siteTab")
    site.block_x.setValue(33.9)
    site.block_y.setValue(-0.6)
    site.block_nx.setValue(BLOCK_NX)
    site.block_ny.setValue(BLOCK_NY)
    site.block_spacing.setValue(0.6)
    qtbot.mouseClick(site.findChild(QPushButton, "addBlock"), Qt.MouseButton.LeftButton)
    assert site.table_model.rowCount() == 9
    assert site.count_label.text().startswith("9 points")
    labels = [site.table_model.index(r, 0).data() for r in range(9)]
    assert labels == [f"P{i:02d}" for i in range(1, 10)]
    assert site.plan.get("P05").x == pytest.approx(34.5) and site.plan.get("P05").y == pytest.approx(0.0)


def step_2_virtual_survey_by_key_presses(session, qtbot):
    window = session["window"]
    capture = window.tab_by_name["captureTab"]
    window.context.devices.start()
    window.show_tab("captureTab")
    capture.setFocus()
    qtbot.waitUntil(lambda: capture.target is not None)
    shots = 0
    while capture.target is not None and shots < SHOTS + 8:
        target = capture.target
        # On arriving at a new point the virtual operator measures the walls and the floor.
        qtbot.waitUntil(
            lambda t=target: capture.target == t and bool(capture.session.range_readings),
            timeout=10000,
        )
        with qtbot.waitSignal(capture.committed, timeout=20000):
            qtbot.keyClick(capture, Qt.Key.Key_Space)
        shots += 1
    assert shots == SHOTS
    assert capture.readouts.target.text().startswith("Survey complete")
    assert f"{SHOTS}/{SHOTS} good" in capture.readouts.progress.text()
    # The readings gave the position: the last point's is within a few cm of its plan.
    assert "cm from the plan" in capture.readouts.position.text()
    assert capture.strip.thumbs[8].pixmap() is not None and not capture.strip.thumbs[8].pixmap().isNull()


def step_3_coverage_reaches_100_percent(session, qtbot):
    window = session["window"]
    coverage = window.tab_by_name["coverageTab"]
    window.show_tab("coverageTab")
    qtbot.waitUntil(lambda: coverage.completeness.value() == 1000)
    assert coverage.gaps.count() == 0
    assert coverage.summary.text().startswith(f"{SHOTS}/{SHOTS} good")


def step_4_localizability_check_runs_in_the_background(session, qtbot):
    window = session["window"]
    coverage = window.tab_by_name["coverageTab"]
    coverage.method.setCurrentText("tds")
    coverage.max_features.setValue(300)  # small images: a few hundred keypoints each
    # While the check runs the event loop keeps turning: a 20 ms timer keeps firing.
    gaps: list[int] = []
    clock = QElapsedTimer()
    timer = QTimer()
    timer.setInterval(20)
    timer.timeout.connect(lambda: gaps.append(clock.restart()))
    clock.start()
    timer.start()
    with qtbot.waitSignal(coverage.runner.succeeded, timeout=150000):
        qtbot.mouseClick(coverage.run_button, Qt.MouseButton.LeftButton)
    timer.stop()
    assert len(gaps) > 50
    # Nearly every tick within 100 ms. The solver's GIL-bound steps (numpy reductions while the
    # retrieval vocabulary is trained) stretch a few ticks to ~0.1–0.2 s; a frozen GUI would
    # show one gap as long as the whole check.
    ordered = sorted(gaps)
    print(
        f"timer gaps during the check: median {ordered[len(gaps) // 2]} ms, "
        f"95 % {ordered[int(0.95 * len(gaps))]} ms, max {ordered[-1]} ms over {len(gaps)} ticks"
    )
    assert ordered[int(0.95 * len(gaps))] < 100 and ordered[-1] < 1000, ordered[-10:]
    text = coverage.check_label.text()
    assert text.startswith("tds: mean") and f"over {SHOTS} references" in text
    mean = float(text.split("mean ")[1].split(" m")[0])
    assert 0.0 < mean < 1.5
    report = coverage.write_report()
    assert report is not None and report.exists() and "Localizability" in report.read_text()


def step_5_localize_a_query_and_read_the_result(session, qtbot):
    from surveyor.ui import jobs

    window = session["window"]
    tab = window.tab_by_name["localizationTab"]
    window.show_tab("localizationTab")
    devices = window.context.devices
    tab.set_queries(jobs.virtual_queries(devices.building, ["k"], seed=3, camera=devices.camera_model))
    with qtbot.waitSignal(tab.runner.succeeded, timeout=60000):
        qtbot.mouseClick(tab.run_button, Qt.MouseButton.LeftButton)  # builds the localizer first
    qtbot.waitUntil(lambda: bool(tab.model.results), timeout=60000)
    text = tab.result_label.text()
    assert "x = " in text and "error" in text, text
    shown = [float(text.split(f"{axis} = ")[1].split(" m")[0]) for axis in "xyz"]
    result = tab.current_result(0)
    assert np.allclose(shown, result.position, atol=0.0005)  # the widget shows the solver's answer
    # The plan shows the solver's own lines (test_ui_tabs checks solid vs dashed exactly).
    assert all(line.ref_id in {r.id for r in result.retrieved} for line in result.lines)
    drawn, _ = tab.used_lines.getData()  # (None, None) when no line is used
    assert (0 if drawn is None else len(drawn)) == 2 * sum(line.used for line in result.lines)
    error_3d = float(text.split("error ")[1].split(" m")[0])
    truth = tab.model.queries[0].truth
    assert np.allclose(truth[:2], [34.5, 0.0], atol=0.01)
    assert error_3d == pytest.approx(float(np.linalg.norm(result.position - truth)), abs=0.001)
    # 240×180 images with a few hundred keypoints, yet well inside the 0.6 m grid spacing.
    assert error_3d < 0.3
    assert tab.thumbs.count() >= 1 and "inliers" in tab.thumbs.item(0).text()
    # The batch view has the query's truth: one table row for the method, exportable.
    assert tab.table.rowCount() == 1 and tab.table.item(0, 0).text() == tab.params().method
    tab.export_csv(session["tmp"] / "results.csv")
    tab.export_png(session["tmp"] / "cdf.png")
    lines = (session["tmp"] / "results.csv").read_text().splitlines()
    assert lines[0].startswith("query,method,x,y,z") and len(lines) == 2
    assert (session["tmp"] / "cdf.png").stat().st_size > 1000
