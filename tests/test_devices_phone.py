"""Phone sources on loopback: a fake phyphox server, Sensor Logger pushes, SensorStream UDP, CSV logs."""

from __future__ import annotations

import json
import math
import socket
import threading
import time
import urllib.parse
import urllib.request
import xml.etree.ElementTree as ET
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
from polling import poll

from surveyor.devices.base import DeviceState
from surveyor.devices.phone_udp import parse_sensorstream_line
from surveyor.devices.registry import open_device
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import expected_phone_readings, look_rotation, rotation_angle_between

EXPERIMENT = Path(__file__).resolve().parents[1] / "resources" / "surveyor.phyphox"
FIELD_NED = 50.0 * np.array([math.cos(math.radians(60)), 0.0, math.sin(math.radians(60))])
TRUE_R_WC = look_rotation(math.radians(40), math.radians(-10), math.radians(3))
ACC, MAG = expected_phone_readings(TRUE_R_WC, FIELD_NED)


def assert_attitude_is_true(source, now: float) -> None:
    estimate = source.attitude_at(now - 0.35, 0.6)
    assert math.degrees(rotation_angle_between(estimate.R_wc, TRUE_R_WC)) < 0.5
    assert not estimate.hold_still


# --- phyphox -----------------------------------------------------------------------------------


def experiment_buffers() -> dict[str, tuple[str, str, str, str]]:
    """Buffer names by sensor from the shipped experiment file (what /config reports)."""
    root = ET.parse(EXPERIMENT).getroot()
    out = {}
    for sensor in root.find("input").findall("sensor"):
        names = {o.get("component"): o.text for o in sensor.findall("output")}
        out[sensor.get("type")] = (names["t"], names["x"], names["y"], names["z"])
    return out


def test_shipped_experiment_records_accelerometer_with_g_and_magnetometer():
    root = ET.parse(EXPERIMENT).getroot()
    assert root.tag == "phyphox"
    buffers = experiment_buffers()
    assert set(buffers) == {"accelerometer", "magnetic_field"}  # "accelerometer" includes g
    containers = {c.text for c in root.find("data-containers")}
    assert {name for names in buffers.values() for name in names} <= containers
    exported = {d.text for s in root.find("export") for d in s}
    assert containers <= exported


class FakePhyphox:
    """phyphox's remote interface: /config, /control and /get with thresholds, on loopback."""

    def __init__(self, rate_hz: float = 50.0) -> None:
        self.buffers = experiment_buffers()
        self.rate_hz = rate_hz
        self.measuring = False
        self.session = "s1"
        self.t0 = time.monotonic()
        self.requests: list[str] = []
        self.garbage = False
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                fake.requests.append(self.path)
                path, _, query = self.path.partition("?")
                status, body = fake.handle(path, urllib.parse.parse_qs(query, keep_blank_values=True))
                self.send_response(status)
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(
            target=self.server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )
        self.thread.start()

    def series(self, sensor: str) -> dict[str, list[float | None]]:
        """The buffers since the start, as the phone would have recorded them."""
        n = int((time.monotonic() - self.t0) * self.rate_hz) if self.measuring else 0
        t = [i / self.rate_hz for i in range(n)]
        values = ACC if sensor == "accelerometer" else MAG
        names = self.buffers[sensor]
        out: dict[str, list[float | None]] = {names[0]: t}
        for axis, name in enumerate(names[1:]):
            out[name] = [float(values[axis]) for _ in t]
        if self.garbage and n:
            out[names[1]][-1] = None  # NaN → null
        return out

    def handle(self, path: str, query: dict[str, list[str]]) -> tuple[int, bytes]:
        if path == "/config":
            inputs = [
                {"source": s, "outputs": [{"x": n[1]}, {"y": n[2]}, {"z": n[3]}, {"t": n[0]}]}
                for s, n in self.buffers.items()
            ]
            return 200, json.dumps({"title": "Surveyor attitude", "inputs": inputs}).encode()
        if path == "/control":
            command = query.get("cmd", [""])[0]
            if command == "start":
                self.measuring, self.t0 = True, time.monotonic()
            elif command == "stop":
                self.measuring = False
            return 200, json.dumps({"result": command in ("start", "stop")}).encode()
        if path == "/get":
            data = {}
            for sensor in self.buffers:
                data.update(self.series(sensor))
            out = {}
            for name, spec in query.items():
                if name not in data:
                    continue  # unknown buffers are skipped
                value, column = spec[0], data[name]
                if value == "full":
                    selected = column
                elif value == "":
                    selected = column[-1:]
                else:
                    threshold, _, reference = value.partition("|")
                    ref = data[reference or name]
                    try:
                        limit = float(threshold)
                    except ValueError:
                        return 400, b'{"error": "bad threshold"}'
                    selected = [v for v, r in zip(column, ref, strict=True) if r is not None and r > limit]
                out[name] = {"size": 0, "updateMode": "partial", "buffer": selected}
            status = {"session": self.session, "measuring": self.measuring, "timedRun": False, "countDown": 0}
            return 200, json.dumps({"buffer": out, "status": status}).encode()
        return 404, b"{}"

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(2.0)


@pytest.fixture
def phyphox(no_leaked_threads):
    fake = FakePhyphox()
    yield fake
    fake.close()


def test_phyphox_polls_with_thresholds_and_starts_stops(phyphox):
    source = open_device("phone", f"phyphox:{phyphox.url}?poll_s=0.05")
    try:
        assert source.wait_for_state(DeviceState.READY, timeout_s=3.0), source.status
        assert phyphox.measuring  # /control?cmd=start was sent
        assert poll(
            lambda: source.newest_t() > time.time() - 0.2 and len(source.samples(time.time() - 1)) > 40
        )
        assert_attitude_is_true(source, time.time())
        partial = [r for r in phyphox.requests if r.startswith("/get") and "%7Cacc_time" in r]
        assert partial, "later polls ask only for values after a threshold"
        # No sample is delivered twice although every poll overlaps the last one.
        times = [s.t for s in source.samples(-math.inf) if s.sensor == "acc"]
        assert len(times) == len(set(times))
    finally:
        source.close()
    assert not phyphox.measuring  # and cmd=stop on close


def test_phyphox_phone_that_stops_and_vanishes_then_returns(phyphox):
    source = open_device("phone", f"phyphox:{phyphox.url}?poll_s=0.05&silence_s=0.5")
    try:
        assert source.wait_for_state(DeviceState.READY, timeout_s=3.0)
        phyphox.measuring = False  # the user pressed pause
        assert source.wait_for_state(DeviceState.ERROR, timeout_s=2.0)
        assert "not measuring" in source.status.reason
        phyphox.garbage = True
        phyphox.measuring = True
        assert source.wait_for_state(DeviceState.READY, timeout_s=2.0)
        assert poll(lambda: source.rejects.counts().get("non-finite sample", 0) > 0)
        port = phyphox.server.server_address[1]
        phyphox.close()  # the phone leaves the Wi-Fi
        gone = time.monotonic()
        assert source.wait_for_state(DeviceState.DISCONNECTED, timeout_s=2.0)
        assert time.monotonic() - gone < 2.0 and "unreachable" in source.status.reason
        back = FakePhyphox()  # comes back (same experiment, new session) on another port…
        back.session = "s2"
        source.base_url = back.url  # …a real phone keeps its address; the fake has a new port
        assert source.wait_for_state(DeviceState.READY, timeout_s=3.0)
        assert poll(lambda: source.newest_t() > time.time() - 0.3)
        back.close()
        assert port
    finally:
        source.close()


def test_phyphox_experiment_without_magnetometer_is_refused(phyphox):
    del phyphox.buffers["magnetic_field"]
    source = open_device("phone", f"phyphox:{phyphox.url}")
    try:
        assert source.wait_for_state(DeviceState.DISCONNECTED, timeout_s=3.0)
        assert "lacks mag" in source.status.reason and "surveyor.phyphox" in source.status.reason
    finally:
        source.close()


# --- Sensor Logger push ----------------------------------------------------------------------


def post(port: int, body: bytes) -> int:
    request = urllib.request.Request(
        f"http://127.0.0.1:{port}/data", data=body, headers={"Content-Type": "application/json"}
    )
    try:
        with urllib.request.urlopen(request, timeout=2.0) as response:
            return response.status
    except urllib.error.HTTPError as error:
        return error.code


def sensor_logger_message(message_id: int, t_ns: int, n: int = 10, acc=ACC, mag=MAG) -> bytes:
    payload = []
    for i in range(n):
        time_ns = t_ns + i * 20_000_000
        payload.append(
            {"name": "accelerometer", "time": time_ns, "values": {"x": 0.01, "y": 0.0, "z": -0.02}}
        )
        payload.append(
            {"name": "gravity", "time": time_ns, "values": dict(zip("xyz", map(float, acc), strict=True))}
        )
        payload.append(
            {
                "name": "magnetometer",
                "time": time_ns + 5_000_000,
                "values": dict(zip("xyz", map(float, mag), strict=True)),
                "accuracy": 3,
            }
        )
        payload.append(
            {"name": "orientation", "time": time_ns, "values": {"qw": 1, "qx": 0, "qy": 0, "qz": 0}}
        )
    return json.dumps(
        {"messageId": message_id, "sessionId": "x", "deviceId": "d", "payload": payload}
    ).encode()


def test_sensor_logger_push_receiver(no_leaked_threads):
    source = open_device("phone", "sensorlogger:http://127.0.0.1:0?silence_s=0.6")
    try:
        assert poll(lambda: source.port != 0 and "listening" in source.status.reason)
        phone_clock_ns = 1_698_501_144_401_773_000  # the phone's clock is years off the host's
        for k in range(8):
            body = sensor_logger_message(k, phone_clock_ns + k * 200_000_000)
            assert post(source.port, body) == 200
        assert source.status.state == DeviceState.READY
        assert_attitude_is_true(source, source.newest_t() + 0.3)
        assert post(source.port, b"{not json") == 400
        bad = sensor_logger_message(
            99, phone_clock_ns + 2_000_000_000, acc=(0.0, 0.0, 0.0), mag=(0.0, 0.0, 0.0)
        )
        assert post(source.port, bad) == 200
        counts = source.rejects.counts()
        assert counts["bad message"] == 1
        assert counts["|acc| far from g"] == 10 and counts["magnetic field near zero"] == 10
        # The phone stops pushing: disconnected within 2 s; it resumes: ready again.
        stopped = time.monotonic()
        assert source.wait_for_state(DeviceState.DISCONNECTED, timeout_s=2.0)
        assert time.monotonic() - stopped < 2.0 and "no samples" in source.status.reason
        assert post(source.port, sensor_logger_message(100, phone_clock_ns + 3_000_000_000)) == 200
        assert source.status.state == DeviceState.READY
    finally:
        source.close()


# --- SensorStream UDP ------------------------------------------------------------------------


def test_sensorstream_line_parsing():
    t, sensors = parse_sensorstream_line(
        "890.71558, 3,   0.076,   9.809,   0.565, 4,  -0.559,   0.032,  -0.134, "
        "5, -21.660,-36.960,-28.140, 86, 31"
    )
    assert t == 890.71558
    assert (
        sensors[3] == (0.076, 9.809, 0.565)
        and sensors[5] == (-21.66, -36.96, -28.14)
        and sensors[86] == (31.0,)
    )
    for bad in ("890.7, 3, 1.0, 2.0", "890.7, 99, 1, 2, 3", "x, 3, 1, 2, 3"):
        with pytest.raises(ValueError):
            parse_sensorstream_line(bad)


def test_sensorstream_udp_receiver_with_garbage_and_dropout(no_leaked_threads):
    source = open_device("phone", "sensorstream:udp://127.0.0.1:0?silence_s=0.5")
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert poll(lambda: source.port != 0 and "listening" in source.status.reason)

        def send_burst(t0: float, n: int = 25) -> None:
            for i in range(n):
                line = (
                    f"{t0 + i * 0.02:.5f}, 3, {ACC[0]:7.3f}, {ACC[1]:7.3f}, {ACC[2]:7.3f}, "
                    f"5, {MAG[0]:7.3f},{MAG[1]:7.3f},{MAG[2]:7.3f}"
                )
                sender.sendto(line.encode(), ("127.0.0.1", source.port))
            sender.sendto(b"\x00\xffgarbage,,,", ("127.0.0.1", source.port))
            sender.sendto(
                f"{t0 + n * 0.02:.5f}, 3, nan, 0, 0, 5, 1, 2, 3".encode(), ("127.0.0.1", source.port)
            )

        send_burst(100.0)
        assert poll(lambda: len(source.samples(-math.inf)) >= 50)
        assert source.status.state == DeviceState.READY
        estimate = source.attitude_at(source.newest_t() - 0.25, 0.5)
        assert math.degrees(rotation_angle_between(estimate.R_wc, TRUE_R_WC)) < 0.5  # %7.3f rounding
        assert poll(lambda: source.rejects.counts().get("bad line", 0) >= 1)
        assert poll(lambda: source.rejects.counts().get("non-finite sample", 0) >= 1)  # the burst's last line
        assert source.wait_for_state(DeviceState.DISCONNECTED, timeout_s=2.0)  # the phone went quiet
        send_burst(101.0)
        assert source.wait_for_state(DeviceState.READY, timeout_s=2.0)
    finally:
        sender.close()
        source.close()


def test_port_in_use_is_reported_and_retried(no_leaked_threads):
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    port = blocker.getsockname()[1]
    source = open_device("phone", f"sensorstream:udp://127.0.0.1:{port}")
    try:
        assert source.wait_for_state(DeviceState.DISCONNECTED, timeout_s=2.0)
        assert "in use" in source.status.reason.lower()
        blocker.close()
        assert poll(lambda: "listening" in source.status.reason, 3.0)
    finally:
        blocker.close()
        source.close()


# --- CSV logs --------------------------------------------------------------------------------


def write_sensor_logger_export(folder: Path, n: int = 50) -> None:
    folder.mkdir()
    t0 = 1_698_501_144_000_000_000
    for name, values in (("Gravity.csv", ACC), ("Magnetometer.csv", MAG)):
        lines = ["time,seconds_elapsed,z,y,x"]  # Sensor Logger's z,y,x order
        for i in range(n):
            lines.append(f"{t0 + i * 20_000_000},{i * 0.02},{values[2]},{values[1]},{values[0]}")
        (folder / name).write_text("\n".join(lines) + "\n")
    (folder / "Accelerometer.csv").write_text("time,seconds_elapsed,z,y,x\n1,0,0.0,0.0,0.0\n")  # no gravity


def test_sensor_logger_csv_export(tmp_path):
    write_sensor_logger_export(tmp_path / "rec")
    source = open_device("phone", f"file:{tmp_path / 'rec' / 'Magnetometer.csv'}")
    assert source.status.state == DeviceState.READY and "Gravity.csv" in source.format
    assert_attitude_is_true(source, 1_698_501_144.5 + 0.35)


def test_phyphox_csv_export(tmp_path):
    (tmp_path / "Accelerometer.csv").write_text(
        '"Time (s)","Acceleration x (m/s^2)","Acceleration y (m/s^2)","Acceleration z (m/s^2)"\n'
        + "".join(f"{i * 0.02:.3f},{ACC[0]:.6f},{ACC[1]:.6f},{ACC[2]:.6f}\n" for i in range(50))
    )
    (tmp_path / "Magnetometer.csv").write_text(
        "Time (s);Magnetic field x (µT);Magnetic field y (µT);Magnetic field z (µT)\n"
        + "".join(f"{i * 0.02:.3f};{MAG[0]:.6f};{MAG[1]:.6f};{MAG[2]:.6f}\n" for i in range(50))
    )
    source = open_device("phone", f"file:{tmp_path}")
    assert source.format == "phyphox"
    assert_attitude_is_true(source, 0.5 + 0.35)


@pytest.mark.parametrize(
    "url",
    [
        "file:/nonexistent/log.csv",
        "phyphox:PHONE:8080",
        "sensorstream:udp://0.0.0.0",
        "sensorlogger:udp://0.0.0.0:1",
        "sensorlogger:http://0.0.0.0:8000?platform=windows",
        "virtual:?mount=sideways",
        "phyphox:http://x?poll=1",
    ],
)
def test_bad_phone_urls_are_user_errors(url):
    with pytest.raises(UserInputError):
        open_device("phone", url)


def test_unrecognised_csv_is_a_user_error(tmp_path):
    (tmp_path / "log.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(UserInputError, match="not a Sensor Logger or phyphox"):
        open_device("phone", f"file:{tmp_path / 'log.csv'}")
