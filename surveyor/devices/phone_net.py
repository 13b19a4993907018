"""Live phone streams: phyphox remote access (poll), Sensor Logger HTTP push, SensorStream UDP.

Formats: ``shared/protocols/phone-sensors.md``. Each source runs one
:class:`~surveyor.devices.worker.ReconnectingWorker` thread. Phone clocks are mapped onto the
host clock with :class:`~surveyor.devices.phone.ClockSync`. A phone that goes quiet for
``silence_s`` (default 1.5 s) turns the status ``disconnected`` ("no samples for …"); the next
sample turns it ``ready`` again.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import time
import urllib.error
import urllib.parse
import urllib.request
from http.server import BaseHTTPRequestHandler, HTTPServer

from surveyor.devices.base import Clock, DeviceError, DeviceState
from surveyor.devices.phone import PHONE_PARAMS, ClockSync, PhoneSourceBase, phone_options
from surveyor.devices.registry import DeviceURL
from surveyor.devices.worker import ReconnectingWorker
from surveyor.errors import UserInputError


class _StreamingSource(PhoneSourceBase):
    """Silence watchdog shared by the live sources."""

    def __init__(self, url: str, clock: Clock | None, silence_s: float, **options) -> None:
        super().__init__(url, clock, **options)
        self.silence_s = silence_s
        self.sync = ClockSync()
        self._last_arrival = -math.inf  # real monotonic time of the last accepted sample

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


# --------------------------------------------------------------------------------------------
# phyphox


class PhyphoxSource(_StreamingSource):
    """Polls a phone running phyphox with remote access on (``resources/surveyor.phyphox``).

    ``/config`` finds the accelerometer and magnetometer buffers, ``/control?cmd=start`` starts
    the experiment (``start=0`` to leave it alone), then ``/get`` is polled every ``poll_s`` with
    thresholds on the time buffers so each poll returns only new values. phyphox is slow and
    single-threaded: requests are serialised (one thread) with a 1 s timeout.
    """

    def __init__(
        self,
        url: str,
        base_url: str,
        clock: Clock | None = None,
        *,
        poll_s: float = 0.1,
        start: bool = True,
        silence_s: float = 1.5,
        **options,
    ) -> None:
        super().__init__(url, clock, silence_s, **options)
        self.base_url = base_url.rstrip("/")
        self.poll_s = poll_s
        self.start = start
        self._session: str | None = None
        self._buffers = {
            "acc": ("acc_time", "accX", "accY", "accZ"),
            "mag": ("mag_time", "magX", "magY", "magZ"),
        }
        self._after = {"acc": math.nan, "mag": math.nan}
        self._started = False
        self._worker = ReconnectingWorker(
            self, self._connect, self._serve_once, lambda: None, describe=self.base_url
        )
        self._worker.start()

    def _request(self, path: str, query: dict[str, str] | None = None) -> dict:
        text = self.base_url + path
        if query:
            text += "?" + urllib.parse.urlencode(query, safe="")
        try:
            with urllib.request.urlopen(text, timeout=1.0) as response:
                return json.loads(response.read().decode("utf-8"))
        except urllib.error.HTTPError as error:
            raise DeviceError(f"phyphox answered HTTP {error.code} to {path}") from None
        except (urllib.error.URLError, TimeoutError, OSError) as error:
            reason = getattr(error, "reason", error)
            raise DeviceError(f"phyphox at {self.base_url} unreachable: {reason}") from None
        except ValueError:
            raise DeviceError(f"phyphox sent something that is not JSON for {path}") from None

    def _connect(self) -> None:
        config = self._request("/config")
        found = {}
        for source in config.get("inputs", []):
            outputs = {k: v for item in source.get("outputs", []) for k, v in item.items()}
            kind = {"accelerometer": "acc", "magnetic_field": "mag"}.get(source.get("source"))
            if kind and all(axis in outputs for axis in "xyzt"):
                found[kind] = (outputs["t"], outputs["x"], outputs["y"], outputs["z"])
        missing = sorted({"acc", "mag"} - set(found))
        if missing:
            raise DeviceError(
                f"the phyphox experiment {config.get('title', '?')!r} lacks "
                f"{' and '.join(missing)}: load resources/surveyor.phyphox"
            )
        self._buffers = found
        self._after = {"acc": math.nan, "mag": math.nan}
        self.sync.reset()
        if self.start and not self._request("/control", {"cmd": "start"}).get("result", False):
            raise DeviceError("phyphox refused to start the experiment")
        self._started = self.start

    def _serve_once(self) -> None:
        query: dict[str, str] = {}
        for kind, (t_name, *axes) in self._buffers.items():
            after = self._after[kind]
            query[t_name] = "full" if math.isnan(after) else repr(after)
            for axis in axes:
                query[axis] = "full" if math.isnan(after) else f"{after!r}|{t_name}"
        reply = self._request("/get", query)
        arrival = self.clock()
        status = reply.get("status", {})
        if self._session is not None and status.get("session") != self._session:
            self._after = {"acc": math.nan, "mag": math.nan}  # another experiment: start over
            self.sync.reset()
        self._session = status.get("session")
        buffers = reply.get("buffer", {})
        batches = {}
        for kind, (t_name, *axes) in self._buffers.items():
            batches[kind] = [buffers.get(name, {}).get("buffer", []) for name in (t_name, *axes)]
        newest = [t for columns in batches.values() for t in columns[0][-1:] if t is not None]
        if newest:
            self.sync.observe(max(newest), arrival)
        accepted = 0
        for kind, columns in batches.items():
            n = min(len(c) for c in columns)
            for i in range(n):
                values = [columns[c][i] for c in range(4)]
                if any(v is None for v in values):
                    self.rejects.reject("non-finite sample", f"{kind} from phyphox")
                    continue
                phone_t, x, y, z = (float(v) for v in values)
                if not math.isnan(self._after[kind]) and phone_t <= self._after[kind]:
                    continue  # already have it
                self._after[kind] = phone_t
                accepted += self._add_sample(kind, self.sync.to_host(phone_t), (x, y, z))
        if status.get("measuring") is False:
            self._set_status(DeviceState.ERROR, "phyphox is not measuring (press ▶ on the phone)")
        else:
            self._arrived(accepted)
            self._watch_silence("waiting for phyphox samples")
        self._worker.stop_event.wait(self.poll_s)

    def close(self) -> None:
        super().close()
        if self._started:
            with contextlib.suppress(DeviceError):  # the phone is gone already: nothing to stop
                self._request("/control", {"cmd": "stop"})


def open_phyphox(url: DeviceURL, clock: Clock | None = None, **context) -> PhyphoxSource:
    """Factory for ``phyphox:http://PHONE:8080?poll_s=0.1&start=1&silence_s=1.5``."""
    url.check_params(PHONE_PARAMS | {"poll_s", "start", "silence_s"})
    parsed = urllib.parse.urlsplit(url.target)
    if parsed.scheme not in ("http", "https") or not parsed.netloc:
        raise UserInputError(f"{url.text}: expected phyphox:http://PHONE:8080")
    return PhyphoxSource(
        url.text,
        url.target,
        clock,
        poll_s=url.get_float("poll_s", 0.1),
        start=url.get_str("start", "1") not in ("0", "false", "no"),
        silence_s=url.get_float("silence_s", 1.5),
        **phone_options(url, context),
    )


# --------------------------------------------------------------------------------------------
# Sensor Logger HTTP push

# Sensor names carrying gravity (tilt needs it; Android "accelerometer" is without gravity).
_SENSOR_LOGGER_ACC = ("totalacceleration", "gravity")


class SensorLoggerReceiver(_StreamingSource):
    """An HTTP server receiving Sensor Logger's push messages (``POST`` JSON).

    Accelerometer samples come from ``totalacceleration`` or ``gravity`` (Android's
    ``accelerometer`` lacks gravity); the magnetometer from ``magnetometer``. ``platform=ios``
    flips the acceleration sign (iOS without "Standardise Units & Frames").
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
        self._server: HTTPServer | None = None
        self._worker = ReconnectingWorker(
            self, self._connect, self._serve_once, self._disconnect, describe=f"http://{host}:{port}"
        )
        self._worker.start()

    def _connect(self) -> None:
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(min(length, 8 << 20))
                ok = receiver._receive(body)
                self.send_response(200 if ok else 400)
                self.send_header("Content-Type", "application/json")
                self.end_headers()
                self.wfile.write(b'{"ok": true}' if ok else b'{"ok": false}')

            def log_message(self, format, *args) -> None:
                pass

        server = HTTPServer((self.host, self.port), Handler)
        server.timeout = 0.1
        self.port = server.server_address[1]  # the real port when 0 was asked for
        self._server = server

    def _disconnect(self) -> None:
        if self._server is not None:
            self._server.server_close()
            self._server = None

    def _serve_once(self) -> None:
        self._server.handle_request()
        self._watch_silence(f"listening on port {self.port}, waiting for Sensor Logger")

    def _receive(self, body: bytes) -> bool:
        arrival = self.clock()
        try:
            message = json.loads(body.decode("utf-8"))
            payload = message["payload"]
            if not isinstance(payload, list):
                raise TypeError("payload is not a list")
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            self.rejects.reject("bad message", body[:80].decode("utf-8", "replace"))
            return False
        self.messages += 1
        times = [item.get("time") for item in payload if isinstance(item, dict)]
        times = [t for t in times if isinstance(t, int)]
        if times:
            self.sync.observe(max(times) * 1e-9, arrival)
        accepted = 0
        for item in payload:
            try:
                name = str(item["name"]).lower()
                kind = "mag" if name == "magnetometer" else "acc" if name in _SENSOR_LOGGER_ACC else None
                if kind is None:
                    continue
                values = item["values"]
                xyz = (float(values["x"]), float(values["y"]), float(values["z"]))
                phone_t = int(item["time"]) * 1e-9
            except (KeyError, TypeError, ValueError):
                self.rejects.reject("bad sample", str(item)[:80])
                continue
            if kind == "acc" and self.ios:
                xyz = (-xyz[0], -xyz[1], -xyz[2])
            accepted += self._add_sample(kind, self.sync.to_host(phone_t), xyz)
        self._arrived(accepted)
        return True


def _listen_address(url: DeviceURL, scheme: str, example: str) -> tuple[str, int]:
    parsed = urllib.parse.urlsplit(url.target)
    try:
        port = parsed.port
    except ValueError:
        port = None
    if parsed.scheme != scheme or port is None:
        raise UserInputError(f"{url.text}: expected {example}")
    return parsed.hostname or "0.0.0.0", port


def open_sensorlogger(url: DeviceURL, clock: Clock | None = None, **context) -> SensorLoggerReceiver:
    """Factory for ``sensorlogger:http://0.0.0.0:PORT?platform=android|ios&silence_s=1.5``."""
    url.check_params(PHONE_PARAMS | {"platform", "silence_s"})
    host, port = _listen_address(url, "http", "sensorlogger:http://0.0.0.0:8000")
    platform = url.get_str("platform", "android")
    if platform not in ("android", "ios"):
        raise UserInputError(f"{url.text}: platform must be android or ios")
    return SensorLoggerReceiver(
        url.text,
        host,
        port,
        clock,
        ios=platform == "ios",
        silence_s=url.get_float("silence_s", 1.5),
        **phone_options(url, context),
    )


# --------------------------------------------------------------------------------------------
# SensorStream UDP

# Values per sensor id ("Sensorstream IMU+GPS"); lines are parsed by id.
SENSORSTREAM_VALUES = {1: 3, 3: 3, 4: 3, 5: 3, 6: 3, 7: 3, 8: 3, 81: 3, 82: 3, 83: 3, 84: 3, 85: 1, 86: 1}
_SENSORSTREAM_KIND = {3: "acc", 5: "mag"}


def parse_sensorstream_line(line: str) -> tuple[float, dict[int, tuple[float, ...]]]:
    """``"890.71558, 3, 0.076, 9.809, 0.565, 5, …"`` → ``(timestamp_s, {id: values})``.

    Raises ValueError for a line that does not follow the format.
    """
    fields = [f.strip() for f in line.strip().split(",")]
    timestamp = float(fields[0])
    sensors: dict[int, tuple[float, ...]] = {}
    i = 1
    while i < len(fields):
        sensor_id = int(fields[i])
        count = SENSORSTREAM_VALUES.get(sensor_id)
        if count is None:
            raise ValueError(f"unknown sensor id {sensor_id}")
        values = tuple(float(v) for v in fields[i + 1 : i + 1 + count])
        if len(values) != count:
            raise ValueError(f"sensor {sensor_id} has {len(values)} values, expected {count}")
        sensors[sensor_id] = values
        i += 1 + count
    return timestamp, sensors


class SensorStreamReceiver(_StreamingSource):
    """Receives "Sensorstream IMU+GPS" UDP CSV lines (ids 3 = accelerometer, 5 = magnetometer)."""

    def __init__(
        self, url: str, host: str, port: int, clock: Clock | None = None, *, silence_s: float = 1.5, **options
    ) -> None:
        super().__init__(url, clock, silence_s, **options)
        self.host, self.port = host, port
        self._socket: socket.socket | None = None
        self._worker = ReconnectingWorker(
            self, self._connect, self._serve_once, self._disconnect, describe=f"udp://{host}:{port}"
        )
        self._worker.start()

    def _connect(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.host, self.port))
        sock.settimeout(0.1)
        self.port = sock.getsockname()[1]
        self._socket = sock

    def _disconnect(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def _serve_once(self) -> None:
        datagrams = []
        try:
            datagrams.append(self._socket.recvfrom(65536)[0])
            # Drain what else is queued: one batch is mapped onto the host clock with one offset.
            self._socket.setblocking(False)
            while len(datagrams) < 1000:
                datagrams.append(self._socket.recvfrom(65536)[0])
        except (TimeoutError, BlockingIOError):
            pass
        finally:
            self._socket.settimeout(0.1)
        if datagrams:
            self._receive(b"\n".join(datagrams))
        self._watch_silence(f"listening on UDP port {self.port}, waiting for SensorStream")

    def _receive(self, data: bytes) -> None:
        arrival = self.clock()
        lines = []
        for line in data.decode("ascii", "replace").splitlines():
            if not line.strip():
                continue
            try:
                lines.append(parse_sensorstream_line(line))
            except (ValueError, IndexError) as error:
                self.rejects.reject("bad line", f"{error}: {line[:60]}")
        if lines:
            self.sync.observe(max(phone_t for phone_t, _ in lines), arrival)
        accepted = 0
        for phone_t, sensors in lines:
            for sensor_id, kind in _SENSORSTREAM_KIND.items():
                if sensor_id in sensors:
                    accepted += self._add_sample(kind, self.sync.to_host(phone_t), sensors[sensor_id])
        self._arrived(accepted)


def open_sensorstream(url: DeviceURL, clock: Clock | None = None, **context) -> SensorStreamReceiver:
    """Factory for ``sensorstream:udp://0.0.0.0:5555?silence_s=1.5``."""
    url.check_params(PHONE_PARAMS | {"silence_s"})
    host, port = _listen_address(url, "udp", "sensorstream:udp://0.0.0.0:5555")
    return SensorStreamReceiver(
        url.text, host, port, clock, silence_s=url.get_float("silence_s", 1.5), **phone_options(url, context)
    )
