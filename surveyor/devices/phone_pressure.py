"""The phone's barometer samples next to its attitude samples: one buffer per phone source.

Every phone source that can carry pressure (phyphox ``pressure`` input, Sensor Logger's
``Barometer``, SensorStream id 85, the virtual phone) owns a :class:`PressureBuffer` and feeds it
host-time samples in **hPa**; the source's :meth:`samples` hands them out as
``SensorSample("pressure", t, hPa)`` beside ``acc``/``mag``, so the capture workflow stores them
with the capture (:func:`surveyor.workflows.capture.commit_capture`) and the floor table finds
them (:mod:`surveyor.workflows.floors`). Implausible values (non-finite, outside
300…1100 hPa: a kPa or Pa column) are rejected and counted, never stored.
"""

from __future__ import annotations

import bisect
import math
import statistics
import threading

from surveyor.devices.base import RejectLog, SensorSample, StaleReadingError
from surveyor.survey.barometer import check_pressure

MAX_PRESSURE_SAMPLES = 65_536
"""Bound of the buffer (hours at a phone barometer's 1–25 Hz); the oldest are dropped."""


class PressureBuffer:
    """Time-sorted pressure samples (host seconds, hPa), thread-safe."""

    def __init__(self, rejects: RejectLog) -> None:
        self.rejects = rejects
        self._lock = threading.Lock()
        self._t: list[float] = []
        self._hpa: list[float] = []

    def add(self, t: float, hpa: float) -> bool:
        """Store one sample; False (and counted) when it is no plausible air pressure."""
        if not isinstance(hpa, (int, float)) or isinstance(hpa, bool) or check_pressure(hpa) is not None:
            self.rejects.reject("implausible pressure", f"pressure t={t!r} {hpa!r} (expected hPa)")
            return False
        if not (isinstance(t, (int, float)) and math.isfinite(t)):
            self.rejects.reject("non-finite time", f"pressure t={t!r}")
            return False
        with self._lock:
            i = bisect.bisect_right(self._t, t)
            self._t.insert(i, float(t))
            self._hpa.insert(i, float(hpa))
            if len(self._t) > MAX_PRESSURE_SAMPLES:
                drop = MAX_PRESSURE_SAMPLES // 16
                del self._t[:drop]
                del self._hpa[:drop]
        return True

    def __len__(self) -> int:
        return len(self._t)

    def samples(self, since: float, source: str = "") -> list[SensorSample]:
        """Samples with ``t > since`` as ``SensorSample("pressure", t, hPa)``."""
        with self._lock:
            i = bisect.bisect_right(self._t, since)
            return [SensorSample("pressure", t, p, source=source) for t, p in zip(self._t[i:], self._hpa[i:],
                                                                                   strict=True)]

    def at(self, t: float, window_s: float = 1.0) -> float:
        """Median pressure (hPa) of the samples within ``window_s / 2`` of ``t``.

        Raises :class:`StaleReadingError` when the window holds none (no barometer, or a gap).
        """
        with self._lock:
            i = bisect.bisect_left(self._t, t - window_s / 2)
            j = bisect.bisect_right(self._t, t + window_s / 2)
            values = self._hpa[i:j]
        if not values:
            raise StaleReadingError(f"no pressure samples within ±{window_s / 2:g} s")
        return float(statistics.median(values))


def merged(samples: list[SensorSample], pressure: list[SensorSample]) -> list[SensorSample]:
    """The attitude samples and the pressure samples in one time-ordered list."""
    if not pressure:
        return samples
    out = samples + pressure
    out.sort(key=lambda s: s.t)
    return out
