"""Plain records going into and coming out of the project file (no SQL, no Qt)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from surveyor.devices.base import SensorSample  # the one sample class: devices make it, db stores it
from surveyor.geometry.camera import CameraModel

ROLES = ("reference", "query")


@dataclass
class NewCapture:
    """Everything one shot stores; :meth:`db.Survey.add_capture` writes it in ONE transaction.

    Attributes
    ----------
    name:
        Unique image name in the survey, e.g. ``"P05_h3.jpg"``.
    image:
        The original encoded image bytes (JPEG/PNG/...), stored unchanged with their SHA-256.
    camera_id:
        Row of :meth:`db.Survey.add_camera`.
    position:
        Camera centre ``C_w`` in world metres, shape (3,).
    rotation_wc:
        ``R_wc`` (camera → world), shape (3, 3).
    role:
        ``"reference"`` or ``"query"``.
    point_label, heading:
        Grid point label (on ``floor_id``, or the only/first floor) and heading 1…8, or ``None``.
    euler_deg:
        The paper's (α, β, γ) in degrees; computed from ``rotation_wc`` when ``None``.
    rangefinder, quality:
        JSON-able dicts: rangefinder readings (metres) and quality scores/flags at the shutter.
    sensor_samples:
        Raw accelerometer/magnetometer/... samples around the shot.
    features:
        Detector name → ``Features.to_bytes()``, cached with the capture.
    """

    name: str
    image: bytes
    camera_id: int
    position: Sequence[float] | np.ndarray
    rotation_wc: Sequence[Sequence[float]] | np.ndarray
    role: str = "reference"
    floor_id: int | None = None
    point_label: str | None = None
    heading: int | None = None
    calibration_id: int | None = None
    euler_deg: Sequence[float] | None = None
    rangefinder: Mapping = field(default_factory=dict)
    quality: Mapping = field(default_factory=dict)
    operator: str = ""
    captured_at: str | None = None
    source: str = ""
    sensor_samples: Sequence[SensorSample] = ()
    features: Mapping[str, bytes] = field(default_factory=dict)


@dataclass(slots=True)
class Capture:
    """A stored capture (without its image bytes: :meth:`db.Survey.image_bytes` reads those).

    ``position`` is ``C_w`` in metres, shape (3,); ``rotation_wc`` is ``R_wc``, shape (3, 3);
    ``euler_deg`` the paper's (α, β, γ) in degrees. A plain record read from the file (slots, not
    frozen: listing thousands must be cheap); changing it changes nothing in the file.
    ``replaced_by`` is the retake that replaced this reference (``None`` while it is current);
    ``deleted_at`` the UTC time it was deleted (``None``: not deleted; a deleted capture is kept,
    restorable, and is never a current capture).

    The listings (:meth:`db.Survey.captures`, :meth:`db.Survey.capture`, …) give a subclass,
    :class:`db.listing.ListedCapture`, that decodes the pose, JSON and image fields of a capture on
    the first access of any of them (issue 14: 20,000 listed in under 200 ms); it reads and changes
    like this class, without the file (it may be closed by then).
    """

    id: int
    name: str
    role: str
    floor_id: int | None
    point_id: int | None
    point_label: str | None
    heading: int | None
    camera_id: int
    calibration_id: int | None
    image_id: int
    position: np.ndarray
    rotation_wc: np.ndarray
    euler_deg: tuple[float, float, float] | None
    rangefinder: dict
    quality: dict
    operator: str
    captured_at: str
    source: str
    image_sha256: str
    image_format: str
    image_size_bytes: int
    width: int
    height: int
    replaced_by: int | None = None
    deleted_at: str | None = None


@dataclass(frozen=True)
class CameraRecord:
    """A stored camera: its id, unique name, COLMAP-style model name and intrinsics."""

    id: int
    name: str
    model: str
    camera: CameraModel
    device_url: str | None


@dataclass(frozen=True)
class GridPointRecord:
    """A stored grid point: planned position and, once surveyed, the measured one (metres)."""

    id: int
    floor_id: int
    label: str
    kind: str
    planned: np.ndarray
    measured: np.ndarray | None


@dataclass(frozen=True)
class CalibrationRecord:
    """A stored calibration (the calibration result of the wizard / `surveyor calibrate`)."""

    id: int
    camera_id: int
    created_at: str
    camera: CameraModel
    rms: float | None
    mean_error: float | None
    per_view_error: dict[str, float]
    used: list[str]
    rejected: dict[str, str]
    board: tuple[int, int] | None
    square_mm: float | None
    std_intrinsics: dict[str, float]
    accepted: bool
    source: str

    def to_json(self) -> dict:
        """The calibration in the ``surveyor calibrate --json`` format of ``cli-json.md``."""
        camera = self.camera
        return {
            "image_size": [camera.width, camera.height],
            "corners": list(self.board) if self.board else None,
            "square_mm": self.square_mm,
            "camera_matrix": camera.K.tolist(),
            "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
            "dist": list(camera.dist),
            "rms": self.rms,
            "mean_error": self.mean_error,
            "per_view_error": dict(self.per_view_error),
            "used": list(self.used),
            "rejected": dict(self.rejected),
            "std_intrinsics": dict(self.std_intrinsics),
            "accepted": self.accepted,
        }


@dataclass(frozen=True)
class ResultRow:
    """One per-query, per-method result of a localization run (metres, milliseconds).

    ``estimate``/``truth`` are (3,) or ``None``; ``error`` says why there is no estimate.
    """

    query: str
    method: str
    estimate: Sequence[float] | None
    truth: Sequence[float] | None = None
    capture_id: int | None = None
    error: str | None = None
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    data: Mapping = field(default_factory=dict)
