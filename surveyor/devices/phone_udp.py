"""\"Sensorstream IMU+GPS\" UDP lines (Android): ``sensorstream:udp://0.0.0.0:5555``."""

from __future__ import annotations

import math
import socket

from surveyor.devices.base import Clock
from surveyor.devices.phone import PHONE_PARAMS, phone_options
from surveyor.devices.phone_net import (
    StreamingSource,
    listen_address,
)
from surveyor.devices.registry import DeviceURL
from surveyor.devices.worker import ReconnectingWorker

# --------------------------------------------------------------------------------------------
# SensorStream UDP

# Values per sensor id ("Sensorstream IMU+GPS"); lines are parsed by id.
SENSORSTREAM_VALUES = {1: 3, 3: 3, 4: 3, 5: 3, 6: 3, 7: 3, 8: 3, 81: 3, 82: 3, 83: 3, 84: 3, 85: 1, 86: 1}
_SENSORSTREAM_KIND = {3: "acc", 5: "mag"}
SENSORSTREAM_PRESSURE = 85
"""The pressure id (one value, hPa: Android's ``TYPE_PRESSURE`` unit)."""


def parse_sensorstream_line(line: str) -> tuple[float, dict[int, tuple[float, ...]]]:
    """``"890.71558, 3, 0.076, 9.809, 0.565, 5, …"`` → ``(timestamp_s, {id: values})``.

    Raises ValueError for a line that does not follow the format.
    """
    fields = [f.strip() for f in line.strip().split(",")]
    timestamp = float(fields[0])
    if not math.isfinite(timestamp):
        raise ValueError(f"non-finite timestamp {fields[0]!r}")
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


class SensorStreamReceiver(StreamingSource):
    """Receives "Sensorstream IMU+GPS" UDP CSV lines (ids 3 = accelerometer, 5 = magnetometer,
    85 = pressure in hPa, kept as ``"pressure"`` samples)."""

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
        sock = self._socket
        assert sock is not None  # the worker serves only after _connect
        datagrams = []
        try:
            datagrams.append(sock.recvfrom(65536)[0])
            # Drain what else is queued: one batch is mapped onto the host clock with one offset.
            sock.setblocking(False)
            while len(datagrams) < 1000:
                datagrams.append(sock.recvfrom(65536)[0])
        except (TimeoutError, BlockingIOError):
            pass
        finally:
            sock.settimeout(0.1)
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
        keep = self._plausible("line", [phone_t for phone_t, _ in lines])
        lines = [line for line, ok in zip(lines, keep, strict=True) if ok]
        if lines:
            self.sync.observe(max(phone_t for phone_t, _ in lines), arrival)
        accepted = 0
        for phone_t, sensors in lines:
            for sensor_id, kind in _SENSORSTREAM_KIND.items():
                if sensor_id in sensors:
                    x, y, z = sensors[sensor_id]
                    accepted += self._add_sample(kind, self.sync.to_host(phone_t), (x, y, z))
            if SENSORSTREAM_PRESSURE in sensors:
                self.pressure.add(self.sync.to_host(phone_t), sensors[SENSORSTREAM_PRESSURE][0])
        self._arrived(accepted)


def open_sensorstream(url: DeviceURL, clock: Clock | None = None, **context) -> SensorStreamReceiver:
    """Factory for ``sensorstream:udp://0.0.0.0:5555?silence_s=1.5``."""
    url.check_params(PHONE_PARAMS | {"silence_s"})
    host, port = listen_address(url, "udp", "sensorstream:udp://0.0.0.0:5555")
    return SensorStreamReceiver(
        url.text,
        host,
        port,
        clock,
        silence_s=url.get_float("silence_s", 1.5, 0.0, 60.0),
        **phone_options(url, context),
    )
