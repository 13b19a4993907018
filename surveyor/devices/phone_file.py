"""Recorded phone logs as a phone source: ``file:LOG.csv|EXPORT_DIR|EXPORT.zip|LOG.json``.

The formats are read by :mod:`.phone_logs` (Sensor Logger CSV/zip/JSON, phyphox CSV/zip). A
file given alone is read with its siblings only when it is one sensor of a Sensor Logger
recording; unreadable siblings are skipped, so every message names the file the user gave or
the one that is missing. ``platform=android|ios`` overrides Sensor Logger's ``Metadata.csv``
(``ios`` = raw iOS axes, "Standardise Units & Frames" off).

**Attitude sanity at import:** a log whose gravity says the camera would be upside down (more
than :data:`UPSIDE_DOWN_DEG` from upright for the declared mount) is refused with the likely
cause — a raw iOS log read as Android (or the reverse), or the wrong ``mount=`` — never imported
upside down.

Sample times are the log's own (s); :meth:`attitude_at` takes times on that clock. A log with a
barometer (Sensor Logger ``Barometer.csv``, phyphox ``Pressure (hPa)``) also gives
:meth:`PhoneLogFile.pressure_at` and ``"pressure"`` samples (hPa).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from surveyor.devices.base import Clock, DeviceState
from surveyor.devices.phone import (
    PHONE_PARAMS,
    UPSIDE_DOWN_DEG,
    PhoneSourceBase,
    phone_options,
    tilt_from_upright_deg,
)
from surveyor.devices.phone_logs import (
    PLATFORMS,
    PhoneLog,
    Table,
    read_csv_file,
    read_phyphox,
    read_sensor_logger,
    read_sensor_logger_json,
    read_zip,
)
from surveyor.devices.registry import DeviceURL
from surveyor.errors import UserInputError

_SENSOR_LOGGER_NAMES = {
    "accelerometer.csv", "accelerometeruncalibrated.csv", "gravity.csv", "totalacceleration.csv",
    "magnetometer.csv", "magnetometeruncalibrated.csv", "metadata.csv", "orientation.csv", "barometer.csv",
}


def load_tables(path: Path) -> dict[str, Table]:
    """The tables of a log given as a folder, a zip, a JSON export or one CSV (with its siblings)."""
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() == ".csv" and p.is_file())
        return {f.name.lower(): read_csv_file(f) for f in files}
    suffix = path.suffix.lower()
    if suffix == ".zip":
        return read_zip(path)
    if suffix == ".json":
        return read_sensor_logger_json(path)
    tables = {path.name.lower(): read_csv_file(path)}
    if path.name.lower() in _SENSOR_LOGGER_NAMES:  # one sensor of a recording: read the others
        for sibling in sorted(path.parent.iterdir()):
            if sibling.name.lower() in _SENSOR_LOGGER_NAMES and sibling.name.lower() not in tables:
                try:
                    tables[sibling.name.lower()] = read_csv_file(sibling)
                except UserInputError:
                    continue  # a damaged sibling is reported below as missing, by its name
    return tables


def read_phone_log(path: Path, platform: str | None = None) -> PhoneLog:
    """Read and recognise a log; raise :class:`UserInputError` naming the file when it is not one."""
    if not path.exists():
        raise UserInputError(f"{path}: no such file or folder")
    tables = load_tables(path)
    log = read_sensor_logger(tables, str(path), platform) or read_phyphox(tables, str(path))
    if log is None:
        looked = ", ".join(t.name for t in tables.values()) or "no CSV files"
        raise UserInputError(
            f"{path}: not a Sensor Logger or phyphox export with accelerometer and magnetometer "
            f"(looked at {looked})"
        )
    return log


def check_gravity_direction(log: PhoneLog, mount: str | np.ndarray, where: str) -> None:
    """Refuse a log whose gravity puts the camera upside down, naming the likely cause."""
    if not log.acc.xyz:
        return
    angle = tilt_from_upright_deg(np.median(np.asarray(log.acc.xyz), axis=0), mount)
    if angle <= UPSIDE_DOWN_DEG:
        return
    other = "android" if log.platform == "ios" else "ios"
    mount_name = mount if isinstance(mount, str) else "the given R_pc"
    raise UserInputError(
        f"{where}: gravity puts the camera {angle:.0f}° from upright (upside down) "
        f"with platform={log.platform} ({log.platform_source}) and mount={mount_name}; most likely "
        f"the log is read with the wrong sign — try platform={other} (iOS without "
        f"\"Standardise Units & Frames\" is platform=ios), or fix mount="
    )


class PhoneLogFile(PhoneSourceBase):
    """A phone log loaded into memory; always ``ready`` once loaded (nothing to lose)."""

    def __init__(
        self, url: str, path: Path, clock: Clock | None = None, platform: str | None = None, **options
    ) -> None:
        super().__init__(url, clock, buffer_s=float("inf"), **options)
        self.path = path
        log = read_phone_log(path, platform)
        check_gravity_direction(log, self.mount, str(path))
        self.format = log.format
        self.platform = log.platform
        for kind, series in (("acc", log.acc), ("mag", log.mag)):
            for _ in range(series.bad_rows):
                self.rejects.reject("bad row", f"{kind} row that is not numbers")
            for t, xyz in zip(series.t, series.xyz, strict=True):
                self._add_sample(kind, t, xyz)
        for _ in range(log.pressure.bad_rows):
            self.rejects.reject("bad row", "pressure row that is not numbers")
        for t, hpa in zip(log.pressure.t, log.pressure.hpa, strict=True):
            self.pressure.add(t, hpa)
        counts = {kind: len(series.t) for kind, series in self._series.items()}
        if min(counts.values()) < 3:
            raise UserInputError(
                f"{path}: {self.format} log with {counts['acc']} usable accelerometer and {counts['mag']} "
                f"magnetometer samples ({self._reject_summary()}); nothing to take an attitude from"
            )
        self._set_status(DeviceState.READY, f"{self.format} log, {self.accepted} samples")

    def _reject_summary(self) -> str:
        counts = self.rejects.counts()
        return ", ".join(f"{reason} ×{n}" for reason, n in sorted(counts.items())) or "no rows"


def open_phone_file(url: DeviceURL, clock: Clock | None = None, **context) -> PhoneLogFile:
    """Factory for ``file:LOG.csv`` / ``file:EXPORT_DIR`` / ``file:EXPORT.zip`` / ``file:LOG.json``."""
    url.check_params(PHONE_PARAMS | {"platform"})
    if not url.target:
        raise UserInputError(f"{url.text}: no file given, e.g. file:recording/Magnetometer.csv")
    platform = url.params.get("platform")
    if platform is not None and platform not in PLATFORMS:
        raise UserInputError(f"{url.text}: platform must be {' or '.join(PLATFORMS)}")
    options = phone_options(url, context)
    return PhoneLogFile(url.text, Path(url.target).expanduser(), clock, platform, **options)
