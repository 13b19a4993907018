"""Laser rangefinder wire protocols: byte-stream parsers with resync, and their commands.

Formats: ``shared/protocols/rangefinders.md``. Each protocol is a class with

* :meth:`RangefinderProtocol.feed` taking any chunk of received bytes (frames may be split across
  chunks or surrounded by garbage) and returning the complete events found so far:
  :class:`Measurement`, :class:`DeviceFault` (the device's own error code as a readable message)
  or :class:`Ack`. Garbage, truncated frames, bad checksums and absurd values are counted in
  ``rejects`` by reason and skipped; ``feed`` never raises anything but :class:`ProtocolError`
  (and in practice never raises).
* command builders (``measure_command`` …) for the host → device direction.

The binary parsers scan for a sync byte, check the length and the checksum, and on failure drop
just that sync byte and scan again, so a real frame that starts inside a broken one is still
found. The ASCII parsers search the buffer for complete tokens.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import ClassVar

from surveyor.devices.base import ProtocolError, RejectLog, check_distance_m


@dataclass(frozen=True)
class Measurement:
    """A distance (m) as the device reported it, with its signal figure if it sends one."""

    distance_m: float
    quality: float | None = None


@dataclass(frozen=True)
class DeviceFault:
    """An error the device reported, e.g. code ``"05"``, message ``"target out of range"``."""

    code: str
    message: str


@dataclass(frozen=True)
class Ack:
    """Any other valid reply (command accepted, status, version)."""

    what: str


Event = Measurement | DeviceFault | Ack


class RangefinderProtocol:
    """Base class: a receive buffer, the resync loop and the reject log.

    Subclasses set the class attributes and implement :meth:`_parse_frame` (binary, called with
    the buffer starting at a sync byte) or override :meth:`_parse_buffer` (ASCII).
    """

    name: ClassVar[str] = ""
    title: ClassVar[str] = ""
    default_baud: ClassVar[int] = 9600
    supports_continuous: ClassVar[bool] = False
    supports_laser: ClassVar[bool] = True
    sync_bytes: ClassVar[bytes] = b""
    """Bytes that may start a frame (the resync loop scans for them)."""
    max_buffer: ClassVar[int] = 512

    def __init__(self, max_range_m: float = 250.0) -> None:
        self.max_range_m = max_range_m
        self.rejects = RejectLog()
        self._buffer = bytearray()

    # --- receive ------------------------------------------------------------------------------

    def feed(self, data: bytes) -> list[Event]:
        """Add received bytes; return the events completed by them (possibly none)."""
        self._buffer += data
        events = self._parse_buffer()
        if len(self._buffer) > self.max_buffer:
            # Only a stream of near-frames can get here; keep the tail, which may be a frame start.
            self.rejects.reject("buffer overflow", f"{len(self._buffer) - self.max_buffer} bytes dropped")
            del self._buffer[: len(self._buffer) - self.max_buffer]
        return events

    def reset(self) -> None:
        """Forget buffered bytes (after a reconnect)."""
        self._buffer.clear()

    def _parse_buffer(self) -> list[Event]:
        events: list[Event] = []
        buffer = self._buffer
        while buffer:
            start = _first_of(buffer, self.sync_bytes)
            if start < 0:
                self.rejects.reject("garbage", f"{len(buffer)} bytes without a frame start")
                buffer.clear()
                break
            if start > 0:
                self.rejects.reject("garbage", f"{start} bytes before a frame start")
                del buffer[:start]
            consumed, event = self._parse_frame(bytes(buffer))
            if consumed == 0:
                # Incomplete. If a complete frame starts further on, this start was a truncated
                # frame (or garbage that looked like one): skip to it instead of waiting.
                later = self._later_frame_start(bytes(buffer))
                if later is None:
                    break
                self.rejects.reject("truncated frame", f"{later} bytes")
                del buffer[:later]
                continue
            del buffer[:consumed]
            if event is not None:
                events.append(event)
        return events

    def _later_frame_start(self, data: bytes) -> int | None:
        """Offset of the first complete, valid frame after ``data[0]``, or None."""
        counted = self.rejects
        self.rejects = RejectLog()  # speculative parses must not count rejects
        try:
            for offset in range(1, len(data)):
                if data[offset] in self.sync_bytes and self._parse_frame(data[offset:])[0] > 1:
                    return offset
            return None
        finally:
            self.rejects = counted

    def _parse_frame(self, data: bytes) -> tuple[int, Event | None]:
        """Parse one frame at ``data[0]`` (a sync byte).

        Returns ``(0, None)`` when more bytes are needed, ``(1, None)`` to drop the sync byte
        (after counting the reason), or ``(length, event)``.
        """
        raise NotImplementedError

    def _distance(self, distance_m: float, quality: float | None = None) -> Measurement | None:
        reason = check_distance_m(distance_m, self.max_range_m)
        if reason is not None:
            self.rejects.reject(reason, f"{distance_m!r} m")
            return None
        return Measurement(distance_m, quality)

    # --- transmit -----------------------------------------------------------------------------

    def startup_commands(self) -> list[bytes]:
        """Bytes to send right after the port opens."""
        return []

    def measure_command(self) -> bytes:
        raise NotImplementedError

    def continuous_command(self) -> bytes:
        raise ProtocolError(f"{self.title} has no continuous mode")

    def stop_command(self) -> bytes:
        raise ProtocolError(f"{self.title} has no continuous mode")

    def laser_command(self, on: bool) -> bytes:
        raise ProtocolError(f"{self.title} cannot switch the laser")

    def probe_command(self) -> bytes | None:
        """A harmless request sent when idle to notice a device that is powered off (or None)."""
        return None

    def push_acknowledgement(self) -> bytes | None:
        """Bytes to answer a measurement nobody asked for (the user pressed the device's button)."""
        return None


def _first_of(buffer: bytes | bytearray, candidates: bytes) -> int:
    positions = [i for i in (buffer.find(bytes([c])) for c in candidates) if i >= 0]
    return min(positions) if positions else -1


# ============================================================================================
# 1. Chengdu JRT 0xAA register protocol

JRT_STATUS = {
    0x00: "no error",
    0x01: "input voltage too low (< 2.2 V)",
    0x02: "internal error",
    0x03: "temperature too low (< -20 °C)",
    0x04: "temperature too high (> +40 °C)",
    0x05: "target out of range",
    0x06: "invalid measurement result",
    0x07: "background light too strong",
    0x08: "laser signal too weak",
    0x09: "laser signal too strong",
    0x0A: "hardware fault 1",
    0x0B: "hardware fault 2",
    0x0C: "hardware fault 3",
    0x0D: "hardware fault 4",
    0x0E: "hardware fault 5",
    0x0F: "laser signal not stable",
    0x10: "hardware fault 6",
    0x11: "hardware fault 7",
    0x81: "invalid frame",
}

_JRT_REG_STATUS = 0x0000
_JRT_REG_MEASURE = 0x0020
_JRT_REG_RESULT = 0x0022
_JRT_REG_LASER = 0x01BE


def jrt_frame(address: int, register: int, payload_words: list[int] | None = None, head: int = 0xAA) -> bytes:
    """A JRT frame ``head ADDR REG [CNT PAYLOAD] CS`` (``CS`` = sum of bytes after head & 0xFF)."""
    body = bytes([address & 0xFF]) + register.to_bytes(2, "big")
    if payload_words is not None:
        body += len(payload_words).to_bytes(2, "big")
        body += b"".join(word.to_bytes(2, "big") for word in payload_words)
    return bytes([head]) + body + bytes([sum(body) & 0xFF])


class JrtProtocol(RangefinderProtocol):
    """Chengdu JRT binary modules (U81B, BA9D, M01/M703 class): ``AA ADDR REG CNT PAYLOAD CS``.

    Distances are uint32 big-endian millimetres; a reply headed ``EE`` or a status register with a
    non-zero code is a :class:`DeviceFault` with the module's status text.
    """

    name = "jrt"
    title = "Chengdu JRT (0xAA)"
    default_baud = 19200
    supports_continuous = True
    sync_bytes = b"\xaa\xee"
    _MAX_WORDS = 8

    def __init__(self, max_range_m: float = 250.0, address: int = 0x00) -> None:
        super().__init__(max_range_m)
        self.address = address

    def _parse_frame(self, data: bytes) -> tuple[int, Event | None]:
        if len(data) < 6:
            return 0, None
        count = int.from_bytes(data[4:6], "big")
        if count == 0 or count > self._MAX_WORDS:
            self.rejects.reject("bad length", f"JRT word count {count}")
            return 1, None
        length = 6 + 2 * count + 1
        if len(data) < length:
            return 0, None
        frame = data[:length]
        if sum(frame[1:-1]) & 0xFF != frame[-1]:
            self.rejects.reject("bad checksum", frame.hex(" "))
            return 1, None
        register = int.from_bytes(frame[2:4], "big")
        payload = frame[6:-1]
        if frame[0] == 0xEE:
            code = payload[-1]
            return length, DeviceFault(f"{code:02X}", JRT_STATUS.get(code, f"unknown error 0x{code:02X}"))
        if register == _JRT_REG_RESULT and count == 3:
            millimetres = int.from_bytes(payload[0:4], "big")
            quality = int.from_bytes(payload[4:6], "big")
            return length, self._distance(millimetres / 1000.0, float(quality))
        if register == _JRT_REG_STATUS:
            code = payload[-1]
            if code:
                return length, DeviceFault(f"{code:02X}", JRT_STATUS.get(code, f"unknown error 0x{code:02X}"))
            return length, Ack("status ok")
        return length, Ack(f"register 0x{register:04X}")

    def startup_commands(self) -> list[bytes]:
        return [b"\x55"]  # autobaud byte; the module answers 0x00 (skipped as garbage)

    def measure_command(self) -> bytes:
        return jrt_frame(self.address, _JRT_REG_MEASURE, [0x0000])

    def continuous_command(self) -> bytes:
        return jrt_frame(self.address, _JRT_REG_MEASURE, [0x0004])

    def stop_command(self) -> bytes:
        return b"X"

    def laser_command(self, on: bool) -> bytes:
        return jrt_frame(self.address, _JRT_REG_LASER, [1 if on else 0])

    def probe_command(self) -> bytes:
        return jrt_frame(self.address | 0x80, _JRT_REG_STATUS)


# ============================================================================================
# 2. The 0x80 address protocol (ASCII metres)


def addr80_frame(*body: int) -> bytes:
    """``body`` + the two's-complement checksum ``(-sum) & 0xFF``."""
    return bytes(body) + bytes([(-sum(body)) & 0xFF])


_ADDR80_VALUE = re.compile(rb"\d{3}\.\d{3,4}")
_ADDR80_ERROR = re.compile(rb"ERR-*(\d+)")
ADDR80_ERRORS = {
    "10": "low battery",
    "14": "calculation error",
    "15": "out of range or laser power low",
    "16": "signal too weak",
    "18": "signal too weak or ambient light too strong",
    "20": "ambient light too strong",
    "26": "display range exceeded",
    "74": "out of range",
}


class Addr80Protocol(RangefinderProtocol):
    """The 0x80/0xFA address modules (DFRobot SEN0366, IADIY LRFX0M20PD): ASCII ``ddd.ddd`` metres."""

    name = "addr80"
    title = "0x80 address protocol"
    default_baud = 9600
    supports_continuous = True

    def __init__(self, max_range_m: float = 250.0, address: int = 0x80) -> None:
        super().__init__(max_range_m)
        self.address = address
        self.sync_bytes = bytes([address])

    def _parse_frame(self, data: bytes) -> tuple[int, Event | None]:
        if len(data) < 3:
            return 0, None
        command, status = data[1], data[2]
        if command == 0x06 and status in (0x82, 0x83):
            for length in (11, 12):
                if len(data) < length:
                    return 0, None
                frame = data[:length]
                if sum(frame) & 0xFF == 0:
                    event = self._reading(frame[3:-1])
                    if event is not False:
                        return length, event
            self.rejects.reject("bad checksum", data[:12].hex(" "))
            return 1, None
        if (command == 0x06 and status == 0x85) or (command == 0x04 and status == 0x82):
            length = 5 if command == 0x06 else 4
            if len(data) < length:
                return 0, None
            if sum(data[:length]) & 0xFF == 0:
                return length, Ack("laser" if command == 0x06 else "stopped")
            self.rejects.reject("bad checksum", data[:length].hex(" "))
            return 1, None
        self.rejects.reject("unknown frame", data[:3].hex(" "))
        return 1, None

    def _reading(self, text: bytes) -> Event | bool | None:
        """The event in a data field; False when the field is not a reading at all."""
        error = _ADDR80_ERROR.fullmatch(text)
        if error:
            code = error.group(1).decode()
            return DeviceFault(code, ADDR80_ERRORS.get(code, f"error {code}"))
        if _ADDR80_VALUE.fullmatch(text):
            return self._distance(float(text))
        return False

    def measure_command(self) -> bytes:
        return addr80_frame(self.address, 0x06, 0x02)

    def continuous_command(self) -> bytes:
        return addr80_frame(self.address, 0x06, 0x03)

    def stop_command(self) -> bytes:
        return addr80_frame(self.address, 0x04, 0x02)

    def laser_command(self, on: bool) -> bytes:
        return addr80_frame(self.address, 0x06, 0x05, 1 if on else 0)


# ============================================================================================
# ASCII protocols: search the buffer for complete tokens


class _AsciiProtocol(RangefinderProtocol):
    """Token search over an ASCII buffer: ``_patterns`` are tried, the earliest match wins."""

    _patterns: ClassVar[list[tuple[re.Pattern[bytes], str]]] = []
    _noise_free: ClassVar[bytes] = b" \r\n"
    """Bytes that are not garbage between tokens (separators, command echoes)."""
    _keep_tail: ClassVar[int] = 40

    def _parse_buffer(self) -> list[Event]:
        events: list[Event] = []
        buffer = self._buffer
        while True:
            best: tuple[int, re.Match[bytes], str] | None = None
            for pattern, kind in self._patterns:
                match = pattern.search(buffer)
                if match and (best is None or match.start() < best[0]):
                    best = (match.start(), match, kind)
            if best is None:
                break
            start, match, kind = best
            self._count_garbage(bytes(buffer[:start]))
            event = self._event(kind, match)
            del buffer[: match.end()]
            if event is not None:
                events.append(event)
        if len(buffer) > self._keep_tail:
            # No complete token: everything except a possible token start is garbage.
            self._count_garbage(bytes(buffer[: -self._keep_tail]))
            del buffer[: -self._keep_tail]
        return events

    def _count_garbage(self, skipped: bytes) -> None:
        if skipped.strip(self._noise_free):
            self.rejects.reject("garbage", f"{len(skipped)} bytes between replies")

    def _event(self, kind: str, match: re.Match[bytes]) -> Event | None:
        raise NotImplementedError


# 3. Single-letter ASCII modules

LETTER_ERRORS = {
    "01": "supply voltage low",
    "02": "internal error",
    "03": "temperature too low",
    "04": "temperature too high",
    "05": "target out of range",
    "06": "invalid measurement",
    "07": "background light too strong",
    "08": "weak reflection",
    "09": "reflection too strong",
}


class LetterProtocol(_AsciiProtocol):
    """Single-letter modules (B605B/FDJZ type): ``D`` → ``D:12.345m,0079`` or ``D:Er08!``.

    The quality figure is 4 digits (smaller = better). There is no continuous command: the
    serial rangefinder repeats ``D`` instead.
    """

    name = "letter"
    title = "single-letter ASCII (D/M/F/O/C/S)"
    default_baud = 9600
    _noise_free = b" \r\n:DMFOCS"
    _patterns = [  # noqa: RUF012 - class constant
        (re.compile(rb"(-?\d*\.\d+)m,\s*(\d{4}|\d{1,3}(?=\D))"), "distance"),
        (re.compile(rb"Er(\d{1,3})(?=\D)"), "error"),
        (re.compile(rb",OK!"), "ok"),
        (re.compile(rb"(-?\d+(?:\.\d+)?)'C,\s*(\d+(?:\.\d+)?)V"), "status"),
    ]

    def __init__(self, max_range_m: float = 250.0, mode: str = "D") -> None:
        super().__init__(max_range_m)
        if mode not in ("D", "M", "F"):
            raise ProtocolError(f"letter protocol mode must be D, M or F, not {mode!r}")
        self.mode = mode

    def _event(self, kind: str, match: re.Match[bytes]) -> Event | None:
        if kind == "distance":
            return self._distance(float(match.group(1)), float(match.group(2)))
        if kind == "error":
            code = match.group(1).decode().zfill(2)
            return DeviceFault(code, LETTER_ERRORS.get(code, f"error {code}"))
        if kind == "status":
            return Ack(f"status {match.group(1).decode()} °C, {match.group(2).decode()} V")
        return Ack("ok")

    def measure_command(self) -> bytes:
        return self.mode.encode()

    def laser_command(self, on: bool) -> bytes:
        return b"O" if on else b"C"

    def probe_command(self) -> bytes:
        return b"S"


# 6. Leica DISTO SPP (GSI words)

# GSI unit digit → metres per last digit (feet variants converted).
_GSI_UNITS = {"0": 1e-3, "1": 0.3048e-3, "6": 1e-4, "7": 0.3048e-4, "8": 1e-5}
DISTO_ERRORS = {"203": "invalid command or state", "204": "calculation error", "220": "communication error"}


class DistoProtocol(_AsciiProtocol):
    """Legacy Leica DISTO over SPP: ``g`` → ``31..00+00001234 51....+0000+000`` (GSI-8 words)."""

    name = "disto"
    title = "Leica DISTO (GSI)"
    default_baud = 9600
    supports_continuous = True
    _noise_free = b" \r\n?"
    _patterns = [  # noqa: RUF012 - class constant
        # A word ends at a separator: "31..00+000012" cut short and followed by the next word
        # must not read as 8 digits.
        (re.compile(rb"31\.\.(\d)(\d)([+-])(\d{16}|\d{8})(?=[ \r\n*])"), "distance"),
        (re.compile(rb"@E(\d{3})"), "error"),
        (re.compile(rb"\?"), "ok"),
    ]

    def _event(self, kind: str, match: re.Match[bytes]) -> Event | None:
        if kind == "distance":
            unit = match.group(2).decode()
            if unit not in _GSI_UNITS:
                self.rejects.reject("unsupported unit", f"GSI unit {unit}")
                return None
            sign = -1.0 if match.group(3) == b"-" else 1.0
            return self._distance(sign * int(match.group(4)) * _GSI_UNITS[unit])
        if kind == "error":
            code = match.group(1).decode()
            return DeviceFault(code, DISTO_ERRORS.get(code, f"DISTO error E{code}"))
        return Ack("ok")

    def measure_command(self) -> bytes:
        return b"g\r\n"

    def continuous_command(self) -> bytes:
        return b"h\r\n"

    def stop_command(self) -> bytes:
        return b"p\r\n"

    def laser_command(self, on: bool) -> bytes:
        return b"o\r\n" if on else b"p\r\n"

    def push_acknowledgement(self) -> bytes:
        return b"cfm\n"


# ============================================================================================
# 4. Egismos laser module v2


def egismos_frame(address: int, command: int, data: bytes = b"") -> bytes:
    """``AA ADDR CMD DATA CS A8`` with ``CS = (ADDR + CMD + sum(DATA)) & 0x7F``."""
    checksum = (address + command + sum(data)) & 0x7F
    return bytes([0xAA, address, command]) + data + bytes([checksum, 0xA8])


EGISMOS_ERRORS = {
    "256": "too bright or too close",
    "255": "laser spot too dim",
    "204": "unable to measure (target moving?)",
}
_EGISMOS_MEASURE = (0x44, 0x45)
_EGISMOS_SET = {0x41: "address set", 0x42: "laser on", 0x43: "laser off", 0x46: "stopped", 0x47: "buzzer"}


class EgismosProtocol(RangefinderProtocol):
    """Egismos laser module v2: ``AA ADDR CMD DATA CS A8``; distances are ASCII millimetres."""

    name = "egismos"
    title = "Egismos v2"
    default_baud = 9600
    supports_continuous = True
    sync_bytes = b"\xaa"
    _MAX_LENGTH = 24

    def __init__(self, max_range_m: float = 250.0, address: int = 0x01) -> None:
        super().__init__(max_range_m)
        self.address = address

    def _parse_frame(self, data: bytes) -> tuple[int, Event | None]:
        end = data.find(0xA8, 4, self._MAX_LENGTH)
        if end < 0:
            if len(data) < self._MAX_LENGTH:
                return 0, None
            self.rejects.reject("unterminated frame", data[:8].hex(" "))
            return 1, None
        frame = data[: end + 1]
        address, command, payload, checksum = frame[1], frame[2], frame[3:-2], frame[-2]
        if (address + command + sum(payload)) & 0x7F != checksum:
            self.rejects.reject("bad checksum", frame.hex(" "))
            return 1, None
        if command in _EGISMOS_MEASURE:
            if payload.isdigit():
                return len(frame), self._distance(int(payload) / 1000.0)
            if payload.startswith(b"ERR") and payload[3:].isdigit():
                code = payload[3:].decode()
                return len(frame), DeviceFault(code, EGISMOS_ERRORS.get(code, f"error {code}"))
            self.rejects.reject("bad payload", frame.hex(" "))
            return 1, None
        if command in _EGISMOS_SET:
            return len(frame), Ack(_EGISMOS_SET[command])
        if command in (0x01, 0x02, 0x04, 0x08):
            return len(frame), Ack(f"info 0x{command:02X}: {payload.hex()}")
        self.rejects.reject("unknown command", frame.hex(" "))
        return 1, None

    def measure_command(self) -> bytes:
        return egismos_frame(self.address, 0x44)

    def continuous_command(self) -> bytes:
        return egismos_frame(self.address, 0x45)

    def stop_command(self) -> bytes:
        return egismos_frame(self.address, 0x46)

    def laser_command(self, on: bool) -> bytes:
        return egismos_frame(self.address, 0x42 if on else 0x43)

    def probe_command(self) -> bytes:
        return egismos_frame(self.address, 0x01)


# ============================================================================================
# 5. Bosch GLM 50 C / 100 C (SPP, "MT protocol")


def crc8_glm(data: bytes) -> int:
    """CRC-8 of the Bosch GLM SPP protocol: polynomial 0xA6, init 0xAA, no reflection, no XOR-out."""
    crc = 0xAA
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0xA6) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def glm_frame(*body: int) -> bytes:
    return bytes(body) + bytes([crc8_glm(bytes(body))])


GLM_STATUS = {
    0: "ok",
    1: "communication timeout",
    3: "checksum error",
    4: "unknown command",
    5: "invalid access level",
    8: "hardware error",
    10: "device not ready",
}


class GlmProtocol(RangefinderProtocol):
    """Bosch GLM 50 C / 100 C over Bluetooth SPP: reply ``STATUS LEN DATA CRC8``.

    The distance is uint32 little-endian × 0.05 mm, from the front edge of the device. There is
    no continuous command (the serial rangefinder repeats the measure request instead).
    """

    name = "glm"
    title = "Bosch GLM 50 C / 100 C"
    default_baud = 9600  # irrelevant on SPP
    sync_bytes = bytes(GLM_STATUS)
    _MAX_LENGTH = 32

    def _parse_frame(self, data: bytes) -> tuple[int, Event | None]:
        if len(data) < 2:
            return 0, None
        length = data[1]
        if length > self._MAX_LENGTH:
            self.rejects.reject("bad length", f"GLM length {length}")
            return 1, None
        total = 2 + length + 1
        if len(data) < total:
            return 0, None
        frame = data[:total]
        if crc8_glm(frame[:-1]) != frame[-1]:
            self.rejects.reject("bad checksum", frame.hex(" "))
            return 1, None
        status = frame[0]
        if status != 0:
            return total, DeviceFault(str(status), GLM_STATUS[status])
        if length == 4:
            (raw,) = struct.unpack("<L", frame[2:6])
            return total, self._distance(raw * 0.05e-3)
        return total, Ack(f"reply of {length} bytes")

    def measure_command(self) -> bytes:
        return glm_frame(0xC0, 0x40, 0x00)

    def laser_command(self, on: bool) -> bytes:
        return glm_frame(0xC0, 0x41 if on else 0x42, 0x00)


PROTOCOLS: dict[str, type[RangefinderProtocol]] = {
    cls.name: cls
    for cls in (JrtProtocol, Addr80Protocol, LetterProtocol, EgismosProtocol, GlmProtocol, DistoProtocol)
}
"""Protocol classes by the ``protocol=`` name used in ``serial:`` URLs."""
