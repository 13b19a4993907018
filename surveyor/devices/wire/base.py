"""What every rangefinder parser shares: the events, the resync loop, the reject log.

Formats: ``shared/protocols/rangefinders.md``. Each protocol (one module per family in this
package) is a class with

* :meth:`RangefinderProtocol.feed` taking any chunk of received bytes (frames may be split across
  chunks or surrounded by garbage) and returning the complete events found so far:
  :class:`Measurement`, :class:`DeviceFault` (the device's own error code as a readable message)
  or :class:`Ack`. Garbage, truncated frames, bad checksums and absurd values are counted in
  ``rejects`` by reason and skipped; ``feed`` never raises anything but :class:`ProtocolError`
  (and in practice never raises).
* command builders (``measure_command`` …) for the host → device direction.

The binary parsers scan for a sync byte, check the length and the checksum, and on failure drop
just that sync byte and scan again, so a real frame that starts inside a broken one is still
found. The ASCII parsers (:class:`AsciiProtocol`) search the buffer for complete tokens.
"""

from __future__ import annotations

import math
import re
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
    sync_bytes: bytes = b""
    """Bytes that may start a frame (the resync loop scans for them)."""
    max_buffer: ClassVar[int] = 512

    def __init__(self, max_range_m: float = 250.0) -> None:
        if not math.isfinite(max_range_m) or max_range_m <= 0.0:
            raise ProtocolError(f"max_range_m must be a positive number of metres, not {max_range_m!r}")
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


class AddressedProtocol(RangefinderProtocol):
    """A protocol whose frames carry a module address (``address=`` in the URL)."""

    default_address: ClassVar[int] = 0

    def __init__(self, max_range_m: float = 250.0, address: int | None = None) -> None:
        super().__init__(max_range_m)
        self.address = self.default_address if address is None else address
        if not 0 <= self.address <= 0xFF:
            raise ProtocolError(f"address must be 0..255, not {self.address}")


def _first_of(buffer: bytes | bytearray, candidates: bytes) -> int:
    positions = [i for i in (buffer.find(bytes([c])) for c in candidates) if i >= 0]
    return min(positions) if positions else -1



class AsciiProtocol(RangefinderProtocol):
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
