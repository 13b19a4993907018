"""Bluetooth LE rangefinders behind the rangefinder interface, on a fake transport replaying notifications.

Notification bytes: the Bosch exchange-data frame is *built* with the layout of
``oberbichler/bosch-plr`` ``bosch_plr/device.py`` (``parse_exchange_data``) and the byte offsets of
``leofuehringer/lasercom`` ``bosch-glm50-27.py`` (``C0 55 10 06 …``, float32 LE at bytes 7..10),
CRC-8 as for the SPP models; the lasercom README's own example ``c055100606007a0094f6463e`` is
quoted as published (12 of the frame's 20 bytes). The DISTO value is a float32 LE in metres on
``3ab10101-…`` (``seichter/d2relay`` ``notes.md``, ``fankib/leica-disto-reader``).
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable

import pytest
from polling import poll

from surveyor.devices.base import DeviceError, DeviceState
from surveyor.devices.ble import DISTO_COMMAND, DISTO_DISTANCE, GLM_CHARACTERISTIC, BleRangefinder
from surveyor.devices.registry import open_device
from surveyor.devices.wire import glm_frame
from surveyor.errors import UserInputError

h = bytes.fromhex


def glm_exchange_frame(distance_m: float, status: int = 0x06) -> bytes:
    """Exchange data: mode 06, device status, id 0x007a, result float32, two zero components."""
    data = bytes([0x06, status]) + (0x007A).to_bytes(2, "little") + struct.pack("<fff", distance_m, 0.0, 0.0)
    return glm_frame(0xC0, 0x55, 0x10, *data)


class FakeBleTransport:
    """Plays a device: answers writes with notifications from a thread of its own, like bleak's loop."""

    def __init__(self, replies: dict[bytes, list[bytes]], *, fail_connect: int = 0) -> None:
        self.replies = replies
        self.fail_connect = fail_connect
        self.written: list[tuple[str, bytes]] = []
        self.connected = False
        self.notify: dict[str, Callable[[bytes], None]] = {}
        self.connects = 0

    def connect(self, address: str, timeout_s: float) -> None:
        self.connects += 1
        if self.connects <= self.fail_connect:
            raise OSError("[org.bluez.Error.Failed] le-connection-abort-by-local")
        self.connected = True

    def start_notify(self, characteristic: str, callback: Callable[[bytes], None]) -> None:
        self.notify[characteristic] = callback

    def write(self, characteristic: str, data: bytes) -> None:
        if not self.connected:
            raise OSError("Not connected")
        self.written.append((characteristic, data))
        for notification in self.replies.get(data, []):
            self.push(notification)

    def push(self, notification: bytes, characteristic: str | None = None) -> None:
        callback = self.notify[characteristic] if characteristic else next(iter(self.notify.values()))
        threading.Thread(target=callback, args=(notification,), daemon=True).start()

    @property
    def is_connected(self) -> bool:
        return self.connected

    def disconnect(self) -> None:
        self.connected = False


GLM_TRIGGER = h("C0 56 01 00 1E")  # leofuehringer/lasercom README: char-write-req 0x001e c05601001e
GLM_EXCHANGE_ON = h("C0 55 02 01 00 1A")  # lasercom bosch-glm50-27.py: write_characteristic(… "c0550201001a")


@pytest.fixture
def opened(no_leaked_threads):
    made = []

    def make(url: str, transport: FakeBleTransport) -> BleRangefinder:
        rf = open_device("rangefinder", url, ble_transport=lambda: transport)
        made.append(rf)
        return rf

    yield make
    for rf in made:
        rf.close()


def test_glm_over_ble_measures_through_exchange_data(opened):
    transport = FakeBleTransport(
        {GLM_EXCHANGE_ON: [glm_exchange_frame(0.0)], GLM_TRIGGER: [glm_exchange_frame(3.217)]}
    )
    rf = opened("ble:40:79:12:9A:E3:88?protocol=glm", transport)
    assert rf.wait_for_state(DeviceState.READY, timeout_s=2.0), rf.status
    assert poll(lambda: (GLM_CHARACTERISTIC, GLM_EXCHANGE_ON) in transport.written)
    reading = rf.measure_distance_m(timeout_s=2.0)
    assert reading.distance_m == pytest.approx(3.217, abs=1e-6)
    assert (GLM_CHARACTERISTIC, GLM_TRIGGER) in transport.written
    assert rf.rejects.total == 0  # the zero-result acknowledgement is not a bad distance


class LaserOffGlm(FakeBleTransport):
    """A GLM whose laser is off: the first trigger only switches it on (lasercom README: "This command
    must be executed twice: the first time to activate the laser and the second time to initiate
    the measurement")."""

    laser_on = False

    def write(self, characteristic: str, data: bytes) -> None:
        if data == GLM_TRIGGER and not self.laser_on:
            self.laser_on = True
            self.written.append((characteristic, data))
            return
        super().write(characteristic, data)


def test_glm_trigger_is_pressed_again_when_the_first_press_only_switched_the_laser_on(opened):
    transport = LaserOffGlm({GLM_TRIGGER: [glm_exchange_frame(2.5)]})
    rf = opened("ble:40:79:12:9A:E3:88?protocol=glm", transport)
    assert rf.wait_for_state(DeviceState.READY, timeout_s=2.0)
    assert rf.measure_distance_m(timeout_s=4.0).distance_m == pytest.approx(2.5, abs=1e-6)
    assert [data for _, data in transport.written].count(GLM_TRIGGER) == 2


def test_glm_button_press_on_the_device_arrives_as_a_reading(opened):
    transport = FakeBleTransport({})
    rf = opened("ble:40:79:12:9A:E3:88?protocol=glm&offset_m=0.040", transport)
    assert rf.wait_for_state(DeviceState.READY, timeout_s=2.0)
    got = []
    rf.add_reading_callback(got.append)
    transport.push(glm_exchange_frame(1.5))
    assert poll(lambda: got, 2.0)
    assert got[0].distance_m == pytest.approx(1.540, abs=1e-6)
    assert rf.latest(max_age_s=1.0) is got[0]


def test_glm_readme_example_is_incomplete_and_gives_no_value(opened):
    # Published in the lasercom README as an example indication; it is 12 of the 20 bytes of an
    # exchange frame (3 header + 16 data + CRC), so nothing may be read out of it.
    transport = FakeBleTransport({})
    rf = opened("ble:40:79:12:9A:E3:88?protocol=glm", transport)
    assert rf.wait_for_state(DeviceState.READY, timeout_s=2.0)
    transport.push(h("c055100606007a0094f6463e"))
    time.sleep(0.3)
    assert rf.latest() is None
    # The rest of a frame arrives in the next notification (BLE splits long frames): one value.
    frame = glm_exchange_frame(2.75)
    transport.push(frame[:12])
    time.sleep(0.05)
    transport.push(frame[12:])
    assert poll(lambda: (r := rf.latest()) is not None and abs(r.distance_m - 2.75) < 1e-6, 2.0)


def test_disto_over_ble(opened):
    transport = FakeBleTransport({b"g": [struct.pack("<f", 4.244)]})
    rf = opened("ble:FD:8B:B0:50:BA:A3?protocol=disto", transport)
    assert rf.wait_for_state(DeviceState.READY, timeout_s=2.0)
    assert set(transport.notify) == {DISTO_DISTANCE}
    assert rf.measure_distance_m(timeout_s=2.0).distance_m == pytest.approx(4.244, abs=1e-6)
    assert transport.written == [(DISTO_COMMAND, b"g")]
    transport.push(b"\x01\x02")  # not a float: counted, never a value
    transport.push(struct.pack("<f", float("nan")))
    assert poll(lambda: rf.rejects.total == 2, 2.0), rf.rejects.counts()
    assert rf.latest().distance_m == pytest.approx(4.244, abs=1e-6)


def test_lost_link_is_disconnected_then_reconnected(opened):
    transport = FakeBleTransport({b"g": [struct.pack("<f", 1.25)]}, fail_connect=1)
    rf = opened("ble:FD:8B:B0:50:BA:A3?protocol=disto", transport)
    rf._worker._retry_s = 0.1  # reconnect fast in the test
    assert poll(lambda: rf.status.state == DeviceState.READY, 3.0), rf.status
    transport.connected = False  # the device walked out of range
    assert poll(lambda: rf.status.state == DeviceState.DISCONNECTED, 2.0)
    assert "lost" in rf.status.reason
    with pytest.raises(DeviceError, match="not connected"):
        rf.measure_distance_m(timeout_s=0.2)
    assert poll(lambda: rf.status.state == DeviceState.READY, 3.0)
    assert rf.measure_distance_m(timeout_s=2.0).distance_m == pytest.approx(1.25)


@pytest.mark.parametrize("url", [
    "ble:not-an-address?protocol=glm",
    "ble:40:79:12:9A:E3:88?protocol=jrt",
    "ble:40:79:12:9A:E3:88?protocol=glm&baud=9600",
    "ble:40:79:12:9A:E3:88?protocol=glm&max_range_m=nan",
])
def test_bad_ble_urls_are_one_line_errors(url):
    with pytest.raises(UserInputError):
        open_device("rangefinder", url, ble_transport=lambda: FakeBleTransport({}))


def test_real_bleak_transport_fails_as_a_status_not_a_crash(no_leaked_threads):
    pytest.importorskip("bleak")  # the optional extra; without it the URL is a clear UserInputError
    rf = open_device("rangefinder", "ble:40:79:12:9A:E3:88?protocol=glm")
    try:
        # No Bluetooth adapter / BlueZ on a test machine: the connect fails and is reported.
        assert poll(lambda: rf.status.state == DeviceState.DISCONNECTED, 15.0), rf.status
        assert rf.status.reason and "Errno" not in rf.status.reason  # a sentence, not an errno
    finally:
        rf.close()


def test_without_bleak_the_url_and_the_scan_say_how_to_install_it(monkeypatch, capsys):
    monkeypatch.setitem(__import__("sys").modules, "bleak", None)  # "import bleak" now fails
    with pytest.raises(UserInputError, match=r"pip install surveyor\[ble\]"):
        open_device("rangefinder", "ble:40:79:12:9A:E3:88?protocol=glm")
    from surveyor.cli import main

    assert main(["devices", "list"]) == 0
    out = capsys.readouterr().out
    assert "Bluetooth LE rangefinders: not scanned; install the extra: pip install surveyor[ble]" in out


def test_scan_recognises_bosch_and_leica_by_service_or_name(monkeypatch):
    bleak = pytest.importorskip("bleak")
    from types import SimpleNamespace

    from surveyor.devices import ble

    def advertised(address, name, uuids):
        device = SimpleNamespace(address=address, name=name)
        return device, SimpleNamespace(local_name=name, service_uuids=uuids)

    found = {
        "A": advertised("40:79:12:9A:E3:88", "GLM50C", [ble.GLM_SERVICE]),
        "B": advertised("FD:8B:B0:50:BA:A3", "DISTO 1234", []),  # by name (leica-disto-reader)
        "C": advertised("11:22:33:44:55:66", None, [ble.DISTO_SERVICE.upper()]),
        "D": advertised("AA:AA:AA:AA:AA:AA", "Headphones", ["0000180f-0000-1000-8000-00805f9b34fb"]),
    }

    async def discover(timeout=5.0, return_adv=False):
        return found

    monkeypatch.setattr(bleak.BleakScanner, "discover", staticmethod(discover))
    assert ble.scan(0.1) == [
        ("11:22:33:44:55:66", "disto", "Leica DISTO"),
        ("40:79:12:9A:E3:88", "glm", "GLM50C"),
        ("FD:8B:B0:50:BA:A3", "disto", "DISTO 1234"),
    ]
