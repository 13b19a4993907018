"""Readers of recorded phone logs: Sensor Logger (CSV folder, zip, JSON) and phyphox (CSV, zip).

Pure functions from files to :class:`PhoneLog` (times in seconds on the log's clock, Android
axes, m/s² with gravity, µT). Columns are found **by name**, never by position.

* **Sensor Logger** (``tszheichoi/awesome-sensor-logger`` ``README.md``, ``UNITS.md``,
  ``CROSSPLATFORM.md``): one ``Name.csv`` per sensor with ``time,seconds_elapsed,z,y,x``
  (``time`` in epoch nanoseconds), ``Metadata.csv`` with ``platform`` (iOS/Android) and, since
  1.29, ``standardisation``. Gravity for tilt: ``TotalAcceleration.csv`` (Android, raw with
  gravity), ``Gravity.csv``, or on iOS ``AccelerometerUncalibrated.csv`` (in g unless
  standardised). ``Accelerometer.csv`` is *without* gravity on both platforms and never used.
  iOS without "Standardise Units & Frames" reports acceleration and gravity with the opposite
  sign on all axes: they are negated here. The JSON export is one array of records
  ``{"sensor": "Gravity", "time": "…", "z": "…", …}`` (strings).
* **phyphox** (``phyphox/phyphox-android`` ``DataExport.java``): one CSV per export set, header
  names quoted, five CSV flavours — separator ``,`` ``\\t`` ``;`` with a decimal point, or ``\\t``
  ``;`` with a **decimal comma** — numbers as ``0.000000000E0``, missing cells ``NaN``; the zip
  export holds ``<set>.csv`` files plus ``meta/device.csv`` and ``meta/time.csv``. Android names
  its columns ``"Acceleration x (m/s^2)"``, iOS ``"X (m/s^2)"`` / ``"X (µT)"``: the axis and the
  unit decide.
"""

from __future__ import annotations

import csv
import json
import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from surveyor.errors import UserInputError
from surveyor.geometry.attitude import STANDARD_GRAVITY

MAX_LOG_BYTES = 512 << 20
"""Larger files are refused rather than read into memory."""
PLATFORMS = ("android", "ios")
"""``android`` = Android axes (Android, or iOS with "Standardise Units & Frames"); ``ios`` = raw iOS."""

# Sensor Logger files that carry gravity, in order of preference; (platforms where it does).
_SENSOR_LOGGER_GRAVITY = (
    ("totalacceleration", ("android",)),
    ("gravity", ("android", "ios")),
    ("accelerometeruncalibrated", ("ios",)),
)
_TRUE = {"true", "1", "yes", "on", "enabled"}
_UNIT_ACC = re.compile(r"\(m/s\^?2\)|\(m/s²\)", re.IGNORECASE)
_UNIT_MAG = re.compile(r"\((?:µ|μ|u)T\)", re.IGNORECASE)
_AXIS_NAME = {
    "acc": re.compile(r"^(?:acceleration\s+)?([xyz])\b", re.IGNORECASE),
    "mag": re.compile(r"^(?:magnetic\s+field\s+)?([xyz])\b", re.IGNORECASE),
}


@dataclass
class Table:
    """One CSV (or one JSON sensor's records): header names and rows of strings."""

    name: str
    header: list[str]
    rows: list[list[str]]
    decimal_comma: bool = False


@dataclass
class Series:
    """Samples of one sensor: times (s, the log's clock) and xyz in Android axes."""

    t: list[float] = field(default_factory=list)
    xyz: list[tuple[float, float, float]] = field(default_factory=list)
    bad_rows: int = 0


@dataclass
class PressureSeries:
    """Barometer samples: times (s, the log's clock) and pressure (hPa)."""

    t: list[float] = field(default_factory=list)
    hpa: list[float] = field(default_factory=list)
    bad_rows: int = 0
    source: str = ""
    """The table it came from, e.g. ``"Barometer.csv"`` (empty: the log has no barometer)."""


@dataclass
class PhoneLog:
    """What a log holds: the accelerometer-with-gravity and magnetometer series and where they came from."""

    format: str
    acc: Series
    mag: Series
    platform: str
    platform_source: str
    """Why that platform: ``"platform=ios"``, ``"Metadata.csv"``, ``"default"`` …"""
    pressure: PressureSeries = field(default_factory=PressureSeries)
    """The barometer, when the log recorded it (Sensor Logger ``Barometer``, phyphox ``Pressure (hPa)``)."""


# --- tables ----------------------------------------------------------------------------------


def _decode(data: bytes, where: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise UserInputError(f"{where}: not a text file (not UTF-8)") from None


def parse_csv(text: str, name: str) -> Table:
    """A phone CSV: the separator from the header line; decimal commas when it is not ``,``."""
    lines = text.splitlines()
    first = lines[0] if lines else ""
    delimiter = max(",;\t", key=first.count)
    rows = list(csv.reader(lines, delimiter=delimiter))
    if not rows:
        raise UserInputError(f"{name}: empty file")
    body = rows[1:]
    decimal_comma = delimiter != "," and any("," in cell for row in body[:20] for cell in row)
    return Table(name, [h.strip() for h in rows[0]], body, decimal_comma)


def read_csv_file(path: Path) -> Table:
    try:
        if path.stat().st_size > MAX_LOG_BYTES:
            raise UserInputError(f"{path}: larger than {MAX_LOG_BYTES >> 20} MB")
        data = path.read_bytes()
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None
    return parse_csv(_decode(data, str(path)), path.name)


def read_zip(path: Path) -> dict[str, Table]:
    """Every ``*.csv`` member of an export zip, by lower-case base name (``meta/`` kept apart)."""
    tables: dict[str, Table] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                if info.is_dir() or not info.filename.lower().endswith(".csv"):
                    continue
                if info.file_size > MAX_LOG_BYTES:
                    raise UserInputError(f"{path}: {info.filename} is larger than {MAX_LOG_BYTES >> 20} MB")
                where = f"{path}:{info.filename}"
                base = info.filename.rsplit("/", 1)[-1]
                key = ("meta/" if info.filename.lower().startswith("meta/") else "") + base.lower()
                tables[key] = parse_csv(_decode(archive.read(info), where), base)
    except (zipfile.BadZipFile, OSError) as error:
        raise UserInputError(f"{path}: not a readable zip export ({error})") from None
    return tables


def read_sensor_logger_json(path: Path) -> dict[str, Table]:
    """Sensor Logger's JSON export (an array of records) as one table per sensor."""
    try:
        if path.stat().st_size > MAX_LOG_BYTES:
            raise UserInputError(f"{path}: larger than {MAX_LOG_BYTES >> 20} MB")
        records = json.loads(_decode(path.read_bytes(), str(path)))
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None
    except ValueError as error:
        raise UserInputError(f"{path}: not JSON ({error})") from None
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise UserInputError(f"{path}: not a Sensor Logger JSON export (expected an array of records)")
    tables: dict[str, Table] = {}
    for record in records:
        sensor = str(record.get("sensor", ""))
        columns = [key for key in record if key != "sensor"]
        table = tables.setdefault(sensor.lower() + ".csv", Table(sensor + ".json", columns, []))
        table.rows.append([str(record.get(column, "")) for column in table.header])
    return tables


# --- numbers ---------------------------------------------------------------------------------


def _number(cell: str, decimal_comma: bool) -> float:
    value = float(cell.strip().replace(",", ".") if decimal_comma else cell)
    if not math.isfinite(value):
        raise ValueError("not finite")
    return value


def _add_rows(series: Series, table: Table, columns: dict[str, int], scale_t: float, scale: float) -> None:
    for row in table.rows:
        try:
            t = _number(row[columns["t"]], table.decimal_comma) * scale_t
            xyz = tuple(_number(row[columns[axis]], table.decimal_comma) * scale for axis in "xyz")
        except (ValueError, IndexError):
            series.bad_rows += 1
            continue
        series.t.append(t)
        series.xyz.append(xyz)  # type: ignore[arg-type]  # three values by construction


# --- Sensor Logger ---------------------------------------------------------------------------


def sensor_logger_platform(tables: dict[str, Table], override: str | None) -> tuple[str, str]:
    """``(platform, why)`` from ``platform=`` or ``Metadata.csv`` (iOS raw unless standardised)."""
    if override is not None:
        return override, f"platform={override}"
    meta = tables.get("metadata.csv")
    if meta is None or not meta.rows:
        return "android", "no Metadata.csv (assumed Android axes)"
    values = dict(zip((h.lower() for h in meta.header), meta.rows[0], strict=False))
    platform = values.get("platform", "").strip().lower()
    if platform not in PLATFORMS:
        return "android", f"Metadata.csv platform {platform or 'missing'!r} (assumed Android axes)"
    if platform == "ios" and values.get("standardisation", "").strip().lower() in _TRUE:
        return "android", "Metadata.csv: iOS with Standardise Units & Frames on"
    if platform == "ios":
        return "ios", "Metadata.csv: iOS, Standardise Units & Frames off"
    return "android", "Metadata.csv: Android"


def _sensor_logger_columns(table: Table) -> dict[str, int] | None:
    names = {h.lower(): i for i, h in enumerate(table.header)}
    if {"time", "x", "y", "z"} <= names.keys():
        return {"t": names["time"], "x": names["x"], "y": names["y"], "z": names["z"]}
    return None


def read_sensor_logger(tables: dict[str, Table], where: str, override: str | None) -> PhoneLog | None:
    """The log in Sensor Logger's per-sensor tables, or None when they are not Sensor Logger's."""
    mag_table = tables.get("magnetometer.csv")
    if mag_table is None or _sensor_logger_columns(mag_table) is None:
        return None
    platform, why = sensor_logger_platform(tables, override)
    choice = next(
        (tables[name + ".csv"] for name, platforms in _SENSOR_LOGGER_GRAVITY
         if platform in platforms and name + ".csv" in tables),
        None,
    )
    if choice is None:
        present = ", ".join(sorted(t.name for t in tables.values())) or "nothing"
        raise UserInputError(
            f"{where}: no accelerometer with gravity (found {present}); record Gravity (or TotalAcceleration "
            "on Android) in Sensor Logger — Accelerometer.csv is without gravity"
        )
    acc_columns = _sensor_logger_columns(choice)
    if acc_columns is None:
        raise UserInputError(f"{where}: {choice.name} lacks time,x,y,z columns")
    raw_ios = platform == "ios"
    # Raw iOS: every acceleration is negated; the uncalibrated accelerometer is in g (UNITS.md).
    sign = -1.0 if raw_ios else 1.0
    in_g = raw_ios and choice.name.lower().startswith("accelerometeruncalibrated")
    unit = STANDARD_GRAVITY if in_g else 1.0
    acc, mag = Series(), Series()
    _add_rows(acc, choice, acc_columns, 1e-9, sign * unit)
    _add_rows(mag, mag_table, _sensor_logger_columns(mag_table) or {}, 1e-9, 1.0)
    return PhoneLog(f"Sensor Logger ({choice.name} + {mag_table.name})", acc, mag, platform, why,
                    read_pressure(tables))


# --- phyphox ---------------------------------------------------------------------------------


def phyphox_columns(header: list[str], kind: str) -> dict[str, int] | None:
    """Time and x/y/z columns of one sensor: the axis from the name, the sensor from the unit.

    The time column of an axis is the nearest ``Time`` column before it (an export set with two
    sensors has a time column for each).
    """
    unit = _UNIT_ACC if kind == "acc" else _UNIT_MAG
    other = _UNIT_MAG if kind == "acc" else _UNIT_ACC
    columns: dict[str, int] = {}
    last_time = None
    for i, name in enumerate(header):
        if name.lower().startswith("time"):
            last_time = i
            continue
        match = _AXIS_NAME[kind].match(name)
        named = bool(re.match(r"^(acceleration|magnetic)", name, re.IGNORECASE))
        if not match or other.search(name) or not (unit.search(name) or named):
            continue
        if kind == "acc" and re.match(r"^(linear|magnetic)", name, re.IGNORECASE):
            continue
        if match.group(1).lower() not in columns and last_time is not None:
            columns[match.group(1).lower()] = i
            columns.setdefault("t", last_time)
    return columns if len(columns) == 4 else None


def read_phyphox(tables: dict[str, Table], where: str) -> PhoneLog | None:
    """The log in phyphox export tables (accelerometer with g and magnetometer), or None."""
    found: dict[str, tuple[Table, dict[str, int]]] = {}
    for key, table in tables.items():
        if key.startswith("meta/"):
            continue
        for kind in ("acc", "mag"):
            columns = phyphox_columns(table.header, kind)
            if columns is not None and kind not in found:
                found[kind] = (table, columns)
    if not found:
        return None
    missing = {"acc": "accelerometer (with g)", "mag": "magnetometer"}
    lacking = [missing[k] for k in missing if k not in found]
    if lacking:
        raise UserInputError(
            f"{where}: phyphox export without {' and '.join(lacking)}; export both "
            "(resources/surveyor.phyphox records both)"
        )
    acc, mag = Series(), Series()
    _add_rows(acc, *found["acc"], 1.0, 1.0)
    _add_rows(mag, *found["mag"], 1.0, 1.0)
    comma = " (decimal comma)" if found["acc"][0].decimal_comma else ""
    return PhoneLog(f"phyphox{comma}", acc, mag, "android", "phyphox uses Android axes on both platforms",
                    read_pressure(tables))


# --- barometer -------------------------------------------------------------------------------

_UNIT_HPA = re.compile(r"\((?:hPa|mbar)\)", re.IGNORECASE)


def _pressure_columns(table: Table) -> tuple[int, int, float] | None:
    """``(time column, pressure column, seconds per time unit)`` of a barometer table, or None.

    Sensor Logger ``Barometer.csv``: ``time`` (epoch ns) and ``pressure`` (hPa = mbar, UNITS.md);
    phyphox: ``"Pressure (hPa)"`` with the nearest ``"Time (s)"`` column before it
    (``pressure.phyphox``'s export set).
    """
    names = [h.lower() for h in table.header]
    if "time" in names and "pressure" in names:
        return names.index("time"), names.index("pressure"), 1e-9
    last_time = None
    for i, name in enumerate(table.header):
        if name.lower().startswith("time"):
            last_time = i
        elif name.lower().startswith("pressure") and _UNIT_HPA.search(name) and last_time is not None:
            return last_time, i, 1.0
    return None


def read_pressure(tables: dict[str, Table]) -> PressureSeries:
    """The barometer series of an export's tables (empty when none has one; rows that are not
    numbers are counted in ``bad_rows``). Sensor Logger's ``Barometer.csv`` is preferred; the Apple
    Watch's ``WatchBarometer`` (kPa unless standardised) is not read."""
    ordered = sorted(tables.items(), key=lambda item: item[0] != "barometer.csv")
    for key, table in ordered:
        if key.startswith("meta/") or key.startswith("watch"):
            continue
        columns = _pressure_columns(table)
        if columns is None:
            continue
        t_col, p_col, scale_t = columns
        series = PressureSeries(source=table.name)
        for row in table.rows:
            try:
                t = _number(row[t_col], table.decimal_comma) * scale_t
                p = _number(row[p_col], table.decimal_comma)
            except (ValueError, IndexError):
                series.bad_rows += 1
                continue
            series.t.append(t)
            series.hpa.append(p)
        return series
    return PressureSeries()
