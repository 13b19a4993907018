"""The "0x80 / 0xFA" address modules (DFRobot SEN0366, IADIY LRFX0M20PD): ASCII ``ddd.ddd`` metres.

Frame ``ADDR CMD STATUS DATA CS`` with ``CS = (-sum) & 0xFF``. Error replies carry ``ERR`` and a
code in the data field, e.g. ``80 06 83 "ERR--15" 4E`` (quoted as a received frame in a public
Python driver of these modules) or ``ERR--1e`` (a hexadecimal code: laser power low). Sources:
``IADIY/LRF-SampleCode`` ``LRFX0M20PD``; ``dotranquochung/Room-Population-Controller``
(``shared/protocols/rangefinders.md`` §2).
"""

from __future__ import annotations

import re

from surveyor.devices.wire.base import Ack, AddressedProtocol, DeviceFault, Event


def addr80_frame(*body: int) -> bytes:
    """``body`` + the two's-complement checksum ``(-sum) & 0xFF``."""
    return bytes(body) + bytes([(-sum(body)) & 0xFF])


_ADDR80_VALUE = re.compile(rb"\d{3}\.\d{3,4}")
# Codes are decimal on most firmware, hexadecimal on some ("ERR--1e").
_ADDR80_ERROR = re.compile(rb"ERR-*([0-9A-Fa-f]{1,4})")
ADDR80_ERRORS = {
    "10": "low battery",
    "14": "calculation error",
    "15": "out of range or laser power low",
    "16": "signal too weak",
    "18": "signal too weak or ambient light too strong",
    "20": "ambient light too strong",
    "26": "display range exceeded",
    "74": "out of range",
    "1E": "laser power low",
}


class Addr80Protocol(AddressedProtocol):
    """The 0x80/0xFA address modules (DFRobot SEN0366, IADIY LRFX0M20PD): ASCII ``ddd.ddd`` metres."""

    name = "addr80"
    title = "0x80 address protocol"
    default_baud = 9600
    supports_continuous = True

    default_address = 0x80

    def __init__(self, max_range_m: float = 250.0, address: int | None = None) -> None:
        super().__init__(max_range_m, address)
        self.sync_bytes = bytes([self.address])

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
                    is_reading, event = self._reading(frame[3:-1])
                    if is_reading:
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

    def _reading(self, text: bytes) -> tuple[bool, Event | None]:
        """``(is a reading, its event)`` for a data field (the event is None for an absurd value)."""
        error = _ADDR80_ERROR.fullmatch(text)
        if error:
            code = error.group(1).decode().upper()
            return True, DeviceFault(code, ADDR80_ERRORS.get(code, f"error {code}"))
        if _ADDR80_VALUE.fullmatch(text):
            return True, self._distance(float(text))
        return False, None

    def measure_command(self) -> bytes:
        return addr80_frame(self.address, 0x06, 0x02)

    def continuous_command(self) -> bytes:
        return addr80_frame(self.address, 0x06, 0x03)

    def stop_command(self) -> bytes:
        return addr80_frame(self.address, 0x04, 0x02)

    def laser_command(self, on: bool) -> bytes:
        return addr80_frame(self.address, 0x06, 0x05, 1 if on else 0)
