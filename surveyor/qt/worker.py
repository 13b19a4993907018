"""Run any long pure-core function off the GUI thread (STYLE.md pattern 3).

A :class:`TaskRunner` takes a plain function ``fn(*args, progress=Progress, **kwargs)`` from the
core, runs it on its own one-thread :class:`QThreadPool` and delivers progress, the result, an
error or the cancellation on the main thread as Qt signals. One task at a time per runner:
submitting a new task cancels the running one, and results of superseded tasks are dropped
(each task carries a generation number, as ndv tags its data requests). ``synchronous=True``
runs the same path inline, for tests that want no threads at all.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, QRunnable, QThreadPool, Signal, Slot

from surveyor.progress import Cancelled, Progress

log = logging.getLogger(__name__)


class _Bridge(QObject):
    """Lives in the main thread; signals emitted from the worker are queued to it."""

    progress = Signal(int, float, str)
    done = Signal(int, object)
    error = Signal(int, object)
    cancelled = Signal(int)


class _Task(QRunnable):
    def __init__(
        self,
        generation: int,
        fn: Callable[..., Any],
        args: tuple,
        kwargs: dict,
        progress: Progress,
        bridge: _Bridge,
    ) -> None:
        super().__init__()
        self.setAutoDelete(True)
        self._generation = generation
        self._fn, self._args, self._kwargs = fn, args, kwargs
        self._progress = progress
        self._bridge = bridge

    def run(self) -> None:  # worker thread
        _execute(self._generation, self._fn, self._args, self._kwargs, self._progress, self._bridge)


def _execute(
    generation: int, fn: Callable[..., Any], args: tuple, kwargs: dict, progress: Progress, bridge: _Bridge
) -> None:
    try:
        progress.check()
        result = fn(*args, progress=progress, **kwargs)
    except Cancelled:
        bridge.cancelled.emit(generation)
    except Exception as error:  # delivered to the GUI as a readable message, never lost
        log.debug("task failed", exc_info=True)
        bridge.error.emit(generation, error)
    else:
        bridge.done.emit(generation, result)


class TaskRunner(QObject):
    """One background task at a time, reporting on the main thread.

    Signals
    -------
    started(str):
        A task named ``str`` was submitted.
    progressed(float, str):
        Fraction in [0, 1] and a message from the current task.
    succeeded(object):
        The current task's return value.
    failed(object):
        The exception the current task raised (not :class:`Cancelled`).
    cancelled():
        The current task stopped after :meth:`cancel`.
    finished():
        After any of the three outcomes of the current task.
    """

    started = Signal(str)
    progressed = Signal(float, str)
    succeeded = Signal(object)
    failed = Signal(object)
    cancelled = Signal()
    finished = Signal()

    def __init__(self, parent: QObject | None = None, *, synchronous: bool = False) -> None:
        super().__init__(parent)
        self.synchronous = synchronous
        self._pool = QThreadPool(self)
        # One thread: a superseded, cancelled task finishes before the next one starts.
        self._pool.setMaxThreadCount(1)
        self._bridge = _Bridge(self)
        self._bridge.progress.connect(self._on_progress)
        self._bridge.done.connect(self._on_done)
        self._bridge.error.connect(self._on_error)
        self._bridge.cancelled.connect(self._on_cancelled)
        self._generation = 0
        self._progress: Progress | None = None
        self._running = False
        self._pending = 0  # submitted tasks whose outcome has not arrived yet (any generation)
        self._lock = threading.Lock()
        self.name = ""

    # -- control -------------------------------------------------------------------------
    def submit(self, fn: Callable[..., Any], *args: Any, name: str = "", **kwargs: Any) -> int:
        """Run ``fn(*args, progress=..., **kwargs)``; cancel whatever this runner was doing.

        Returns the task's generation number.
        """
        self.cancel()
        self._generation += 1
        generation, bridge = self._generation, self._bridge
        self._progress = Progress(lambda fraction, text: bridge.progress.emit(generation, fraction, text))
        self._running = True
        self.name = name or getattr(fn, "__name__", "task")
        with self._lock:
            self._pending += 1
        self.started.emit(self.name)
        if self.synchronous:
            _execute(self._generation, fn, args, kwargs, self._progress, self._bridge)
        else:
            self._pool.start(_Task(self._generation, fn, args, kwargs, self._progress, self._bridge))
        return self._generation

    def cancel(self) -> None:
        """Ask the current task to stop at its next progress check (cooperative)."""
        if self._progress is not None:
            self._progress.cancel()

    def is_running(self) -> bool:
        """Whether the latest submitted task has not reported an outcome yet."""
        return self._running

    def busy(self) -> bool:
        """Whether any task (also a superseded one) is still executing or undelivered."""
        return self._pending > 0 or self._pool.activeThreadCount() > 0

    def wait(self, timeout_ms: int = -1) -> bool:
        """Block until the worker thread is idle; ``True`` if it is."""
        return self._pool.waitForDone(timeout_ms)

    def shutdown(self, timeout_ms: int = 10000) -> bool:
        """Cancel, wait for the worker and release its thread (at window close)."""
        self.cancel()
        ok = self._pool.waitForDone(timeout_ms)
        self._pool.clear()
        self._running = False
        return ok

    # -- delivery (main thread) ------------------------------------------------------------
    def _settle(self, generation: int) -> bool:
        with self._lock:
            self._pending -= 1
        current = generation == self._generation
        if current:
            self._running = False
        return current

    @Slot(int, float, str)
    def _on_progress(self, generation: int, fraction: float, message: str) -> None:
        if generation == self._generation and self._running:
            self.progressed.emit(fraction, message)

    @Slot(int, object)
    def _on_done(self, generation: int, result: object) -> None:
        if self._settle(generation):
            self.succeeded.emit(result)
            self.finished.emit()

    @Slot(int, object)
    def _on_error(self, generation: int, error: object) -> None:
        if self._settle(generation):
            log.warning("%s failed: %s", self.name, error)
            self.failed.emit(error)
            self.finished.emit()

    @Slot(int)
    def _on_cancelled(self, generation: int) -> None:
        if self._settle(generation):
            log.info("%s cancelled", self.name)
            self.cancelled.emit()
            self.finished.emit()
