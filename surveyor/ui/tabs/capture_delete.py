"""Deleting a shot from the Capture tab: the selected thumbnail, Del / its right-click menu /
*Delete shot…*, a confirmation that names the capture, and Edit ▸ Undo (Ctrl+Z) that restores it.

The delete is :func:`surveyor.workflows.capture.delete_capture` (soft: the capture stays in the
project file as deleted, restorable) through :meth:`surveyor.ui.project.ProjectModel.delete_capture`,
pushed on the window's undo stack as :class:`surveyor.ui.undo.DeleteShot`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from PySide6.QtCore import Qt
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import QWidget

from surveyor.errors import UserInputError
from surveyor.ui.tabs.capture_panels import ThumbStrip
from surveyor.ui.undo import DeleteShot
from surveyor.workflows.capture import describe_capture

log = logging.getLogger(__name__)


def confirmation_text(store, capture) -> str:
    """What the confirmation asks: the capture named, what becomes of its slot and its history."""
    text = f"Delete the shot {describe_capture(capture)}?"
    if capture.role == "reference" and capture.replaced_by is None and capture.heading is not None:
        text += f"\n\nPoint {capture.point_label} heading {capture.heading} then has no reference"
        older = store.retaken(capture.id)
        if older:
            text += f" (the shot it replaced, {older[-1].name}, stays history: it does not come back)"
        text += "."
    return text + "\n\nIt stays in the project file as deleted: Edit ▸ Undo (Ctrl+Z) restores it."


class ShotDeleter:
    """The Capture tab's *Delete shot…* action over its thumbnail strip.

    Parameters
    ----------
    tab:
        The Capture tab (the action's shortcut context, the dialogs' parent); it has ``project``,
        ``context.undo``, ``confirm(text) -> bool`` and ``error(title, error)``.
    strip:
        The thumbnail strip whose selected shot is deleted.
    changed:
        Called after a delete, undo or redo (the tab refreshes its session, strip and progress).
    """

    def __init__(self, tab: QWidget, strip: ThumbStrip, changed: Callable[[], None]) -> None:
        self.tab, self.strip, self.changed = tab, strip, changed
        self.action = QAction("Delete shot… (Del)", tab)
        self.action.setObjectName("actionDeleteShot")
        self.action.setShortcut(QKeySequence(Qt.Key.Key_Delete))
        self.action.setShortcutContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
        self.action.setToolTip("Delete the selected shot (asks first; Ctrl+Z restores it)")
        self.action.triggered.connect(self.delete_selected)
        tab.addAction(self.action)  # Del anywhere in the tab (the distance field keeps its own Del)
        strip.addAction(self.action)  # the thumbnails' right-click menu

    def delete_selected(self) -> bool:
        """Delete the selected shot after asking; ``True`` when it was deleted."""
        tab = self.tab
        capture_id = self.strip.selected_capture()
        if capture_id is None or not tab.project.is_open:
            what = "has no shot" if self.strip.selected is not None else "is selected"
            heading = f"h{self.strip.selected} " if self.strip.selected is not None else "no heading "
            tab.error("Delete shot", f"{heading}{what}: click a thumbnail of a stored shot first")
            return False
        store = tab.project.store
        capture = store.capture(capture_id)
        answer = tab.confirm(confirmation_text(store, capture))
        tab.window().activateWindow()  # the keys (Space, Del, Ctrl+Z) are the tab's again after the
        tab.setFocus()  # dialog, also where no window manager hands the focus back
        if not answer:
            return False
        try:
            tab.project.delete_capture(capture_id)
        except UserInputError as error:
            tab.error("Delete shot", error)
            return False
        log.info("deleted capture %s", describe_capture(capture))
        text = f"delete {capture.name}"
        tab.context.undo.push(DeleteShot(tab.project, capture_id, text, tab.error, self.changed))
        self.strip.select(None)
        self.changed()
        if capture.role == "reference" and capture.point_label is not None and capture.heading is not None:
            tab.jump_to(capture.point_label, capture.heading)  # the next shot fills the gap
        tab.readouts.show_shutter(f"deleted {capture.name} (Ctrl+Z restores it)", "warn")
        return True
