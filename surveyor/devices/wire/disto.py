"""Legacy Leica DISTO over Bluetooth SPP (D8, D3a BT, D330i; DISTO OEM / DLS modules): GSI-8 words.

``g`` → ``31..00+00001234 51....+0000+000`` (1 mm units) or ``31..06+xxxxxxxx 51....+00000000``
(1/10 mm, DLS reference manual p. 28); errors ``@Ezzz``. Sources:
``MSander68/Leica-DISTO-SPP-Bluetooth-2.1`` ``Protocol.md`` (``shared/protocols/rangefinders.md`` §6).
"""

from __future__ import annotations

import re

from surveyor.devices.wire.base import Ack, AsciiProtocol, DeviceFault, Event

# GSI unit digit → metres per last digit (feet variants converted).
_GSI_UNITS = {"0": 1e-3, "1": 0.3048e-3, "6": 1e-4, "7": 0.3048e-4, "8": 1e-5}
DISTO_ERRORS = {"203": "invalid command or state", "204": "calculation error", "220": "communication error"}


class DistoProtocol(AsciiProtocol):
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
