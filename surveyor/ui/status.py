"""The status bar: each device's state, its last reading and the reading's age.

Four indicators with readings do not fit beside each other on a 1280 px laptop screen at full
length, and a QLabel cannot be narrower than its text: the status bar then overflowed and the
right-most indicator was cut off. Each indicator therefore asks for its full text but accepts
being narrowed down to ``kind: state…``; what does not fit is elided with "…" (the whole text is
in the tooltip), so every indicator stays inside the window with its state readable.
"""

from __future__ import annotations

import time

from PySide6.QtCore import QSize, Qt, QTimer
from PySide6.QtGui import QPainter, QPaintEvent, QPalette
from PySide6.QtWidgets import QLabel, QSizePolicy, QStatusBar, QStyle, QStyleOption, QWidget

#: Background colours by condition (readable on light and dark themes with black text).
COLOURS = {"ok": "#c8f0c8", "stale": "#ffe08a", "error": "#ffb3b3", "idle": "#e0e0e0"}
DEVICE_KINDS = ("camera", "rangefinder", "phone", "trigger")


def _age_text(age_s: float) -> str:
    """``now``, ``0.4 s``, ``12 s``, ``5 min``: short, so four indicators fit a 1280 px status bar."""
    if age_s < 0.05:
        return "now"
    if age_s < 10:
        return f"{age_s:.1f} s"
    if age_s < 120:
        return f"{age_s:.0f} s"
    return f"{age_s / 60:.0f} min"


class DeviceIndicator(QLabel):
    """``camera: ready · 20.1 fps · 0.1 s`` with a background colour by condition.

    Parameters
    ----------
    kind:
        Device kind shown as the label's prefix.
    stale_after_s:
        A reading older than this (seconds) is shown as stale (yellow); ``None`` never goes stale
        (the trigger only reports when pressed).
    """

    def __init__(self, kind: str, stale_after_s: float | None = 2.0, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.kind = kind
        self.setObjectName(f"status_{kind}")
        self.stale_after_s = stale_after_s
        self.state = "disconnected"
        self.reason = ""
        self.reading = ""
        self.reading_time: float | None = None  # time.monotonic() of the last reading
        self.setMargin(2)
        self.setSizePolicy(QSizePolicy.Policy.Preferred, QSizePolicy.Policy.Preferred)
        self.refresh()

    # -- size: the full text if there is room, ``kind: state…`` at least --------------------------
    def _padding(self) -> int:
        return 2 * self.margin() + 8

    def minimumSizeHint(self) -> QSize:
        hint = super().minimumSizeHint()
        width = self.fontMetrics().horizontalAdvance(f"{self.kind}: {self.state}…") + self._padding()
        return QSize(min(hint.width(), width), hint.height())

    def sizeHint(self) -> QSize:
        hint = super().sizeHint()
        return QSize(self.fontMetrics().horizontalAdvance(self.text()) + self._padding(), hint.height())

    def shown_text(self) -> str:
        """The text as drawn: the whole of it, or its start elided with "…" to the width given."""
        width = self.contentsRect().width() - self._padding() + 4
        return self.fontMetrics().elidedText(self.text(), Qt.TextElideMode.ElideRight, max(0, width))

    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        option = QStyleOption()
        option.initFrom(self)
        self.style().drawPrimitive(QStyle.PrimitiveElement.PE_Widget, option, painter, self)  # the colour
        painter.setPen(self.palette().color(QPalette.ColorRole.WindowText))
        rect = self.contentsRect().adjusted(self.margin() + 2, 0, -self.margin() - 2, 0)
        painter.drawText(rect, Qt.AlignmentFlag.AlignVCenter | Qt.AlignmentFlag.AlignLeft, self.shown_text())

    def set_state(self, state: str, reason: str = "") -> None:
        self.state, self.reason = state, reason
        self.refresh()

    def set_reading(self, text: str, timestamp: float | None = None) -> None:
        """Record a reading; ``timestamp`` is ``time.monotonic()`` seconds (now when ``None``)."""
        self.reading = text
        self.reading_time = time.monotonic() if timestamp is None else timestamp
        self.refresh()

    def age_s(self) -> float | None:
        return None if self.reading_time is None else max(0.0, time.monotonic() - self.reading_time)

    def condition(self) -> str:
        """``ok``, ``stale``, ``error`` or ``idle`` (not connected)."""
        if self.state == "error":
            return "error"
        if self.state in ("disconnected", "connecting"):
            return "idle"
        age = self.age_s()
        if self.stale_after_s is not None and (age is None or age > self.stale_after_s):
            return "stale"
        return "ok"

    def refresh(self) -> None:
        parts = [f"{self.kind}: {self.state}"]
        if self.reading:
            parts.append(self.reading)
        age = self.age_s()
        if age is not None:
            parts.append(_age_text(age))
        self.setText(" · ".join(parts))
        condition = self.condition()
        self.setStyleSheet(f"QLabel {{ background: {COLOURS[condition]}; color: black; border-radius: 3px }}")
        tip = f"{self.kind} is {self.state}"
        if self.reason:
            tip += f": {self.reason}"
        self.setToolTip(f"{tip}\n{self.text()}")


class DeviceStatusBar(QStatusBar):
    """A status bar with one :class:`DeviceIndicator` per device kind, refreshed twice a second."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("statusBar")
        self.indicators: dict[str, DeviceIndicator] = {}
        for kind in DEVICE_KINDS:
            # The trigger reports only when pressed and the rangefinder only when measuring: an
            # old reading of theirs is no fault (the Capture tab judges readings per point).
            indicator = DeviceIndicator(kind, None if kind in ("trigger", "rangefinder") else 2.0, self)
            self.indicators[kind] = indicator
            self.addPermanentWidget(indicator)
        self._timer = QTimer(self)
        self._timer.setInterval(500)
        self._timer.timeout.connect(self._tick)
        self._timer.start()

    def _tick(self) -> None:
        for indicator in self.indicators.values():
            indicator.refresh()

    def stop(self) -> None:
        self._timer.stop()
