"""Rangefinder replies as their vendors' documents and other people's drivers give them (issue 11 item 8).

Each byte string below is quoted from the source named beside it (or, where marked *built*, made
with the framing rule that source documents, because it publishes the rule but no captured frame).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from polling import poll

from surveyor.devices.base import DeviceError, DeviceState
from surveyor.devices.registry import open_device
from surveyor.devices.simulators import PtyRangefinder, RangefinderEmulator
from surveyor.devices.wire import Ack, DeviceFault, Measurement, addr80_frame, egismos_frame, glm_frame
from surveyor.devices.wire.addr80 import Addr80Protocol
from surveyor.devices.wire.egismos import EgismosProtocol
from surveyor.devices.wire.glm import GlmProtocol, describe_glm_status
from surveyor.devices.wire.letter import LetterProtocol
from surveyor.errors import UserInputError

h = bytes.fromhex

# --- single-letter modules: https://wf-fdjz.com/show-105-94-1.html and the B605B quick start
# (https://www.scribd.com/document/436483867/605B-Quick-Start), replies quoted as printed there.
VENDOR_LETTER_REPLIES = [
    (",OK!", Ack("ok")),  # power-on "Ready To Go"
    ("O,OK", Ack("ok")),  # 'O' turn laser on: echo + ",OK"
    ("C, OK", Ack("ok")),  # 'C' turn laser off: echo + ", OK"
    ("C, OK!", Ack("ok")),  # the quick start's wording of the same
    ("S18.0\u2019C, 2.7V", Ack("status 18.0 °C, 2.7 V")),  # 'S' status, typographic apostrophe
    ("D12.345m, 0079", Measurement(12.345, 79.0)),
    ("D 2.345m, 0079", Measurement(2.345, 79.0)),  # tens digit a space below 10 m
    ("D:Er08!", DeviceFault("08", "weak reflection")),
]


@pytest.mark.parametrize(("text", "expected"), VENDOR_LETTER_REPLIES)
def test_letter_module_replies_from_the_vendor_pages(text, expected):
    protocol = LetterProtocol()
    events = protocol.feed(text.encode("utf-8") + b"\r\n")
    assert events == [expected]
    assert protocol.rejects.total == 0


def test_letter_status_in_a_single_byte_code_page_too():
    # The same ’ sent as cp1252 0x92 by a module that does not speak UTF-8.
    assert LetterProtocol().feed("S18.0\u2019C, 2.7V\r\n".encode("cp1252")) == [Ack("status 18.0 °C, 2.7 V")]


@pytest.fixture
def pty_module(tmp_path, no_leaked_threads):
    made = []

    def make(emulator: RangefinderEmulator, url_options: str = ""):
        device = PtyRangefinder(tmp_path / "ttyLASER", emulator, np.random.default_rng(3))
        rf = open_device("rangefinder", f"serial:{device.path}?protocol={emulator.protocol}{url_options}")
        made.append((rf, device))
        assert rf.wait_for_state(DeviceState.READY, timeout_s=3.0), rf.status
        return rf, device

    yield make
    for rf, device in made:
        rf.close()
        device.close()


def test_idle_letter_module_answering_the_status_probe_stays_ready(pty_module):
    # S is the idle probe; the emulator answers it with the vendor's "18.0’C, 2.7V". Before,
    # that reply was not recognised and the module was shown as "not answering" within 1.5 s.
    rf, device = pty_module(RangefinderEmulator("letter", lambda: 2.0))
    states = []
    rf.add_status_callback(lambda status: states.append(status))
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        time.sleep(0.1)
    assert device.emulator.requests.count(b"S") >= 2  # the probe really went out, several times
    assert rf.status.state == DeviceState.READY, rf.status
    assert not [s for s in states if s.state == DeviceState.ERROR], states
    rf.set_laser(True)  # "O" → "O,OK"
    assert poll(lambda: device.emulator.laser_on)
    assert rf.measure_distance_m(timeout_s=2.0).distance_m == pytest.approx(2.0)


# --- Egismos v2: furbrain/CircuitPython_laser_egismos laser_egismos.py — a set command succeeds
# only when the reply's data byte is 0x01 (_send_command_and_raise_on_failure). Frames *built*
# with its _build_frame rule: AA ADDR CMD DATA (ADDR+CMD+DATA)&0x7F A8.


def test_egismos_set_command_acknowledged_with_01_is_success():
    assert EgismosProtocol().feed(h("AA 01 42 01 44 A8")) == [Ack("laser on")]


@pytest.mark.parametrize(("frame", "what"), [
    (h("AA 01 42 00 43 A8"), "laser on"),
    (h("AA 01 43 00 44 A8"), "laser off"),
    (h("AA 01 46 00 47 A8"), "stop"),
])
def test_egismos_refusal_with_data_00_is_an_error(frame, what):
    assert frame == egismos_frame(0x01, frame[2], b"\x00")  # the driver's framing rule
    events = EgismosProtocol().feed(frame)
    assert events == [DeviceFault("00", f"command refused: {what}")]


# --- Bosch GLM: oberbichler/bosch-plr bosch_plr/device.py parse_frame — the reply status byte is
# a bit field. The data bytes are the published measure reply "00 04 13 0E 00 00 32"
# (leofuehringer/lasercom README: 180.15 mm); status bits set and the CRC-8 recomputed (*built*).

PUBLISHED_GLM_REPLY = h("00 04 13 0E 00 00 32")


def glm_reply_with_status(status: int) -> bytes:
    return glm_frame(status, 0x04, 0x13, 0x0E, 0x00, 0x00)


def test_glm_published_reply_and_crc():
    assert glm_reply_with_status(0x00) == PUBLISHED_GLM_REPLY
    assert GlmProtocol().feed(PUBLISHED_GLM_REPLY) == [Measurement(pytest.approx(0.18015))]


@pytest.mark.parametrize(("status", "message"), [
    (0x01, "communication timeout"),
    (0x02, "invalid mode or frame overflow"),
    (0x03, "checksum error"),
    (0x04, "unknown command"),
    (0x05, "invalid access level"),
    (0x06, "invalid data"),
    (0x08, "hardware error"),
    (0x10, "device not ready (sensor not calibrated?)"),
    (0x18, "hardware error, device not ready (sensor not calibrated?)"),
    (0x31, "communication timeout, device not ready (sensor not calibrated?), "
           "device asks to talk (hand raised)"),
])
def test_glm_status_bits_are_faults_naming_every_flag(status, message):
    protocol = GlmProtocol()
    assert protocol.feed(glm_reply_with_status(status)) == [DeviceFault(f"0x{status:02X}", message)]
    assert protocol.rejects.total == 0  # a device status, not garbage


def test_glm_hand_raised_alone_keeps_the_distance():
    assert describe_glm_status(0x20) == "device asks to talk (hand raised)"
    assert GlmProtocol().feed(glm_reply_with_status(0x20)) == [Measurement(pytest.approx(0.18015))]


# --- 0x80 address modules. Frames quoted as received in a public Python driver of these modules
# (its comment: SUCC b'\x80\x06\x83000.212\xa4', ERROR b'\x80\x06\x83ERR--15N'); "ERR--1e" is the
# frame of issue 11 item 8, checksum by the documented rule (-sum) & 0xFF (*built*).

QUOTED_ADDR80_OK = b"\x80\x06\x83000.212\xa4"
QUOTED_ADDR80_ERR15 = b"\x80\x06\x83ERR--15N"
ERR_1E = addr80_frame(0x80, 0x06, 0x82, *b"ERR--1e")


def test_addr80_frames_quoted_by_a_driver():
    assert addr80_frame(0x80, 0x06, 0x83, *b"000.212") == QUOTED_ADDR80_OK
    assert Addr80Protocol().feed(QUOTED_ADDR80_OK) == [Measurement(pytest.approx(0.212))]
    expected = DeviceFault("15", "out of range or laser power low")
    assert Addr80Protocol().feed(QUOTED_ADDR80_ERR15) == [expected]


def test_addr80_hex_error_code_is_reported_at_once_not_held_back():
    protocol = Addr80Protocol()
    # The 11 bytes alone give the fault: before, the parser waited for a 12th byte, then dropped it.
    assert protocol.feed(ERR_1E) == [DeviceFault("1E", "laser power low")]
    assert protocol.rejects.total == 0


class LowPowerModule(RangefinderEmulator):
    def error_frame(self) -> bytes:
        return ERR_1E


def test_addr80_low_power_error_surfaces_before_the_timeout(pty_module):
    rf, _ = pty_module(LowPowerModule("addr80", lambda: None))
    start = time.monotonic()
    with pytest.raises(DeviceError, match="laser power low"):
        rf.measure_distance_m(timeout_s=3.0)
    assert time.monotonic() - start < 1.0  # the user sees "low power", not a 3 s timeout


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "0", "-5"])
def test_max_range_must_be_a_positive_finite_number(bad):
    with pytest.raises(UserInputError, match="max_range_m"):
        open_device("rangefinder", f"serial:/dev/null?protocol=jrt&max_range_m={bad}")


@pytest.mark.parametrize("url", [
    "phyphox:http://127.0.0.1:9?poll_s=0",
    "phyphox:http://127.0.0.1:9?poll_s=-1",
    "phyphox:http://127.0.0.1:9?silence_s=nan",
    "sensorstream:udp://127.0.0.1:0?silence_s=0",
    "sensorlogger:http://127.0.0.1:0?hold_still_deg=inf",
    "file:/tmp/x.csv?declination_deg=nan",
])
def test_phone_timing_and_angle_parameters_are_checked(url):
    with pytest.raises(UserInputError, match=r"must be|finite"):
        open_device("phone", url)


def test_serial_poll_period_must_be_positive():
    with pytest.raises(UserInputError, match="poll_s"):
        open_device("rangefinder", "serial:/dev/null?protocol=letter&poll_s=0")
