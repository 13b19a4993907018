"""The Capture tab's panels: what the operator reads while shooting (views only, no survey logic).

The key read-outs (target, heading error, position deviation, verdict, shutter feedback) sit in
one panel that is always visible; the details (pitch/roll, steadiness, the readings and the typed
entry, the check table) scroll when the window is small (a 1280×720 field laptop).
"""

from __future__ import annotations

import html

from PySide6.QtCore import QEvent, QSize, Qt, Signal
from PySide6.QtGui import QColor, QKeyEvent, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (
    QComboBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSizePolicy,
    QVBoxLayout,
    QWidget,
)

from surveyor.ui.images import fit

VERDICT_COLOURS = {"pass": "#c8f0c8", "warn": "#ffe08a", "fail": "#ffb3b3", "idle": "#e8e8e8"}
THUMB_BORDERS = {"pass": "#30a040", "warn": "#f0a020", "fail": "#d02020"}
THUMB_W, THUMB_H = 80, 60
SELECTED_FRAME = "#1e5bd8"


def colour(label: QLabel, verdict: str) -> None:
    """Paint ``label`` by verdict (pass / warn / fail / idle), black text on every theme."""
    label.setStyleSheet(f"background: {VERDICT_COLOURS[verdict]}; color: black")


def wrapping_label(text: str, name: str) -> QLabel:
    """A label that wraps instead of widening the window (a long verdict once grew it by 400 px)."""
    label = QLabel(text, objectName=name)
    label.setWordWrap(True)
    label.setMargin(3)
    label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
    label.setMinimumWidth(120)
    return label


class KeyReadouts(QGroupBox):
    """Target, survey progress, heading, position, verdict and the last shutter press: never hidden."""

    def __init__(self) -> None:
        super().__init__("Target")
        self.target = wrapping_label("no plan", "targetLabel")
        font = self.target.font()
        font.setPointSize(font.pointSize() + 3)
        font.setBold(True)
        self.target.setFont(font)
        self.progress = wrapping_label("", "captureProgress")
        self.heading = wrapping_label("–", "headingLabel")
        self.position = wrapping_label("–", "positionLabel")
        self.verdict = wrapping_label("no shot yet", "verdictLabel")
        self.shutter = wrapping_label("shutter: ready", "shutterLabel")
        form = QFormLayout(self)
        form.setRowWrapPolicy(QFormLayout.RowWrapPolicy.DontWrapRows)
        form.addRow(self.target)
        form.addRow("Survey", self.progress)
        form.addRow("Heading", self.heading)
        form.addRow("Position", self.position)
        form.addRow("Last shot", self.verdict)
        form.addRow("Shutter", self.shutter)

    def show_shutter(self, text: str, state: str) -> None:
        """``state``: ``pass`` accepted, ``warn`` queued/ignored, ``fail`` refused."""
        self.shutter.setText(text)
        colour(self.shutter, state)


class DistanceEdit(QLineEdit):
    """The typed-distance field. It takes digits, the decimal mark and unit letters (so ``1500mm``
    types), Enter adds the reading and is never a shutter press, Esc leaves the field; Space, R and
    N stay the tab's keys (shoot, retake, skip) so the operator is never trapped in it."""

    #: Esc was pressed: the controller takes the focus back.
    escaped = Signal()

    PASS_THROUGH = (Qt.Key.Key_Space, Qt.Key.Key_R, Qt.Key.Key_N)
    OWN = (Qt.Key.Key_Return, Qt.Key.Key_Enter, Qt.Key.Key_Escape)

    def __init__(self) -> None:
        super().__init__(objectName="readingEdit")
        self.setPlaceholderText("distance + Enter (Esc leaves)")

    def event(self, event: QEvent) -> bool:
        if event.type() == QEvent.Type.ShortcutOverride and isinstance(event, QKeyEvent):
            key = event.key()
            if key in self.OWN:
                event.accept()  # Enter is the reading's, not the shutter remote's
                return True
            if key in self.PASS_THROUGH and not event.modifiers() & ~Qt.KeyboardModifier.ShiftModifier:
                event.ignore()  # let the tab's shortcut have it
                return True
        return super().event(event)

    def keyPressEvent(self, event: QKeyEvent) -> None:
        if event.key() == Qt.Key.Key_Escape:
            self.clearFocus()
            self.escaped.emit()
            return
        super().keyPressEvent(event)


class PositionDetails(QGroupBox):
    """The rangefinder readings of the point, the typed entry and *Measure position*."""

    def __init__(self) -> None:
        super().__init__("Position (rangefinder)")
        self.readings = wrapping_label("no readings", "readingsLabel")
        self.plane_combo = QComboBox(objectName="readingPlane")
        self.plane_combo.setToolTip("The wall (or the floor) measured to, and the beam direction")
        self.plane_combo.setSizeAdjustPolicy(QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
        self.plane_combo.setMinimumContentsLength(12)
        self.reading_edit = DistanceEdit()
        self.measure_button = QPushButton("Measure position (M)", objectName="measureButton")
        self.measure_button.setShortcut("M")
        typed = QHBoxLayout()
        typed.addWidget(self.plane_combo, 2)
        typed.addWidget(self.reading_edit, 1)
        layout = QVBoxLayout(self)
        layout.addWidget(self.readings)
        layout.addLayout(typed)
        layout.addWidget(self.measure_button)


class AttitudeDetails(QGroupBox):
    """Pitch / roll and steadiness of the phone (the heading is a key read-out)."""

    def __init__(self) -> None:
        super().__init__("Phone attitude")
        self.tilt = wrapping_label("–", "tiltLabel")
        self.hold = wrapping_label("–", "holdLabel")
        form = QFormLayout(self)
        form.addRow("Pitch / roll", self.tilt)
        form.addRow("Steadiness", self.hold)


class ChecksTable(QLabel):
    """The last shot's checks as a coloured table."""

    def __init__(self) -> None:
        super().__init__("", objectName="checksLabel")
        self.setWordWrap(True)
        self.setTextFormat(Qt.TextFormat.RichText)
        self.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        self.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)

    def show_checks(self, checks) -> None:
        rows = "".join(
            f"<tr><td style='background:{VERDICT_COLOURS[str(c.verdict)]}; color:black'>"
            f"&nbsp;{html.escape(c.name)}&nbsp;</td><td>&nbsp;{html.escape(c.message)}</td></tr>"
            for c in checks
        )
        self.setText(f"<table cellspacing='2'>{rows}</table>")


class ShutterButtons(QWidget):
    """Capture, Capture anyway, Retake last, Skip."""

    def __init__(self) -> None:
        super().__init__()
        self.shoot = QPushButton("Capture (Space)", objectName="shootButton")
        self.shoot.setMinimumHeight(34)
        self.force = QPushButton("Anyway (Shift+Space)", objectName="forceButton")
        self.force.setToolTip("Store the shot although a check fails (it is poor in the coverage)")
        self.retake = QPushButton("Retake last (R)", objectName="retakeButton")
        self.skip = QPushButton("Skip (N)", objectName="skipButton")
        first = QHBoxLayout()
        first.addWidget(self.shoot, 2)
        first.addWidget(self.force, 1)
        second = QHBoxLayout()
        second.addWidget(self.retake)
        second.addWidget(self.skip)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addLayout(first)
        layout.addLayout(second)


class ThumbLabel(QLabel):
    """One heading's thumbnail; a press (left or right button) selects it."""

    pressed = Signal()

    def mousePressEvent(self, event) -> None:
        self.pressed.emit()
        super().mousePressEvent(event)


class ThumbStrip(QWidget):
    """The 8 headings of the current point, bordered by verdict; a click selects one (the shot
    *Delete shot* acts on; its right-click menu holds the same action)."""

    #: The selected heading changed (0: none).
    selection_changed = Signal(int)

    def __init__(self) -> None:
        super().__init__()
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.thumbs: dict[int, QLabel] = {}
        #: heading → id of the capture shown there.
        self.captures: dict[int, int] = {}
        self.selected: int | None = None
        self._styles: dict[int, str] = {}
        self._pixmaps: dict[int, QPixmap] = {}  # as fitted, without the selection frame
        for h in range(1, 9):
            label = ThumbLabel(objectName=f"thumb{h}")
            label.setFixedSize(THUMB_W + 6, THUMB_H + 6)
            label.setAlignment(Qt.AlignmentFlag.AlignCenter)
            label.pressed.connect(lambda h=h: self.select(h))
            self.thumbs[h] = label
            layout.addWidget(label)
            self.set_missing(h)
        layout.addStretch(1)
        self.setContextMenuPolicy(Qt.ContextMenuPolicy.ActionsContextMenu)
        self.setToolTip("Click a shot to select it; Del or the right-click menu deletes it (asks first)")

    def _style(self, heading: int, style: str) -> None:
        """The verdict border; the selected one also gets a blue frame inside it (over its picture)."""
        self._styles[heading] = style
        selected = heading == self.selected
        self.thumbs[heading].setStyleSheet(style + ("; background: #9cc3ff" if selected else ""))
        pixmap = self._pixmaps.get(heading)
        if pixmap is not None:
            if selected:
                pixmap = pixmap.copy()
                painter = QPainter(pixmap)
                painter.setPen(QPen(QColor(SELECTED_FRAME), 6))
                painter.drawRect(pixmap.rect())
                painter.end()
            self.thumbs[heading].setPixmap(pixmap)

    def select(self, heading: int | None) -> None:
        """Select ``heading`` (1…8) or nothing (``None``)."""
        previous, self.selected = self.selected, heading
        for h in {previous, heading} - {None}:
            self._style(h, self._styles[h])
        self.selection_changed.emit(heading or 0)

    def selected_capture(self) -> int | None:
        """The id of the capture in the selected thumbnail (``None``: none selected, or missing)."""
        return None if self.selected is None else self.captures.get(self.selected)

    def set_missing(self, heading: int) -> None:
        widget = self.thumbs[heading]
        widget.clear()
        self.captures.pop(heading, None)
        self._pixmaps.pop(heading, None)
        widget.setText(f"h{heading}\n{45 * (heading - 1)}°\nmissing")
        self._style(heading, "border: 3px solid #d0d0d0; background: #f4f4f4; color: black")

    def set_thumb(self, heading: int, pixmap: QPixmap, verdict: str, capture_id: int | None = None) -> None:
        self._pixmaps[heading] = fit(pixmap, QSize(THUMB_W, THUMB_H))
        if capture_id is not None:
            self.captures[heading] = capture_id
        self._style(heading, f"border: 3px solid {THUMB_BORDERS.get(verdict, '#d0d0d0')}")
