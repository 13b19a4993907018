"""What all tabs share: the context, a background runner with a progress bar, tab switching."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QHBoxLayout, QProgressBar, QPushButton, QScrollArea, QWidget

from surveyor.qt.worker import TaskRunner
from surveyor.ui.context import AppContext
from surveyor.ui.messages import show_error


def vertical_scroll(content: QWidget, object_name: str = "") -> QScrollArea:
    """``content`` in a frameless area that scrolls up and down only: the side panels of the tabs,
    so their read-outs stay reachable on a 1280×720 screen without a sideways scroll bar."""
    scroll = QScrollArea(objectName=object_name)
    scroll.setWidgetResizable(True)
    scroll.setFrameShape(QScrollArea.Shape.NoFrame)
    scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
    scroll.setWidget(content)
    return scroll


class Tab(QWidget):
    """Base of the tabs: holds the :class:`AppContext` and the tab's :class:`TaskRunner`.

    Signals
    -------
    request_tab(str):
        Ask the window to show another tab by its object name (e.g. ``"captureTab"``).
    request_capture(str, int):
        Ask the window to aim the Capture tab at a point and heading (e.g. from the gaps list).
    """

    request_tab = Signal(str)
    request_capture = Signal(str, int)

    def __init__(self, context: AppContext, name: str) -> None:
        super().__init__()
        self.setObjectName(name)
        self.context = context
        self.runner = TaskRunner(self, synchronous=context.synchronous)

    def runners(self) -> list[TaskRunner]:
        return [self.runner]

    def shutdown(self) -> None:
        """Stop timers and threads of this tab (the window calls it at close)."""

    def error(self, title: str, error: BaseException | str) -> None:
        show_error(self, title, error)


class ProgressRow(QWidget):
    """A progress bar with its message and a Cancel button, bound to a :class:`TaskRunner`."""

    def __init__(self, runner: TaskRunner, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.bar = QProgressBar()
        self.bar.setRange(0, 1000)
        self.bar.setTextVisible(True)
        self.bar.setFormat("idle")
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(runner.cancel)
        layout.addWidget(self.bar, 1)
        layout.addWidget(self.cancel_button)
        runner.started.connect(self._started)
        runner.progressed.connect(self._progress)
        runner.succeeded.connect(lambda _r: self._end("done", 1000))
        runner.failed.connect(lambda _e: self._end("failed", 0))
        runner.cancelled.connect(lambda: self._end("cancelled", 0))

    def _started(self, name: str) -> None:
        self.bar.setValue(0)
        self.bar.setFormat(f"{name}…")
        self.cancel_button.setEnabled(True)

    def _progress(self, fraction: float, message: str) -> None:
        self.bar.setValue(round(fraction * 1000))
        self.bar.setFormat(f"{message} — %p%" if message else "%p%")

    def _end(self, text: str, value: int) -> None:
        self.bar.setValue(value)
        self.bar.setFormat(text)
        self.cancel_button.setEnabled(False)
