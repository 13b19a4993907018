"""Clocks the devices take (``clock()`` → seconds): the real one and a manual one for tests and demos.

Both have ``now()`` and ``sleep(s)`` for :func:`~surveyor.devices.capture_loop.run_capture_loop`
and are callable, so either can be passed as a device's ``clock=``.
"""

from __future__ import annotations

import threading
import time


class RealClock:
    """Wall-clock time (:func:`time.time`) and real sleeping."""

    def now(self) -> float:
        return time.time()

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, seconds))

    def __call__(self) -> float:
        return self.now()


class ManualClock:
    """A clock that only moves when told (``advance``) or slept on: ten virtual minutes in a second.

    Thread-safe (device threads read it while a test or the GUI moves it). Starts at ``start``,
    or at the host time when none is given so that timestamps look like real ones.
    """

    def __init__(self, start: float | None = None) -> None:
        self._t = time.time() if start is None else float(start)
        self._lock = threading.Lock()

    @property
    def t(self) -> float:
        with self._lock:
            return self._t

    def now(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        with self._lock:
            self._t += float(seconds)

    def sleep(self, seconds: float) -> None:
        self.advance(max(0.0, seconds))

    def __call__(self) -> float:
        return self.t
