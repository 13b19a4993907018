"""The log dock: Python ``logging`` shown in a dock and written to a file."""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

from PySide6.QtCore import QObject, Qt, Signal
from PySide6.QtGui import QFontDatabase
from PySide6.QtWidgets import QDockWidget, QPlainTextEdit, QWidget

FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


class _Relay(QObject):
    line = Signal(str)


class QtLogHandler(logging.Handler):
    """Forwards records (from any thread) to the GUI through a queued signal."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.relay = _Relay()
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(RuntimeError):  # the dock is gone at shutdown
            self.relay.line.emit(self.format(record))


class LogDock(QDockWidget):
    """A read-only text view of the ``surveyor`` logger, capped at 5000 lines."""

    def __init__(self, log_file: Path | None = None, parent: QWidget | None = None) -> None:
        super().__init__("Log", parent)
        self.setObjectName("logDock")
        self.view = QPlainTextEdit(readOnly=True)
        self.view.setMaximumBlockCount(5000)
        self.view.setFont(QFontDatabase.systemFont(QFontDatabase.SystemFont.FixedFont))
        self.setWidget(self.view)
        self.setAllowedAreas(Qt.DockWidgetArea.BottomDockWidgetArea | Qt.DockWidgetArea.RightDockWidgetArea)
        self.handler = QtLogHandler()
        self.handler.relay.line.connect(self.view.appendPlainText)
        self._logger = logging.getLogger("surveyor")
        self._logger.setLevel(logging.INFO)
        self._logger.addHandler(self.handler)
        self.file_handler: logging.FileHandler | None = None
        if log_file is not None:
            log_file.parent.mkdir(parents=True, exist_ok=True)
            self.file_handler = logging.FileHandler(log_file, encoding="utf-8")
            self.file_handler.setLevel(logging.DEBUG)
            self.file_handler.setFormatter(logging.Formatter(FORMAT))
            self._logger.addHandler(self.file_handler)

    def detach(self) -> None:
        """Remove the handlers (at window close) so no record reaches a deleted widget."""
        self._logger.removeHandler(self.handler)
        if self.file_handler is not None:
            self._logger.removeHandler(self.file_handler)
            self.file_handler.close()
