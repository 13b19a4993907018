"""Readable error messages for people: one sentence, no traceback (the log keeps the detail)."""

from __future__ import annotations

import logging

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
