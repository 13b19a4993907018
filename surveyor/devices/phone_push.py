"""Sensor Logger's HTTP push (Android and iOS): ``sensorlogger:http://0.0.0.0:PORT``."""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from surveyor.devices.base import Clock
from surveyor.devices.phone import PHONE_PARAMS, phone_options
from surveyor.devices.phone_net import (
    MAX_REPLY_BYTES,
    StreamingSource,
    listen_address,
    no_json_constant,
)
from surveyor.devices.registry import DeviceURL
from surveyor.devices.worker import ReconnectingWorker
from surveyor.errors import UserInputError

# --------------------------------------------------------------------------------------------
# Sensor Logger HTTP push

# The push entries used, by sensor name: accelerometers carrying gravity (tilt needs it; Android
# "accelerometer" is without gravity), the magnetometer and the barometer.
_SENSOR_LOGGER_KINDS = {"totalacceleration": "acc", "gravity": "acc", "magnetometer": "mag",
                        "barometer": "pressure"}


class SensorLoggerReceiver(StreamingSource):
    """An HTTP server receiving Sensor Logger's push messages (``POST`` JSON).

    Accelerometer samples come from ``totalacceleration`` or ``gravity`` (Android's
    ``accelerometer`` lacks gravity); the magnetometer from ``magnetometer``. ``platform=ios``
    flips the acceleration sign (iOS without "Standardise Units & Frames"). ``barometer`` entries
    (``values.pressure`` in hPa = mbar, as in the CSV export's ``Barometer.csv``; UNITS.md) are
    kept as ``"pressure"`` samples for the floor table and :meth:`pressure_at`.
    """

    def __init__(
        self,
        url: str,
        host: str,
        port: int,
        clock: Clock | None = None,
        *,
        ios: bool = False,
        silence_s: float = 1.5,
        **options,
    ) -> None:
        super().__init__(url, clock, silence_s, **options)
        self.host, self.port = host, port
        self.ios = ios
        self.messages = 0
        self._server: BoundedHTTPServer | None = None
        self._receive_lock = threading.Lock()
        self._worker = ReconnectingWorker(
            self, self._connect, self._serve_once, self._disconnect, describe=f"http://{host}:{port}"
        )
        self._worker.start()

    def _connect(self) -> None:
        server = BoundedHTTPServer((self.host, self.port), _push_handler(self))
        server.timeout = 0.1
        self.port = server.server_address[1]  # the real port when 0 was asked for
        self._server = server

    def _disconnect(self) -> None:
        if self._server is not None:
            self._server.server_close()
            self._server = None

    def _serve_once(self) -> None:
        assert self._server is not None  # the worker serves only after _connect
        self._server.handle_request()  # accepts one connection; its handler runs on its own thread
        self._watch_silence(f"listening on port {self.port}, waiting for Sensor Logger")

    def _receive(self, body: bytes) -> bool:
        """Take one push message (called on a connection's thread); False when it is not one."""
        arrival = self.clock()
        try:
            message = json.loads(body.decode("utf-8"), parse_constant=no_json_constant)
            payload = message["payload"]
            if not isinstance(payload, list):
                raise TypeError("payload is not a list")
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            self.rejects.reject("bad message", body[:80].decode("utf-8", "replace"))
            return False
        samples = []
        for item in payload:
            sample = self._push_sample(item)
            if sample is not None:
                samples.append(sample)
        keep = self._plausible("push", [t for _, t, _ in samples])
        samples = [sample for sample, ok in zip(samples, keep, strict=True) if ok]
        with self._receive_lock:  # connections arrive concurrently; one clock mapping per message
            self.messages += 1
            if samples:
                self.sync.observe(max(t for _, t, _ in samples), arrival)
            accepted = 0
            for kind, t, xyz in samples:
                if kind == "pressure":
                    self.pressure.add(self.sync.to_host(t), xyz[0])
                else:
                    accepted += self._add_sample(kind, self.sync.to_host(t), xyz)
        self._arrived(accepted)
        return True

    def _push_sample(self, item: object) -> tuple[str, float, tuple[float, float, float]] | None:
        """``(kind, phone time s, xyz)`` of one payload entry we use, None for others (bad ones counted)."""
        if not isinstance(item, dict):
            self.rejects.reject("bad sample", str(item)[:80])
            return None
        name = str(item.get("name", "")).lower()
        kind = _SENSOR_LOGGER_KINDS.get(name)
        if kind is None:
            return None
        values, time_ns = item.get("values"), item.get("time")
        if not isinstance(values, dict) or not isinstance(time_ns, (int, float)) or isinstance(time_ns, bool):
            self.rejects.reject("bad sample", str(item)[:80])
            return None
        if not (EPOCH_NS_RANGE[0] < time_ns < EPOCH_NS_RANGE[1]):
            self.rejects.reject("implausible time", f"{name} time={time_ns!r}"[:80])
            return None
        if kind == "pressure":
            hpa = values.get("pressure")
            if not isinstance(hpa, (int, float)) or isinstance(hpa, bool):
                self.rejects.reject("bad sample", str(item)[:80])
                return None
            return kind, time_ns * 1e-9, (float(hpa), 0.0, 0.0)
        xyz = [values.get(axis) for axis in "xyz"]
        numbers = [float(v) for v in xyz if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if len(numbers) != 3:
            self.rejects.reject("bad sample", str(item)[:80])
            return None
        sign = -1.0 if kind == "acc" and self.ios else 1.0
        return kind, time_ns * 1e-9, (sign * numbers[0], sign * numbers[1], sign * numbers[2])


EPOCH_NS_RANGE = (946_684_800e9, 4_102_444_800e9)
"""Sensor Logger times are UTC epoch nanoseconds: anything outside 2000–2100 is not one."""
MAX_CONNECTIONS = 32
"""Concurrent push connections served; more are closed at once (a flood cannot exhaust threads)."""
CONNECTION_TIMEOUT_S = 2.0
"""Per-connection socket timeout: an idle or slow client is dropped, never waited on."""


class BoundedHTTPServer(ThreadingHTTPServer):
    """A threading HTTP server with a cap on concurrent connections (each handler has a timeout)."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], handler) -> None:
        super().__init__(address, handler)
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        self.refused = 0

    def process_request(self, request, client_address) -> None:
        if not self._slots.acquire(blocking=False):
            self.refused += 1
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()


def _push_handler(receiver: SensorLoggerReceiver) -> type[BaseHTTPRequestHandler]:
    """The request handler of a :class:`SensorLoggerReceiver`: validated length, bounded body."""

    class Handler(BaseHTTPRequestHandler):
        timeout = CONNECTION_TIMEOUT_S

        def do_POST(self) -> None:
            text = self.headers.get("Content-Length")
            if text is None or not text.strip().isdigit():
                receiver.rejects.reject("bad message", f"Content-Length {text!r}")
                self._answer(411 if text is None else 400, b'{"ok": false, "error": "Content-Length"}')
                return
            length = int(text)
            if length > MAX_REPLY_BYTES:
                receiver.rejects.reject("bad message", f"{length} bytes")
                self._answer(413, b'{"ok": false, "error": "too large"}')
                return
            try:
                body = self.rfile.read(length)
            except OSError:  # the client went quiet: the timeout ends the connection
                receiver.rejects.reject("bad message", "connection timed out in the body")
                return
            ok = len(body) == length and receiver._receive(body)
            self._answer(200 if ok else 400, b'{"ok": true}' if ok else b'{"ok": false}')

        def _answer(self, code: int, body: bytes) -> None:
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format, *args) -> None:
            pass

    return Handler



def open_sensorlogger(url: DeviceURL, clock: Clock | None = None, **context) -> SensorLoggerReceiver:
    """Factory for ``sensorlogger:http://0.0.0.0:PORT?platform=android|ios&silence_s=1.5``."""
    url.check_params(PHONE_PARAMS | {"platform", "silence_s"})
    host, port = listen_address(url, "http", "sensorlogger:http://0.0.0.0:8000")
    platform = url.get_str("platform", "android")
    if platform not in ("android", "ios"):
        raise UserInputError(f"{url.text}: platform must be android or ios")
    return SensorLoggerReceiver(
        url.text,
        host,
        port,
        clock,
        ios=platform == "ios",
        silence_s=url.get_float("silence_s", 1.5, 0.0, 60.0),
        **phone_options(url, context),
    )


