"""The tabs and dialogs one by one, on the real window (offscreen, small renders, manual clock)."""

from __future__ import annotations

import os
import time

import cv2
import numpy as np
import pytest
from PySide6.QtCore import Qt


def test_settings_dialog_validates_and_saves(window, qtbot, tmp_path):
    from surveyor.ui.settings import SettingsStore
    from surveyor.ui.settings_dialog import SettingsDialog

    dialog = SettingsDialog(window.context.settings.value, window)
    qtbot.addWidget(dialog)
    dialog.accepted_settings.connect(window._apply_settings)
    dialog.url_edits["camera_url"].setText("")
    dialog.accept()
    assert "Camera URL is empty" in dialog.message.text()
    dialog.url_edits["camera_url"].setText("opencv:0")
    dialog.number_edits["heading_tolerance_deg"].setValue(7.0)
    dialog.accept()
    saved = SettingsStore(tmp_path / "config").load()
    assert saved.camera_url == "opencv:0" and saved.heading_tolerance_deg == 7.0


def test_site_tab_scale_origin_click_add_and_csv(window, qtbot, tmp_path):
    assert window.create_project(tmp_path / "site.survey")
    site = window.tab_by_name["siteTab"]
    # A plan image 400×300 px; until scaled it is shown at 100 px/m from its bottom-left corner.
    image = np.full((300, 400, 3), 255, np.uint8)
    cv2.line(image, (50, 250), (250, 250), (0, 0, 0), 2)
    cv2.imwrite(str(tmp_path / "plan.png"), image)
    with qtbot.waitSignal(site.runner.finished, timeout=5000):
        site.load_image(tmp_path / "plan.png")  # decoded on the tab's worker
    assert site.plan_image is not None and site.floor_plan is not None
    # Scale: the two ends of the 200 px line are 5 m apart → 40 px/m.
    site.set_tool("scale")
    site.scale_distance.setValue(5.0)
    world = site.floor_plan.pixel_to_world
    site.view.click_at(*world((50.0, 250.0)))
    site.view.click_at(*world((250.0, 250.0)))
    assert site.floor_plan.scale_px_per_m == pytest.approx(40.0, rel=1e-6)
    # Origin at the line's left end: that pixel is now (0, 0) m.
    site.set_tool("origin")
    site.view.click_at(*site.floor_plan.pixel_to_world((50.0, 250.0)))
    assert np.allclose(site.floor_plan.pixel_to_world((50.0, 250.0)), 0.0, atol=1e-9)
    assert "40.0 px/m" in site.plan_info.text()
    # Click-to-add, then a block, then the CSV round trip.
    site.set_tool("add")
    site.view.click_at(1.0, 2.0)
    assert site.plan.labels == ["M01"]
    site.block_nx.setValue(2)
    site.block_ny.setValue(2)
    qtbot.mouseClick(site.findChild(type(site.add_paper), "addBlock"), Qt.MouseButton.LeftButton)
    assert len(site.plan) == 5
    site.export_csv(tmp_path / "grid.csv")
    text = (tmp_path / "grid.csv").read_text()
    assert text.splitlines()[0] == "label,x,y,z,kind" and "M01,1,2,1.5,manual" in text
    (tmp_path / "more.csv").write_text("label,x,y\nQ1,3,4\n")
    site.import_csv(tmp_path / "more.csv")
    assert "Q1" in site.plan.labels and len(site.plan) == 6


def test_site_tab_rejects_a_duplicate_block_readably(window, qtbot, tmp_path):
    from PySide6.QtWidgets import QMessageBox

    assert window.create_project(tmp_path / "dup.survey")
    site = window.tab_by_name["siteTab"]
    site.add_paper_block()
    site.add_paper_block()  # same labels again: refused, nothing written
    assert len(site.plan) == 24
    qtbot.waitUntil(lambda: site.findChild(QMessageBox, "errorDialog") is not None)
    assert "duplicate" in site.findChild(QMessageBox, "errorDialog").text()


def test_gap_double_click_jumps_to_capture(window, qtbot, tmp_path):
    assert window.create_project(tmp_path / "gaps.survey", demo_site=True)
    coverage = window.tab_by_name["coverageTab"]
    window.show_tab("coverageTab")
    assert coverage.gaps.count() == 24  # one row per point, not one per gap
    item = coverage.gaps.item(1)  # point b in plan order
    assert item.text() == "b: missing h1, h2, h3, h4, h5, h6, h7, h8"
    coverage._gap_activated(item)
    capture = window.tab_by_name["captureTab"]
    assert window.tabs.currentWidget() is capture
    assert (capture.target.label, capture.target.heading) == ("b", 1)  # its first missing heading
    assert capture.readouts.target.text().startswith("Point b · heading 1")


def test_status_bar_shows_states_ages_and_colours(window, qtbot, tmp_path):
    bar = window.statusBar()
    window.context.devices.start()
    qtbot.waitUntil(lambda: bar.indicators["camera"].state == "ready", timeout=5000)
    camera = bar.indicators["camera"]
    camera.set_reading("20 fps")
    assert camera.condition() == "ok" and "camera: ready · 20 fps" in camera.text()
    camera.set_reading("20 fps", time.monotonic() - 10.0)
    assert camera.condition() == "stale" and "10 s" in camera.text()
    camera.set_state("error", "USB cable unplugged")
    assert camera.condition() == "error" and "unplugged" in camera.toolTip()
    assert "#ffb3b3" in camera.styleSheet()


def test_calibration_wizard_opens_from_the_menu(window, qtbot, tmp_path):
    pytest.importorskip("calib_wizard.ui")
    from PySide6.QtGui import QAction
    from PySide6.QtWidgets import QWizard

    assert window.create_project(tmp_path / "cal.survey")
    window.findChild(QAction, "actionCalibrate").trigger()
    qtbot.waitUntil(lambda: window.findChild(QWizard, "calibrationWizard") is not None)
    wizard = window.findChild(QWizard, "calibrationWizard")
    assert wizard.isVisible()
    wizard.reject()


def test_live_preview_at_least_15_fps_at_912x684(qtbot, tmp_path):
    """The paper camera (912×684) in the virtual building, real clock: the preview keeps up."""
    from surveyor.ui.app import build_window, make_application

    make_application()
    win = build_window(settings_dir=tmp_path / "config", demo=True)
    qtbot.addWidget(win)
    win.confirm = lambda text: True
    win.show()
    win.context.devices.start()
    capture = win.tab_by_name["captureTab"]
    win.show_tab("captureTab")
    assert win.context.devices.camera_model.size == (912, 684)
    qtbot.waitUntil(lambda: capture.preview.frames_shown >= 5, timeout=10000)
    start, frames = time.monotonic(), capture.preview.frames_shown
    qtbot.waitUntil(lambda: capture.preview.frames_shown >= frames + 30, timeout=10000)
    fps = (capture.preview.frames_shown - frames) / (time.monotonic() - start)
    win.close()
    if fps < 15.0 and os.getloadavg()[0] > 2 * (os.cpu_count() or 1):
        pytest.skip(f"machine overloaded (load {os.getloadavg()[0]:.1f}): measured {fps:.1f} fps")
    assert fps >= 15.0, fps
    assert not capture.live.running


def test_sensor_log_is_written_to_the_project(window, qtbot, tmp_path):
    assert window.create_project(tmp_path / "log.survey")
    window.context.devices.start()
    sensors = window.tab_by_name["sensorsTab"]
    window.show_tab("sensorsTab")
    clock = window.context.devices.clock
    qtbot.mouseClick(sensors.log_button, Qt.MouseButton.LeftButton)
    assert sensors.logging and sensors.log_button.text() == "Stop logging"
    for _ in range(5):  # half a second of phone samples at 50 Hz
        count = len(sensors._log_buffer)
        clock.advance(0.1)
        qtbot.waitUntil(lambda n=count: len(sensors._log_buffer) > n, timeout=3000)
    qtbot.waitUntil(lambda: len(sensors.acc) > 10)  # the plots' buffers fill too
    qtbot.mouseClick(sensors.log_button, Qt.MouseButton.LeftButton)
    store = window.context.project.store
    rows = store.sensor_samples(session=sensors._log_session)
    sensors_seen = {r.sensor for r in rows}
    assert {"accelerometer", "magnetometer"} <= sensors_seen and len(rows) >= 40


def test_gui_command_is_registered_and_default():
    from surveyor.cli import build_parser

    args = build_parser().parse_args(["gui", "--demo", "--db", "x.survey"])
    assert args.demo and str(args.db) == "x.survey" and args.func.__module__ == "surveyor.commands.gui"


def test_shutter_remote_key_takes_a_shot(window, qtbot, tmp_path):
    assert window.create_project(tmp_path / "remote.survey", demo_site=True)
    window.context.devices.start()
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    capture.setFocus()
    qtbot.waitUntil(lambda: bool(capture.session.range_readings), timeout=10000)
    with qtbot.waitSignal(capture.committed, timeout=20000) as blocker:
        qtbot.keyClick(capture, Qt.Key.Key_Return)  # the remote's "Enter"
    stored = window.context.project.store.capture(blocker.args[0])
    assert (stored.point_label, stored.heading, stored.name) == ("a", 1, "a_h1.jpg")
    assert stored.quality["verdict"] in ("pass", "warn")
    assert stored.rangefinder["sources"] == ["rangefinder"] * 3


def test_site_plan_points_planes_and_active_calibration_survive_reopen(window, qtbot, tmp_path,
                                                                        place_plan_by_clicks):
    from PySide6.QtWidgets import QMessageBox

    from surveyor.ui.cameras_dialog import CamerasDialog

    path = tmp_path / "reopen.survey"
    assert window.create_project(path)
    site = window.tab_by_name["siteTab"]
    image = np.full((300, 400, 3), 255, np.uint8)
    cv2.imwrite(str(tmp_path / "plan.png"), image)
    with qtbot.waitSignal(site.runner.finished, timeout=5000):
        site.load_image(tmp_path / "plan.png")
    placed = place_plan_by_clicks(site)  # 40 px/m, +X straight up the image
    site.block_nx.setValue(3)
    site.block_ny.setValue(1)
    site.add_block()
    model = site.table_model
    model.setData(model.index(0, 0), "door")  # relabel P01
    model.setData(model.index(1, 1), 7.25)  # move P02 in x
    site.select("P03")
    site.remove_selected()
    planes = site.planes
    planes.add_wall()
    row = next(r for r in range(planes.table.rowCount()) if planes.table.item(r, 0).text() == "wall 1")
    planes.table.item(row, 2).setText("6.5")
    # A calibration that is not the camera's current one, made active in Tools ▸ Cameras.
    store = window.context.project.store
    first = store.add_calibration(
        image_size=(240, 180), fx=200.0, fy=200.0, cx=120, cy=90, dist=[0, 0, 0, 0, 0], camera_name="pocket"
    )
    camera_id = store.calibration(first).camera_id
    store.add_calibration(
        image_size=(240, 180), fx=210.0, fy=210.0, cx=120, cy=90, dist=[0, 0, 0, 0, 0], camera_id=camera_id
    )
    dialog = CamerasDialog(store, window)
    qtbot.addWidget(dialog)
    item = next(
        dialog.tree.topLevelItem(0).child(i)
        for i in range(2)
        if dialog.tree.topLevelItem(0).child(i).data(0, Qt.ItemDataRole.UserRole)[1] == first
    )
    dialog.tree.setCurrentItem(item)
    qtbot.mouseClick(dialog.make_active, Qt.MouseButton.LeftButton)
    assert "active" in dialog.tree.topLevelItem(0).child(0).text(4)

    window.close_project()
    assert site.plan_image is None and len(site.plan) == 0
    assert window.open_project(path)
    restored = site.floor_plan.to_dict()
    assert restored["image_size"] == placed["image_size"] == [400, 300]
    assert restored["origin_px"] == pytest.approx(placed["origin_px"])
    for key in ("scale_px_per_m", "rotation_deg"):
        assert restored[key] == pytest.approx(placed[key])
    assert site.floor_plan.to_dict()["rotation_deg"] == pytest.approx(90.0)
    assert site.plan_image.shape == (300, 400, 3)
    assert site.plan.labels == ["door", "P02"]
    assert site.plan.get("P02").x == pytest.approx(7.25)
    assert planes.references()["wall 1"].coordinate_m == 6.5
    store = window.context.project.store
    assert store.active_calibration(camera_id).id == first
    # Removing a point that has captures is refused with the reason.
    from db import NewCapture
    from surveyor.geometry.attitude import look_rotation

    jpeg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))[1].tobytes()
    store.add_capture(
        NewCapture(
            name="door_h1.jpg",
            image=jpeg,
            camera_id=camera_id,
            position=[0, 0, 1.5],
            rotation_wc=look_rotation(0.0),
            point_label="door",
            heading=1,
        )
    )
    site.select("door")
    site.remove_selected()
    qtbot.waitUntil(lambda: site.findChild(QMessageBox, "errorDialog") is not None)
    assert "has 1 capture" in site.findChild(QMessageBox, "errorDialog").text()
    assert "door" in site.plan.labels


def test_typed_rangefinder_readings_give_the_position(window, qtbot, tmp_path):
    """A real site: planes from the project file, distances typed + Enter (a handheld unit or a
    keyboard-mode rangefinder); the reading is timed when typed and ages as the session says."""
    from PySide6.QtWidgets import QMessageBox

    from surveyor.survey.plan import GridPoint
    from surveyor.survey.position import FloorReferences, ReferencePlane

    assert window.create_project(tmp_path / "typed.survey")
    project = window.context.project
    project.add_points([GridPoint("P1", 2.0, 3.0, 1.5)])
    project.set_references(
        FloorReferences([ReferencePlane("west", "x", 0.0), ReferencePlane("south", "y", 0.0)])
    )
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    choices = [capture.position.plane_combo.itemData(i) for i in range(capture.position.plane_combo.count())]
    assert choices[:3] == [("west", "-x"), ("south", "-y"), ("floor", "-z")]
    clock = window.context.devices.clock
    for text in ("2.010", "3,020", "1.5"):  # a comma works as the decimal mark too
        capture.position.reading_edit.setFocus()
        qtbot.keyClicks(capture.position.reading_edit, text)
        qtbot.keyClick(capture.position.reading_edit, Qt.Key.Key_Return)  # not the shutter while typing
        clock.advance(10.0)
    readings = {r.plane: r for r in capture.session.range_readings}
    assert readings["west"].distance_m == 2.01 and readings["south"].distance_m == 3.02
    assert capture.session.live().rangefinder_age_s == pytest.approx(30.0)  # the oldest reading
    assert "2.2 cm from the plan" in capture.readouts.position.text()  # hypot(1 cm, 2 cm)
    assert window.context.project.captures() == []  # Enter in the field took no shot
    capture.position.reading_edit.setText("far")
    capture.positioning.enter_reading()
    # Said in the position panel, not in a modal dialog in the middle of the walk.
    assert "not a distance" in capture.position.readings.text()
    assert capture.findChild(QMessageBox, "errorDialog") is None
    assert len(capture.session.range_readings) == 3


def test_failed_check_blocks_the_shot_until_capture_anyway(window, qtbot, tmp_path):
    import math

    from surveyor.geometry.attitude import look_rotation
    from surveyor.survey.plan import heading_yaw

    assert window.create_project(tmp_path / "force.survey", demo_site=True)
    devices = window.context.devices
    devices.start()
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    qtbot.waitUntil(lambda: bool(capture.session.range_readings), timeout=10000)
    _, C = devices.operator.get()
    devices.operator.set(look_rotation(heading_yaw(1) + math.radians(25.0)), C)  # turned too far
    devices.clock.advance(1.2)
    capture.shoot()
    qtbot.waitUntil(lambda: "NOT stored" in capture.readouts.verdict.text(), timeout=20000)
    assert "heading" in capture.readouts.verdict.text() and window.context.project.captures() == []
    assert capture.target.label == "a" and capture.target.heading == 1
    with qtbot.waitSignal(capture.committed, timeout=20000) as blocker:
        capture.shoot_anyway()
    stored = window.context.project.store.capture(blocker.args[0])
    assert stored.quality["forced"] is True and stored.quality["verdict"] == "fail"
    assert (
        stored.calibration_id is None
        and len(window.context.project.store.sensor_samples(capture_id=stored.id)) > 0
    )


def test_localization_plan_draws_the_solvers_lines(window):
    """The solver's lines, not rays to the estimate: used solid (the tab's item), every line
    dashed on the plan, each from its reference centre along the solver's direction; every
    retrieved reference is marked, also one without a pose (no ray: fused's PnP decided)."""
    from surveyor.geometry.pipeline import LocalizationResult, PairLine, RetrievedReference
    from surveyor.workflows.localize import Query

    tab = window.tab_by_name["localizationTab"]
    used = PairLine(7, np.array([0.0, 0.0, 1.5]), np.array([0.0, 1.0, 0.0]), 80.0, True, 0.2)
    unused = PairLine(9, np.array([4.0, 0.0, 1.5]), np.array([0.6, 0.8, 0.0]), 20.0, False, 1.5)
    retrieved = [RetrievedReference(i, f"r{i}", 50.0, np.array([x, 0.0, 1.5]), 50, True)
                 for i, x in ((7, 0.0), (9, 4.0), (11, -3.0))]
    result = LocalizationResult(
        "q",
        np.array([0.2, 2.0, 1.5]),
        np.eye(3),
        "fused",
        "fused:lines",
        retrieved,
        0.2,
        0.8,
        0.1,
        {"total": 1.0},
        lines=[used, unused],
    )
    tab._draw(result, Query("q", np.zeros((8, 8, 3), np.uint8)))
    x, y = tab.used_lines.getData()
    segment = np.c_[x, y]
    assert segment.shape == (2, 2) and np.allclose(segment[0], [0.0, 0.0])
    assert np.allclose(segment[1, 0], 0.0) and segment[1, 1] > 2.0  # along +y past the estimate, not to it
    dashed = np.c_[tab.view._lines.getData()]
    assert dashed.shape == (6, 2) and np.allclose(dashed[2], [4.0, 0.0])
    step = dashed[3] - dashed[2]
    assert np.allclose(step / np.linalg.norm(step), [0.6, 0.8])
    assert np.allclose(dashed[4], [-3.0, 0.0]) and np.allclose(dashed[5], dashed[4])  # no ray
    marked = np.c_[tab.view._refs.getData()]
    assert np.allclose(marked, [[0.0, 0.0], [4.0, 0.0], [-3.0, 0.0]])
