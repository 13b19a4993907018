"""Trigger (debounce, HID reports, unplug), cameras, the registry, and the `surveyor devices` commands."""

from __future__ import annotations

import queue

import cv2
import numpy as np
import pytest
from polling import poll

from surveyor.cli import main
from surveyor.devices.base import DeviceState
from surveyor.devices.clock import ManualClock
from surveyor.devices.registry import SCHEMES, open_device, parse_device_url
from surveyor.devices.simulators import PtyRangefinder, RangefinderEmulator
from surveyor.devices.trigger import TRIGGER_KEYS, HidReportInterpreter
from surveyor.errors import UserInputError


class FakeHid:
    """hidapi's device object: reports come from a queue; ``unplugged`` makes read raise."""

    def __init__(self, reports: queue.Queue) -> None:
        self.reports = reports
        self.unplugged = False

    def open(self, vendor_id: int, product_id: int) -> None:
        if self.unplugged:
            raise OSError("open failed")

    def read(self, size: int, timeout_ms: int = 0) -> list[int]:
        if self.unplugged:
            raise OSError("read error")
        try:
            return list(self.reports.get(timeout=timeout_ms / 1000))
        except queue.Empty:
            return []

    def close(self) -> None:
        pass


def test_key_trigger_debounces_and_ignores_other_keys():
    trigger = open_device("trigger", "keys:?debounce_s=0.2")
    presses = []
    trigger.add_press_callback(presses.append)
    assert trigger.press("Volume Up", 10.0)
    assert not trigger.press("Volume Up", 10.1)  # a bounce
    assert not trigger.press("A", 10.5)
    assert trigger.press("Enter", 10.5)
    assert [p.key for p in presses] == ["Volume Up", "Enter"] and trigger.bounces == 1
    assert set(TRIGGER_KEYS) >= {"Volume Up", "Enter"}


def test_hid_report_interpreter_variants():
    consumer = HidReportInterpreter()
    assert [consumer.feed(bytes(r)) for r in ([3, 1], [3, 1], [3, 0], [3, 1])] == [
        "Button",
        None,
        None,
        "Button",
    ]
    array_style = HidReportInterpreter()
    assert array_style.feed(bytes([2, 0xE9, 0])) == "Volume Up" and array_style.feed(bytes([2, 0, 0])) is None
    keyboard = HidReportInterpreter()
    assert keyboard.feed(bytes([0, 0, 0x28, 0, 0, 0, 0, 0])) == "Enter"


def test_hid_trigger_presses_debounce_and_reconnect(no_leaked_threads):
    reports: queue.Queue = queue.Queue()
    fake = FakeHid(reports)
    clock = ManualClock(100.0)  # press times come from this clock: debounce without sleeping
    trigger = open_device("trigger", "hid:2717:0040?debounce_s=0.15", hid_factory=lambda: fake, clock=clock)
    presses = []
    trigger.add_press_callback(presses.append)
    try:
        assert trigger.wait_for_state(DeviceState.READY, timeout_s=2.0)
        for report in ([3, 0xE9, 0], [3, 0, 0], [3, 0xE9, 0], [3, 0, 0]):  # a double bounce
            reports.put(report)
        assert poll(lambda: reports.empty() and len(presses) == 1)
        assert presses[0].key == "Volume Up" and trigger.bounces == 1
        fake.unplugged = True
        assert trigger.wait_for_state(DeviceState.DISCONNECTED, timeout_s=2.0)
        fake.unplugged = False
        assert trigger.wait_for_state(DeviceState.READY, timeout_s=2.0)
        clock.sleep(0.2)
        reports.put([3, 0xE9, 0])
        assert poll(lambda: len(presses) == 2)
    finally:
        trigger.close()


def test_folder_camera_replays_images(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), np.full((24, 32, 3), i * 50, np.uint8))
    camera = open_device("camera", f"file:{tmp_path}")
    frames = [camera.read_frame(), camera.capture_still()]
    assert frames[0].image[0, 0, 0] == 0 and frames[1].image[0, 0, 0] == 50 and frames[1].still
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserInputError, match="no images"):
        open_device("camera", f"file:{tmp_path / 'empty'}")
    with pytest.raises(UserInputError, match="not a folder"):
        open_device("camera", f"file:{tmp_path / 'missing'}")


def test_opencv_camera_that_cannot_open_is_disconnected(no_leaked_threads):
    camera = open_device("camera", "opencv:/dev/nonexistent-video")
    try:
        assert camera.wait_for_state(DeviceState.DISCONNECTED, timeout_s=3.0)
        assert "cannot open camera" in camera.status.reason
    finally:
        camera.close()


def test_registry_parsing_and_errors():
    url = parse_device_url("serial:COM7?protocol=disto&baud=9600")
    assert (url.scheme, url.target, url.params) == ("serial", "COM7", {"protocol": "disto", "baud": "9600"})
    assert parse_device_url("phyphox:http://10.0.0.5:8080").target == "http://10.0.0.5:8080"
    assert parse_device_url("hid:2717:0040").target == "2717:0040"
    for kind, scheme in (("camera", "opencv"), ("rangefinder", "keyboard"), ("phone", "sensorstream")):
        assert scheme in SCHEMES[kind]
    with pytest.raises(UserInputError, match="unknown device kind"):
        open_device("laser", "virtual:")
    with pytest.raises(UserInputError, match="SCHEME:TARGET"):
        open_device("rangefinder", "/dev/ttyUSB0")
    with pytest.raises(UserInputError, match="hexadecimal"):
        open_device("trigger", "hid:shutter")


def test_keyboard_rangefinder():
    rf = open_device("rangefinder", "keyboard:")
    assert rf.status.state == DeviceState.READY
    assert rf.submit_text("3.217 m").distance_m == pytest.approx(3.217)
    assert rf.submit_text("oops") is None and rf.rejects.counts() == {"bad typed distance": 1}
    assert rf.latest(max_age_s=5.0).distance_m == pytest.approx(3.217)


# --- the CLI ---------------------------------------------------------------------------------


def test_cli_devices_list(capsys):
    assert main(["devices", "list"]) == 0
    out = capsys.readouterr().out
    for section in ("Serial / Bluetooth SPP ports", "HID devices", "Cameras", "virtual:"):
        assert section in out


def test_cli_devices_test_prints_distances(tmp_path, capsys, no_leaked_threads):
    device = PtyRangefinder(
        tmp_path / "ttyLASER",
        RangefinderEmulator("jrt", lambda: 3.217),
        np.random.default_rng(0),
        garbage_probability=0.3,
    )
    try:
        assert main(["devices", "test", f"serial:{device.path}?protocol=jrt", "--seconds", "0.5"]) == 0
    finally:
        device.close()
    out = capsys.readouterr().out
    assert "distance 3.217 m (signal 84)" in out
    assert out.count("distance 3.217 m") >= 2


def test_cli_devices_test_fails_with_the_reason(tmp_path, capsys, no_leaked_threads):
    code = main(["devices", "test", f"serial:{tmp_path / 'ttyGONE'}?protocol=glm", "--timeout", "0.5"])
    assert code == 1
    assert "ttyGONE" in capsys.readouterr().err
    assert main(["devices", "test", "virtual:"]) == 2  # which kind?
    assert "--kind" in capsys.readouterr().err
