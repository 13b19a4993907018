"""Capture quality checks at the shutter: pass / warn / fail with readable reasons.

Every threshold lives in one typed, versioned :class:`QualitySettings` (degrees, metres, seconds,
grey levels: the units a person types in the settings dialog). The checks:

``sharpness``   variance of the Laplacian of the grey image; images wider than the working
                width (912 px, the paper's) are shrunk to it first, so the same threshold means
                the same blur for any camera resolution at or above it.
``exposure``    mean brightness and the fractions of clipped shadows / highlights.
``features``    ORB keypoint count on the same grey image (retrieval and pose need texture).
``steadiness``  attitude spread over the last moments ("hold still").
``heading``     measured yaw against the target heading, wrapped at ±180°.
``level``       pitch and roll against a level camera.
``<device> age``  age of the latest rangefinder / phone reading.
``position``    deviation of the measured position from the planned point.

Each function returns a :class:`Check`; :func:`assess_capture` runs those whose inputs are
given and returns a :class:`QualityReport` (worst verdict wins).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from enum import StrEnum

import cv2
import numpy as np

from surveyor.errors import UserInputError
from surveyor.survey.plan import angle_difference, heading_yaw

QUALITY_SETTINGS_VERSION = 1


class Verdict(StrEnum):
    """Outcome of a check; compares by severity with :func:`worst`."""

    PASS = "pass"
    WARN = "warn"
    FAIL = "fail"

    @property
    def rank(self) -> int:
        return _RANK[self]


_RANK = {Verdict.PASS: 0, Verdict.WARN: 1, Verdict.FAIL: 2}


def worst(verdicts: Iterable[Verdict | str]) -> Verdict:
    """The most severe verdict (``PASS`` for none)."""
    return max((Verdict(v) for v in verdicts), key=lambda v: v.rank, default=Verdict.PASS)


# (warn field, fail field, whether a larger value is worse) of every threshold pair.
_THRESHOLD_PAIRS: tuple[tuple[str, str, bool], ...] = (
    ("sharpness_warn", "sharpness_fail", False),
    ("brightness_low_warn", "brightness_low_fail", False),
    ("features_warn", "features_fail", False),
    ("brightness_high_warn", "brightness_high_fail", True),
    ("clipped_warn", "clipped_fail", True),
    ("steadiness_warn_deg", "steadiness_fail_deg", True),
    ("heading_warn_deg", "heading_fail_deg", True),
    ("level_warn_deg", "level_fail_deg", True),
    ("rangefinder_age_warn_s", "rangefinder_age_fail_s", True),
    ("phone_age_warn_s", "phone_age_fail_s", True),
    ("position_warn_m", "position_fail_m", True),
)


_INTEGER_SETTINGS = ("working_width_px", "shadow_level", "highlight_level", "orb_max_features",
                     "features_warn", "features_fail")


@dataclass(frozen=True)
class QualitySettings:
    """Thresholds of the shutter checks. A value beyond ``*_warn`` warns, beyond ``*_fail`` fails.

    Stored in settings files with :meth:`to_dict`; :meth:`from_dict` rejects unknown keys and
    settings written by a newer version.
    """

    version: int = QUALITY_SETTINGS_VERSION
    working_width_px: int = 912
    sharpness_warn: float = 60.0
    sharpness_fail: float = 20.0
    brightness_low_warn: float = 50.0
    brightness_low_fail: float = 25.0
    brightness_high_warn: float = 205.0
    brightness_high_fail: float = 235.0
    shadow_level: int = 5
    highlight_level: int = 250
    clipped_warn: float = 0.05
    clipped_fail: float = 0.25
    orb_max_features: int = 1500
    features_warn: int = 300
    features_fail: int = 80
    hold_window_s: float = 1.0
    steadiness_warn_deg: float = 1.0
    steadiness_fail_deg: float = 3.0
    heading_warn_deg: float = 5.0
    heading_fail_deg: float = 10.0
    level_warn_deg: float = 3.0
    level_fail_deg: float = 8.0
    rangefinder_age_warn_s: float = 30.0
    rangefinder_age_fail_s: float = 120.0
    phone_age_warn_s: float = 0.5
    phone_age_fail_s: float = 2.0
    position_warn_m: float = 0.05
    position_fail_m: float = 0.15

    def __post_init__(self) -> None:
        if self.version != QUALITY_SETTINGS_VERSION:
            raise UserInputError(f"quality settings version {self.version} is not supported "
                                 f"(this Surveyor reads version {QUALITY_SETTINGS_VERSION})")
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
                raise UserInputError(f"quality setting {f.name} must be a finite number, got {value!r}")
            if value < 0:
                raise UserInputError(f"quality setting {f.name} must be ≥ 0, got {value}")
        for warn, fail, higher_is_worse in _THRESHOLD_PAIRS:
            w, f = getattr(self, warn), getattr(self, fail)
            if (w > f) if higher_is_worse else (w < f):
                relation = "≤" if higher_is_worse else "≥"
                raise UserInputError(f"quality setting {warn} must be {relation} {fail}")
        for name in _INTEGER_SETTINGS:
            value = getattr(self, name)
            if int(value) != value:
                raise UserInputError(f"quality setting {name} must be a whole number, got {value}")
            object.__setattr__(self, name, int(value))  # 640.0 from a JSON file is fine
        if self.working_width_px < 64 or self.orb_max_features < 1:
            raise UserInputError("quality settings: working_width_px ≥ 64 and orb_max_features ≥ 1")
        if not self.shadow_level < self.highlight_level <= 255:
            raise UserInputError("quality settings: need shadow_level < highlight_level ≤ 255")

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> QualitySettings:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise UserInputError(f"quality settings: unknown key(s) {', '.join(sorted(unknown))}")
        return cls(**data)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Check:
    """One check's outcome.

    Attributes
    ----------
    name:
        Which check (``"sharpness"``, ``"heading"``, …).
    verdict:
        pass / warn / fail.
    value:
        The measured figure in ``unit`` (NaN when it could not be measured).
    reason:
        Short phrase for lists and the coverage JSON (``"blurred"``), empty when passed.
    message:
        One readable sentence with the value and the thresholds.
    """

    name: str
    verdict: Verdict
    value: float
    unit: str
    reason: str
    message: str

    def to_dict(self) -> dict[str, object]:
        value = self.value if math.isfinite(self.value) else None
        return {"name": self.name, "verdict": str(self.verdict), "value": value, "unit": self.unit,
                "reason": self.reason, "message": self.message}


@dataclass(frozen=True)
class QualityReport:
    """All checks run for one shot."""

    checks: tuple[Check, ...]
    settings_version: int = QUALITY_SETTINGS_VERSION

    @property
    def verdict(self) -> Verdict:
        return worst(c.verdict for c in self.checks)

    @property
    def reasons(self) -> list[str]:
        """Short reasons of the checks that did not pass, fails first."""
        bad = sorted((c for c in self.checks if c.verdict != Verdict.PASS), key=lambda c: -c.verdict.rank)
        return [c.reason for c in bad]

    def get(self, name: str) -> Check | None:
        return next((c for c in self.checks if c.name == name), None)

    def to_dict(self) -> dict[str, object]:
        return {"verdict": str(self.verdict), "reasons": self.reasons,
                "settings_version": self.settings_version, "checks": [c.to_dict() for c in self.checks]}

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> QualityReport:
        """Rebuild a stored report (values stored as ``None`` come back as NaN)."""
        try:
            checks = tuple(
                Check(str(c["name"]), Verdict(c["verdict"]),
                      math.nan if c.get("value") is None else float(c["value"]),
                      str(c.get("unit", "")), str(c.get("reason", "")), str(c.get("message", "")))
                for c in data["checks"]  # type: ignore[attr-defined]
            )
        except (KeyError, TypeError, ValueError) as error:
            raise UserInputError(f"stored quality report is malformed ({error})") from None
        return cls(checks, int(data.get("settings_version", QUALITY_SETTINGS_VERSION)))  # type: ignore[call-overload]


# --- grading helpers ----------------------------------------------------------------------------

def _grade_high(value: float, warn: float, fail: float) -> Verdict:
    """Verdict for a figure where larger is worse (NaN fails: it could not be measured)."""
    if not math.isfinite(value) or value > fail:
        return Verdict.FAIL
    return Verdict.WARN if value > warn else Verdict.PASS


def _grade_low(value: float, warn: float, fail: float) -> Verdict:
    """Verdict for a figure where smaller is worse."""
    if not math.isfinite(value) or value < fail:
        return Verdict.FAIL
    return Verdict.WARN if value < warn else Verdict.PASS


def _check(name: str, verdict: Verdict, value: float, unit: str, reason: str, message: str) -> Check:
    return Check(name, verdict, float(value), unit, "" if verdict == Verdict.PASS else reason, message)


# --- image checks -------------------------------------------------------------------------------

@dataclass(frozen=True)
class ImageMetrics:
    """Figures measured on one image (shrunk to the working width if wider).

    ``sharpness``: variance of the Laplacian (grey levels²); ``brightness``: mean grey level
    0…255; ``shadows`` / ``highlights``: fractions of pixels at or beyond the clip levels;
    ``features``: ORB keypoint count.
    """

    sharpness: float
    brightness: float
    shadows: float
    highlights: float
    features: int


def working_gray(image: np.ndarray, width_px: int) -> np.ndarray:
    """``image`` (H×W grey or H×W×3/4 BGR[A]; uint8, uint16 or float 0…1) as uint8 grey ≤ ``width_px`` wide.

    Wider images are shrunk (INTER_AREA) so the figures mean the same for any camera of at least
    that width; narrower ones are measured as they are, because upsampling would smooth them and
    fake blur (a sharp 456 px frame upsampled ×2 loses ~95 % of its Laplacian variance).
    """
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[0] < 8 or img.shape[1] < 8:
        raise UserInputError(f"image must be H×W or H×W×C with sides ≥ 8 px, got shape {img.shape}")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(np.nan_to_num(img.astype(np.float64)) * 255.0, 0, 255).astype(np.uint8)
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[:, :, 0]
        elif img.shape[2] in (3, 4):
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
        else:
            raise UserInputError(f"image has {img.shape[2]} channels; expected 1, 3 or 4")
    h, w = img.shape
    if w > width_px:
        img = cv2.resize(img, (width_px, max(1, round(h * width_px / w))), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


def measure_image(image: np.ndarray, settings: QualitySettings | None = None) -> ImageMetrics:
    """Sharpness, exposure and feature figures of ``image`` (see :class:`ImageMetrics`)."""
    settings = settings or QualitySettings()
    gray = working_gray(image, settings.working_width_px)
    sharpness = float(cv2.Laplacian(gray, cv2.CV_64F).var())
    orb = cv2.ORB_create(nfeatures=settings.orb_max_features)  # type: ignore[attr-defined]
    keypoints = orb.detect(gray, None)
    return ImageMetrics(
        sharpness=sharpness,
        brightness=float(gray.mean()),
        shadows=float(np.mean(gray <= settings.shadow_level)),
        highlights=float(np.mean(gray >= settings.highlight_level)),
        features=len(keypoints),
    )


def check_sharpness(metrics: ImageMetrics, settings: QualitySettings) -> Check:
    verdict = _grade_low(metrics.sharpness, settings.sharpness_warn, settings.sharpness_fail)
    return _check("sharpness", verdict, metrics.sharpness, "", "blurred",
                  f"sharpness {metrics.sharpness:.0f} (variance of Laplacian; warn below "
                  f"{settings.sharpness_warn:g}, fail below {settings.sharpness_fail:g})")


def check_exposure(metrics: ImageMetrics, settings: QualitySettings) -> Check:
    s = settings
    candidates = [
        (_grade_low(metrics.brightness, s.brightness_low_warn, s.brightness_low_fail), "too dark"),
        (_grade_high(metrics.brightness, s.brightness_high_warn, s.brightness_high_fail), "too bright"),
        (_grade_high(metrics.shadows, s.clipped_warn, s.clipped_fail), "clipped shadows"),
        (_grade_high(metrics.highlights, s.clipped_warn, s.clipped_fail), "clipped highlights"),
    ]
    verdict, reason = max(candidates, key=lambda c: c[0].rank)
    return _check("exposure", verdict, metrics.brightness, "grey level", reason,
                  f"mean brightness {metrics.brightness:.0f} (ok {s.brightness_low_warn:g}–"
                  f"{s.brightness_high_warn:g}), {100 * metrics.shadows:.1f} % shadows and "
                  f"{100 * metrics.highlights:.1f} % highlights clipped (warn above "
                  f"{100 * s.clipped_warn:g} %)")


def check_features(metrics: ImageMetrics, settings: QualitySettings) -> Check:
    verdict = _grade_low(metrics.features, settings.features_warn, settings.features_fail)
    return _check("features", verdict, metrics.features, "keypoints", "few features",
                  f"{metrics.features} ORB features (warn below {settings.features_warn}, "
                  f"fail below {settings.features_fail})")


# --- attitude, timing and position checks --------------------------------------------------------

def attitude_spread_deg(samples_rad: np.ndarray | Sequence[Sequence[float]]) -> float:
    """Largest deviation in degrees of any of yaw/pitch/roll from its circular mean.

    ``samples_rad``: shape (N, 3) — yaw, pitch, roll in radians over the hold window. Wrap-aware,
    so samples either side of ±180° yaw are close. NaN for fewer than 2 samples.
    """
    a = np.asarray(samples_rad, dtype=np.float64).reshape(-1, 3)
    a = a[np.all(np.isfinite(a), axis=1)]
    if len(a) < 2:
        return math.nan
    mean = np.arctan2(np.sin(a).mean(axis=0), np.cos(a).mean(axis=0))
    dev = (a - mean + np.pi) % (2 * np.pi) - np.pi
    return math.degrees(float(np.abs(dev).max()))


def check_steadiness(spread_deg: float, settings: QualitySettings) -> Check:
    """"Hold still": the attitude spread (degrees) over the hold window; NaN = not enough samples.

    The spread comes from the phone source (its estimate's ``spread_rad``) or from
    :func:`attitude_spread_deg` over recent samples.
    """
    if not math.isfinite(spread_deg):
        return _check("steadiness", Verdict.WARN, spread_deg, "°", "attitude not steady yet",
                      "not enough attitude samples in the hold window to judge steadiness")
    verdict = _grade_high(spread_deg, settings.steadiness_warn_deg, settings.steadiness_fail_deg)
    return _check("steadiness", verdict, spread_deg, "°", "hold still",
                  f"attitude moved {spread_deg:.1f}° while holding (warn above "
                  f"{settings.steadiness_warn_deg:g}°, fail above {settings.steadiness_fail_deg:g}°)")


def heading_error_deg(yaw_rad: float, heading: int) -> float:
    """Signed error in degrees of a measured yaw against a target heading 1…8, in [-180, 180)."""
    return math.degrees(angle_difference(yaw_rad, heading_yaw(heading)))


def check_heading(yaw_rad: float, heading: int, settings: QualitySettings) -> Check:
    """Measured yaw (rad, counter-clockwise from +X_w) against the target ``heading``."""
    error = heading_error_deg(yaw_rad, heading) if math.isfinite(yaw_rad) else math.nan
    verdict = _grade_high(abs(error), settings.heading_warn_deg, settings.heading_fail_deg)
    # Positive error: the camera points counter-clockwise of the target, so turn clockwise.
    turn = "" if verdict == Verdict.PASS or not math.isfinite(error) else (
        ", turn right" if error > 0 else ", turn left")
    return _check("heading", verdict, error, "°", "heading off",
                  f"heading error {error:+.1f}° against heading {heading}{turn}"
                  f" (warn above {settings.heading_warn_deg:g}°, fail above {settings.heading_fail_deg:g}°)")


def check_level(pitch_rad: float, roll_rad: float, settings: QualitySettings) -> Check:
    """Pitch and roll (rad) of the camera against level (the paper shoots horizontally)."""
    tilt = max(abs(math.degrees(pitch_rad)), abs(math.degrees(roll_rad)))
    verdict = _grade_high(tilt, settings.level_warn_deg, settings.level_fail_deg)
    return _check("level", verdict, tilt, "°", "tilted",
                  f"pitch {math.degrees(pitch_rad):+.1f}°, roll {math.degrees(roll_rad):+.1f}° (warn above "
                  f"{settings.level_warn_deg:g}°, fail above {settings.level_fail_deg:g}°)")


def check_age(device: str, age_s: float | None, settings: QualitySettings) -> Check:
    """Age in seconds of the latest reading of ``device`` (``"rangefinder"`` or ``"phone"``); None = never."""
    if device not in ("rangefinder", "phone"):
        raise ValueError(f"no age limits for device {device!r}")
    warn = getattr(settings, f"{device}_age_warn_s")
    fail = getattr(settings, f"{device}_age_fail_s")
    name = f"{device} age"
    if age_s is None or not math.isfinite(age_s):
        return _check(name, Verdict.FAIL, math.nan, "s", f"no {device} reading",
                      f"no {device} reading yet")
    verdict = _grade_high(max(age_s, 0.0), warn, fail)
    return _check(name, verdict, age_s, "s", f"stale {device}",
                  f"{device} reading is {age_s:.1f} s old (warn above {warn:g} s, fail above {fail:g} s)")


def check_position(deviation_m: np.ndarray | Sequence[float] | float, settings: QualitySettings) -> Check:
    """Deviation of the measured camera centre from the planned point: a vector (3,) or its length (m)."""
    d = np.asarray(deviation_m, dtype=np.float64)
    distance = float(np.linalg.norm(d)) if d.ndim else float(abs(d))
    verdict = _grade_high(distance, settings.position_warn_m, settings.position_fail_m)
    return _check("position", verdict, distance, "m", "off plan",
                  f"{100 * distance:.1f} cm from the planned point (warn above "
                  f"{100 * settings.position_warn_m:g} cm, fail above {100 * settings.position_fail_m:g} cm)")


def assess_capture(settings: QualitySettings | None = None, *, image: np.ndarray | None = None,
                   spread_deg: float | None = None,
                   yaw_rad: float | None = None, pitch_rad: float | None = None,
                   roll_rad: float | None = None, target_heading: int | None = None,
                   reading_ages_s: Mapping[str, float | None] | None = None,
                   deviation_m: np.ndarray | Sequence[float] | None = None,
                   extra: Iterable[Check] = ()) -> QualityReport:
    """Run every check whose inputs are given and collect them in a :class:`QualityReport`.

    Parameters
    ----------
    image:
        The shot (H×W or H×W×3 BGR).
    spread_deg:
        Attitude spread over the hold window, degrees (see :func:`attitude_spread_deg`).
    yaw_rad, pitch_rad, roll_rad:
        The attitude at the shutter (radians; yaw counter-clockwise from +X_w).
    target_heading:
        1…8; needed with ``yaw_rad`` for the heading check.
    reading_ages_s:
        ``{"rangefinder": age, "phone": age}`` in seconds (None = no reading).
    deviation_m:
        Measured minus planned camera centre, shape (3,), metres.
    extra:
        Further checks computed elsewhere (e.g. a position-consistency check).
    """
    settings = settings or QualitySettings()
    checks: list[Check] = []
    if image is not None:
        metrics = measure_image(image, settings)
        checks += [check_sharpness(metrics, settings), check_exposure(metrics, settings),
                   check_features(metrics, settings)]
    if spread_deg is not None:
        checks.append(check_steadiness(spread_deg, settings))
    if yaw_rad is not None and target_heading is not None:
        checks.append(check_heading(yaw_rad, target_heading, settings))
    if pitch_rad is not None and roll_rad is not None:
        checks.append(check_level(pitch_rad, roll_rad, settings))
    for device, age in (reading_ages_s or {}).items():
        checks.append(check_age(device, age, settings))
    if deviation_m is not None:
        checks.append(check_position(deviation_m, settings))
    checks.extend(extra)
    return QualityReport(tuple(checks), settings.version)
