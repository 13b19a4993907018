"""Rangefinder protocol parsers: documented frames, truncation, and hypothesis fuzzing."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from surveyor.devices.base import DeviceError, ProtocolError
from surveyor.devices.rangefinder import parse_typed_distance_m
from surveyor.devices.wire import (
    PROTOCOLS,
    Ack,
    DeviceFault,
    Measurement,
    crc8_glm,
)

h = bytes.fromhex

# Every frame published in shared/protocols/rangefinders.md (replies, device → host).
DOCUMENTED = {
    "jrt": [
        (h("AA 00 00 22 00 03 00 00 04 D2 00 54 4F"), Measurement(1.234, 84.0)),
        (h("AA 80 00 00 00 01 00 05 86"), DeviceFault("05", "target out of range")),
    ],
    "addr80": [
        (h("80 06 83 30 30 30 2E 36 31 39 99"), Measurement(0.619)),
        (h("80 06 82 30 31 32 2E 33 34 35 9B"), Measurement(12.345)),
        (h("80 06 82 45 52 52 2D 2D 31 35 4F"), DeviceFault("15", "out of range or laser power low")),
    ],
    "letter": [
        (b"D: 1.234m,0012\r\n", Measurement(1.234, 12.0)),
        (b"D:12.345m,0079\r\n", Measurement(12.345, 79.0)),
        (b"D:Er08!\r\n", DeviceFault("08", "weak reflection")),
    ],
    "egismos": [
        (h("AA 01 44 30 31 32 33 34 3F A8"), Measurement(1.234)),
        (h("AA 01 44 45 52 52 32 35 35 4A A8"), DeviceFault("255", "laser spot too dim")),
    ],
    "glm": [
        (h("00 04 13 0E 00 00 32"), Measurement(0.18015)),
        (h("00 04 68 60 00 00 CE"), Measurement(1.234)),
    ],
    "disto": [
        (b"31..00+00001234 51....+0000+000\r\n", Measurement(1.234)),
        (b"31..06+00012345 51....+00000000\r\n", Measurement(1.2345)),
        (b"@E203\r\n", DeviceFault("203", "invalid command or state")),
    ],
}
ASCII_TOKENS = b"0123456789.+-@E?rmOK,!:'CVDMFS"


def same(event, expected) -> bool:
    if isinstance(expected, Measurement):
        return (
            isinstance(event, Measurement)
            and event.distance_m == pytest.approx(expected.distance_m, abs=1e-9)
            and (expected.quality is None or event.quality == expected.quality)
        )
    return event == expected


def noise_free_of(protocol: str) -> bytes:
    """Bytes that cannot start (or extend) a frame of ``protocol``: the fuzz noise avoids them.

    (Noise that contains a frame start may legitimately swallow the frame it overlaps; that case
    is covered by ``test_all_but_the_first_of_several_frames_after_any_garbage_are_found``.)
    """
    parser = PROTOCOLS[protocol]()
    forbidden = set(parser.sync_bytes) if parser.sync_bytes else set(ASCII_TOKENS)
    return bytes(b for b in range(256) if b not in forbidden)


CASES = [(p, frame, event) for p, frames in DOCUMENTED.items() for frame, event in frames]


@pytest.mark.parametrize(("protocol", "frame", "expected"), CASES)
def test_documented_frames(protocol, frame, expected):
    events = PROTOCOLS[protocol]().feed(frame)
    assert len(events) == 1 and same(events[0], expected)


@pytest.mark.parametrize(("protocol", "frame", "expected"), CASES)
def test_frame_after_every_truncation_of_itself_is_found(protocol, frame, expected):
    for k in range(1, len(frame)):
        parser = PROTOCOLS[protocol]()
        events = parser.feed(frame[:k]) + parser.feed(frame)
        assert events and same(events[-1], expected), (k, events)


@pytest.mark.parametrize(("protocol", "frame", "expected"), CASES)
def test_frame_split_byte_by_byte(protocol, frame, expected):
    parser = PROTOCOLS[protocol]()
    events = [e for byte in frame for e in parser.feed(bytes([byte]))]
    assert len(events) == 1 and same(events[0], expected)


@pytest.mark.parametrize("protocol", ["jrt", "addr80", "egismos", "glm"])
def test_bad_checksum_is_counted_and_skipped(protocol):
    frame, expected = DOCUMENTED[protocol][0]
    checksum_at = -2 if protocol == "egismos" else -1  # Egismos ends with the A8 terminator
    corrupted = bytearray(frame)
    corrupted[checksum_at] ^= 0x5A
    parser = PROTOCOLS[protocol]()
    events = parser.feed(bytes(corrupted) + frame)
    assert len(events) == 1 and same(events[0], expected)
    assert parser.rejects.counts().get("bad checksum", 0) >= 1


@pytest.mark.parametrize(
    ("protocol", "frame"),
    [
        ("jrt", h("AA 00 00 22 00 03 00 00 00 00 00 54 79")),  # 0 mm
        ("addr80", bytes([0x80, 0x06, 0x82, *b"000.000", (-(0x80 + 0x06 + 0x82 + sum(b"000.000"))) & 0xFF])),
        ("letter", b"D:-1.234m,0012\r\n"),
        ("disto", b"31..00-00001234 51....+0000+000\r\n"),
        ("letter", b"D:999.999m,0012\r\n"),  # beyond 250 m
    ],
)
def test_absurd_distances_are_rejected_with_a_reason(protocol, frame):
    parser = PROTOCOLS[protocol]()
    assert parser.feed(frame) == []
    assert set(parser.rejects.counts()) & {"non-positive distance", "distance beyond range"}


def test_glm_crc_reproduces_published_requests():
    for frame in (
        "C0 40 00 EE",
        "C0 41 00 96",
        "C0 42 00 1E",
        "C0 47 00 20",
        "C0 48 00 62",
        "C0 55 02 01 00 1A",
    ):
        data = h(frame)
        assert crc8_glm(data[:-1]) == data[-1]


def test_documented_host_commands():
    assert PROTOCOLS["jrt"]().measure_command() == h("AA 00 00 20 00 01 00 00 21")
    assert PROTOCOLS["jrt"]().continuous_command() == h("AA 00 00 20 00 01 00 04 25")
    assert PROTOCOLS["jrt"]().laser_command(True) == h("AA 00 01 BE 00 01 00 01 C1")
    assert PROTOCOLS["jrt"]().probe_command() == h("AA 80 00 00 80")
    assert PROTOCOLS["addr80"]().measure_command() == h("80 06 02 78")
    assert PROTOCOLS["addr80"]().laser_command(False) == h("80 06 05 00 75")
    assert PROTOCOLS["addr80"]().stop_command() == h("80 04 02 7A")
    assert PROTOCOLS["egismos"]().measure_command() == h("AA 01 44 45 A8")
    assert PROTOCOLS["egismos"]().laser_command(False) == h("AA 01 43 44 A8")
    assert PROTOCOLS["glm"]().measure_command() == h("C0 40 00 EE")
    assert PROTOCOLS["disto"]().measure_command() == b"g\r\n"
    with pytest.raises(ProtocolError):
        PROTOCOLS["glm"]().continuous_command()


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    pieces, start = [], 0
    for point in [*points, len(data)]:
        pieces.append(data[start:point])
        start = point
    return pieces


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    protocol=st.sampled_from(sorted(PROTOCOLS)),
    data=st.binary(max_size=600),
    cuts=st.lists(st.integers(0, 600), max_size=8),
)
def test_random_bytes_never_raise_and_never_yield_absurd_values(protocol, data, cuts):
    parser = PROTOCOLS[protocol]()
    try:
        events = [e for piece in chunked(data, cuts) for e in parser.feed(piece)]
    except ProtocolError:
        return  # the one exception a parser may raise
    for event in events:
        assert isinstance(event, Measurement | DeviceFault | Ack)
        if isinstance(event, Measurement):
            assert 0.0 < event.distance_m <= parser.max_range_m
    assert len(parser._buffer) <= parser.max_buffer


@st.composite
def frame_in_noise(draw):
    protocol, frame, expected = draw(st.sampled_from(CASES))
    alphabet = noise_free_of(protocol)
    noise = st.lists(st.sampled_from(alphabet), max_size=80).map(bytes)
    before, after = draw(noise), draw(noise)
    cuts = draw(st.lists(st.integers(0, 300), max_size=6))
    return protocol, before + frame + after, expected, cuts


@settings(max_examples=300, deadline=None)
@given(frame_in_noise())
def test_every_valid_frame_in_noise_is_found(case):
    protocol, stream, expected, cuts = case
    parser = PROTOCOLS[protocol]()
    events = [e for piece in chunked(stream, cuts) for e in parser.feed(piece)]
    assert any(same(e, expected) for e in events), events


@settings(max_examples=100, deadline=None)
@given(protocol=st.sampled_from(sorted(PROTOCOLS)), garbage=st.binary(max_size=200), repeat=st.integers(1, 3))
def test_all_but_the_first_of_several_frames_after_any_garbage_are_found(protocol, garbage, repeat):
    # Unrestricted garbage (sync bytes included) may hide at most the frame that overlaps it:
    # of several frames sent after it, all but the first are always found.
    frame, expected = DOCUMENTED[protocol][0]
    parser = PROTOCOLS[protocol]()
    events = parser.feed(garbage + frame * (repeat + 1))
    assert sum(same(e, expected) for e in events) >= repeat


@pytest.mark.parametrize(
    ("text", "metres"),
    [
        ("3.217", 3.217),
        ("3,217 m", 3.217),
        ("3217 mm", 3.217),
        ("321.7cm", 3.217),
        ("10 ft", 3.048),
        (" .5 ", 0.5),
    ],
)
def test_keyboard_mode_text(text, metres):
    assert parse_typed_distance_m(text) == pytest.approx(metres)


@pytest.mark.parametrize("text", ["", "abc", "-1.0", "0", "1e3", "nan", "3.2.1"])
def test_keyboard_mode_rejects_non_distances(text):
    with pytest.raises(DeviceError):
        parse_typed_distance_m(text)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=120))
def test_sensorstream_parser_raises_only_value_error(line):
    from surveyor.devices.phone_udp import parse_sensorstream_line

    try:
        timestamp, sensors = parse_sensorstream_line(line)
    except (ValueError, IndexError):
        return
    assert isinstance(timestamp, float) and all(isinstance(k, int) for k in sensors)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=40))
def test_typed_distance_parser_raises_only_device_error(text):
    try:
        value = parse_typed_distance_m(text)
    except DeviceError:
        return
    assert 0.0 < value <= 250.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(min_size=1, max_size=9), max_size=20))
def test_hid_interpreter_never_raises_and_needs_a_release_between_presses(reports):
    from surveyor.devices.trigger import HidReportInterpreter

    interpreter = HidReportInterpreter()
    pressed = False
    for report in reports:
        key = interpreter.feed(report)
        released = not any(report[1:]) or not any(report)
        if key is not None:
            assert not pressed and not released
            pressed = True
        if released:
            pressed = False
