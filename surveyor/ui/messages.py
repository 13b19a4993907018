"""Readable error messages for people: one sentence, no traceback (the log keeps the detail)."""

from __future__ import annotations

import logging
import sys
import traceback
from types import TracebackType

from PySide6.QtWidgets import QMessageBox, QWidget

from surveyor.errors import SurveyorError

log = logging.getLogger(__name__)


def describe(error: BaseException) -> str:
    """A one-paragraph description of ``error`` fit for a dialog or the status bar."""
    if isinstance(error, SurveyorError):
        return str(error) or type(error).__name__
    if isinstance(error, OSError):
        where = f" ({error.filename})" if error.filename else ""
        return f"{error.strerror or error}{where}"
    text = str(error).strip().splitlines()
    detail = text[0] if text else ""
    kind = type(error).__name__
    return f"Unexpected problem ({kind}){': ' + detail if detail else ''}. See the log for details."


def show_error(parent: QWidget | None, title: str, error: BaseException | str) -> None:
    """Log ``error`` with its traceback and show the person a short message box."""
    message = error if isinstance(error, str) else describe(error)
    if isinstance(error, SurveyorError):
        log.error("%s: %s", title, message)  # a user mistake: no traceback, even in the log
    elif isinstance(error, BaseException):
        log.error("%s: %s", title, message, exc_info=(type(error), error, error.__traceback__))
    else:
        log.error("%s: %s", title, message)
    box = QMessageBox(QMessageBox.Icon.Warning, title, message, QMessageBox.StandardButton.Ok, parent)
    box.setObjectName("errorDialog")
    box.open()  # window-modal but non-blocking: tests and the event loop keep turning


def ask(parent: QWidget | None, text: str) -> bool:
    """A Yes/No question (No is the default); ``True`` for Yes."""
    answer = QMessageBox.question(
        parent,
        "Surveyor",
        text,
        QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
        QMessageBox.StandardButton.No,
    )
    return answer == QMessageBox.StandardButton.Yes


class ExceptionGuard:
    """Turns an exception that escaped a Qt slot (PySide6 hands it to ``sys.excepthook``) into a
    log line with its traceback and one readable dialog, instead of a traceback on stderr.

    A hook installed before (e.g. pytest-qt's) is still called, so tests keep failing on it; the
    interpreter's own default (print to stderr) is not. At most one dialog is open at a time:
    a slot failing on every timer tick must not bury the window under dialogs.
    """

    def __init__(self, parent: QWidget | None) -> None:
        self.parent = parent
        self.previous = sys.excepthook
        self.dialog: QMessageBox | None = None
        self.count = 0

    def install(self) -> None:
        sys.excepthook = self.hook

    def uninstall(self) -> None:
        if sys.excepthook == self.hook:
            sys.excepthook = self.previous

    def hook(self, kind: type[BaseException], error: BaseException, tb: TracebackType | None) -> None:
        if issubclass(kind, KeyboardInterrupt | SystemExit):
            sys.__excepthook__(kind, error, tb)
            return
        self.count += 1
        message = describe(error)
        log.error("unexpected error: %s\n%s", message, "".join(traceback.format_exception(kind, error, tb)))
        if self.dialog is None or not self.dialog.isVisible():
            self.dialog = QMessageBox(
                QMessageBox.Icon.Critical,
                "Unexpected problem",
                message,
                QMessageBox.StandardButton.Ok,
                self.parent,
            )
            self.dialog.setObjectName("exceptionDialog")
            self.dialog.setInformativeText("The work so far is saved. The log (View ▸ Log) has the details.")
            self.dialog.open()
        if self.previous is not sys.__excepthook__:
            self.previous(kind, error, tb)
