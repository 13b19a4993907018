"""Typed, versioned application settings stored as JSON (labelme-style layered config).

Packaged defaults ← the user file ← command-line overrides. Unknown keys and wrong types are
rejected with one clear :class:`~surveyor.errors.UserInputError`; the file is written atomically
(temp file + ``os.replace``). The location is always passed in (``settings_dir``), so tests and
the demo never touch the real home directory. Window layout lives in ``QSettings`` instead
(see :func:`layout_settings`), because it is Qt state, not user data.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

from surveyor.errors import UserInputError
from surveyor.workflows.acceptance import DEFAULT_TARGET_GOOD, DEFAULT_TARGET_P90_M, Targets

SETTINGS_VERSION = 1
SETTINGS_FILE = "settings.json"
MAX_RECENT = 8


@dataclass
class AppSettings:
    """What a user can change in the settings dialog.

    Attributes
    ----------
    camera_url, rangefinder_url, phone_url, trigger_url:
        Device URLs for :func:`surveyor.devices.open_device`; ``virtual:`` uses the virtual building,
        ``keys:`` makes the keyboard (space) the shutter.
    heading_tolerance_deg:
        Largest accepted difference between the phone's heading and the target heading (degrees).
    tilt_tolerance_deg:
        Largest accepted pitch/roll away from level (degrees).
    position_tolerance_m:
        Largest accepted distance between the measured and the planned position (metres).
    declination_deg:
        Magnetic declination of the site, east positive (degrees), added to the e-compass heading.
    length_unit:
        ``"m"`` or ``"mm"``: how lengths are shown (the code always works in metres).
    preview_fps:
        Target frame rate of the live camera preview.
    target_good_fraction:
        Acceptance: the fraction of targets (point × heading) with a good capture a survey needs.
    target_p90_m:
        Acceptance: the largest leave-one-out 90th-percentile 3D error (metres).
    cluster:
        Where batch work (the localizability check) runs: ``""`` here, ``"N"`` a local Dask
        cluster of N workers, ``tcp://HOST:8786`` an existing one
        (:func:`surveyor.workflows.distributed.parse_cluster`, docs/cluster.md).
    recent_files:
        Most recently opened project files, newest first.
    """

    camera_url: str = "virtual:"
    rangefinder_url: str = "virtual:"
    phone_url: str = "virtual:"
    trigger_url: str = "keys:"
    heading_tolerance_deg: float = 5.0
    tilt_tolerance_deg: float = 3.0
    position_tolerance_m: float = 0.05
    declination_deg: float = 0.0
    length_unit: str = "m"
    preview_fps: float = 20.0
    target_good_fraction: float = DEFAULT_TARGET_GOOD
    target_p90_m: float = DEFAULT_TARGET_P90_M
    cluster: str = ""
    recent_files: list[str] = field(default_factory=list)

    def validate(self) -> None:
        """Raise :class:`UserInputError` for values out of range."""
        if self.length_unit not in ("m", "mm"):
            raise UserInputError(f"length unit must be 'm' or 'mm', not {self.length_unit!r}")
        for name in ("heading_tolerance_deg", "tilt_tolerance_deg", "position_tolerance_m", "preview_fps"):
            if not getattr(self, name) > 0:
                raise UserInputError(f"setting {name} must be positive, got {getattr(self, name)}")
        Targets(self.target_good_fraction, self.target_p90_m)  # raises for targets out of range
        if not -180.0 <= self.declination_deg <= 180.0:
            raise UserInputError(f"declination must be within ±180°, got {self.declination_deg}")

    def add_recent(self, path: str | os.PathLike) -> None:
        """Put ``path`` first in :attr:`recent_files` (no duplicates, at most 8)."""
        text = str(Path(path).resolve())
        self.recent_files = [text, *[p for p in self.recent_files if p != text]][:MAX_RECENT]

    def to_dict(self) -> dict[str, Any]:
        return {"version": SETTINGS_VERSION, **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AppSettings:
        """Build from a parsed file; unknown keys, wrong types and newer versions are errors."""
        if not isinstance(data, dict):
            raise UserInputError("settings must be a JSON object")
        data = dict(data)
        version = data.pop("version", SETTINGS_VERSION)
        if not isinstance(version, int) or version > SETTINGS_VERSION:
            raise UserInputError(
                f"settings version {version!r} is newer than this Surveyor understands ({SETTINGS_VERSION})"
            )
        hints = get_type_hints(cls)
        unknown = sorted(set(data) - set(hints))
        if unknown:
            raise UserInputError(f"unknown setting(s): {', '.join(unknown)}")
        values: dict[str, Any] = {}
        for key, value in data.items():
            values[key] = _coerce(key, hints[key], value)
        settings = cls(**values)
        settings.validate()
        return settings


def _coerce(key: str, hint: Any, value: Any) -> Any:
    if hint is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if hint is str and isinstance(value, str):
        return value
    if (
        getattr(hint, "__origin__", None) is list
        and isinstance(value, list)
        and all(isinstance(v, str) for v in value)
    ):
        return list(value)
    raise UserInputError(f"setting {key} has the wrong type: {value!r}")


class SettingsStore:
    """Load and save :class:`AppSettings` in ``settings_dir/settings.json``."""

    def __init__(self, settings_dir: str | os.PathLike) -> None:
        self.directory = Path(settings_dir)
        self.path = self.directory / SETTINGS_FILE

    def load(self) -> AppSettings:
        """The saved settings, or the defaults when there is no file yet."""
        if not self.path.exists():
            return AppSettings()
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as error:
            raise UserInputError(f"cannot read settings {self.path}: {error}") from error
        try:
            return AppSettings.from_dict(data)
        except UserInputError as error:
            raise UserInputError(f"{self.path}: {error}") from error

    def save(self, settings: AppSettings) -> None:
        """Write atomically: a crash mid-write leaves the old file intact."""
        settings.validate()
        self.directory.mkdir(parents=True, exist_ok=True)
        text = json.dumps(settings.to_dict(), indent=2, sort_keys=True)
        fd, tmp = tempfile.mkstemp(prefix=".settings-", suffix=".json", dir=self.directory)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(text)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def default_settings_dir() -> Path:
    """The per-user configuration folder (``SURVEYOR_CONFIG_DIR`` overrides it)."""
    override = os.environ.get("SURVEYOR_CONFIG_DIR")
    if override:
        return Path(override)
    from PySide6.QtCore import QStandardPaths

    base = QStandardPaths.writableLocation(QStandardPaths.StandardLocation.GenericConfigLocation)
    return Path(base or Path.home() / ".config") / "surveyor"


def layout_settings(settings_dir: str | os.PathLike):
    """``QSettings`` (INI file beside settings.json) for window geometry and dock state."""
    from PySide6.QtCore import QSettings

    return QSettings(str(Path(settings_dir) / "layout.ini"), QSettings.Format.IniFormat)


def format_length(value_m: float, unit: str = "m") -> str:
    """A length in metres as the user wants to read it: ``"1.234 m"`` or ``"1234 mm"``."""
    return f"{1000.0 * value_m:.0f} mm" if unit == "mm" else f"{value_m:.3f} m"
