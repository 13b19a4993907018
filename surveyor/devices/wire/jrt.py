"""Chengdu JRT "0xAA register" modules (U81B, BA9D, M01/M703 class; IADIY LRF60M3PS).

Frame ``AA ADDR REG_hi REG_lo [CNT_hi CNT_lo PAYLOAD] CS``; ``CS`` = sum of the bytes after the
head & 0xFF; a reply headed ``EE`` is an error reply. Sources: ``MAUI65/jrt-green-laser``
``laser_commands.py`` / ``laser_serial.py``, ``cmsedore/jrt-laser-distance-sensor``
``jrtserial.py`` (see ``shared/protocols/rangefinders.md`` §1).
"""

from __future__ import annotations

from surveyor.devices.wire.base import Ack, AddressedProtocol, DeviceFault, Event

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


class JrtProtocol(AddressedProtocol):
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
    default_address = 0x00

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
