"""Single-letter ASCII modules ("B605B"/FDJZ type): ``D``/``M``/``F`` measure, ``O``/``C`` laser, ``S``.

The vendor's pages (https://wf-fdjz.com/show-105-94-1.html and the B605B quick start,
https://www.scribd.com/document/436483867/605B-Quick-Start) give the replies as ``,OK!`` at
power-up, ``,OK`` / ``, OK`` (and ``, OK!``) after ``O``/``C``, ``18.0’C, 2.7V`` (a typographic
apostrophe) after ``S``, ``12.345m, 0079`` or `` 2.345m,0079`` after ``D``, and ``:Er08!`` on a
failed measurement. The module echoes the command byte first.
"""

from __future__ import annotations

import re

from surveyor.devices.base import ProtocolError
from surveyor.devices.wire.base import Ack, AsciiProtocol, DeviceFault, Event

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


# The degree mark before "C" in the status reply: the vendor's pages print a typographic
# apostrophe (U+2019, UTF-8 E2 80 99); modules differ, so also ASCII ', cp1252 0x92, ´ and °.
_DEGREE = rb"(?:'|\xe2\x80\x99|\x92|\xc2?\xb4|\xc2?\xb0)"


class LetterProtocol(AsciiProtocol):
    """Single-letter modules (B605B/FDJZ type): ``D`` → ``D:12.345m,0079`` or ``D:Er08!``.

    The quality figure is 4 digits (smaller = better). There is no continuous command: the
    serial rangefinder repeats ``D`` instead. ``S`` (the idle probe) answers the status line, so
    a module that answers it is alive.
    """

    name = "letter"
    title = "single-letter ASCII (D/M/F/O/C/S)"
    default_baud = 9600
    _noise_free = b" \r\n:!DMFOCS"
    _patterns = [  # noqa: RUF012 - class constant
        (re.compile(rb"(-?\d*\.\d+)m,\s*(\d{4}|\d{1,3}(?=\D))"), "distance"),
        (re.compile(rb"Er(\d{1,3})(?=\D)"), "error"),
        # ",OK!" at power-up, ",OK" / ", OK" after O and C (the "!" may follow: noise-free).
        (re.compile(rb",\s?OK"), "ok"),
        (re.compile(rb"(-?\d+(?:\.\d+)?)" + _DEGREE + rb"C,\s*(\d+(?:\.\d+)?)V"), "status"),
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
