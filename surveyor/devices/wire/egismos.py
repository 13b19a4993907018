"""Egismos laser module v2 (cave-survey "SAP" builds): ``AA ADDR CMD DATA CS A8``.

``CS = (ADDR + CMD + sum(DATA)) & 0x7F``; distances are ASCII millimetres; set commands
(laser on/off, stop, buzzer, address) answer one data byte, ``01`` on success — anything else
(``00``) is a failure, as ``furbrain/CircuitPython_laser_egismos`` ``laser_egismos.py``
(``_send_command_and_raise_on_failure``) treats it.
"""

from __future__ import annotations

from surveyor.devices.wire.base import Ack, AddressedProtocol, DeviceFault, Event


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
_EGISMOS_SET = {0x41: "set address", 0x42: "laser on", 0x43: "laser off", 0x46: "stop", 0x47: "buzzer"}


class EgismosProtocol(AddressedProtocol):
    """Egismos laser module v2: ``AA ADDR CMD DATA CS A8``; distances are ASCII millimetres."""

    name = "egismos"
    title = "Egismos v2"
    default_baud = 9600
    supports_continuous = True
    sync_bytes = b"\xaa"
    _MAX_LENGTH = 24
    default_address = 0x01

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
            if payload[:1] == b"\x01":
                return len(frame), Ack(_EGISMOS_SET[command])
            # The module refused the command (data byte 00): an error, never a success.
            refused = f"command refused: {_EGISMOS_SET[command]}"
            return len(frame), DeviceFault(payload.hex() or "none", refused)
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
