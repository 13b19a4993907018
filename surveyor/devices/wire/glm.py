"""Bosch GLM / PLR "MT protocol": replies ``STATUS LEN DATA CRC8``, device requests ``C0 CMD LEN DATA CRC8``.

The reply's first byte is a bit field (``oberbichler/bosch-plr`` ``bosch_plr/device.py``,
``parse_frame``): bits 7–6 = 00 for a response; bit 5 "hand raised" (the device asks to talk),
bit 4 "not ready" (e.g. sensor not calibrated), bit 3 hardware error, bits 2–0 the communication
status (0 success, 1 timeout, 2 invalid mode / frame overflow, 3 checksum error, 4 unknown
command, 5 invalid access level, 6 invalid data). Frames whose bits 7–6 are 11 are requests; the
device sends one (command 0x55, "exchange data", 16 data bytes: mode, status, id uint16, result
float32 LE metres, two components) for each measurement once ``C0 55 02 01 00 1A`` has been
written — that is how the Bluetooth LE models (GLM 50-27 C, GLM 100-25 C) report over GATT
(``leofuehringer/lasercom`` ``bosch-glm50-27.py``: distance at bytes 7..10).
"""

from __future__ import annotations

import struct

from surveyor.devices.wire.base import Ack, DeviceFault, Event, RangefinderProtocol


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


GLM_COMM_STATUS = {
    0: "ok",
    1: "communication timeout",
    2: "invalid mode or frame overflow",
    3: "checksum error",
    4: "unknown command",
    5: "invalid access level",
    6: "invalid data",
    7: "reserved communication status",
}
"""Bits 2–0 of a reply's status byte."""
GLM_HAND_RAISED = 0x20
GLM_NOT_READY = 0x10
GLM_HARDWARE_ERROR = 0x08
_REQUEST = 0xC0
_EXCHANGE_DATA = 0x55
_EXCHANGE_LENGTH = 16


def describe_glm_status(status: int) -> str:
    """Every flag set in a reply's status byte, in words (``"ok"`` when none is)."""
    words = []
    if status & 0x07:
        words.append(GLM_COMM_STATUS[status & 0x07])
    if status & GLM_HARDWARE_ERROR:
        words.append("hardware error")
    if status & GLM_NOT_READY:
        words.append("device not ready (sensor not calibrated?)")
    if status & GLM_HAND_RAISED:
        words.append("device asks to talk (hand raised)")
    return ", ".join(words) or "ok"


class GlmProtocol(RangefinderProtocol):
    """Bosch GLM 50 C / 100 C over Bluetooth SPP (and the BLE models' exchange data, see the module).

    Replies ``STATUS LEN DATA CRC8``: a 4-byte reply to the measure request is uint32
    little-endian × 0.05 mm from the front edge of the device. A status with the communication
    bits, "hardware error" or "not ready" set is a :class:`DeviceFault` naming every flag; "hand
    raised" alone does not spoil the data. There is no continuous command (the serial
    rangefinder repeats the measure request instead).
    """

    name = "glm"
    title = "Bosch GLM 50 C / 100 C"
    default_baud = 9600  # irrelevant on SPP
    # Bits 7-6 are 00 in every reply and 11 in every device request (C0 for the long format).
    sync_bytes = bytes(range(0x40)) + bytes([_REQUEST])
    _MAX_LENGTH = 32

    def _parse_frame(self, data: bytes) -> tuple[int, Event | None]:
        header = 3 if data[0] == _REQUEST else 2
        if len(data) < header:
            return 0, None
        length = data[header - 1]
        if length > self._MAX_LENGTH:
            self.rejects.reject("bad length", f"GLM length {length}")
            return 1, None
        total = header + length + 1
        if len(data) < total:
            return 0, None
        frame = data[:total]
        if crc8_glm(frame[:-1]) != frame[-1]:
            self.rejects.reject("bad checksum", frame.hex(" "))
            return 1, None
        payload = frame[header:-1]
        if header == 3:
            if frame[1] == _EXCHANGE_DATA and length == _EXCHANGE_LENGTH:
                return total, self._exchange_data(payload)
            return total, Ack(f"device request 0x{frame[1]:02X}")
        status = frame[0]
        if status & (0x07 | GLM_HARDWARE_ERROR | GLM_NOT_READY):
            return total, DeviceFault(f"0x{status:02X}", describe_glm_status(status))
        if length == 4:
            (raw,) = struct.unpack("<L", payload)
            return total, self._distance(raw * 0.05e-3)
        if length == _EXCHANGE_LENGTH:  # the reply to the "exchange data" request itself
            return total, self._exchange_data(payload)
        return total, Ack(f"reply of {length} bytes ({describe_glm_status(status)})")

    def _exchange_data(self, payload: bytes) -> Event | None:
        """``mode, status, id (uint16), result (float32 LE, m), component 1, component 2``."""
        (result_m,) = struct.unpack("<f", payload[4:8])
        if result_m == 0.0:  # no measurement yet (the acknowledgement of the request)
            return Ack("exchange data")
        return self._distance(float(result_m))

    def measure_command(self) -> bytes:
        return glm_frame(_REQUEST, 0x40, 0x00)

    def laser_command(self, on: bool) -> bytes:
        return glm_frame(_REQUEST, 0x41 if on else 0x42, 0x00)

    @staticmethod
    def exchange_data_request() -> bytes:
        """``C0 55 02 01 00 1A``: ask the device to send each measurement as exchange data."""
        return glm_frame(_REQUEST, _EXCHANGE_DATA, 0x02, 0x01, 0x00)
