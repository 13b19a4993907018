"""Rangefinders: serial / Bluetooth-SPP devices speaking one of :mod:`.protocols`, and keyboard mode.

``serial:PORT?protocol=jrt&baud=19200`` opens :class:`SerialRangefinder`; PORT is a serial device
(``/dev/ttyUSB0``), a Bluetooth SPP port (``/dev/rfcomm0``, ``COM7``) or any pyserial URL. The
port is opened, read and written only by the device's own thread; callers enqueue commands and
wait on a condition with a timeout. When the port vanishes (unplug, Bluetooth drop) the status
turns ``disconnected`` at once and the thread retries every ``retry_s`` until it is back; a
device that stays silent to the idle probe turns ``error`` ("not answering").
"""

from __future__ import annotations

import contextlib
import queue
import re
import threading
import time
from collections.abc import Callable
from typing import Protocol

from surveyor.devices.base import (
    CallbackList,
    Clock,
    DeviceBase,
    DeviceError,
    DeviceState,
    DeviceTimeout,
    DistanceReading,
    check_distance_m,
)
from surveyor.devices.registry import DeviceURL
from surveyor.devices.wire import PROTOCOLS, Ack, DeviceFault, Measurement, RangefinderProtocol
from surveyor.devices.wire.base import AddressedProtocol
from surveyor.devices.worker import ReconnectingWorker
from surveyor.errors import UserInputError


class RangefinderBase(DeviceBase):
    """Newest reading, reading callbacks and "wait for the next reading" shared by rangefinders."""

    kind = "rangefinder"
    supports_continuous = False
    supports_laser = False

    def __init__(self, url: str, clock: Clock | None = None) -> None:
        super().__init__(url, clock)
        self._readings = CallbackList()
        self._cond = threading.Condition()
        self._latest: DistanceReading | None = None
        self._generation = 0  # bumped by every reading or device fault, for waiters
        self._last_fault: DeviceFault | None = None
        self._measure_lock = threading.Lock()

    def latest(self, max_age_s: float | None = None) -> DistanceReading | None:
        """The newest reading, or None when there is none (or it is older than ``max_age_s``)."""
        with self._cond:
            reading = self._latest
        if reading is None or (max_age_s is not None and not reading.is_fresh(self.clock(), max_age_s)):
            return None
        return reading

    def add_reading_callback(self, callback: Callable[[DistanceReading], None]) -> Callable[[], None]:
        """``callback(reading)`` for every accepted reading (called on the device's thread)."""
        return self._readings.add(callback)

    def _publish(self, reading: DistanceReading) -> None:
        with self._cond:
            self._latest = reading
            self._last_fault = None
            self._generation += 1
            self._cond.notify_all()
        self._readings(reading)

    def _publish_distance(self, distance_m: float, quality: float | None) -> None:
        """Publish a device distance (the user's offset already added), or count it if absurd."""
        reason = check_distance_m(distance_m)
        if reason is not None:
            self.rejects.reject("offset gives absurd distance", f"{distance_m} m ({reason})")
            return
        self._publish(DistanceReading(distance_m, self.clock(), quality))

    def _publish_fault(self, fault: DeviceFault) -> None:
        self.rejects.reject("device error", f"{fault.code}: {fault.message}")
        with self._cond:
            self._last_fault = fault
            self._generation += 1
            self._cond.notify_all()

    def _wait_next(self, generation: int, timeout_s: float) -> DistanceReading:
        """Wait (real time) for the reading after ``generation``; raise on a fault or timeout."""
        with self._cond:
            got = self._cond.wait_for(lambda: self._generation > generation, timeout_s)
            if not got:
                raise DeviceTimeout(f"no distance within {timeout_s:g} s ({self.status})")
            if self._last_fault is not None:
                fault = self._last_fault
                raise DeviceError(f"rangefinder error {fault.code}: {fault.message}")
            assert self._latest is not None
            return self._latest

    def start_continuous(self) -> None:
        raise DeviceError(f"{self.url}: no continuous mode")

    def stop_continuous(self) -> None:
        raise DeviceError(f"{self.url}: no continuous mode")

    def set_laser(self, on: bool) -> None:
        raise DeviceError(f"{self.url}: the laser cannot be switched")


class SerialLink(Protocol):
    """The part of a pyserial port the rangefinder uses."""

    in_waiting: int

    def write(self, data: bytes) -> int | None: ...
    def read(self, size: int = 1) -> bytes: ...
    def close(self) -> None: ...


class SerialRangefinder(RangefinderBase):
    """A rangefinder on a serial or Bluetooth SPP port.

    Parameters
    ----------
    port:
        Device path or pyserial URL.
    protocol:
        A parser instance from :mod:`surveyor.devices.wire`.
    baud:
        Baud rate (ignored by SPP links).
    offset_m:
        Added to every distance (e.g. 0.040 m from a GLM's front edge to its tripod socket).
    poll_s:
        For protocols without a continuous command, how often continuous mode re-asks.
    probe_s:
        Idle time after which the probe command checks that the device still answers.
    silence_s:
        In continuous mode, no frame for this long turns the state ``error`` and re-sends the
        continuous request (a power-cycled module has forgotten it).
    retry_s:
        Pause between reconnection attempts.
    """

    def __init__(
        self,
        url: str,
        port: str,
        protocol: RangefinderProtocol,
        *,
        baud: int | None = None,
        offset_m: float = 0.0,
        poll_s: float = 0.25,
        probe_s: float = 0.5,
        silence_s: float = 1.5,
        retry_s: float = 0.5,
        clock: Clock | None = None,
    ) -> None:
        super().__init__(url, clock)
        self.port = port
        self.protocol = protocol
        self.rejects = protocol.rejects
        self.baud = baud or protocol.default_baud
        self.offset_m = offset_m
        self.poll_s = poll_s
        self.probe_s = probe_s
        self.silence_s = silence_s
        self.supports_continuous = True  # emulated by polling where the protocol has no command
        self.supports_laser = type(protocol).laser_command is not RangefinderProtocol.laser_command
        self._serial: SerialLink | None = None
        self._commands: queue.Queue[bytes] = queue.Queue()
        self._continuous = False
        self._pending_request = False
        # Times on the real monotonic clock: they pace the I/O thread, not reading ages.
        self._last_rx = 0.0
        self._last_tx = 0.0
        self._probe_sent_at: float | None = None
        self._last_resume = 0.0
        self._worker = ReconnectingWorker(
            self, self._connect, self._serve_once, self._disconnect, retry_s=retry_s, describe=port
        )
        self._worker.start()

    @property
    def continuous(self) -> bool:
        return self._continuous

    # --- caller side --------------------------------------------------------------------------

    def measure_distance_m(self, timeout_s: float = 3.0) -> DistanceReading:
        """Ask for one measurement and wait up to ``timeout_s`` for it.

        Raises :class:`DeviceError` when the port is not open or the device reports an error,
        :class:`DeviceTimeout` when nothing valid arrives in time.
        """
        with self._measure_lock:
            state = self.status.state
            if state not in (DeviceState.READY, DeviceState.BUSY, DeviceState.ERROR):
                raise DeviceError(f"rangefinder not connected ({self.status})")
            with self._cond:
                generation = self._generation
            if not self._continuous:
                self._pending_request = True
                self._set_status(DeviceState.BUSY, "measuring")
                self._commands.put(self.protocol.measure_command())
            try:
                return self._wait_next(generation, timeout_s)
            except DeviceTimeout:
                self._set_status(DeviceState.ERROR, "no reply to a measurement (device off or asleep?)")
                raise
            finally:
                self._pending_request = False
                if self.status.state == DeviceState.BUSY:
                    self._set_status(DeviceState.READY)

    def start_continuous(self) -> None:
        self._last_rx = time.monotonic()  # the silence watchdog counts from now
        self._continuous = True
        self._commands.put(self._continuous_request())

    def stop_continuous(self) -> None:
        self._continuous = False
        if self.protocol.supports_continuous:
            self._commands.put(self.protocol.stop_command())

    def set_laser(self, on: bool) -> None:
        if not self.supports_laser:
            super().set_laser(on)
        self._commands.put(self.protocol.laser_command(on))

    def close(self) -> None:
        self._worker.stop()
        super().close()

    def _continuous_request(self) -> bytes:
        if self.protocol.supports_continuous:
            return self.protocol.continuous_command()
        return self.protocol.measure_command()

    # --- device thread ------------------------------------------------------------------------

    def _connect(self) -> None:
        import serial  # pyserial; imported here so the registry works without it

        link: SerialLink = serial.serial_for_url(self.port, baudrate=self.baud, timeout=0.05,
                                                 write_timeout=1.0)
        self._serial = link
        self.protocol.reset()
        for command in self.protocol.startup_commands():
            link.write(command)
        if self._continuous:  # resume after a reconnect
            self._commands.put(self._continuous_request())
        self._last_rx = self._last_tx = time.monotonic()
        self._probe_sent_at = None

    def _disconnect(self) -> None:
        if self._serial is not None:
            with contextlib.suppress(OSError):
                self._serial.close()
            self._serial = None

    def _serve_once(self) -> None:
        link = self._serial
        if link is None:  # the worker serves only after _connect succeeded
            raise DeviceError(f"{self.port}: serial port not open")
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                break
            link.write(command)
            self._last_tx = time.monotonic()
        data = link.read(max(1, link.in_waiting))
        now = time.monotonic()
        if data:
            for event in self.protocol.feed(data):
                self._handle(event, now)
        self._keep_alive(now)

    def _handle(self, event, now: float) -> None:
        self._last_rx = now
        self._probe_sent_at = None
        if self.status.state == DeviceState.ERROR:
            self._set_status(DeviceState.READY)
        if isinstance(event, Measurement):
            self._publish_distance(event.distance_m + self.offset_m, event.quality)
            unsolicited = not self._pending_request and not self._continuous
            acknowledgement = self.protocol.push_acknowledgement()
            if unsolicited and acknowledgement:
                self._commands.put(acknowledgement)
        elif isinstance(event, DeviceFault):
            self._publish_fault(event)
        if self._continuous and not self.protocol.supports_continuous and not isinstance(event, Ack):
            self._last_tx = now  # the next poll goes out poll_s after this reply

    def _keep_alive(self, now: float) -> None:
        if self._continuous and not self.protocol.supports_continuous and now - self._last_tx > self.poll_s:
            self._commands.put(self.protocol.measure_command())
            self._last_tx = now
        if self._continuous and now - self._last_rx > self.silence_s:
            if self.status.state == DeviceState.READY:
                self._set_status(DeviceState.ERROR, f"continuous readings stopped {self.silence_s:g} s ago")
            if now - self._last_resume > self.silence_s:
                # A module that was power-cycled has forgotten it was streaming: ask again.
                self._commands.put(self._continuous_request())
                self._last_resume = now
        probe = self.protocol.probe_command()
        if probe is None:
            return
        if self._probe_sent_at is not None:
            if now - self._probe_sent_at > 1.0 and self.status.state != DeviceState.ERROR:
                self._set_status(DeviceState.ERROR, "device not answering (powered off?)")
            if now - self._probe_sent_at > 1.0:
                self._probe_sent_at = None  # ask again
        elif (
            now - max(self._last_rx, self._last_tx) > self.probe_s
            and not self._pending_request
            and not self._continuous
        ):
            self._commands.put(probe)
            self._probe_sent_at = now


_SERIAL_PARAMS = frozenset({"protocol", "baud", "offset_m", "max_range_m", "address", "mode", "poll_s"})


def open_serial_rangefinder(url: DeviceURL, clock: Clock | None = None, **_context) -> SerialRangefinder:
    """Factory for ``serial:PORT?protocol=NAME&baud=N&offset_m=X&max_range_m=Y&address=A&mode=D``."""
    url.check_params(_SERIAL_PARAMS)
    if not url.target:
        raise UserInputError(f"{url.text}: no serial port given, e.g. serial:/dev/ttyUSB0?protocol=jrt")
    name = url.get_str("protocol", "jrt")
    if name not in PROTOCOLS:
        raise UserInputError(f"{url.text}: unknown protocol {name!r} (known: {', '.join(PROTOCOLS)})")
    options: dict = {"max_range_m": url.get_float("max_range_m", 250.0)}
    if "address" in url.params:
        if not issubclass(PROTOCOLS[name], AddressedProtocol):
            raise UserInputError(f"{url.text}: protocol {name} has no address")
        options["address"] = url.get_int("address", 0)
    if "mode" in url.params:
        if name != "letter":
            raise UserInputError(f"{url.text}: mode= is for protocol=letter")
        options["mode"] = url.get_str("mode", "D")
    try:
        protocol = PROTOCOLS[name](**options)
    except DeviceError as error:
        raise UserInputError(f"{url.text}: {error}") from None
    return SerialRangefinder(
        url.text,
        url.target,
        protocol,
        baud=url.get_int("baud", protocol.default_baud),
        offset_m=url.get_float("offset_m", 0.0),
        poll_s=url.get_float("poll_s", 0.25, 0.0, 10.0),
        clock=clock,
    )


# --------------------------------------------------------------------------------------------
# Keyboard mode

_TYPED = re.compile(r"^\s*([+-]?\d+(?:[.,]\d+)?|[+-]?[.,]\d+)\s*(mm|cm|m|ft|')?\s*$", re.IGNORECASE)
_UNIT_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "ft": 0.3048, "'": 0.3048}


def parse_typed_distance_m(text: str) -> float:
    """A distance typed by a keyboard-mode rangefinder (``"3.217"``, ``"3,217 m"``, ``"3217 mm"``).

    Raises :class:`DeviceError` when the text is not a plausible distance.
    """
    match = _TYPED.match(text)
    if not match:
        raise DeviceError(f"not a distance: {text!r}")
    value = float(match.group(1).replace(",", ".")) * _UNIT_M[(match.group(2) or "m").lower()]
    reason = check_distance_m(value)
    if reason:
        raise DeviceError(f"{reason}: {text!r}")
    return value


class KeyboardRangefinder(RangefinderBase):
    """A rangefinder in Bluetooth-HID keyboard mode: it types the distance and Enter.

    The GUI puts a text input in focus and calls :meth:`submit_text` on Enter;
    :meth:`measure_distance_m` waits for the next submitted distance (the operator presses the
    device's button). There is no link to lose, so the state is always ``ready``.
    """

    def __init__(self, url: str, clock: Clock | None = None) -> None:
        super().__init__(url, clock)
        self._set_status(DeviceState.READY, "type or send the distance, then Enter")

    def submit_text(self, text: str) -> DistanceReading | None:
        """Accept one typed line; returns the reading, or None (counted in ``rejects``) if invalid."""
        try:
            distance_m = parse_typed_distance_m(text)
        except DeviceError as error:
            self.rejects.reject("bad typed distance", str(error))
            return None
        reading = DistanceReading(distance_m, self.clock())
        self._publish(reading)
        return reading

    def measure_distance_m(self, timeout_s: float = 30.0) -> DistanceReading:
        with self._cond:
            generation = self._generation
        return self._wait_next(generation, timeout_s)


def open_keyboard_rangefinder(url: DeviceURL, clock: Clock | None = None, **_context) -> KeyboardRangefinder:
    url.check_params(frozenset())
    return KeyboardRangefinder(url.text, clock)
