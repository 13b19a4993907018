"""The capture session: what the Capture tab shows and does, as a pure model.

A :class:`CaptureSession` holds the plan's walking order, the current target (grid point and
heading), the latest rangefinder readings and phone attitudes with their timestamps, and the
thumbnails of the shots taken. It runs the shutter checks (:mod:`surveyor.survey.quality`),
turns the readings into a position (:mod:`surveyor.survey.position`) and, on capture, builds a
:class:`CaptureRecord` and hands it to an injected ``store(record) -> capture id`` callable (the
GUI passes one that writes the project file in one transaction). Nothing here knows about
storage, devices or Qt; time comes from the caller (``now``) or an injected clock.

Rules:

- Readings are validated when they arrive (a NaN or a reading along the wrong axis is refused
  with :class:`~surveyor.errors.UserInputError`, so a bad one never reaches a capture).
- Rangefinder readings belong to the point: they are kept while only the heading changes (the
  tripod stays) and dropped when the target moves to another point.
- A shot whose checks fail is not stored unless forced ("capture anyway"); a stored shot marks
  its target done and moves on along the walking order.
- If ``store`` raises, nothing changes (the capture is not marked done and can be retried).

Threads: readings may arrive from device threads and :meth:`CaptureSession.assess` may run on a
worker (it works on a locked snapshot of the readings); changing the target (capture, jump,
skip, retake) belongs to one thread, the GUI's.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from surveyor.errors import UserInputError
from surveyor.fileio import encode_jpeg
from surveyor.geometry.attitude import yaw_pitch_roll
from surveyor.survey.coverage import CaptureSummary, compute_coverage
from surveyor.survey.plan import HEADINGS, GridPlan, GridPoint, heading_yaw
from surveyor.survey.position import (
    FloorReferences,
    PositionFix,
    RangefinderSetup,
    RangeReading,
    ReferencePlane,
    position_from_readings,
    suggested_readings,
    validate_reading,
)
from surveyor.survey.quality import (
    Check,
    QualityReport,
    QualitySettings,
    Verdict,
    assess_capture,
    check_heading,
)
from surveyor.survey.quality import attitude_spread_deg as spread_of_samples
from surveyor.survey.walk import Target, WalkOrder

THUMBNAIL_WIDTH_PX = 160
JPEG_QUALITY = 95


@dataclass(frozen=True)
class AttitudeReading:
    """One camera attitude from the phone.

    Attributes
    ----------
    R_wc:
        ``(3, 3)`` camera → world rotation.
    timestamp:
        Host clock, seconds.
    spread_rad:
        The source's own steadiness figure (RMS angle over its window), or NaN.
    """

    R_wc: np.ndarray
    timestamp: float
    spread_rad: float = math.nan

    @functools.cached_property
    def yaw_pitch_roll(self) -> tuple[float, float, float]:
        """Radians; yaw counter-clockwise from +X_w (:func:`surveyor.geometry.attitude.yaw_pitch_roll`)."""
        return yaw_pitch_roll(self.R_wc)


@dataclass(frozen=True)
class Assessment:
    """The checks of one (prospective) shot, as shown at the shutter.

    Attributes
    ----------
    target:
        What was being shot.
    report:
        All checks; ``report.verdict`` is the traffic light.
    fix:
        The position from the readings (``None`` if it could not be computed; a check says why).
    attitude:
        The attitude used (``None`` without a phone reading).
    now:
        Host time of the assessment, seconds.
    """

    target: Target
    report: QualityReport
    fix: PositionFix | None
    attitude: AttitudeReading | None
    now: float

    @property
    def verdict(self) -> Verdict:
        return self.report.verdict

    @property
    def can_capture(self) -> bool:
        """A labelled capture is possible at all (there is a position and an attitude)."""
        return self.fix is not None and self.attitude is not None


@dataclass(frozen=True)
class LiveStatus:
    """What the Capture tab shows between shots (degrees for display, seconds for ages).

    ``heading_error_deg`` is measured − target yaw wrapped into [−180, 180) (positive: turn
    right); NaN fields mean "no phone attitude yet"; ages are ``None`` without a reading.
    """

    target: Target | None
    target_yaw_deg: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    heading_error_deg: float
    heading_verdict: Verdict
    steadiness_deg: float
    phone_age_s: float | None
    rangefinder_age_s: float | None


@dataclass(frozen=True)
class CaptureRecord:
    """Everything one committed shot stores (field names follow ``db.NewCapture``).

    Attributes
    ----------
    name:
        Unique image name, e.g. ``"k_h3.jpg"`` (``"k_h3_r2.jpg"`` for a retake).
    point_label, heading:
        The target.
    image:
        The shot, H×W×3 BGR uint8.
    image_bytes:
        The same, JPEG-encoded (what the project file keeps).
    thumbnail:
        Small BGR copy for the strip, :data:`THUMBNAIL_WIDTH_PX` wide.
    position:
        ``(3,)`` measured camera centre, metres.
    position_sigma_m:
        ``(3,)`` its standard deviation per axis, metres.
    planned:
        ``(3,)`` planned camera centre, metres.
    rotation_wc:
        ``(3, 3)`` ``R_wc`` from the phone.
    rangefinder:
        JSON-ready readings and the position derivation.
    quality:
        JSON-ready quality report (plus ``forced`` and ``yaw_pitch_roll_deg``).
    timestamp:
        Host clock at the shutter, seconds.
    forced:
        Stored although a check failed.
    role:
        ``"reference"``.
    """

    name: str
    point_label: str
    heading: int
    image: np.ndarray
    image_bytes: bytes
    thumbnail: np.ndarray
    position: np.ndarray
    position_sigma_m: np.ndarray
    planned: np.ndarray
    rotation_wc: np.ndarray
    rangefinder: dict[str, object]
    quality: dict[str, object]
    timestamp: float
    forced: bool = False
    role: str = "reference"

    @property
    def verdict(self) -> Verdict:
        return Verdict(str(self.quality["verdict"]))

    def new_capture_fields(self) -> dict[str, object]:
        """Keyword arguments for ``db.NewCapture`` (the caller adds ``camera_id``, ``floor_id``, …)."""
        return {"name": self.name, "image": self.image_bytes, "position": self.position,
                "rotation_wc": self.rotation_wc, "role": self.role, "point_label": self.point_label,
                "heading": self.heading, "rangefinder": self.rangefinder, "quality": self.quality}

    def summary(self, capture_id: int | None = None) -> CaptureSummary:
        """What coverage needs of this record."""
        return CaptureSummary(self.point_label, self.heading, self.verdict,
                              tuple(self.quality.get("reasons", ())), capture_id)  # type: ignore[arg-type]


@dataclass(frozen=True)
class CaptureOutcome:
    """Result of :meth:`CaptureSession.capture`.

    ``stored`` is False when the checks failed and the shot was not forced (``record`` is then
    ``None``); ``capture_id`` is what ``store`` returned; ``next_target`` the new current target.
    """

    assessment: Assessment
    stored: bool
    record: CaptureRecord | None = None
    capture_id: int | None = None
    next_target: Target | None = None


def make_thumbnail(image: np.ndarray, width_px: int = THUMBNAIL_WIDTH_PX) -> np.ndarray:
    """A ``width_px``-wide copy of ``image`` (aspect kept)."""
    h, w = image.shape[:2]
    height = max(1, round(h * width_px / w))
    return cv2.resize(image, (width_px, height), interpolation=cv2.INTER_AREA)


def _as_bgr_uint8(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or img.shape[0] < 8 or img.shape[1] < 8:
        raise UserInputError(f"the camera frame must be a uint8 H×W(×3) image, got {img.dtype} {img.shape}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img


@dataclass
class CaptureSession:
    """The state of a capture run over one floor's plan.

    Parameters
    ----------
    plan:
        The floor's grid plan.
    references:
        The floor's reference planes (walls, floor) for the rangefinder.
    setup:
        Rangefinder mount offsets and tolerances.
    settings:
        Quality thresholds.
    store:
        ``store(record) -> capture id (or None)``, called for every committed shot.
    done:
        Targets already good (e.g. ``compute_coverage(...).done`` when resuming).
    existing_names:
        Image names already used in the project (retake names avoid them).
    require_rangefinder:
        Without it, unmeasured axes come from the plan with a warning instead of a failure.
    clock:
        Host clock in seconds, used when ``now`` is not given.
    """

    plan: GridPlan
    references: FloorReferences = field(default_factory=FloorReferences)
    setup: RangefinderSetup = field(default_factory=RangefinderSetup)
    settings: QualitySettings = field(default_factory=QualitySettings)
    store: Callable[[CaptureRecord], int | None] | None = None
    done: set[Target] = field(default_factory=set)
    existing_names: set[str] = field(default_factory=set)
    require_rangefinder: bool = True
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        self.walk = WalkOrder(self.plan)
        self.done = set(self.done)
        self.existing_names = set(self.existing_names)
        self._readings: dict[tuple[str, str], RangeReading] = {}
        self._attitudes: deque[AttitudeReading] = deque(maxlen=512)
        self._thumbnails: dict[Target, np.ndarray] = {}
        self._lock = threading.Lock()  # guards _readings and _attitudes
        self.walk.next_target(self.done)

    # --- target ---------------------------------------------------------------------------------

    @property
    def target(self) -> Target | None:
        """The current target (``None`` when everything is done or the plan is empty)."""
        return self.walk.current

    @property
    def point(self) -> GridPoint | None:
        return None if self.target is None else self.plan.get(self.target.label)

    def _moved_to(self, previous: Target | None) -> None:
        if previous is None or self.target is None or previous.label != self.target.label:
            self.clear_range_readings()

    def jump_to(self, label: str, heading: int | None = None) -> Target:
        """Make ``label`` (at ``heading``, or its first heading not done) the target."""
        previous = self.target
        target = self.walk.jump_to(label, heading, self.done)
        self._moved_to(previous)
        return target

    def skip(self) -> Target | None:
        """Leave the current target for later and go to the next one not done."""
        previous = self.target
        if previous is None:
            return self.walk.next_target(self.done)
        target = self.walk.next_target(self.done | {previous}, include_after=False)
        if target is None and previous not in self.done:
            target = self.walk.jump_to(previous.label, previous.heading)  # it was the only one left
        self._moved_to(previous)
        return target

    def retake(self, label: str, heading: int) -> Target:
        """Shoot ``label``/``heading`` again: it stops counting as done and becomes the target."""
        self.done.discard(Target(label, heading))
        return self.jump_to(label, heading)

    def remaining(self) -> int:
        return len(self.walk.remaining(self.done))

    # --- readings -------------------------------------------------------------------------------

    def add_range_reading(self, reading: RangeReading, now: float | None = None) -> RangeReading:
        """Keep ``reading`` (validated) as the latest to its plane; a typed value gets ``now`` as time."""
        validate_reading(reading, self.references, self.setup)
        if reading.timestamp is None:
            reading = RangeReading(reading.plane, reading.direction, reading.distance_m,
                                   self._now(now), reading.offset_m)
        with self._lock:
            self._readings[(reading.plane, reading.direction)] = reading
        return reading

    def clear_range_readings(self) -> None:
        with self._lock:
            self._readings.clear()

    @property
    def range_readings(self) -> list[RangeReading]:
        """The kept readings of the current point (a copy)."""
        with self._lock:
            return list(self._readings.values())

    def suggested_readings(self) -> list[tuple[ReferencePlane, str, float]]:
        """What to measure at the current point: ``(plane, direction, expected distance m)`` per axis."""
        point = self.point
        if point is None:
            return []
        return suggested_readings(point.position.tolist(), self.references, self.setup)

    def add_attitude(self, R_wc: np.ndarray, timestamp: float,
                     spread_rad: float = math.nan) -> AttitudeReading:
        """Keep a phone attitude (``R_wc`` (3, 3), host time s, the source's spread if it has one)."""
        R = np.asarray(R_wc, dtype=np.float64)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise UserInputError("phone attitude must be a finite 3×3 rotation")
        if not math.isfinite(timestamp):
            raise UserInputError("phone attitude needs a finite timestamp")
        reading = AttitudeReading(R, float(timestamp), float(spread_rad))
        with self._lock:
            self._attitudes.append(reading)
        return reading

    @property
    def attitude(self) -> AttitudeReading | None:
        """The latest phone attitude."""
        with self._lock:
            return self._attitudes[-1] if self._attitudes else None

    def steadiness_deg(self, now: float | None = None) -> float:
        """Attitude spread in degrees: the source's own figure, else over the hold window."""
        latest = self.attitude
        if latest is None:
            return math.nan
        if math.isfinite(latest.spread_rad):
            return math.degrees(latest.spread_rad)
        now = self._now(now)
        with self._lock:
            recent = [a for a in self._attitudes if now - a.timestamp <= self.settings.hold_window_s]
        window = [a.yaw_pitch_roll for a in recent]
        return spread_of_samples(window)

    def live(self, now: float | None = None) -> LiveStatus:
        """Attitude against the target heading and reading ages, for the live indicators."""
        now = self._now(now)
        target = self.target
        target_yaw = math.nan if target is None else math.degrees(heading_yaw(target.heading))
        attitude = self.attitude
        ypr = (math.nan,) * 3 if attitude is None else tuple(math.degrees(a) for a in attitude.yaw_pitch_roll)
        error = math.nan
        verdict = Verdict.FAIL
        if target is not None and attitude is not None:
            check = check_heading(attitude.yaw_pitch_roll[0], target.heading, self.settings)
            error, verdict = check.value, check.verdict
        ages = [now - r.timestamp for r in self.range_readings if r.timestamp is not None]
        return LiveStatus(target, target_yaw, ypr[0], ypr[1], ypr[2], error, verdict,
                          self.steadiness_deg(now), None if attitude is None else now - attitude.timestamp,
                          max(ages) if ages else None)

    # --- checks and capture ---------------------------------------------------------------------

    def _now(self, now: float | None) -> float:
        return self.clock() if now is None else float(now)

    def assess(self, image: np.ndarray | None = None, now: float | None = None) -> Assessment:
        """Run the shutter checks for the current target (image checks only if ``image`` is given).

        Raises
        ------
        UserInputError
            There is no target (all done or empty plan).
        """
        target = self.target
        if target is None:
            raise UserInputError("nothing left to capture: every target is done")
        now = self._now(now)
        planned = self.plan.get(target.label).position
        readings = self.range_readings
        extra: list[Check] = []
        fix: PositionFix | None = None
        try:
            fix = position_from_readings(readings, self.references, self.setup, planned)
        except UserInputError as error:  # e.g. the plan changed under kept readings
            extra.append(Check("readings", Verdict.FAIL, math.nan, "", "bad readings", str(error)))
        if fix is not None:
            check = fix.check()
            if check.verdict == Verdict.WARN and self.require_rangefinder:
                check = replace(check, verdict=Verdict.FAIL)  # an axis was not measured
            extra.append(check)
        ages: dict[str, float | None] = {}
        attitude = self.attitude
        ages["phone"] = None if attitude is None else now - attitude.timestamp
        if readings:
            # The oldest reading is the one most likely to be out of date.
            ages["rangefinder"] = max((now - r.timestamp for r in readings if r.timestamp is not None),
                                      default=None)
        elif self.require_rangefinder:
            ages["rangefinder"] = None
        ypr = attitude.yaw_pitch_roll if attitude is not None else (None, None, None)
        report = assess_capture(
            self.settings, image=image,
            spread_deg=self.steadiness_deg(now) if attitude is not None else None,
            yaw_rad=ypr[0], pitch_rad=ypr[1], roll_rad=ypr[2], target_heading=target.heading,
            reading_ages_s=ages,
            deviation_m=None if fix is None or not any(s == "rangefinder" for s in fix.sources)
            else fix.deviation_m,
            extra=extra)
        return Assessment(target, report, fix, attitude, now)

    def capture(self, image: np.ndarray, now: float | None = None, force: bool = False) -> CaptureOutcome:
        """Take the shot of the current target.

        Runs :meth:`assess` with the image; stores unless a check failed (or ``force``); then
        marks the target done, keeps its thumbnail and moves to the next target. A forced shot
        counts as done for this session (the operator accepted it); coverage still lists it as
        poor, so a resumed session (:func:`resume_done`) offers it again.

        Raises
        ------
        UserInputError
            No target; no phone attitude or no position at all (a capture needs both labels,
            even when forced); a malformed image.
        """
        image = _as_bgr_uint8(image)
        assessment = self.assess(image, now)
        if not assessment.can_capture:
            missing = "phone attitude" if assessment.attitude is None else "position"
            reasons = "; ".join(assessment.report.reasons)
            raise UserInputError(f"cannot label this shot: no {missing} ({reasons})")
        if assessment.verdict == Verdict.FAIL and not force:
            return CaptureOutcome(assessment, stored=False, next_target=self.target)
        record = self._record(assessment, image, forced=assessment.verdict == Verdict.FAIL)
        capture_id = self.store(record) if self.store is not None else None
        # Only after a successful store: a failed write leaves the session as it was.
        self.existing_names.add(record.name)
        self.done.add(assessment.target)
        self._thumbnails[assessment.target] = record.thumbnail
        previous = assessment.target
        next_target = self.walk.advance(self.done)
        self._moved_to(previous)
        return CaptureOutcome(assessment, True, record, capture_id, next_target)

    def _record(self, assessment: Assessment, image: np.ndarray, forced: bool) -> CaptureRecord:
        assert assessment.fix is not None and assessment.attitude is not None  # can_capture checked
        target = assessment.target
        name = self._unique_name(target)
        quality = assessment.report.to_dict()
        quality["forced"] = forced
        quality["yaw_pitch_roll_deg"] = [math.degrees(a) for a in assessment.attitude.yaw_pitch_roll]
        rangefinder = assessment.fix.to_dict()
        rangefinder["setup"] = {"horizontal_offset_m": self.setup.horizontal_offset_m,
                                "vertical_offset_m": self.setup.vertical_offset_m}
        return CaptureRecord(
            name=name, point_label=target.label, heading=target.heading, image=image,
            image_bytes=encode_jpeg(image, JPEG_QUALITY), thumbnail=make_thumbnail(image),
            position=assessment.fix.position.copy(), position_sigma_m=assessment.fix.sigma_m.copy(),
            planned=self.plan.get(target.label).position, rotation_wc=assessment.attitude.R_wc.copy(),
            rangefinder=rangefinder, quality=quality, timestamp=assessment.now, forced=forced)

    def _unique_name(self, target: Target) -> str:
        base = f"{target.label}_h{target.heading}"
        name, attempt = f"{base}.jpg", 1
        while name in self.existing_names:
            attempt += 1
            name = f"{base}_r{attempt}.jpg"
        return name

    # --- thumbnails -----------------------------------------------------------------------------

    def set_thumbnail(self, label: str, heading: int, image: np.ndarray) -> None:
        """Show ``image`` (any size; shrunk) for a shot taken earlier, e.g. when resuming."""
        self._thumbnails[Target(label, heading)] = make_thumbnail(_as_bgr_uint8(image))

    def thumbnails(self, label: str | None = None) -> list[np.ndarray | None]:
        """The point's thumbnails for headings 1…8 (``None`` where not shot); default current point."""
        label = label if label is not None else (self.target.label if self.target else None)
        if label is None:
            return [None] * len(HEADINGS)
        self.plan.get(label)
        return [self._thumbnails.get(Target(label, h)) for h in HEADINGS]


def resume_done(summaries: Iterable[CaptureSummary], plan: GridPlan,
                poor_verdicts: Collection[Verdict] = (Verdict.FAIL,)) -> set[Target]:
    """Targets already good from stored captures: the ``done`` set for a resumed session."""
    return compute_coverage(plan, summaries, poor_verdicts=poor_verdicts).done
