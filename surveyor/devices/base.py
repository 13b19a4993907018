"""Device interfaces: states, readings and one small ``Protocol`` per kind of device.

Every device (STYLE.md pattern 4, after pymmcore-plus) is a plain Python object that

* runs its I/O on its own background thread (never the caller's), with timeouts;
* has a :class:`DeviceStatus` (``connecting / ready / busy / error / disconnected`` plus a
  human-readable reason) and calls the status callbacks registered with
  :meth:`DeviceBase.add_status_callback` on every change — from its own thread, so a GUI must
  marshal them to its main thread (a queued Qt signal does that);
* timestamps every reading with the host clock (``clock()``, seconds; :func:`time.time` unless a
  clock is injected) so a capture can refuse readings older than an age limit;
* rejects garbage (bad frames, NaN, absurd values) with a count per reason in
  :attr:`DeviceBase.rejects`, never passing it on as data.

Units are in the names: metres, seconds, radians, m/s² and µT.
"""

from __future__ import annotations

import math
import os
import re
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np

from surveyor.errors import SurveyorError

Clock = Callable[[], float]
"""A function returning the current time in seconds (host clock; :func:`time.time` by default)."""


class DeviceError(SurveyorError):
    """A device could not do what was asked (not connected, timed out, reported an error)."""


def plain_reason(error: BaseException) -> str:
    """One short sentence for why an operation failed, without Python's ``[Errno 2]`` tuples.

    An :class:`OSError` with an errno becomes its system message (``No such file or directory``,
    ``Connection refused``) plus the file it names; anything else is its first line, with any
    ``[Errno N]`` prefixes dropped (pyserial nests them: ``[Errno 2] could not open port …``).
    """
    errno_ = getattr(error, "errno", None)
    if isinstance(error, OSError) and isinstance(errno_, int) and errno_ > 0:
        text = os.strerror(errno_)
        return f"{text}: {error.filename}" if error.filename else text
    text = re.sub(r"\[Errno -?\d+\]\s*", "", str(error).strip()) or type(error).__name__
    return text.splitlines()[0][:200]


class DeviceTimeout(DeviceError):
    """No answer within the timeout."""


class StaleReadingError(DeviceError):
    """There is no reading young enough for the requested age limit / time window."""


class ProtocolError(DeviceError):
    """The only exception a protocol parser may raise (it normally counts and skips garbage)."""


class DeviceState(StrEnum):
    """Life-cycle state of a device."""

    CONNECTING = "connecting"
    READY = "ready"
    BUSY = "busy"
    ERROR = "error"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True)
class DeviceStatus:
    """A state, why the device is in it, and since when (host clock, s)."""

    state: DeviceState
    reason: str = ""
    since: float = 0.0

    def __str__(self) -> str:
        return f"{self.state.value}: {self.reason}" if self.reason else self.state.value


StatusCallback = Callable[[DeviceStatus], None]


class RejectLog:
    """Thread-safe counts of rejected input, by reason (``"bad checksum"``, ``"|g| = 3.1 m/s²"`` …).

    The reason strings are short categories; the last full message is kept in :attr:`last`.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self.last: str = ""

    def reject(self, reason: str, detail: str = "") -> None:
        """Count one rejected item under ``reason`` (``detail`` is kept as :attr:`last`)."""
        with self._lock:
            self._counts[reason] += 1
            self.last = f"{reason}: {detail}" if detail else reason

    def counts(self) -> dict[str, int]:
        """A snapshot ``{reason: count}``."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    def merge(self, other: RejectLog) -> None:
        """Add ``other``'s counts to this log (used to fold a parser's log into its device's)."""
        for reason, count in other.counts().items():
            with self._lock:
                self._counts[reason] += count
        if other.last:
            self.last = other.last


class DeviceBase:
    """Status bookkeeping shared by every device implementation.

    Parameters
    ----------
    url:
        The URL the device was opened with (stored in each capture's metadata).
    clock:
        Host clock for timestamps and ages, seconds.
    """

    kind: str = "device"

    def __init__(self, url: str, clock: Clock | None = None) -> None:
        self.url = url
        self.clock: Clock = clock or time.time
        self.rejects = RejectLog()
        self._status_lock = threading.Lock()
        self._status = DeviceStatus(DeviceState.CONNECTING, "opening", self.clock())
        self._status_callbacks: list[StatusCallback] = []

    @property
    def status(self) -> DeviceStatus:
        with self._status_lock:
            return self._status

    def add_status_callback(self, callback: StatusCallback) -> Callable[[], None]:
        """Call ``callback(status)`` on every status change; returns a function that removes it.

        Callbacks run on the device's thread; they must be quick and thread-safe.
        """
        with self._status_lock:
            self._status_callbacks.append(callback)

        def remove() -> None:
            with self._status_lock:
                if callback in self._status_callbacks:
                    self._status_callbacks.remove(callback)

        return remove

    def _set_status(self, state: DeviceState, reason: str = "") -> None:
        with self._status_lock:
            if self._status.state == state and self._status.reason == reason:
                return
            self._status = DeviceStatus(state, reason, self.clock())
            status, callbacks = self._status, list(self._status_callbacks)
        for callback in callbacks:
            callback(status)

    def wait_for_state(self, *states: DeviceState, timeout_s: float) -> bool:
        """Poll until the state is one of ``states`` (True) or ``timeout_s`` passes (False).

        Uses the real monotonic clock: it is for tests and the CLI, not for the capture loop.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.status.state in states:
                return True
            time.sleep(0.01)
        return self.status.state in states

    def close(self) -> None:
        """Stop the device's thread and release the port/socket. Idempotent."""
        self._set_status(DeviceState.DISCONNECTED, "closed")

    def __enter__(self):
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Readings


@dataclass(frozen=True)
class Frame:
    """One camera image with the host time it was taken (s)."""

    image: np.ndarray
    timestamp: float
    still: bool = False


@dataclass(frozen=True)
class DistanceReading:
    """One rangefinder distance (m) with the host time it arrived (s).

    ``quality`` is the device's own signal figure when it sends one (protocol-specific scale).
    """

    distance_m: float
    timestamp: float
    quality: float | None = None

    def age_s(self, now: float) -> float:
        return now - self.timestamp

    def is_fresh(self, now: float, max_age_s: float) -> bool:
        """True when the reading is at most ``max_age_s`` old (and not from the future)."""
        return -0.05 <= now - self.timestamp <= max_age_s


def check_distance_m(distance_m: float, max_range_m: float = 250.0) -> str | None:
    """The reason a distance is absurd (``None`` when it is plausible)."""
    if not math.isfinite(distance_m):
        return "non-finite distance"
    if distance_m <= 0.0:
        return "non-positive distance"
    if distance_m > max_range_m:
        return "distance beyond range"
    return None


@dataclass(frozen=True)
class SensorSample:
    """One raw sensor reading in SI units; three-axis sensors in Android device axes.

    The one sample class of the project: the devices produce it and the survey file stores it
    (``db`` takes it as it is).

    Attributes
    ----------
    sensor:
        What measured it. Phone sources give ``"acc"`` (specific force with gravity, m/s²; flat
        and still ≈ (0, 0, +9.81)) and ``"mag"`` (magnetic field, µT); stored logs also use
        ``"accelerometer"``, ``"magnetometer"``, ``"gyroscope"`` (rad/s) and ``"rangefinder"``
        (m, in ``x``).
    t:
        Host time (s) — phone clocks are mapped onto the host clock by the source.
    x, y, z:
        The axes (``y``/``z`` are ``None`` for scalar sensors).
    source:
        The device URL it came from (empty when not recorded).
    """

    sensor: str
    t: float
    x: float | None
    y: float | None = None
    z: float | None = None
    source: str = ""

    @property
    def xyz(self) -> tuple[float | None, float | None, float | None]:
        return (self.x, self.y, self.z)


@dataclass(frozen=True)
class AttitudeEstimate:
    """The camera attitude at one instant, from the phone samples in a window around it.

    Attributes
    ----------
    t:
        The instant (host clock, s), usually the shutter time.
    R_wc:
        3×3 rotation camera → world (``x_w = R_wc @ x_c + C_w``), true north with the site's
        declination applied.
    roll_rad, pitch_rad, yaw_rad:
        :func:`surveyor.geometry.attitude.yaw_pitch_roll` of ``R_wc``: azimuth of the optical
        axis counter-clockwise from +X_w, its elevation (positive up), rotation about it.
    spread_rad:
        RMS angle between the per-sample attitudes and ``R_wc``: how much the phone moved.
    hold_still:
        True when ``spread_rad`` exceeded the tolerance: ask the operator to hold still and retry.
    n_acc, n_mag:
        How many samples of each sensor went into the estimate.
    g_norm_mps2, field_uT:
        Magnitudes of the robust-mean accelerometer and magnetometer vectors.
    """

    t: float
    R_wc: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    spread_rad: float
    hold_still: bool
    n_acc: int
    n_mag: int
    g_norm_mps2: float = float("nan")
    field_uT: float = float("nan")


@dataclass(frozen=True)
class TriggerEvent:
    """One accepted (debounced) trigger press: which key and when (host clock, s)."""

    key: str
    timestamp: float


# --------------------------------------------------------------------------------------------
# One Protocol per kind.  Implementations subclass DeviceBase; these describe what callers use.


@runtime_checkable
class Device(Protocol):
    url: str
    rejects: RejectLog

    @property
    def status(self) -> DeviceStatus: ...

    def add_status_callback(self, callback: StatusCallback) -> Callable[[], None]: ...

    def close(self) -> None: ...


@runtime_checkable
class Camera(Device, Protocol):
    """A camera: a preview stream and (where the backend allows) full-resolution stills."""

    def read_frame(self, timeout_s: float = 1.0) -> Frame:
        """The newest preview frame (raises :class:`DeviceTimeout` / :class:`DeviceError`)."""
        ...

    def capture_still(self, timeout_s: float = 5.0) -> Frame:
        """A full-resolution still taken now (``Frame.still`` is True)."""
        ...


@runtime_checkable
class Rangefinder(Device, Protocol):
    """A laser rangefinder. Optional abilities are advertised by the ``supports_*`` flags."""

    supports_continuous: bool
    supports_laser: bool

    def measure_distance_m(self, timeout_s: float = 3.0) -> DistanceReading:
        """Trigger one measurement and wait for it (raises :class:`DeviceError` with the reason)."""
        ...

    def start_continuous(self) -> None: ...

    def stop_continuous(self) -> None: ...

    def set_laser(self, on: bool) -> None: ...

    def latest(self, max_age_s: float | None = None) -> DistanceReading | None:
        """The newest reading, or None if there is none younger than ``max_age_s``."""
        ...

    def add_reading_callback(self, callback: Callable[[DistanceReading], None]) -> Callable[[], None]: ...


@runtime_checkable
class PhoneAttitudeSource(Device, Protocol):
    """A stream (or log) of phone accelerometer + magnetometer samples and the attitude from it."""

    def samples(self, since: float) -> list[SensorSample]:
        """All buffered samples with ``t > since`` (host clock), oldest first."""
        ...

    def newest_t(self) -> float:
        """Time of the newest sample of the sensor that lags most (wait for it to pass ``t + window_s/2``)."""
        ...

    def attitude_at(self, t: float, window_s: float = 0.6) -> AttitudeEstimate:
        """Attitude from the samples in ``[t - window_s/2, t + window_s/2]``.

        Raises :class:`StaleReadingError` when the window holds too few samples of either sensor.
        """
        ...


@runtime_checkable
class Trigger(Device, Protocol):
    """A capture trigger (Bluetooth shutter remote, key press); presses are debounced."""

    debounce_s: float

    def add_press_callback(self, callback: Callable[[TriggerEvent], None]) -> Callable[[], None]: ...


@dataclass
class CallbackList:
    """A thread-safe list of callbacks of one argument (readings, presses)."""

    _callbacks: list[Callable] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, callback: Callable) -> Callable[[], None]:
        with self._lock:
            self._callbacks.append(callback)

        def remove() -> None:
            with self._lock:
                if callback in self._callbacks:
                    self._callbacks.remove(callback)

        return remove

    def __call__(self, value) -> None:
        with self._lock:
            callbacks = list(self._callbacks)
        for callback in callbacks:
            callback(value)
