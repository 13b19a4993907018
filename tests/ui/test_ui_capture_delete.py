"""Deleting a wrong shot in the Capture tab (issue 10), through the real widgets: select its
thumbnail, Del, the confirmation dialog naming it, Ctrl+Z / Ctrl+Shift+Z; the deleted shot leaves
coverage, the references and the session's done targets; deleting a retake does not bring the
replaced shot back, and undo walks back through the delete and then the retake."""

from __future__ import annotations

from PySide6.QtCore import QSize, Qt, QTimer
from PySide6.QtGui import QAction
from PySide6.QtWidgets import QApplication, QMessageBox

from surveyor.geometry.pipeline import LocalizerParams
from surveyor.ui.images import fit, thumbnail_pixmap
from surveyor.ui.messages import ask
from surveyor.ui.tabs.capture_panels import SELECTED_FRAME, THUMB_H, THUMB_W
from surveyor.workflows.references import reference_captures


def answer_next_question(button: QMessageBox.StandardButton, seen: list[str]) -> None:
    """Click ``button`` in the next modal message box (the real one ``ask`` opens), noting its text."""

    def poll() -> None:
        box = QApplication.activeModalWidget()
        if isinstance(box, QMessageBox):
            seen.append(box.text())
            box.button(button).click()
        else:
            QTimer.singleShot(20, poll)

    QTimer.singleShot(0, poll)


def refocus(qtbot, window, widget) -> None:
    """Wait until ``window`` is active again after a modal dialog (keyboard shortcuts need that)."""
    window.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is window)
    widget.setFocus()


def shoot(qtbot, capture) -> int:
    qtbot.waitUntil(lambda: bool(capture.session.range_readings), timeout=10000)
    with qtbot.waitSignal(capture.committed, timeout=20000) as shot:
        capture.shoot_anyway()
    return shot.args[0]


def test_delete_a_retaken_shot_asks_names_it_and_undo_restores_it(window, qtbot, tmp_path):
    assert window.create_project(tmp_path / "delete.survey", demo_site=True)
    window.context.devices.start()
    project, undo = window.context.project, window.context.undo
    capture, coverage = window.tab_by_name["captureTab"], window.tab_by_name["coverageTab"]
    window.show_tab("captureTab")
    capture.jump_to("a", 1)
    old = shoot(qtbot, capture)
    capture.retake()
    new = shoot(qtbot, capture)  # replaces old at a h1 (undoable: "retake a h1")
    other = shoot(qtbot, capture)  # a h2
    strip = capture.strip
    assert strip.captures == {1: new, 2: other}

    def current() -> list[int]:
        return [c.id for c in project.captures("reference") if (c.point_label, c.heading) == ("a", 1)]

    def strip_shows(capture_id: int) -> bool:
        expected = fit(thumbnail_pixmap(project.store, capture_id), QSize(THUMB_W, THUMB_H))
        return strip.thumbs[1].pixmap().toImage() == expected.toImage()

    def done() -> set:
        return {(t.label, t.heading) for t in capture.session.done}

    # Del with no thumbnail selected: a dialog says what to do, nothing is deleted.
    capture.setFocus()
    qtbot.keyClick(capture, Qt.Key.Key_Delete)
    qtbot.waitUntil(lambda: window.findChild(QMessageBox, "errorDialog") is not None)
    assert "click a thumbnail" in window.findChild(QMessageBox, "errorDialog").text()
    window.findChild(QMessageBox, "errorDialog").close()
    assert current() == [new]

    # Click h1's thumbnail, press Del: the real confirmation names the shot; No keeps it.
    qtbot.mouseClick(strip.thumbs[1], Qt.MouseButton.LeftButton)
    assert strip.selected == 1 and strip.selected_capture() == new
    frame = strip.thumbs[1].pixmap().toImage().pixelColor(1, THUMB_H // 2)
    assert frame.name() == SELECTED_FRAME  # the selection is drawn over the picture
    capture.confirm = lambda text: ask(capture, text)
    asked: list[str] = []
    name = project.store.capture(new).name
    answer_next_question(QMessageBox.StandardButton.No, asked)
    qtbot.keyClick(capture, Qt.Key.Key_Delete)
    assert len(asked) == 1 and name in asked[0] and "point a heading 1" in asked[0], asked
    assert "stays history" in asked[0] and "Ctrl+Z" in asked[0]
    assert current() == [new] and strip.captures[1] == new

    # Yes deletes it: h1 has no reference (the retaken shot is NOT back), everywhere.
    refocus(qtbot, window, capture)  # the tab asks for the focus back; activation is asynchronous
    answer_next_question(QMessageBox.StandardButton.Yes, asked)
    qtbot.keyClick(capture, Qt.Key.Key_Delete)
    assert len(asked) == 2
    assert current() == [] and project.store.capture(new).deleted_at is not None
    assert 1 not in strip.captures and "missing" in strip.thumbs[1].text()
    assert (capture.target.label, capture.target.heading) == ("a", 1)  # the next shot fills it
    assert ("a", 1) not in done() and ("a", 2) in done()
    assert "deleted" in capture.readouts.shutter.text()
    ids = {c.id for c in reference_captures(project.store, LocalizerParams(k=1))}
    assert ids == {other}
    window.show_tab("coverageTab")  # recomputed when shown (the delete marked it stale)
    assert [s.value for s in coverage.coverage.rose("a")][:2] == ["missing", "good"]
    assert coverage.summary.text().startswith("1/")
    window.show_tab("captureTab")
    refocus(qtbot, window, capture)

    # Ctrl+Z restores it (current again, thumbnail back); Ctrl+Z again undoes the retake.
    assert undo.undoText() == f"delete {name}"
    qtbot.keyClick(capture, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    assert current() == [new] and strip_shows(new) and ("a", 1) in done()
    qtbot.keyClick(capture, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    assert current() == [old] and strip_shows(old)
    # Ctrl+Shift+Z redoes the retake, then the delete: again no reference at a h1.
    redo = Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier
    qtbot.keyClick(capture, Qt.Key.Key_Z, redo)
    assert current() == [new]
    qtbot.keyClick(capture, Qt.Key.Key_Z, redo)
    assert current() == [] and "missing" in strip.thumbs[1].text()
    assert len(project.store.captures(history=True, deleted=True)) == 3  # nothing left the file


def test_the_delete_action_is_in_the_menus_and_spares_the_distance_field(window, qtbot, tmp_path):
    assert window.create_project(tmp_path / "menus.survey", demo_site=True)
    window.context.devices.start()
    capture = window.tab_by_name["captureTab"]
    window.show_tab("captureTab")
    capture.jump_to("a", 1)
    shot = shoot(qtbot, capture)
    assert capture.deleter.action in capture.strip.actions()  # the thumbnails' right-click menu
    assert capture.strip.contextMenuPolicy() == Qt.ContextMenuPolicy.ActionsContextMenu
    asked: list[str] = []
    capture.confirm = lambda text: asked.append(text) or True
    # Del typed in the distance field edits the field; it deletes no shot.
    qtbot.mouseClick(capture.strip.thumbs[1], Qt.MouseButton.LeftButton)
    field = capture.position.reading_edit
    field.setFocus()
    qtbot.keyClicks(field, "15")
    field.setCursorPosition(0)
    qtbot.keyClick(field, Qt.Key.Key_Delete)
    assert field.text() == "5" and not asked
    # Edit ▸ Delete selected shot… does what Del does.
    menu_action = window.findChild(QAction, "actionEditDeleteShot")
    menu_action.trigger()
    assert asked and window.context.project.store.capture(shot).deleted_at is not None
