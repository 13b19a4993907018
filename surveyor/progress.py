"""Progress reporting and cooperative cancellation for long pure-core work.

Long work is a plain function taking ``progress: Progress | None``. It calls
``progress(fraction, message)`` now and then and ``progress.check()`` (via :func:`report`) at
safe points; a cancelled task raises :class:`Cancelled`. The GUI adapter and the CLI both
build a :class:`Progress` and pass it in, so one code path serves both.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from surveyor.errors import SurveyorError

ProgressCallback = Callable[[float, str], None]


class Cancelled(SurveyorError):
    """Raised inside a long task when its :class:`Progress` was cancelled."""


class Progress:
    """A progress sink with a thread-safe cancel flag.

    Parameters
    ----------
    callback:
        Receives ``(fraction in [0, 1], message)``; may be ``None``.
    """

    def __init__(self, callback: ProgressCallback | None = None) -> None:
        self._callback = callback
        self._cancel = threading.Event()

    def __call__(self, fraction: float, message: str = "") -> None:
        self.check()
        if self._callback is not None:
            self._callback(min(max(float(fraction), 0.0), 1.0), message)

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def check(self) -> None:
        """Raise :class:`Cancelled` if cancellation was requested."""
        if self._cancel.is_set():
            raise Cancelled("cancelled")

    def sub(self, start: float, stop: float) -> Progress:
        """A child progress mapping its [0, 1] onto ``[start, stop]`` of this one."""
        parent = self

        def forward(fraction: float, message: str) -> None:
            parent(start + (stop - start) * fraction, message)

        child = Progress(forward)
        child._cancel = self._cancel
        return child


def report(progress: Progress | None, fraction: float, message: str = "") -> None:
    """Report to ``progress`` if given (and raise :class:`Cancelled` if it was cancelled)."""
    if progress is not None:
        progress(fraction, message)
