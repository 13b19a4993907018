"""Hostile and failing phone streams on 127.0.0.1 (issue 13 items 4, 5, 6, 13).

No traceback, no unbounded buffer, no stale value shown as live.

Every network test here uses loopback only, a bounded number of packets and bounded time.
"""

from __future__ import annotations

import http.client
import json
import math
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from polling import poll

from surveyor.cli import main
from surveyor.devices import phone
from surveyor.devices.base import DeviceState
from surveyor.devices.registry import open_device
from surveyor.geometry.attitude import expected_phone_readings, look_rotation

ACC, MAG = expected_phone_readings(look_rotation(0.7, -0.1, 0.02), [25.0, 0.0, 43.0])


def sensorstream_line(t: float, acc=ACC, mag=MAG) -> str:
    """The app's line format: ``timestamp, 3, ax, ay, az, 5, mx, my, mz`` (%7.3f values)."""
    a = ", ".join(f"{v:7.3f}" for v in acc)
    m = ",".join(f"{v:7.3f}" for v in mag)
    return f"{t:.5f}, 3, {a}, 5, {m}"


@pytest.fixture
def udp_source(no_leaked_threads):
    source = open_device("phone", "sensorstream:udp://127.0.0.1:0?silence_s=1.0")
    assert poll(lambda: source.port != 0 and "listening" in source.status.reason, 3.0)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield source, lambda text: sender.sendto(text.encode(), ("127.0.0.1", source.port))
    sender.close()
    source.close()


def test_nan_and_inf_timestamps_on_udp_are_counted_not_raised(udp_source):
    source, send = udp_source
    for k in range(20):
        send(sensorstream_line(100.0 + 0.02 * k))
    for bad in ("nan", "inf", "-inf", "1e999"):
        send(sensorstream_line(0.0).replace("0.00000", bad, 1))
    send(sensorstream_line(1e12))  # one absurd time among sane ones: must not move the clock
    for k in range(20, 40):
        send(sensorstream_line(100.0 + 0.02 * k))
    assert poll(lambda: source.rejects.counts().get("bad line", 0) >= 4, 2.0), source.rejects.counts()
    assert source.status.state == DeviceState.READY
    samples = source.samples(-math.inf)
    assert samples and all(math.isfinite(s.t) for s in samples)
    assert max(s.t for s in samples) - min(s.t for s in samples) < 5.0  # one clock mapping


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.one_of(
    st.text(max_size=80),
    st.builds(sensorstream_line, st.floats(allow_nan=True, allow_infinity=True)),
    st.builds(lambda t, v: sensorstream_line(t, acc=(v, v, v)), st.floats(0, 1e6), st.floats()),
), max_size=10))
def test_any_sensorstream_batch_never_raises_and_stores_only_finite(udp_source, lines):
    source, _ = udp_source
    source._receive("\n".join(lines).encode("utf-8", "surrogatepass"))  # the receive path, no socket
    for sample in source.samples(-math.inf):
        assert math.isfinite(sample.t) and all(math.isfinite(v) for v in sample.xyz)


def test_udp_flood_keeps_the_buffer_bounded(udp_source, monkeypatch):
    monkeypatch.setattr(phone, "MAX_SAMPLES_PER_SENSOR", 2000)
    source, send = udp_source
    lines = [sensorstream_line(1000.0 + 0.001 * k) for k in range(10_000)]
    for k in range(0, len(lines), 20):  # 500 datagrams of 20 lines: 10 000 samples per sensor
        send("\n".join(lines[k:k + 20]))
        if k % 400 == 0:
            time.sleep(0.002)  # the kernel drops what the receiver has no room for; some must get in
    dropped = lambda: source.rejects.counts().get("buffer full (oldest dropped)", 0)  # noqa: E731
    assert poll(lambda: dropped() > 0, 5.0), source.accepted
    time.sleep(0.3)
    lengths = [len(series.t) for series in source._series.values()]
    assert max(lengths) <= 2000, lengths
    newest = source.samples(-math.inf)[-1].t
    assert newest == max(s.t for s in source.samples(-math.inf))  # the newest were kept


def test_stream_that_stops_is_stale_within_2s(udp_source):
    source, send = udp_source
    for k in range(30):
        send(sensorstream_line(5.0 + 0.02 * k))
        time.sleep(0.005)
    assert poll(lambda: source.status.state == DeviceState.READY, 2.0)
    stopped = time.monotonic()
    assert poll(lambda: source.status.state == DeviceState.DISCONNECTED, 2.0)
    assert time.monotonic() - stopped < 2.0
    assert source.seconds_since_data() > 1.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_devices_test_exits_nonzero_when_the_stream_dies_and_never_prints_stale(capsys, no_leaked_threads):
    port = free_udp_port()
    stop = threading.Event()

    def receiver_is_up() -> bool:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                return True
            return False

    def phone_app() -> None:  # streams for 1.5 s once the receiver listens, then the phone goes away
        poll(lambda: receiver_is_up() or stop.is_set(), 10.0)
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        start = time.monotonic()
        k = 0
        while not stop.is_set() and time.monotonic() - start < 1.5:
            sender.sendto(sensorstream_line(50.0 + 0.02 * k).encode(), ("127.0.0.1", port))
            k += 1
            time.sleep(0.02)
        sender.close()

    thread = threading.Thread(target=phone_app)
    thread.start()
    try:
        url = f"sensorstream:udp://127.0.0.1:{port}"
        code = main(["devices", "test", url, "--seconds", "4.5", "--timeout", "8"])
    finally:
        stop.set()
        thread.join()
    out, err = capsys.readouterr()
    assert code == 1 and "stream stopped" in err
    lines = [line for line in out.splitlines() if line.startswith(("attitude", "stale"))]
    live = [i for i, line in enumerate(lines) if line.startswith("attitude")]
    assert live, out
    after = lines[live[-1] + 1:]  # once the phone stopped: only "stale", never the last attitude again
    assert len(after) >= 2 and all(line.startswith("stale") for line in after), out


# --- Sensor Logger HTTP push -------------------------------------------------------------------


@pytest.fixture
def push_source(no_leaked_threads):
    source = open_device("phone", "sensorlogger:http://127.0.0.1:0")
    assert poll(lambda: source.port != 0 and "listening" in source.status.reason, 3.0)
    yield source
    source.close()


def push(port: int, body: bytes, headers: dict[str, str] | None = None) -> int:
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=3.0)
    try:
        connection.putrequest("POST", "/data")
        for key, value in (headers if headers is not None else {"Content-Length": str(len(body))}).items():
            connection.putheader(key, value)
        connection.endheaders()
        connection.send(body)
        return connection.getresponse().status
    finally:
        connection.close()


def message(t0_ns: int, n: int = 10, time_override=None) -> bytes:
    payload = []
    for i in range(n):
        t = t0_ns + i * 20_000_000 if time_override is None else time_override
        for name, values in (("gravity", ACC), ("magnetometer", MAG)):
            xyz = dict(zip("xyz", map(float, values), strict=True))
            payload.append({"name": name, "time": t, "values": xyz})
    return json.dumps({"messageId": 1, "payload": payload}, allow_nan=True).encode()


T0 = 1_698_501_144_401_773_000


@pytest.mark.parametrize(("headers", "status"), [
    ({}, 411),
    ({"Content-Length": "abc"}, 400),
    ({"Content-Length": "-5"}, 400),
    ({"Content-Length": "99999999999"}, 413),
])
def test_bad_content_length_is_refused_without_a_traceback(push_source, capfd, headers, status):
    assert push(push_source.port, b"{}", headers) == status
    assert push(push_source.port, message(T0)) == 200  # and the server keeps serving
    assert "Traceback" not in capfd.readouterr().err


def test_infinite_and_nan_times_are_rejected_samples(push_source, capfd):
    body = message(T0).replace(str(T0).encode(), b"Infinity", 1)
    assert push(push_source.port, body) == 200
    assert push(push_source.port, message(T0, time_override=float("nan"))) == 200
    assert push(push_source.port, message(T0, time_override=1e300)) == 200
    counts = push_source.rejects.counts()
    assert counts.get("bad sample", 0) >= 1 and counts.get("implausible time", 0) == 20, counts
    assert all(math.isfinite(s.t) for s in push_source.samples(-math.inf))
    assert "Traceback" not in capfd.readouterr().err


def test_idle_connections_do_not_freeze_the_receiver(push_source):
    idle = [socket.create_connection(("127.0.0.1", push_source.port)) for _ in range(5)]
    try:
        started = time.monotonic()
        assert push(push_source.port, message(T0)) == 200  # served while five clients sit idle
        assert time.monotonic() - started < 1.0
        assert push_source.status.state == DeviceState.READY
    finally:
        for connection in idle:
            connection.close()


def test_a_client_that_stalls_in_its_body_is_dropped(push_source):
    stalled = socket.create_connection(("127.0.0.1", push_source.port))
    try:
        stalled.sendall(b"POST /data HTTP/1.1\r\nContent-Length: 1000\r\n\r\n{\"payload\": [")
        started = time.monotonic()
        stalled.settimeout(4.0)
        assert stalled.recv(100) == b""  # the server hung up on it after its timeout
        assert time.monotonic() - started < 3.5
    finally:
        stalled.close()
    assert push(push_source.port, message(T0)) == 200


# --- phyphox -----------------------------------------------------------------------------------


class HostilePhyphox(BaseHTTPRequestHandler):
    """phyphox's /config and /control as the app answers them; /get drips or sends odd numbers."""

    mode = "drip"

    def do_GET(self) -> None:
        if self.path.startswith("/config"):
            config = {"title": "Surveyor", "inputs": [
                {"source": source, "outputs": [{axis: f"{prefix}{axis.upper()}"} for axis in "xyz"]
                 + [{"t": f"{prefix}_time"}]}
                for source, prefix in (("accelerometer", "acc"), ("magnetic_field", "mag"))
            ]}
            self._send(json.dumps(config).encode())
        elif self.path.startswith("/control"):
            self._send(b'{"result": true}')
        elif self.mode == "drip":
            self.send_response(200)
            self.send_header("Content-Length", "100000")
            self.end_headers()
            try:
                for _ in range(60):  # one byte every 0.1 s: never a complete reply
                    self.wfile.write(b" ")
                    self.wfile.flush()
                    time.sleep(0.1)
            except OSError:
                pass
        else:
            now = time.monotonic() % 1000
            values = "[NaN, Infinity, -1e999, \"abc\", true, null]"
            junk = json.loads(values, parse_constant=str)
            names = ("accX", "accY", "accZ", "magX", "magY", "magZ")
            buffers = {name: {"size": 0, "buffer": junk} for name in names}
            buffers["acc_time"] = buffers["mag_time"] = {"size": 0, "buffer": [now] * 6}
            reply = json.dumps({"buffer": buffers, "status": {"session": "s", "measuring": True}}).encode()
            self._send(reply.replace(b'"NaN"', b"NaN").replace(b'"Infinity"', b"Infinity"))

    def _send(self, body: bytes) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format, *args) -> None:
        pass


@pytest.fixture
def hostile_phyphox(no_leaked_threads):
    servers = []

    def make(mode: str):
        handler = type("Handler", (HostilePhyphox,), {"mode": mode})
        server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        server.daemon_threads = True
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
        servers.append(server)
        return server.server_address[1]

    yield make
    for server in servers:
        server.shutdown()
        server.server_close()


def test_phyphox_server_dripping_bytes_does_not_stay_ready(hostile_phyphox):
    port = hostile_phyphox("drip")
    source = open_device("phone", f"phyphox:http://127.0.0.1:{port}?poll_s=0.05")
    try:
        states = []
        source.add_status_callback(lambda status: states.append(status))
        assert poll(lambda: any("too slow" in s.reason for s in states), 5.0), states
        assert source.status.state != DeviceState.READY
    finally:
        source.close()


def test_phyphox_nan_inf_and_junk_values_are_counted(hostile_phyphox, capfd):
    port = hostile_phyphox("junk")
    source = open_device("phone", f"phyphox:http://127.0.0.1:{port}?poll_s=0.05&start=0")
    try:
        counted = lambda: source.rejects.counts().get("non-finite sample", 0)  # noqa: E731
        assert poll(lambda: counted() >= 10, 3.0), source.rejects.counts()
        assert source.samples(-math.inf) == []
        assert "Traceback" not in capfd.readouterr().err
    finally:
        source.close()


# --- devices test file:… -------------------------------------------------------------------------


def test_devices_test_bad_csv_names_that_file(tmp_path, capsys):
    (tmp_path / "bad.csv").write_text("a,b,c\n1,2,3\n")
    (tmp_path / "sibling.csv").write_bytes(b"\xff\xfe\x00 not text")
    assert main(["devices", "test", f"file:{tmp_path / 'bad.csv'}"]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "sibling.csv" not in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(("platform", "upside_down"), [("android", True), ("ios", False)])
def test_raw_ios_push_is_never_shown_upside_down(no_leaked_threads, platform, upside_down):
    # CROSSPLATFORM.md (awesome-sensor-logger): iOS gravity is negated unless "Standardise Units &
    # Frames" is on. Raw iOS values read as Android would put the camera upside down.
    source = open_device("phone", f"sensorlogger:http://127.0.0.1:0?platform={platform}")
    try:
        assert poll(lambda: source.port != 0 and "listening" in source.status.reason, 3.0)
        body = json.loads(message(T0, n=30))
        for item in body["payload"]:
            if item["name"] == "gravity":
                item["values"] = {axis: -value for axis, value in item["values"].items()}
        assert push(source.port, json.dumps(body).encode()) == 200
        t = source.newest_t() - 0.3
        if upside_down:
            with pytest.raises(phone.UpsideDownError, match="platform=ios"):
                source.attitude_at(t, 0.6)
        else:
            assert abs(math.degrees(source.attitude_at(t, 0.6).roll_rad)) < 10
    finally:
        source.close()


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=12,
)
PUSH_ITEMS = st.fixed_dictionaries({
    "name": st.sampled_from(["gravity", "magnetometer", "totalacceleration", "orientation"]) | JSON_VALUES,
    # Mostly plausible epoch nanoseconds (so samples do get stored), also anything at all.
    "time": st.integers(T0, T0 + 10**10) | st.integers(-2**70, 2**70) | st.floats() | JSON_VALUES,
    "values": st.fixed_dictionaries({"x": st.floats() | JSON_VALUES, "y": st.floats(), "z": st.floats()})
    | JSON_VALUES,
})


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(PUSH_ITEMS, max_size=8) | JSON_VALUES)
def test_any_push_message_never_raises_and_stores_only_finite(push_source, payload):
    body = json.dumps({"messageId": 1, "payload": payload}, allow_nan=True).encode()
    push_source._receive(body)  # the receive path without the socket
    for sample in push_source.samples(-math.inf):
        assert math.isfinite(sample.t) and all(math.isfinite(v) for v in sample.xyz)


PHYPHOX_REPLIES = st.fixed_dictionaries({
    "buffer": st.dictionaries(
        st.sampled_from(["acc_time", "accX", "accY", "accZ", "other"]),
        st.fixed_dictionaries({"buffer": st.lists(st.floats() | JSON_VALUES, max_size=6)}) | JSON_VALUES,
    ) | JSON_VALUES,
})


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(PHYPHOX_REPLIES)
def test_any_phyphox_get_reply_gives_only_finite_rows(no_leaked_threads, reply):
    source = open_device("phone", "phyphox:http://127.0.0.1:9?start=0")  # port 9: nobody answers
    try:
        rows = source._valid_rows("acc", reply, ("acc_time", "accX", "accY", "accZ"))
        assert all(len(row) == 4 and all(math.isfinite(v) for v in row) for row in rows)
    finally:
        source.close()
