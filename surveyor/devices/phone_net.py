"""What the live phone streams share: the silence watchdog, batch plausibility, bounded HTTP GET.

The sources: :mod:`.phone_phyphox` (phyphox remote access, polled), :mod:`.phone_push` (Sensor
Logger HTTP push), :mod:`.phone_udp` (SensorStream UDP). Formats:
``shared/protocols/phone-sensors.md``. Each source runs one
:class:`~surveyor.devices.worker.ReconnectingWorker` thread and validates every sample (finite
time and values, plausible ranges; rejects counted, never raised). Phone clocks are mapped onto
the host clock with :class:`~surveyor.devices.phone.ClockSync`. A phone that goes quiet for
``silence_s`` (default 1.5 s) turns the status ``disconnected`` ("no samples for …"); the next
sample turns it ``ready`` again.
"""

from __future__ import annotations

import contextlib
import http.client
import math
import socket
import statistics
import threading
import time
import urllib.parse

from surveyor.devices.base import Clock, DeviceError, DeviceState, plain_reason
from surveyor.devices.phone import ClockSync, PhoneSourceBase
from surveyor.devices.registry import DeviceURL
from surveyor.devices.worker import ReconnectingWorker
from surveyor.errors import UserInputError

BATCH_SPAN_S = 60.0
"""A sample time further than this from the median of its batch is rejected (corrupt or hostile)."""
REQUEST_DEADLINE_S = 2.0
"""Whole-request deadline for phyphox (a stalled or dripping server is cut off, never waited on)."""
MAX_REPLY_BYTES = 8 << 20
"""Largest phyphox reply or Sensor Logger message accepted."""


class StreamingSource(PhoneSourceBase):
    """Silence watchdog shared by the live sources."""

    _worker: ReconnectingWorker  # each source starts its own in its __init__

    def __init__(self, url: str, clock: Clock | None, silence_s: float, **options) -> None:
        super().__init__(url, clock, **options)
        self.silence_s = silence_s
        self.sync = ClockSync()
        self._last_arrival = -math.inf  # real monotonic time of the last accepted sample

    def seconds_since_data(self) -> float:
        """Real seconds since the last accepted sample (inf before the first): > ``silence_s`` is stale."""
        return time.monotonic() - self._last_arrival

    def _plausible(self, kind: str, times: list[float]) -> list[bool]:
        """Which phone times of one batch may be used: finite, and within a minute of the batch's median.

        One absurd time (a hostile or corrupt packet) must not move the clock mapping of the rest.
        """
        finite = [t for t in times if isinstance(t, (int, float)) and math.isfinite(t)]
        middle = statistics.median(finite) if finite else 0.0
        keep = []
        for t in times:
            if not (isinstance(t, (int, float)) and math.isfinite(t)):
                self.rejects.reject("non-finite time", f"{kind} t={t!r}")
                keep.append(False)
            elif abs(t - middle) > BATCH_SPAN_S:
                self.rejects.reject("time far from its batch", f"{kind} t={t!r}")
                keep.append(False)
            else:
                keep.append(True)
        return keep

    def _arrived(self, accepted: int) -> None:
        if accepted:
            self._last_arrival = time.monotonic()
            if self.status.state != DeviceState.READY:
                self._set_status(DeviceState.READY)

    def _watch_silence(self, waiting: str) -> None:
        quiet_s = time.monotonic() - self._last_arrival
        if math.isinf(quiet_s):
            self._set_status(DeviceState.CONNECTING, waiting)
        elif quiet_s > self.silence_s and self.status.state == DeviceState.READY:
            self._set_status(DeviceState.DISCONNECTED, f"no samples from the phone for {self.silence_s:g} s")

    def close(self) -> None:
        self._worker.stop()
        super().close()


def no_json_constant(name: str) -> None:
    """``json.loads`` hook: ``NaN`` / ``Infinity`` are not numbers here (phyphox writes null)."""
    return None


def http_get(url: str, deadline_s: float, limit: int, *, what: str) -> bytes:
    """GET ``url`` and return its body, within ``deadline_s`` for the *whole* exchange.

    A per-read socket timeout does not stop a server that drips a byte at a time; here a timer
    shuts the socket at the deadline, so the caller always gets an answer or a
    :class:`DeviceError` in time. Bodies over ``limit`` bytes are refused.
    """
    parsed = urllib.parse.urlsplit(url)
    connection_class = http.client.HTTPSConnection if parsed.scheme == "https" else http.client.HTTPConnection
    try:
        connection = connection_class(parsed.hostname or "", parsed.port, timeout=min(1.0, deadline_s))
    except ValueError as error:  # a port that is not a number
        raise DeviceError(f"{what} at {url}: {error}") from None
    expired = threading.Event()
    opened: list[socket.socket] = []

    def cut_off() -> None:
        expired.set()
        for sock in opened:  # the response keeps its own reference: shut the socket itself
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)

    timer = threading.Timer(deadline_s, cut_off)
    timer.daemon = True
    timer.start()
    try:
        connection.connect()
        opened.append(connection.sock)
        if expired.is_set():
            cut_off()
        connection.request("GET", (parsed.path or "/") + (f"?{parsed.query}" if parsed.query else ""))
        response = connection.getresponse()
        if response.status != 200:
            raise DeviceError(f"{what} answered HTTP {response.status} to {parsed.path}")
        body = response.read(limit + 1)
        if len(body) > limit:
            raise DeviceError(f"{what} sent more than {limit >> 20} MB for {parsed.path}")
    except (OSError, http.client.HTTPException) as error:
        if expired.is_set():
            raise DeviceError(
                f"{what} at {parsed.netloc} too slow: no complete reply within {deadline_s:g} s "
                "(stalled or dripping connection)"
            ) from None
        reason = getattr(error, "reason", None) or error  # urllib wraps the socket error
        raise DeviceError(f"{what} at {parsed.netloc} unreachable: {plain_reason(reason)}") from None
    finally:
        timer.cancel()
        connection.close()
    if expired.is_set():
        raise DeviceError(f"{what} at {parsed.netloc} too slow: no complete reply within {deadline_s:g} s")
    return body



def listen_address(url: DeviceURL, scheme: str, example: str) -> tuple[str, int]:
    try:
        parsed = urllib.parse.urlsplit(url.target)
        port = parsed.port
    except ValueError:  # "udp://[::1" (unclosed IPv6 bracket) or a port that is not a number
        raise UserInputError(f"{url.text}: not a valid URL; expected {example}") from None
    if parsed.scheme != scheme or port is None:
        raise UserInputError(f"{url.text}: expected {example}")
    return parsed.hostname or "0.0.0.0", port


