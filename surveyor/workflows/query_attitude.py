"""The query phone's attitude from a recorded phone log, at the moment each photo was taken.

A photo's moment is its EXIF ``DateTimeOriginal`` (+ ``SubSecTimeOriginal``) in local time, made
absolute by ``OffsetTimeOriginal`` (EXIF 2.31) or by the ``utc_offset`` the user gives; the log
is read by :mod:`surveyor.devices` (Sensor Logger and phyphox exports, the same readers as the
``file:`` phone device) and the attitude at that moment is its e-compass estimate
(:meth:`PhoneSourceBase.attitude_at`). Only logs with absolute times (Sensor Logger's epoch
nanoseconds) can be aligned; a log that does not cover a photo's moment is refused by name.
The same alignment gives the query's barometer reading (:func:`pressures_from_phone_log`), which
restricts retrieval to its floor (:mod:`surveyor.workflows.floors`).
"""

from __future__ import annotations

import datetime as dt
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from surveyor.devices.base import DeviceError, RejectLog
from surveyor.devices.phone_file import PhoneLogFile, load_tables
from surveyor.devices.phone_logs import read_pressure
from surveyor.devices.phone_pressure import PressureBuffer
from surveyor.errors import UserInputError

_DATETIME_ORIGINAL, _SUBSEC_ORIGINAL, _OFFSET_ORIGINAL, _EXIF_IFD = 0x9003, 0x9291, 0x9011, 0x8769
_OFFSET = re.compile(r"^([+-])(\d{2}):(\d{2})$")


def _ascii_tags(tiff: bytes, wanted: set[int]) -> dict[int, str]:
    """ASCII values of ``wanted`` tags of IFD0 and the EXIF sub-IFD of a TIFF block (EXIF's layout)."""
    order = {b"II": "little", b"MM": "big"}.get(tiff[:2])
    if order is None or len(tiff) < 8:
        return {}

    def number(offset: int, size: int) -> int:
        if offset + size > len(tiff):
            raise ValueError("EXIF block truncated")
        return int.from_bytes(tiff[offset:offset + size], order)  # type: ignore[arg-type]

    found: dict[int, str] = {}
    pending, seen = [number(4, 4)], set()
    while pending:
        ifd = pending.pop()
        if ifd in seen or ifd == 0:
            continue
        seen.add(ifd)
        for k in range(number(ifd, 2)):
            entry = ifd + 2 + 12 * k
            tag, kind, count = number(entry, 2), number(entry + 2, 2), number(entry + 4, 4)
            if tag == _EXIF_IFD:
                pending.append(number(entry + 8, 4))
            elif tag in wanted and kind == 2:  # ASCII, NUL-terminated; inline when it fits 4 bytes
                start = entry + 8 if count <= 4 else number(entry + 8, 4)
                found[tag] = tiff[start:start + count].split(b"\0")[0].decode("ascii", "replace").strip()
    return found


def exif_tags(data: bytes, wanted: set[int]) -> dict[int, str]:
    """The ``wanted`` ASCII EXIF tags of a JPEG file's bytes (``{}`` without an EXIF block)."""
    if data[:2] != b"\xff\xd8":
        return {}
    i = 2
    while i + 4 <= len(data) and data[i] == 0xFF:
        marker, length = data[i + 1], int.from_bytes(data[i + 2:i + 4], "big")
        if marker == 0xE1 and data[i + 4:i + 10] == b"Exif\0\0":
            try:
                return _ascii_tags(data[i + 10:i + 2 + length], wanted)
            except ValueError:
                return {}
        if marker == 0xDA:  # start of scan: no more metadata segments
            break
        i += 2 + length
    return {}


def parse_utc_offset(text: str) -> dt.timezone:
    """``"+02:00"`` / ``"-05:30"`` as a timezone, or one clear error."""
    match = _OFFSET.match(text.strip())
    if not match or int(match[2]) > 14 or int(match[3]) >= 60:
        raise UserInputError(f"UTC offset must look like +02:00 or -05:30, got {text!r}")
    sign = 1 if match[1] == "+" else -1
    return dt.timezone(sign * dt.timedelta(hours=int(match[2]), minutes=int(match[3])))


def photo_time(path: Path, utc_offset: str | None = None) -> float:
    """The moment ``path`` was taken, as POSIX seconds (UTC), from its EXIF time.

    ``utc_offset`` (``"+02:00"``) is used when the photo has no ``OffsetTimeOriginal``; the
    photo's own offset wins when it has one.
    """
    tags = exif_tags(Path(path).read_bytes(), {_DATETIME_ORIGINAL, _SUBSEC_ORIGINAL, _OFFSET_ORIGINAL})
    stamp = tags.get(_DATETIME_ORIGINAL)
    if not stamp:
        raise UserInputError(f"{path.name}: no EXIF DateTimeOriginal, so it cannot be matched to the phone "
                             f"log; give its attitude with --attitude CSV")
    try:
        local = dt.datetime.strptime(stamp, "%Y:%m:%d %H:%M:%S")
    except ValueError:
        raise UserInputError(f"{path.name}: EXIF DateTimeOriginal {stamp!r} is not a date and time") from None
    zone_text = tags.get(_OFFSET_ORIGINAL) or utc_offset
    if zone_text is None:
        raise UserInputError(f"{path.name}: EXIF has no OffsetTimeOriginal (time zone); give --utc-offset "
                             f"+HH:MM for the camera's clock")
    subsec = tags.get(_SUBSEC_ORIGINAL, "")
    fraction = float(f"0.{subsec}") if subsec.isdigit() else 0.0
    return local.replace(tzinfo=parse_utc_offset(zone_text)).timestamp() + fraction


def attitudes_from_phone_log(photos: Sequence[Path], log: Path, *, utc_offset: str | None = None,
                             window_s: float = 0.6) -> dict[str, np.ndarray]:
    """Photo file name → camera ``R_wc`` (3, 3) from the phone log at the photo's EXIF moment.

    Raises
    ------
    UserInputError
        A photo without a usable EXIF time, a log that is not a phone log, or a moment the log
        does not cover (with the log's time span, so a clock or time-zone error is visible).
    """
    source = PhoneLogFile(f"file:{log}", Path(log))
    out = {}
    for path in photos:
        t = photo_time(Path(path), utc_offset)
        try:
            out[Path(path).name] = source.attitude_at(t, window_s).R_wc
        except DeviceError as error:
            logged = source.samples(-math.inf)
            start, stop = (logged[0].t, logged[-1].t) if logged else (math.nan, math.nan)
            raise UserInputError(
                f"{Path(path).name}: the phone log {Path(log).name} has no attitude at the photo's time "
                f"{dt.datetime.fromtimestamp(t, dt.UTC):%Y-%m-%d %H:%M:%S} UTC ({error}); the log covers "
                f"{_utc(start)} to {_utc(stop)} — check the camera's clock and --utc-offset") from None
    return out


def _utc(t: float) -> str:
    return f"{dt.datetime.fromtimestamp(t, dt.UTC):%Y-%m-%d %H:%M:%S} UTC" if math.isfinite(t) else "nothing"


def pressures_from_phone_log(photos: Sequence[Path], log: Path, *, utc_offset: str | None = None,
                             window_s: float = 2.0) -> dict[str, tuple[float, float]]:
    """Photo file name → ``(pressure hPa, POSIX time)`` from the log's barometer at the photo's moment.

    The log may hold the barometer alone (Sensor Logger ``Barometer.csv``, phyphox ``Pressure
    (hPa)``): only its times must be absolute (Sensor Logger's epoch nanoseconds). The reading is
    the median of the samples within ``window_s / 2`` of the moment.

    Raises
    ------
    UserInputError
        No barometer in the log, or a photo's moment it does not cover (with the log's span).
    """
    path = Path(log)
    if not path.exists():
        raise UserInputError(f"{path}: no such file or folder")
    series = read_pressure(load_tables(path))
    buffer = PressureBuffer(RejectLog())
    for t, hpa in zip(series.t, series.hpa, strict=True):
        buffer.add(t, hpa)
    if not len(buffer):
        raise UserInputError(f"{path.name}: no barometer in this phone log (record Barometer in Sensor "
                             "Logger, or use resources/surveyor-barometer.phyphox in phyphox)")
    logged = buffer.samples(-math.inf)
    out = {}
    for photo in photos:
        t = photo_time(Path(photo), utc_offset)
        try:
            out[Path(photo).name] = (buffer.at(t, window_s), t)
        except DeviceError as error:
            raise UserInputError(
                f"{Path(photo).name}: the phone log {path.name} has no pressure at the photo's time "
                f"{_utc(t)} ({error}); its barometer covers {_utc(logged[0].t)} to {_utc(logged[-1].t)}"
                " — check the camera's clock and --utc-offset") from None
    return out
