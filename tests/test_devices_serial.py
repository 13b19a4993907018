"""Serial rangefinders against emulated modules on pty pairs: replies, continuous, faults, reconnects."""

from __future__ import annotations

import time

import numpy as np
import pytest
from polling import poll

from surveyor.devices.base import DeviceError, DeviceState
from surveyor.devices.registry import open_device
from surveyor.devices.simulators import PtyRangefinder, RangefinderEmulator
from surveyor.devices.wire import PROTOCOLS
from surveyor.errors import UserInputError

pytestmark = pytest.mark.skipif(not hasattr(__import__("os"), "openpty"), reason="needs os.openpty")


class Target:
    """The distance the emulated module sees; None = out of range."""

    def __init__(self, distance_m: float | None = 3.217) -> None:
        self.distance_m = distance_m

    def __call__(self) -> float | None:
        return self.distance_m


@pytest.fixture
def rig(tmp_path, no_leaked_threads):
    made = []

    def make(protocol: str, **options):
        target = Target()
        device = PtyRangefinder(
            tmp_path / "ttyLASER", RangefinderEmulator(protocol, target), np.random.default_rng(7), **options
        )
        rf = open_device("rangefinder", f"serial:{device.path}?protocol={protocol}&poll_s=0.05")
        made.append((rf, device))
        assert rf.wait_for_state(DeviceState.READY, timeout_s=3.0), rf.status
        return rf, device, target

    yield make
    for rf, device in made:
        rf.close()
        device.close()


@pytest.mark.parametrize("protocol", sorted(PROTOCOLS))
def test_request_reply_through_garbage_and_split_frames(rig, protocol):
    rf, device, target = rig(protocol, garbage_probability=0.6, split_replies=True)
    for k in range(8):
        target.distance_m = 1.0 + 0.731 * k
        reading = rf.measure_distance_m(timeout_s=2.0)
        assert reading.distance_m == pytest.approx(target.distance_m, abs=1e-4)
        assert reading.is_fresh(time.time(), 1.0)
    assert device.garbage_sent > 0
    assert rf.rejects.total > 0  # the garbage was seen, counted and skipped


@pytest.mark.parametrize("protocol", sorted(PROTOCOLS))
def test_device_error_is_a_readable_message(rig, protocol):
    rf, _, target = rig(protocol)
    target.distance_m = None
    with pytest.raises(DeviceError, match=r"rangefinder error \w+: [a-z]"):
        rf.measure_distance_m(timeout_s=2.0)
    assert rf.rejects.counts()["device error"] == 1
    target.distance_m = 2.5
    assert rf.measure_distance_m(timeout_s=2.0).distance_m == pytest.approx(2.5, abs=1e-4)


@pytest.mark.parametrize("protocol", sorted(PROTOCOLS))
def test_continuous_mode_streams_fresh_readings(rig, protocol):
    rf, device, target = rig(protocol, garbage_probability=0.3, split_replies=True)
    seen = []
    rf.add_reading_callback(seen.append)
    rf.start_continuous()
    assert poll(lambda: len(seen) >= 5)
    target.distance_m = 7.5
    assert poll(lambda: rf.latest(max_age_s=0.5) is not None and abs(rf.latest().distance_m - 7.5) < 1e-3)
    rf.stop_continuous()
    if PROTOCOLS[protocol].supports_continuous:
        assert poll(lambda: not device.emulator.continuous)
    else:  # emulated by polling: the measure requests stop
        count = len(device.emulator.requests)
        assert not poll(lambda: len(device.emulator.requests) > count + 1, 0.3)


@pytest.mark.parametrize("protocol", [p for p, cls in sorted(PROTOCOLS.items()) if cls.supports_laser])
def test_laser_on_off(rig, protocol):
    rf, device, _ = rig(protocol)
    rf.set_laser(True)
    assert poll(lambda: device.emulator.laser_on)
    rf.set_laser(False)
    assert poll(lambda: not device.emulator.laser_on)


@pytest.mark.parametrize("protocol", ["jrt", "glm", "disto"])
def test_unplug_gives_disconnected_within_2s_and_reconnects(rig, protocol):
    rf, device, target = rig(protocol)
    states = []
    rf.add_status_callback(lambda status: states.append(status.state))
    rf.start_continuous()
    assert poll(lambda: rf.latest(max_age_s=0.3) is not None)
    device.unplug()
    unplugged = time.monotonic()
    assert poll(lambda: rf.status.state == DeviceState.DISCONNECTED, 2.0)
    assert time.monotonic() - unplugged < 2.0
    assert rf.status.reason
    with pytest.raises(DeviceError, match="not connected"):
        rf.measure_distance_m(timeout_s=0.5)
    assert poll(lambda: rf.latest(max_age_s=0.5) is None, 1.0)  # readings age out
    device.replug()
    target.distance_m = 4.25
    assert poll(lambda: rf.status.state == DeviceState.READY, 3.0)
    # Continuous mode resumes by itself after the reconnect.
    assert poll(lambda: (r := rf.latest(max_age_s=0.3)) is not None and abs(r.distance_m - 4.25) < 1e-3)
    assert DeviceState.DISCONNECTED in states and states[-1] == DeviceState.READY


@pytest.mark.parametrize("protocol", ["jrt", "letter", "egismos"])
def test_power_off_is_noticed_by_the_probe(rig, protocol):
    rf, device, _ = rig(protocol)
    device.powered = False
    assert poll(lambda: rf.status.state == DeviceState.ERROR, 2.0)
    assert "not answering" in rf.status.reason
    device.powered = True
    assert poll(lambda: rf.status.state == DeviceState.READY, 3.0)
    assert rf.measure_distance_m(timeout_s=2.0).distance_m == pytest.approx(3.217, abs=1e-4)


def test_timeout_when_the_device_is_silent(rig):
    rf, device, _ = rig("glm")  # no probe command: silence shows up as timeouts
    device.powered = False
    start = time.monotonic()
    with pytest.raises(DeviceError, match=r"no distance within 0\.3 s"):
        rf.measure_distance_m(timeout_s=0.3)
    assert time.monotonic() - start < 1.0
    assert rf.status.state == DeviceState.ERROR and "no reply" in rf.status.reason
    device.powered = True
    assert rf.measure_distance_m(timeout_s=2.0).distance_m == pytest.approx(3.217, abs=1e-4)
    assert rf.status.state == DeviceState.READY


@pytest.mark.parametrize("protocol", ["addr80", "glm", "disto"])
def test_continuous_stream_that_stops_is_an_error_within_2s(rig, protocol):
    rf, device, _ = rig(protocol)
    rf.start_continuous()
    assert poll(lambda: rf.latest(max_age_s=0.3) is not None)
    device.powered = False
    stopped = time.monotonic()
    assert poll(lambda: rf.status.state == DeviceState.ERROR, 2.0)
    assert time.monotonic() - stopped < 2.0 and "stopped" in rf.status.reason
    assert poll(lambda: rf.latest(max_age_s=0.5) is None, 1.0)
    device.powered = True
    device.emulator.continuous = False  # it lost power: it forgot it was streaming; we ask again
    assert poll(lambda: rf.status.state == DeviceState.READY and rf.latest(max_age_s=0.3) is not None)


def test_port_that_never_existed_is_disconnected_with_reason(tmp_path, no_leaked_threads):
    rf = open_device("rangefinder", f"serial:{tmp_path / 'nothing'}?protocol=jrt")
    try:
        assert rf.wait_for_state(DeviceState.DISCONNECTED, timeout_s=2.0)
        assert "nothing" in rf.status.reason or "No such file" in rf.status.reason
    finally:
        rf.close()


@pytest.mark.parametrize(
    "url",
    [
        "serial:/dev/ttyUSB0?protocol=nope",
        "serial:/dev/ttyUSB0?protocol=jrt&bauds=9600",
        "serial:/dev/ttyUSB0?baud=fast",
        "serial:?protocol=jrt",
        "serial:/dev/ttyUSB0?protocol=glm&address=3",
        "laser:/dev/ttyUSB0",
    ],
)
def test_bad_urls_are_user_errors(url):
    with pytest.raises(UserInputError):
        open_device("rangefinder", url)


def test_offset_is_applied(tmp_path, no_leaked_threads):
    emulator = RangefinderEmulator("glm", Target(2.0))
    device = PtyRangefinder(tmp_path / "tty", emulator, np.random.default_rng(1))
    rf = open_device("rangefinder", f"serial:{device.path}?protocol=glm&offset_m=0.04")
    try:
        assert rf.wait_for_state(DeviceState.READY, timeout_s=3.0)
        assert rf.measure_distance_m(2.0).distance_m == pytest.approx(2.04, abs=1e-4)
    finally:
        rf.close()
        device.close()
