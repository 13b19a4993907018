"""A capture loop over live devices that never stores a stale reading: the soak test's subject.

:func:`run_capture_loop` is a plain function with an injectable clock (``now()`` and
``sleep(s)``): with :class:`~surveyor.devices.clock.ManualClock` and the virtual devices, ten
virtual minutes run in seconds; with :class:`~surveyor.devices.clock.RealClock` it runs against
real devices in real time. Each shutter time gets a distance younger than
``max_distance_age_s`` and the phone attitude from a window around it, or the capture is
recorded as dropped with the reason — never stored with old data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from surveyor.devices.base import AttitudeEstimate, DeviceError, DistanceReading
from surveyor.progress import Progress


@dataclass(frozen=True)
class StoredCapture:
    """A capture with the readings it was stored with."""

    index: int
    shutter_t: float
    distance: DistanceReading
    attitude: AttitudeEstimate


@dataclass(frozen=True)
class DroppedCapture:
    """A capture that was not stored, and why (which device, what went wrong)."""

    index: int
    shutter_t: float
    reason: str


@dataclass
class CaptureLoopResult:
    stored: list[StoredCapture] = field(default_factory=list)
    dropped: list[DroppedCapture] = field(default_factory=list)
    status_changes: list[tuple[str, str]] = field(default_factory=list)


def run_capture_loop(
    rangefinder,
    phone,
    clock,
    *,
    n_captures: int,
    interval_s: float = 1.0,
    max_distance_age_s: float = 0.5,
    window_s: float = 0.6,
    phone_wait_s: float = 0.5,
    poll_s: float = 0.05,
    progress: Progress | None = None,
) -> CaptureLoopResult:
    """Take ``n_captures`` captures, one every ``interval_s``, from a rangefinder and a phone.

    Parameters
    ----------
    rangefinder:
        A :class:`~surveyor.devices.base.Rangefinder` in continuous mode.
    phone:
        A :class:`~surveyor.devices.base.PhoneAttitudeSource`.
    clock:
        ``now() -> s`` and ``sleep(s)``; the devices must use the same clock.
    max_distance_age_s:
        A distance older than this at the shutter time is stale.
    window_s:
        The attitude window centred on the shutter time.
    phone_wait_s:
        How long after the window's end to wait for its samples to arrive (network latency).
    poll_s:
        Polling step while waiting.

    Returns
    -------
    Stored and dropped captures (every shutter time ends up in exactly one of the two lists).
    """
    result = CaptureLoopResult()
    rangefinder.add_status_callback(lambda s: result.status_changes.append(("rangefinder", str(s))))
    phone.add_status_callback(lambda s: result.status_changes.append(("phone", str(s))))
    next_shutter = clock.now()
    for index in range(n_captures):
        if progress is not None:
            progress(index / n_captures, f"capture {index + 1}/{n_captures}")
        clock.sleep(next_shutter - clock.now())
        shutter = clock.now()
        # On a fixed schedule (no drift from oversleeping); a late capture does not cause a burst.
        next_shutter = max(next_shutter + interval_s, shutter)
        distance = rangefinder.latest(max_age_s=max_distance_age_s)
        if distance is None:
            result.dropped.append(
                DroppedCapture(index, shutter, f"rangefinder: no fresh distance ({rangefinder.status})")
            )
            continue
        # The window's second half is in the future: wait for it, bounded.
        deadline = shutter + window_s / 2 + phone_wait_s
        while phone.newest_t() < shutter + window_s / 2 and clock.now() < deadline:
            clock.sleep(poll_s)
        try:
            attitude = phone.attitude_at(shutter, window_s)
        except DeviceError as error:
            result.dropped.append(DroppedCapture(index, shutter, f"phone: {error} ({phone.status})"))
            continue
        if attitude.hold_still:
            result.dropped.append(DroppedCapture(index, shutter, "phone: moving, hold still"))
            continue
        result.stored.append(StoredCapture(index, shutter, distance, attitude))
    if progress is not None:
        progress(1.0, "done")
    return result
