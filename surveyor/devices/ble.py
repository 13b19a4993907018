"""Bluetooth LE rangefinders (Bosch GLM 50-27 C / 100-25 C, Leica DISTO D1/D2/D110/D810/X).

URL: ``ble:ADDRESS?protocol=glm|disto``.

Current handheld rangefinders speak GATT, not serial SPP. The profiles come from public drivers:

* **Bosch** (``leofuehringer/lasercom`` ``bosch-glm50-27.py``; ``oberbichler/bosch-plr``
  ``bosch_plr/device.py``): service ``02a6c0d0-0451-4000-b000-fb3210111989``, one characteristic
  ``02a6c0d1-…`` carrying the same framed MT protocol as the SPP models. Writing
  ``C0 55 02 01 00 1A`` and enabling indications makes the device send each measurement as an
  "exchange data" frame ``C0 55 10 …`` (float32 LE metres at bytes 7..10), parsed by
  :class:`~surveyor.devices.wire.glm.GlmProtocol`; ``C0 56 01 00 1E`` triggers the laser (the
  first press switches it on, the next one measures, as on the device's button).
* **Leica DISTO** (``seichter/d2relay`` ``notes.md``; ``fankib/leica-disto-reader``
  ``disto_discover.py``; ``karianpour/leica-disto-keyboard`` ``go/main.go``): service
  ``3ab10100-f831-4395-b29d-570977d5bf94``; ``3ab10101-…`` indicates the distance as a float32 LE
  in metres; ``3ab10109-…`` takes ASCII commands (``g`` measures).

The transport is :class:`BleakTransport` (the optional ``bleak`` package, ``pip install
surveyor[ble]``) or anything with the same five methods (tests replay recorded notifications).
Like every device, the link runs on its own thread; a lost link turns the status
``disconnected`` and is retried every ``retry_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import queue
import re
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from surveyor.devices.base import Clock, DeviceError, DeviceState, DeviceTimeout, DistanceReading
from surveyor.devices.rangefinder import RangefinderBase
from surveyor.devices.registry import DeviceURL
from surveyor.devices.wire import Ack, DeviceFault, Event, GlmProtocol, Measurement, RangefinderProtocol
from surveyor.devices.worker import ReconnectingWorker
from surveyor.errors import UserInputError

GLM_SERVICE = "02a6c0d0-0451-4000-b000-fb3210111989"
GLM_CHARACTERISTIC = "02a6c0d1-0451-4000-b000-fb3210111989"
DISTO_SERVICE = "3ab10100-f831-4395-b29d-570977d5bf94"
DISTO_DISTANCE = "3ab10101-f831-4395-b29d-570977d5bf94"
DISTO_COMMAND = "3ab10109-f831-4395-b29d-570977d5bf94"
NOTIFICATION_QUEUE = 256
"""Notifications waiting for the device thread; beyond this the oldest is dropped (and counted)."""


class DistoBleProtocol(RangefinderProtocol):
    """A DISTO distance indication: exactly 4 bytes, float32 little-endian metres.

    Each notification is one value (GATT keeps them apart), so :meth:`feed` takes whole
    notifications instead of a byte stream.
    """

    name = "disto"
    title = "Leica DISTO (Bluetooth LE)"

    def feed(self, data: bytes) -> list[Event]:
        if len(data) != 4:
            self.rejects.reject("bad length", f"DISTO notification of {len(data)} bytes: {data.hex(' ')}")
            return []
        (distance_m,) = struct.unpack("<f", data)
        event = self._distance(float(distance_m))
        return [event] if event is not None else []

    def measure_command(self) -> bytes:
        return b"g"


@dataclass(frozen=True)
class BleProfile:
    """Where a family's GATT service keeps its data and what to write to it."""

    name: str
    title: str
    service: str
    notify: str
    command: str
    startup: tuple[bytes, ...]
    measure: bytes
    parser: Callable[[float], RangefinderProtocol]
    retrigger_s: float | None = None
    """Press the trigger once more after this long without a reading (the first press may only
    switch the laser on, as the device's own button does)."""


PROFILES = {
    "glm": BleProfile(
        "glm",
        "Bosch GLM (Bluetooth LE)",
        GLM_SERVICE,
        GLM_CHARACTERISTIC,
        GLM_CHARACTERISTIC,
        (GlmProtocol.exchange_data_request(),),
        bytes.fromhex("C0 56 01 00 1E"),
        lambda max_range_m: GlmProtocol(max_range_m),
        retrigger_s=1.0,
    ),
    "disto": BleProfile(
        "disto",
        "Leica DISTO (Bluetooth LE)",
        DISTO_SERVICE,
        DISTO_DISTANCE,
        DISTO_COMMAND,
        (),
        b"g",
        lambda max_range_m: DistoBleProtocol(max_range_m),
    ),
}


class BleTransport(Protocol):
    """The five GATT operations a BLE rangefinder needs (all blocking, called from its thread)."""

    def connect(self, address: str, timeout_s: float) -> None: ...

    def start_notify(self, characteristic: str, callback: Callable[[bytes], None]) -> None: ...

    def write(self, characteristic: str, data: bytes) -> None: ...

    @property
    def is_connected(self) -> bool: ...

    def disconnect(self) -> None: ...


class BleakTransport:
    """:class:`BleTransport` over ``bleak``: its asyncio loop runs on a thread of its own."""

    def __init__(self) -> None:
        import bleak  # optional extra; the factory turns its absence into one clear line

        self._bleak = bleak
        self._client: bleak.BleakClient | None = None
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="bleak event loop", daemon=True)
        self._thread.start()

    def _run(self, coroutine, timeout_s: float):
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop).result(timeout_s)

    def _connected_client(self):
        if self._client is None:
            raise DeviceError("Bluetooth LE: not connected")
        return self._client

    def connect(self, address: str, timeout_s: float) -> None:
        self._client = self._bleak.BleakClient(address, timeout=timeout_s)
        try:
            self._run(self._client.connect(), timeout_s + 1.0)
        except (FileNotFoundError, ConnectionRefusedError) as error:
            raise DeviceError(no_bluetooth_service(error)) from None

    def start_notify(self, characteristic: str, callback: Callable[[bytes], None]) -> None:
        client = self._connected_client()
        self._run(client.start_notify(characteristic, lambda _char, data: callback(bytes(data))), 5.0)

    def write(self, characteristic: str, data: bytes) -> None:
        self._run(self._connected_client().write_gatt_char(characteristic, data, response=True), 5.0)

    @property
    def is_connected(self) -> bool:
        return self._client is not None and self._client.is_connected

    def disconnect(self) -> None:
        try:
            if self._client is not None:
                with contextlib.suppress(Exception):  # the link is gone already: nothing to close
                    self._run(self._client.disconnect(), 5.0)
        finally:
            self._client = None
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(2.0)
            if not self._thread.is_alive():
                self._loop.close()


class BleRangefinder(RangefinderBase):
    """A rangefinder reached over Bluetooth LE through a :class:`BleTransport`.

    Parameters
    ----------
    address:
        The device's Bluetooth address (``AA:BB:CC:DD:EE:FF``, or the UUID macOS gives it).
    profile:
        One of :data:`PROFILES`.
    transport_factory:
        Makes a fresh transport for each connection attempt (default :class:`BleakTransport`).
    offset_m:
        Added to every distance (the reference the device measures from is set on the device).
    """

    supports_continuous = False
    supports_laser = False

    def __init__(
        self,
        url: str,
        address: str,
        profile: BleProfile,
        transport_factory: Callable[[], BleTransport] = BleakTransport,
        *,
        offset_m: float = 0.0,
        max_range_m: float = 250.0,
        connect_timeout_s: float = 10.0,
        retry_s: float = 2.0,
        clock: Clock | None = None,
    ) -> None:
        super().__init__(url, clock)
        self.address = address
        self.profile = profile
        self.protocol = profile.parser(max_range_m)
        self.rejects = self.protocol.rejects
        self.offset_m = offset_m
        self.connect_timeout_s = connect_timeout_s
        self._transport_factory = transport_factory
        self._transport: BleTransport | None = None
        self._commands: queue.Queue[bytes] = queue.Queue()
        self._notifications: queue.Queue[bytes] = queue.Queue(NOTIFICATION_QUEUE)
        self._worker = ReconnectingWorker(
            self, self._connect, self._serve_once, self._disconnect, retry_s=retry_s,
            describe=f"BLE {address}",
        )
        self._worker.start()

    def measure_distance_m(self, timeout_s: float = 5.0) -> DistanceReading:
        """Trigger a measurement and wait for the indication (or for the user to press the button)."""
        with self._measure_lock:
            if self.status.state not in (DeviceState.READY, DeviceState.BUSY, DeviceState.ERROR):
                raise DeviceError(f"rangefinder not connected ({self.status})")
            with self._cond:
                generation = self._generation
            self._commands.put(self.profile.measure)
            try:
                retrigger_s = self.profile.retrigger_s
                if retrigger_s is not None and timeout_s > retrigger_s:
                    try:
                        return self._wait_next(generation, retrigger_s)
                    except DeviceTimeout:  # that press switched the laser on: press again
                        self._commands.put(self.profile.measure)
                        timeout_s -= retrigger_s
                return self._wait_next(generation, timeout_s)
            except DeviceTimeout:
                self._set_status(DeviceState.ERROR, "no reply to a measurement (device asleep?)")
                raise

    def close(self) -> None:
        self._worker.stop()
        super().close()

    # --- device thread ------------------------------------------------------------------------

    def _on_notification(self, data: bytes) -> None:
        """Runs on the transport's thread: hand the bytes over, never block it."""
        while True:
            try:
                self._notifications.put_nowait(data)
                return
            except queue.Full:
                with contextlib.suppress(queue.Empty):
                    self._notifications.get_nowait()
                    self.rejects.reject("notification queue full", "oldest notification dropped")

    def _connect(self) -> None:
        transport = self._transport_factory()
        self._transport = transport
        try:
            transport.connect(self.address, self.connect_timeout_s)
            self.protocol.reset()
            transport.start_notify(self.profile.notify, self._on_notification)
            for command in self.profile.startup:
                transport.write(self.profile.command, command)
        except BaseException:
            self._disconnect()  # the worker only releases links that connected
            raise

    def _disconnect(self) -> None:
        if self._transport is not None:
            with contextlib.suppress(Exception):  # releasing a dead link must not raise
                self._transport.disconnect()
            self._transport = None

    def _serve_once(self) -> None:
        transport = self._transport
        assert transport is not None  # the worker serves only after _connect
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                break
            transport.write(self.profile.command, command)
        try:
            data = self._notifications.get(timeout=0.1)
        except queue.Empty:
            data = None
        if data is not None:
            for event in self.protocol.feed(data):
                self._handle(event)
        if not transport.is_connected:
            raise DeviceError(f"Bluetooth LE link to {self.address} lost")

    def _handle(self, event: Event) -> None:
        if self.status.state == DeviceState.ERROR:
            self._set_status(DeviceState.READY)
        if isinstance(event, Measurement):
            self._publish_distance(event.distance_m + self.offset_m, event.quality)
        elif isinstance(event, DeviceFault):
            self._publish_fault(event)
        elif isinstance(event, Ack):
            pass  # acknowledgements carry nothing to show


# A MAC address, or the per-host UUID that macOS shows instead of it.
_ADDRESS = re.compile(
    r"^(?:[0-9A-F]{2}(?::[0-9A-F]{2}){5}|[0-9A-F]{8}(?:-[0-9A-F]{4}){3}-[0-9A-F]{12})$", re.IGNORECASE
)
_BLE_PARAMS = frozenset({"protocol", "offset_m", "max_range_m"})


def open_ble_rangefinder(
    url: DeviceURL,
    clock: Clock | None = None,
    ble_transport: Callable[[], BleTransport] | None = None,
    **_context,
) -> BleRangefinder:
    """Factory for ``ble:AA:BB:CC:DD:EE:FF?protocol=glm|disto&offset_m=X&max_range_m=Y``."""
    url.check_params(_BLE_PARAMS)
    if not _ADDRESS.match(url.target):
        raise UserInputError(
            f"{url.text}: expected ble:AA:BB:CC:DD:EE:FF?protocol=glm (see `surveyor devices list`)"
        )
    name = url.get_str("protocol", "glm")
    if name not in PROFILES:
        raise UserInputError(f"{url.text}: protocol for Bluetooth LE must be one of {', '.join(PROFILES)}")
    if ble_transport is None:
        try:
            import bleak  # noqa: F401 - only checking that the optional extra is there
        except ImportError:
            raise UserInputError(
                f"{url.text}: Bluetooth LE needs the optional bleak package (pip install surveyor[ble])"
            ) from None
        ble_transport = BleakTransport
    try:
        return BleRangefinder(
            url.text,
            url.target,
            PROFILES[name],
            ble_transport,
            offset_m=url.get_float("offset_m", 0.0),
            max_range_m=url.get_float("max_range_m", 250.0),
            clock=clock,
        )
    except DeviceError as error:  # a bad max_range_m, found before any thread starts
        raise UserInputError(f"{url.text}: {error}") from None


def no_bluetooth_service(error: OSError) -> str:
    """The message for a machine whose Bluetooth stack cannot be reached (on Linux: no BlueZ / D-Bus)."""
    reason = error.strerror or error
    return f"no Bluetooth service on this computer (Linux: BlueZ over the system D-Bus; {reason})"


def scan(timeout_s: float = 4.0) -> list[tuple[str, str, str]]:
    """``(address, protocol, name)`` of the BLE rangefinders advertising nearby (needs bleak)."""
    from bleak import BleakScanner

    try:
        found = asyncio.run(BleakScanner.discover(timeout=timeout_s, return_adv=True))
    except (FileNotFoundError, ConnectionRefusedError) as error:
        raise DeviceError(no_bluetooth_service(error)) from None
    out = []
    for device, advertisement in found.values():
        uuids = {u.lower() for u in advertisement.service_uuids}
        name = device.name or advertisement.local_name or ""
        if GLM_SERVICE in uuids or name.upper().startswith(("GLM", "PLR")):
            out.append((device.address, "glm", name or "Bosch"))
        elif DISTO_SERVICE in uuids or "DISTO" in name.upper():
            out.append((device.address, "disto", name or "Leica DISTO"))
    return sorted(out)
