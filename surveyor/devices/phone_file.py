"""Recorded phone logs: Sensor Logger and phyphox CSV exports (``file:LOG.csv`` or ``file:DIR``).

Columns are found **by name**, never by position: Sensor Logger writes ``time,seconds_elapsed,z,y,x``
(note the order) with ``time`` in UTC epoch nanoseconds; phyphox writes ``"Time (s)",
"Acceleration x (m/s^2)", …`` / ``"Magnetic field x (µT)", …`` with seconds since the start.
A log of one sensor is read together with its siblings in the same folder (Sensor Logger: one
file per sensor; phyphox: one file per export set). For tilt the accelerometer must include
gravity: Sensor Logger's ``TotalAcceleration.csv`` or ``Gravity.csv`` are preferred to
``Accelerometer.csv`` (which on Android is without gravity).

Sample times are the log's own (s); :meth:`attitude_at` takes times on that clock.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

from surveyor.devices.base import Clock, DeviceState
from surveyor.devices.phone import PHONE_PARAMS, PhoneSourceBase, phone_options
from surveyor.devices.registry import DeviceURL
from surveyor.errors import UserInputError

# Preference order of Sensor Logger accelerometer files (the first present wins).
_SENSOR_LOGGER_ACC = ("TotalAcceleration.csv", "Gravity.csv", "Accelerometer.csv")
_PHYPHOX_AXIS = {
    "acc": re.compile(r"^acceleration ([xyz])\b", re.IGNORECASE),
    "mag": re.compile(r"^magnetic field ([xyz])\b", re.IGNORECASE),
}


def _read_table(path: Path) -> tuple[list[str], list[list[str]]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as error:
        raise UserInputError(f"{path}: cannot read ({error})") from None
    first = text.splitlines()[0] if text else ""
    delimiter = max(",;\t", key=first.count)
    rows = list(csv.reader(text.splitlines(), delimiter=delimiter))
    if not rows:
        raise UserInputError(f"{path}: empty file")
    return [h.strip() for h in rows[0]], rows[1:]


def _columns_sensor_logger(header: list[str]) -> dict[str, int] | None:
    names = {h.lower(): i for i, h in enumerate(header)}
    if {"time", "x", "y", "z"} <= names.keys():
        return {"t": names["time"], "x": names["x"], "y": names["y"], "z": names["z"]}
    return None


def _columns_phyphox(header: list[str], kind: str) -> dict[str, int] | None:
    columns: dict[str, int] = {}
    for i, name in enumerate(header):
        if "t" not in columns and name.lower().startswith("time"):
            columns["t"] = i
        match = _PHYPHOX_AXIS[kind].match(name)
        if match:
            columns[match.group(1).lower()] = i
    return columns if len(columns) == 4 else None


class PhoneLogFile(PhoneSourceBase):
    """A phone log loaded into memory; always ``ready`` once loaded (nothing to lose)."""

    def __init__(self, url: str, path: Path, clock: Clock | None = None, **options) -> None:
        super().__init__(url, clock, buffer_s=float("inf"), **options)
        self.path = path
        self.format = ""
        if not path.exists():
            raise UserInputError(f"{path}: no such file or folder")
        files = sorted(path.glob("*.csv")) if path.is_dir() else [path]
        siblings = sorted(path.parent.glob("*.csv")) if path.is_file() else files
        loaded = self._load_sensor_logger(siblings) or self._load_phyphox(siblings)
        if not loaded:
            raise UserInputError(
                f"{path}: not a Sensor Logger or phyphox CSV export with accelerometer and magnetometer "
                f"(looked at {', '.join(f.name for f in files) or 'no CSV files'})"
            )
        self._set_status(DeviceState.READY, f"{self.format} log, {self.accepted} samples")

    def _add_rows(self, kind: str, rows: list[list[str]], columns: dict[str, int], scale_t: float) -> int:
        count = 0
        for row in rows:
            try:
                t = float(row[columns["t"]]) * scale_t
                xyz = (float(row[columns["x"]]), float(row[columns["y"]]), float(row[columns["z"]]))
            except (ValueError, IndexError):
                self.rejects.reject("bad row", ",".join(row)[:60])
                continue
            count += self._add_sample(kind, t, xyz)
        return count

    def _load_sensor_logger(self, files: list[Path]) -> bool:
        by_name = {f.name.lower(): f for f in files}
        acc = next((by_name[n.lower()] for n in _SENSOR_LOGGER_ACC if n.lower() in by_name), None)
        mag = by_name.get("magnetometer.csv")
        if acc is None or mag is None:
            return False
        for kind, path in (("acc", acc), ("mag", mag)):
            header, rows = _read_table(path)
            columns = _columns_sensor_logger(header)
            if columns is None:
                return False
            self._add_rows(kind, rows, columns, 1e-9)  # epoch nanoseconds → s
        self.format = f"Sensor Logger ({acc.name} + {mag.name})"
        return True

    def _load_phyphox(self, files: list[Path]) -> bool:
        found: dict[str, tuple[list[list[str]], dict[str, int]]] = {}
        for path in files:
            header, rows = _read_table(path)
            for kind in ("acc", "mag"):
                columns = _columns_phyphox(header, kind)
                if columns is not None and kind not in found:
                    found[kind] = (rows, columns)
        if set(found) != {"acc", "mag"}:
            return False
        for kind, (rows, columns) in found.items():
            self._add_rows(kind, rows, columns, 1.0)
        self.format = "phyphox"
        return True


def open_phone_file(url: DeviceURL, clock: Clock | None = None, **context) -> PhoneLogFile:
    """Factory for ``file:LOG.csv`` / ``file:EXPORT_DIR``."""
    url.check_params(PHONE_PARAMS)
    if not url.target:
        raise UserInputError(f"{url.text}: no file given, e.g. file:recording/Magnetometer.csv")
    return PhoneLogFile(url.text, Path(url.target).expanduser(), clock, **phone_options(url, context))
