"""What a survey team hit in a real window (issue 10), each driven through the real widgets."""

from __future__ import annotations

import itertools
import logging
import math

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtWidgets import QMessageBox

from surveyor.survey.plan import HEADINGS, heading_yaw


def _wait_for_readings(qtbot, capture) -> None:
    qtbot.waitUntil(
        lambda: capture.session is not None and bool(capture.session.range_readings), timeout=10000
    )


# -- 1: errors in slots ------------------------------------------------------------------------
@pytest.mark.qt_no_exception_capture
def test_an_exception_in_a_slot_becomes_a_dialog_and_a_log_line(window, qtbot, caplog, capsys):
    def broken() -> None:
        raise ZeroDivisionError("the slot divided by zero")

    window.context.project.points_changed.connect(broken)
    with caplog.at_level(logging.ERROR, logger="surveyor"):
        window.context.project.points_changed.emit()
    qtbot.waitUntil(lambda: window.findChild(QMessageBox, "exceptionDialog") is not None)
    dialog = window.findChild(QMessageBox, "exceptionDialog")
    assert "ZeroDivisionError" in dialog.text() and "divided by zero" in dialog.text()
    assert any("divided by zero" in r.getMessage() and "Traceback" in r.getMessage() for r in caplog.records)
    assert "Traceback" not in capsys.readouterr().err  # nothing left for stderr alone


def test_a_file_whose_grid_points_cannot_be_read_is_refused_and_nothing_stale_stays(window, qtbot, tmp_path):
    assert window.create_project(tmp_path / "good.survey", demo_site=True)
    store = window.context.project.store
    store.conn.execute("UPDATE grid_points SET kind='virtual' WHERE label='a'")
    store.conn.commit()
    window.close_project()
    assert not window.open_project(tmp_path / "good.survey")
    qtbot.waitUntil(lambda: window.findChild(QMessageBox, "errorDialog") is not None)
    assert "grid points cannot be read" in window.findChild(QMessageBox, "errorDialog").text()
    coverage = window.tab_by_name["coverageTab"]
    assert coverage.summary.text() == "no project" and coverage.gaps.count() == 0


# -- 2 and 4: the window fits a field laptop, a failed shot does not grow it ----------------------
def test_the_window_fits_1280x720_and_a_failed_shot_keeps_its_size(make_window, qtbot, tmp_path):
    from surveyor.geometry.attitude import look_rotation

    window = make_window(size=(1280, 720))
    hint = window.minimumSizeHint()
    assert hint.width() <= 1280 and hint.height() <= 690, hint  # 30 px left for a title bar
    assert window.create_project(tmp_path / "small.survey", demo_site=True)
    devices = window.context.devices
    devices.start()
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    _wait_for_readings(qtbot, capture)
    size = window.size()
    _, C = devices.operator.get()
    devices.operator.set(look_rotation(heading_yaw(1) + math.radians(25.0)), C)  # turned too far
    devices.clock.advance(1.2)
    capture.shoot()
    qtbot.waitUntil(lambda: "NOT stored" in capture.readouts.verdict.text(), timeout=20000)
    qtbot.wait(50)
    assert window.size() == size
    # The key read-outs are inside the window, whatever the details panel does.
    frame = window.rect()
    for label in (
        capture.readouts.target,
        capture.readouts.heading,
        capture.readouts.position,
        capture.readouts.verdict,
        capture.readouts.shutter,
    ):
        assert label.isVisible()
        corner = label.mapTo(window, QPoint(label.width() - 1, label.height() - 1))
        assert frame.contains(label.mapTo(window, QPoint(0, 0))) and frame.contains(corner), (
            label.objectName()
        )
    assert "refused by the checks" in capture.readouts.shutter.text()


@pytest.mark.parametrize("width", [1280, 1366])
def test_every_status_indicator_fits_inside_the_window_with_its_state_readable(make_window, qtbot, width):
    """Four indicators with long readings at 1280 px: the right-most one used to be cut off at the
    window's edge. Now each is inside the status bar, none overlaps the next, and each shows at
    least ``kind: state`` (the rest elided with "…", the whole text in its tooltip)."""
    window = make_window(size=(width, 720))
    bar = window.statusBar()
    long = {"camera": "20.1 fps", "rangefinder": "12.345 m", "phone": "1218 samples", "trigger": "Volume Up"}
    for kind, indicator in bar.indicators.items():
        indicator.set_state("ready")
        indicator.set_reading(long[kind] + " · 99 % battery · firmware 1.2.3")
    qtbot.wait(50)
    assert window.width() == width
    edges = []
    for kind, indicator in bar.indicators.items():
        left = indicator.mapTo(window, QPoint(0, 0)).x()
        right = indicator.mapTo(window, QPoint(indicator.width(), 0)).x()
        assert indicator.isVisible() and left >= 0 and right <= width, (kind, left, right)
        state = f"{kind}: ready"
        assert indicator.shown_text().startswith(state), (kind, indicator.shown_text())
        assert indicator.width() >= indicator.fontMetrics().horizontalAdvance(state), kind
        assert indicator.text() in indicator.toolTip()
        edges.append((left, right))
    assert all(a[1] <= b[0] for a, b in itertools.pairwise(edges)), edges
    elided = [i for i in bar.indicators.values() if i.shown_text() != i.text()]
    assert all(i.shown_text().endswith("…") for i in elided)


# -- 3: roses --------------------------------------------------------------------------------------
def test_rose_sectors_point_along_the_stored_yaw():
    from surveyor.ui.plan_view import rose_sector

    for h in HEADINGS:
        outline = rose_sector(h)
        middle = outline[1:].mean(axis=0)
        angle = math.atan2(middle[1], middle[0])
        assert math.isclose(math.remainder(angle - heading_yaw(h), 2 * math.pi), 0.0, abs_tol=1e-9)
    assert rose_sector(3)[1:, 1].min() > 0  # heading 3 = 90° = north: entirely above the centre


@pytest.mark.parametrize(("heading", "direction"), [(1, (1, 0)), (3, (0, -1)), (5, (-1, 0)), (7, (0, 1))])
def test_rose_sector_is_drawn_where_the_heading_looks(qtbot, heading, direction):
    """On screen (y down): heading 1 east = right, heading 3 north = up, 5 west, 7 south."""
    from surveyor.survey.plan import GridPoint
    from surveyor.ui.app import make_application
    from surveyor.ui.plan_view import PlanView

    make_application()
    view = PlanView()
    qtbot.addWidget(view)
    view.resize(400, 400)
    point = GridPoint("p", 0.0, 0.0, 1.5)
    view.set_roses({("p", heading): "good"}, [point])
    view.focus((-1.0, 1.0), (-1.0, 1.0), padding=0)
    view.show()
    qtbot.waitExposed(view)
    image = view.grab().toImage()
    green = [
        (x, y)
        for x in range(0, image.width(), 2)
        for y in range(0, image.height(), 2)
        if (c := image.pixelColor(x, y)).green() > 140 and c.red() < 90 and c.blue() < 110
    ]
    assert green
    vb = view.getPlotItem().vb
    centre = view.mapFromScene(vb.mapViewToScene(QPointF(0.0, 0.0)))
    offset = np.mean(green, axis=0) - (centre.x(), centre.y())
    assert np.dot(offset / np.linalg.norm(offset), direction) > 0.9, offset


# -- 5: nothing stale after File ▸ Open; the check comes back after a restart ----------------------
def _fake_check(store):
    from surveyor.ui.check_result import CheckResult

    refs = store.captures("reference")[:3]
    truths = np.array([c.position for c in refs], dtype=np.float64)
    estimates = truths + np.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [math.nan] * 3])
    return CheckResult(
        "fused",
        tuple(c.name for c in refs),
        tuple(c.point_label for c in refs),
        truths,
        estimates,
        {"method": "fused"},
    )


def test_open_another_project_clears_results_and_the_check_survives_a_restart(make_window, qtbot, tmp_path):
    window = make_window()
    assert window.create_project(tmp_path / "a.survey", demo_site=True)
    devices = window.context.devices
    devices.start()
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    for _ in range(3):
        _wait_for_readings(qtbot, capture)
        with qtbot.waitSignal(capture.committed, timeout=20000):
            capture.shoot()
    coverage = window.tab_by_name["coverageTab"]
    coverage._on_check((_fake_check(window.context.project.store), None))
    assert (
        coverage.check_label.text().startswith("fused: mean") and len(coverage.view._errors.getData()[0]) == 4
    )
    localization = window.tab_by_name["localizationTab"]
    localization.thumbs.addItem("a reference")
    localization.view.set_uncertainty((1.0, 2.0), 0.3)

    assert window.create_project(tmp_path / "b.survey")
    assert coverage.check_label.text() == "not run yet" and coverage.view._errors.getData()[0] is None
    assert coverage.gaps.count() == 0 and coverage.summary.text().startswith("0/0")
    assert localization.thumbs.count() == 0 and localization.view.uncertainty_circle()[0].size == 0
    assert capture.readouts.verdict.text() == "no shot yet"
    window.close()

    again = make_window(settings_dir=tmp_path / "config2")
    assert again.open_project(tmp_path / "a.survey")
    shown = again.tab_by_name["coverageTab"]
    assert shown.check_label.text().startswith("fused: mean") and "stored" in shown.check_label.text()
    assert "1 not localized" in shown.check_label.text()


# -- 6: keyboard ----------------------------------------------------------------------------------
def test_the_distance_field_is_no_keyboard_trap(window, qtbot, tmp_path):
    from surveyor.survey.plan import GridPoint
    from surveyor.survey.position import FloorReferences, ReferencePlane

    assert window.create_project(tmp_path / "keys.survey")
    project = window.context.project
    project.add_points([GridPoint("P1", 2.0, 3.0, 1.5), GridPoint("P2", 4.0, 3.0, 1.5)])
    project.set_references(
        FloorReferences([ReferencePlane("west", "x", 0.0), ReferencePlane("south", "y", 0.0)])
    )
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    edit = capture.position.reading_edit
    edit.setFocus()
    qtbot.keyClicks(edit, "1500mm")  # M types into the field: it is a unit there
    qtbot.keyClick(edit, Qt.Key.Key_Return)
    assert [r.distance_m for r in capture.session.range_readings] == [1.5]
    assert project.captures() == []  # Enter took no shot
    qtbot.keyClick(edit, Qt.Key.Key_Return)  # a stray Enter in the empty field: nothing
    assert project.captures() == [] and len(capture.session.range_readings) == 1
    qtbot.keyClick(edit, Qt.Key.Key_Space)  # the shutter, answered even from the field
    assert edit.text() == "" and "press by key" in capture.readouts.shutter.text()
    heading = capture.target.heading
    qtbot.keyClick(edit, Qt.Key.Key_N)  # skip, not a letter in the field
    assert edit.text() == "" and capture.target.heading != heading
    qtbot.keyClick(edit, Qt.Key.Key_Escape)
    assert not edit.hasFocus()


def test_every_shutter_press_is_answered_and_refusals_are_logged(window, qtbot, tmp_path, caplog):
    assert window.create_project(tmp_path / "press.survey")
    capture = window.tab_by_name["captureTab"]
    with caplog.at_level(logging.WARNING, logger="surveyor"):
        capture.shoot()  # no grid points
    assert (
        "refused" in capture.readouts.shutter.text() and "no grid points" in capture.readouts.shutter.text()
    )
    assert any("refused" in r.getMessage() for r in caplog.records)


# -- 7: Del, confirmation, undo ---------------------------------------------------------------------
def test_del_removes_the_highlighted_row_after_asking_and_undo_restores_it(window, qtbot, tmp_path):
    from PySide6.QtGui import QAction

    assert window.create_project(tmp_path / "del.survey")
    site = window.tab_by_name["siteTab"]
    window.show_tab("siteTab")
    site.add_paper_block()
    site.select("a")  # selected on the plan …
    asked: list[str] = []
    site.confirm = lambda text: asked.append(text) or False
    site.table.setFocus()
    site.table.setCurrentIndex(site.table_model.index(0, 0))
    for _ in range(3):
        qtbot.keyClick(site.table, Qt.Key.Key_Down)  # … then the row of d highlighted by keys
    qtbot.keyClick(site.table, Qt.Key.Key_Delete)
    assert asked and "d" in asked[0].split()[3] and len(site.plan) == 24  # declined: nothing removed
    site.confirm = lambda text: True
    qtbot.keyClick(site.table, Qt.Key.Key_Delete)
    assert "d" not in site.plan.labels and "a" in site.plan.labels and len(site.plan) == 23
    window.findChild(QAction, "actionUndo").trigger()
    assert "d" in site.plan.labels and len(site.plan) == 24
    window.findChild(QAction, "actionRedo").trigger()
    assert "d" not in site.plan.labels


def test_plan_edits_undo_block_point_edit_and_placement(window, qtbot, tmp_path):
    import cv2

    assert window.create_project(tmp_path / "undo.survey")
    site = window.tab_by_name["siteTab"]
    undo = window.context.undo
    site.add_paper_block()
    site.edit_point("b", {"x": 40.0})
    assert site.plan.get("b").x == 40.0
    undo.undo()
    assert site.plan.get("b").x != 40.0
    undo.undo()
    assert len(site.plan) == 0
    undo.redo()
    assert len(site.plan) == 24
    cv2.imwrite(str(tmp_path / "plan.png"), np.full((300, 400, 3), 255, np.uint8))
    with qtbot.waitSignal(site.runner.finished, timeout=5000):
        site.load_image(tmp_path / "plan.png")
    site.set_tool("origin")
    site.view.click_at(1.0, 1.0)
    assert site.tool() == "select"  # the tool disarms after its click
    moved = site.floor_plan.origin_px
    undo.undo()
    assert site.floor_plan.origin_px != moved


def test_plan_placement_clicks_do_not_rewrite_the_plan_image(window, qtbot, tmp_path, monkeypatch,
                                                             place_plan_by_clicks):
    """Scale, origin and axis clicks (and their undo/redo) update the placement only: the stored
    image row and its bytes stay, and the image is never re-encoded (it cost ~0.35 s a click)."""
    import cv2

    assert window.create_project(tmp_path / "place.survey")
    site = window.tab_by_name["siteTab"]
    image = np.full((300, 400, 3), 255, np.uint8)
    cv2.line(image, (50, 250), (250, 250), (0, 0, 0), 2)
    cv2.imwrite(str(tmp_path / "plan.png"), image)
    with qtbot.waitSignal(site.runner.finished, timeout=5000):
        site.load_image(tmp_path / "plan.png")
    store = window.context.project.store
    floor_id = window.context.project.floor_id
    image_id = next(f for f in store.floors() if f["id"] == floor_id)["plan_image_id"]
    stored = store.floor_plan(floor_id)
    images = store.conn.execute("SELECT COUNT(*) FROM images").fetchone()[0]
    encodes: list[int] = []
    real_imencode = cv2.imencode
    monkeypatch.setattr(cv2, "imencode", lambda *a, **k: encodes.append(1) or real_imencode(*a, **k))

    placed = place_plan_by_clicks(site)
    assert placed["scale_px_per_m"] == pytest.approx(40.0) and placed["rotation_deg"] == pytest.approx(90.0)
    window.context.undo.undo()
    assert site.floor_plan.to_dict()["rotation_deg"] == pytest.approx(0.0)
    window.context.undo.redo()
    assert site.floor_plan.to_dict() == placed

    assert encodes == []
    assert next(f for f in store.floors() if f["id"] == floor_id)["plan_image_id"] == image_id
    assert store.floor_plan(floor_id) == stored
    assert store.conn.execute("SELECT COUNT(*) FROM images").fetchone()[0] == images


# -- minor -------------------------------------------------------------------------------------------
def test_menus_settings_shortcut_help_and_save_as(window, qtbot, tmp_path):
    from PySide6.QtGui import QAction, QKeySequence
    from PySide6.QtWidgets import QTableWidget

    from surveyor.ui.shortcuts import ShortcutsDialog

    settings = window.findChild(QAction, "actionSettings")
    assert settings.shortcut() == QKeySequence("Ctrl+,")
    window.findChild(QAction, "actionShortcuts").trigger()
    dialog = window.findChild(ShortcutsDialog, "shortcutsDialog")
    assert dialog is not None and dialog.findChild(QTableWidget, "shortcutTable").rowCount() >= 10
    assert window.create_project(tmp_path / "orig.survey", demo_site=True)
    assert window.save_project_as(tmp_path / "copy.survey")
    assert (
        window.context.project.path == tmp_path / "copy.survey"
        and len(window.context.project.grid_plan()) == 24
    )
    assert "copy.survey" in window.windowTitle()


def test_platform_plugin_hint_names_the_debian_package():
    from surveyor.ui.app import missing_libraries, platform_plugin_problem

    env = {"DISPLAY": ":0"}
    hint = platform_plugin_problem(env, "linux", lambda: ["libxcb-cursor.so.0", "libxcb-icccm.so.4"])
    assert "apt-get install libxcb-cursor0 libxcb-icccm4" in hint
    assert platform_plugin_problem(env, "linux", lambda: []) is None
    assert platform_plugin_problem({"QT_QPA_PLATFORM": "offscreen"}, "linux", lambda: ["x.so.1"]) is None
    assert "DISPLAY" in platform_plugin_problem({}, "linux", lambda: [])
    # The real plugin's dependencies, through ldd: a list of sonames (empty on a complete system).
    assert all(".so" in name for name in missing_libraries())


def test_cdf_is_a_step_function_in_metres(qtbot):
    from surveyor.ui.app import make_application
    from surveyor.ui.plots import CdfPlot

    make_application()
    plot = CdfPlot()
    qtbot.addWidget(plot)
    plot.set_errors({"fused 3D": [0.004, 0.008, math.nan]})
    curve = plot.getPlotItem().listDataItems()[0]
    assert curve.opts["stepMode"] == "center"
    x, _ = curve.getData()
    assert x.max() < 0.02  # metres, not millimetres
    assert not plot.getPlotItem().getAxis("bottom").autoSIPrefix


def test_sparse_survey_asks_before_the_check(window, tmp_path):
    assert window.create_project(tmp_path / "sparse.survey", demo_site=True)
    coverage = window.tab_by_name["coverageTab"]
    asked: list[str] = []
    coverage.confirm = lambda text: asked.append(text) or False
    coverage.run_check()
    assert asked and "0 % complete" in asked[0] and not coverage.runner.is_running()


def test_acceptance_targets_pass_and_fail():
    from surveyor.survey.coverage import CaptureSummary, compute_coverage
    from surveyor.survey.plan import GridPlan, GridPoint
    from surveyor.ui.check_result import CheckResult
    from surveyor.ui.tabs.coverage import acceptance_text
    from surveyor.workflows.acceptance import Targets

    plan = GridPlan([GridPoint("a", 0.0, 0.0, 1.5)])
    report = compute_coverage(plan, [CaptureSummary("a", h, "pass", h) for h in HEADINGS])
    truths = np.zeros((10, 3))
    check = CheckResult(
        "fused", tuple("abcdefghij"), tuple("abcdefghij"), truths, truths + np.array([0.1, 0, 0]), {}
    )
    assert acceptance_text(report, check, Targets(0.95, 0.3)).count("PASS") == 2
    assert "FAIL" in acceptance_text(report, check, Targets(0.95, 0.05))
    bad = CheckResult("fused", ("a", "b"), ("a", "b"), np.zeros((2, 3)), np.full((2, 3), np.nan), {})
    assert "∞" in acceptance_text(report, bad, Targets(0.95, 0.3))


def test_point_labels_never_print_over_each_other_and_all_show_when_zoomed_in(qtbot):
    """Seen at 1280×720: the Capture tab's small plan printed a dense grid's labels on top of each
    other. Only labels with room are drawn; zoomed in, every one is."""
    from surveyor.survey.plan import GridPoint
    from surveyor.ui.app import make_application
    from surveyor.ui.plan_view import PlanView

    make_application()
    view = PlanView()
    qtbot.addWidget(view)
    view.resize(600, 160)
    points = [GridPoint(f"C{i:02d}", 30.0 + 0.9 * (i % 8), -0.9 * (i // 8), 1.5) for i in range(24)]
    view.set_points(points)
    view.focus((0.0, 62.0), (-3.0, 1.0), padding=0)
    view.show()
    qtbot.waitExposed(view)
    crowded = view.visible_labels()
    assert 0 < len(crowded) < len(points)
    vb = view.getPlotItem().vb
    boxes = []
    for text in view._labels:
        if text.isVisible():
            boxes.append(text.mapRectToScene(text.boundingRect()))
    assert not any(a.intersects(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])
    view.resize(900, 700)
    view.focus((29.5, 37.0), (-2.5, 0.5), padding=0)
    qtbot.waitUntil(lambda: len(view.visible_labels()) == len(points), timeout=3000)
    assert vb.viewRange()[0][1] - vb.viewRange()[0][0] < 10


def test_uncertainty_circle_has_the_results_radius(qtbot):
    from surveyor.ui.app import make_application
    from surveyor.ui.plan_view import PlanView

    make_application()
    view = PlanView()
    qtbot.addWidget(view)
    view.set_uncertainty((1.0, 2.0), 0.25)
    x, y = view.uncertainty_circle()
    assert np.allclose(np.hypot(x - 1.0, y - 2.0), 0.25)
    view.set_uncertainty((1.0, 2.0), float("nan"))
    assert view.uncertainty_circle()[0].size == 0


def test_a_blank_gl_frame_is_recognised_and_the_side_view_draws_in_2d(qtbot):
    from PySide6.QtGui import QColor, QImage, QPainter

    from surveyor.ui.app import make_application
    from surveyor.ui.plots import SideView, _uniform

    make_application()
    blank = QImage(200, 100, QImage.Format.Format_RGB32)
    blank.fill(QColor("white"))
    assert _uniform(blank)
    drawn = blank.copy()
    painter = QPainter(drawn)
    painter.setPen(QColor("black"))
    for x in range(3, 200, 7):  # a grid that does not fall on the sampled pixels only
        painter.drawLine(x, 0, x, 99)
    painter.end()
    assert not _uniform(drawn)
    view = SideView(use_opengl=False)
    qtbot.addWidget(view)
    view.set_scene(np.array([[1.0, 0.0, 1.5]]), np.array([[0.0, 1.0, 0.0]]), np.array([1.0, 1.0, 1.5]))
    assert not view.check_drawing()  # the 2D view is in use
    assert view._refs.points().size == 1


def test_the_rangefinder_plot_keeps_sparse_readings(window):
    from surveyor.devices.base import DistanceReading

    sensors = window.tab_by_name["sensorsTab"]
    window.show_tab("sensorsTab")
    for t in (0.0, 100.0, 200.0):  # one reading every 100 s, as a surveyor measures
        sensors.add_distance(DistanceReading(1.5 + t / 1000, sensors.t0 + t))
    sensors.refresh()
    x, _ = sensors.dist_curves[0].getData()
    assert len(x) == 3


def test_a_second_press_while_shooting_is_refused_not_a_second_shot(window, qtbot, tmp_path):
    assert window.create_project(tmp_path / "double.survey", demo_site=True)
    window.context.devices.start()
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    _wait_for_readings(qtbot, capture)
    with qtbot.waitSignal(capture.committed, timeout=20000):
        capture.shoot(source="remote (Return)")
        capture.shoot(source="remote (Return)")  # the stray second press, before the first is in
        assert "still being taken" in capture.readouts.shutter.text()
    qtbot.wait(200)
    assert len(window.context.project.captures("reference")) == 1


def test_report_is_judged_against_the_operators_targets(window, tmp_path):
    """The Coverage tab's spin boxes (kept in the settings) decide the report's pass/fail, and
    the report lists one row per grid point, not one per gap."""
    assert window.create_project(tmp_path / "demo.survey", demo_site=True)
    coverage = window.tab_by_name["coverageTab"]
    coverage.refresh()
    points = len(coverage.coverage.points)
    coverage.target_good.setValue(1)  # 1 %: an empty survey still fails (0 % good)
    coverage.target_p90.setValue(0.75)
    assert window.context.settings.value.target_p90_m == 0.75
    text = coverage.write_report().read_text(encoding="utf-8")
    acceptance = text.split("<table id='acceptance'>")[1].split("</table>")[0]
    assert "≥ 1 %" in acceptance and "≤ 0.75 m" in acceptance and "not run" in acceptance
    rows = text.split("<table id='points'>")[1].split("</table>")[0].split("<tr")[2:]
    assert len(rows) == points and all("missing h1, h2, h3, h4, h5, h6, h7, h8" in r for r in rows)


def test_capture_thumbnails_come_from_the_stored_thumbnails(window, tmp_path, monkeypatch):
    """The Capture tab's heading strip shows the db's stored 160 px thumbnail, made once: it never
    decodes the full reference image (a 12 MP reference took ~0.1 s per thumbnail)."""
    import cv2

    from db import NewCapture
    from surveyor.geometry.attitude import look_rotation
    from surveyor.geometry.camera import paper_camera
    from surveyor.ui.images import thumbnail_pixmap

    assert window.create_project(tmp_path / "thumbs.survey", demo_site=True)
    store = window.context.project.store
    camera_id = store.add_camera(paper_camera().scaled(1200, 900), name="cam")
    full = np.zeros((900, 1200, 3), np.uint8)
    full[:, 600:] = (0, 0, 255)  # right half red: the thumbnail must show the picture, not a blank
    capture_id = store.add_capture(NewCapture(
        name="a_h2.jpg", image=cv2.imencode(".jpg", full)[1].tobytes(), camera_id=camera_id,
        position=[0.0, 0.0, 1.5], rotation_wc=look_rotation(np.radians(45.0)), point_label="a", heading=2))
    survey_type = type(store)

    def full_decode(*_args, **_kwargs):
        raise AssertionError("the full image was decoded for a thumbnail")

    monkeypatch.setattr(survey_type, "image", full_decode)
    capture = window.tab_by_name["captureTab"]
    capture._fill_thumbs("a")
    pixmap = capture.strip.thumbs[2].pixmap()
    assert pixmap is not None and not pixmap.isNull() and pixmap.width() <= 80
    picture = pixmap.toImage()
    left, right = picture.pixelColor(5, picture.height() // 2), picture.pixelColor(picture.width() - 5, 10)
    assert left.red() < 40 and right.red() > 200
    assert store.conn.execute("SELECT max_side FROM thumbnails").fetchall() == [(160,)]
    # Made once: later strips read the stored JPEG, not the image bytes.
    monkeypatch.setattr(survey_type, "image_bytes", full_decode)
    capture._fill_thumbs("a")
    assert not capture.strip.thumbs[2].pixmap().isNull()
    assert thumbnail_pixmap(store, capture_id).width() == 160
    with pytest.raises(KeyError):  # a reference deleted since: the Localization tab shows no icon
        thumbnail_pixmap(store, capture_id + 100)


def test_undo_of_a_retake_brings_the_replaced_reference_back(window, qtbot, tmp_path):
    """R then a shot replaces the reference; Ctrl+Z makes the old one current again (its thumbnail
    back in the strip), Ctrl+Shift+Z the retake; the project file keeps both, one current."""
    from PySide6.QtCore import QSize

    from surveyor.ui.images import fit, thumbnail_pixmap
    from surveyor.ui.tabs.capture_panels import THUMB_H, THUMB_W

    assert window.create_project(tmp_path / "retake.survey", demo_site=True)
    window.context.devices.start()
    project = window.context.project
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    capture.jump_to("a", 1)
    qtbot.waitUntil(lambda: bool(capture.session.range_readings), timeout=10000)
    with qtbot.waitSignal(capture.committed, timeout=20000) as first:
        capture.shoot_anyway()
    capture.retake()
    assert (capture.target.label, capture.target.heading) == ("a", 1)
    qtbot.waitUntil(lambda: bool(capture.session.range_readings), timeout=10000)
    with qtbot.waitSignal(capture.committed, timeout=20000) as second:
        capture.shoot_anyway()
    old, new = first.args[0], second.args[0]

    def current() -> list[int]:
        return [c.id for c in project.captures("reference") if (c.point_label, c.heading) == ("a", 1)]

    def strip_shows(capture_id: int) -> bool:
        expected = fit(thumbnail_pixmap(project.store, capture_id), QSize(THUMB_W, THUMB_H))
        return capture.strip.thumbs[1].pixmap().toImage() == expected.toImage()

    undo = window.context.undo
    assert current() == [new] and undo.undoText() == "retake a h1"
    undo.undo()
    assert current() == [old] and [c.id for c in project.store.retaken(old)] == [new]
    assert strip_shows(old)
    undo.redo()
    assert current() == [new] and strip_shows(new)
    assert len(project.store.captures(history=True)) == 2
