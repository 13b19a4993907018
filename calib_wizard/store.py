"""The calibration record of the project file, and the adapter that saves and loads one.

:class:`CalibrationData` (with its :class:`CalibrationView` s) is what ``db.Survey`` stores for a
calibration (``store_calibration`` / ``calibration_data``): enough to show the residuals again
and to recalibrate later — every used view's pose, corners (with their board indices),
residuals and dropped corners — for pinhole and fisheye lenses. This is the only module of the
calibration core that knows that repository API; it does not import :mod:`db` (the core sits
below it), ``survey`` is any object with those methods.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from calib_wizard.board import Board
from calib_wizard.calibrate import CalibrationResult
from calib_wizard.fitting import Fit, ViewPoints
from calib_wizard.uncertainty import projection_uncertainty
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel

LENS_MODELS = ("pinhole", "fisheye")


@dataclass(frozen=True)
class CalibrationView:
    """One view of a calibration, as stored.

    Attributes
    ----------
    used:
        False for a view left out (its reason is in :attr:`CalibrationData.rejected`).
    rvec, tvec_mm:
        Board-to-camera pose ``(3,)`` (used views).
    corner_ids, corners, residuals:
        Board indices ``(M,)`` of the corners used, their pixels ``(M, 2)`` and projected minus
        detected ``(M, 2)`` px.
    rejected_corners:
        Board indices of the corners dropped as outliers.
    """

    name: str
    used: bool = True
    error_px: float | None = None
    rvec: np.ndarray | None = None
    tvec_mm: np.ndarray | None = None
    corner_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    corners: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    residuals: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    rejected_corners: tuple[int, ...] = ()


@dataclass(frozen=True)
class CalibrationData:
    """One calibration with its evidence (what :meth:`CalibrationsMixin.store_calibration` writes).

    Attributes
    ----------
    camera:
        Image size and intrinsics; ``dist`` is OpenCV's ``(k1, k2, p1, p2, k3)`` for a pinhole
        lens and ``(k1, k2, k3, k4)`` for a fisheye one.
    lens_model:
        ``"pinhole"`` or ``"fisheye"``.
    distortion_model:
        The calibration's model name (e.g. ``"k1k2p1p2"``), ``""`` if unknown.
    per_view_error, used, rejected:
        Image name → RMS error (px); the names used; name → why it was left out.
    board, square_mm, board_kind, marker_mm, dictionary:
        Inner corners ``(cols, rows)``, square side, ``"checkerboard"`` or ``"charuco"`` with its
        marker side and ArUco dictionary.
    std_intrinsics, std:
        σ of fx fy cx cy (px), and of every term.
    views:
        The per-view evidence (may be empty for imported intrinsics).
    """

    camera: CameraModel
    lens_model: str = "pinhole"
    distortion_model: str = ""
    rms: float | None = None
    mean_error: float | None = None
    per_view_error: Mapping[str, float] = field(default_factory=dict)
    used: Sequence[str] = ()
    rejected: Mapping[str, str] = field(default_factory=dict)
    board: tuple[int, int] | None = None
    square_mm: float | None = None
    board_kind: str = "checkerboard"
    marker_mm: float | None = None
    dictionary: str | None = None
    std_intrinsics: Mapping[str, float] = field(default_factory=dict)
    std: Mapping[str, float] = field(default_factory=dict)
    accepted: bool = False
    source: str = ""
    views: Sequence[CalibrationView] = ()

    def __post_init__(self) -> None:
        if self.lens_model not in LENS_MODELS:
            raise UserInputError(f"unknown lens model {self.lens_model!r} ({', '.join(LENS_MODELS)})")
        if self.lens_model == "fisheye" and len(self.camera.dist) != 4:
            raise UserInputError("a fisheye calibration has 4 distortion coefficients (k1..k4)")


def _views(result: CalibrationResult) -> list[CalibrationView]:
    views = []
    for name in result.used:
        rvec, tvec = result.poses[name]
        has_board = result.board is not None
        views.append(CalibrationView(
            name=name, used=True, error_px=result.per_view_error[name], rvec=np.ravel(rvec),
            tvec_mm=np.ravel(tvec), corner_ids=result.ids(name), corners=result.image_points[name],
            residuals=result.residuals(name) if has_board else np.zeros((0, 2)),
            rejected_corners=tuple(result.rejected_corners.get(name, ())),
        ))
    views += [CalibrationView(name=name, used=False) for name in result.rejected]
    return views


def to_calibration_data(result: CalibrationResult) -> CalibrationData:
    """The project file's record of ``result``."""
    width, height = result.image_size
    camera = CameraModel(width, height, result.fx, result.fy, result.cx, result.cy,
                         tuple(float(v) for v in result.dist))
    board = result.board
    return CalibrationData(
        camera=camera, lens_model="fisheye" if result.is_fisheye else "pinhole",
        distortion_model=result.model, rms=result.rms, mean_error=result.mean_error,
        per_view_error=result.per_view_error, used=result.used, rejected=result.rejected,
        board=board.pattern_size if board else None, square_mm=board.square_mm if board else None,
        board_kind=board.kind if board else "checkerboard", marker_mm=board.marker_mm if board else None,
        dictionary=board.dictionary if board and board.is_charuco else None,
        std_intrinsics={k: result.std[k] for k in ("fx", "fy", "cx", "cy") if k in result.std},
        std=dict(result.std), accepted=result.accepted,
        source=f"calib_wizard ({result.model}); " + "; ".join(result.notes), views=_views(result),
    )


def save_calibration(survey, result: CalibrationResult, images: Sequence[tuple[str, bytes]] = (), *,
                     camera_name: str = "camera", camera_id: int | None = None) -> int:
    """Store ``result``, its per-view evidence and its view images (``(name, encoded bytes)``)
    in one transaction; return the calibration id.

    ``survey`` is an open :class:`db.Survey`; ``camera_id`` the camera calibrated (``None``
    creates a camera named ``camera_name``).
    """
    return survey.store_calibration(to_calibration_data(result), images=list(images),
                                    camera_id=camera_id, camera_name=camera_name)


def _board(data: CalibrationData) -> Board | None:
    if not (data.board and data.square_mm):
        return None
    try:
        if data.board_kind == "charuco":
            return Board(*data.board, data.square_mm, kind="charuco", marker_mm=data.marker_mm,
                         dictionary=data.dictionary or "")
        return Board(*data.board, data.square_mm)
    except UserInputError:
        return None  # a board this version cannot rebuild: the numbers are still shown


def from_calibration_data(data: CalibrationData) -> CalibrationResult:
    """A stored calibration as a :class:`CalibrationResult` with its poses and corners (residual
    plots work again) and, when the views are there, its projection-uncertainty map."""
    camera = data.camera
    board = _board(data)
    model = data.distortion_model or ("fisheye" if data.lens_model == "fisheye" else "k1k2p1p2k3")
    # the views with a stored pose; built as a dict first so the pose's type is known not None
    poses = {v.name: (v.rvec, v.tvec_mm) for v in data.views
             if v.used and v.rvec is not None and v.tvec_mm is not None}
    used = [v for v in data.views if v.used and v.name in poses]
    full = board.n_corners if board else -1
    result = CalibrationResult(
        image_size=(camera.width, camera.height), board=board, camera_matrix=camera.K,
        dist=np.asarray(camera.dist, np.float64), model=model,
        rms=float(data.rms) if data.rms is not None else float("nan"),
        per_view_error=dict(data.per_view_error), rejected=dict(data.rejected),
        std=dict(data.std or data.std_intrinsics), notes=[data.source] if data.source else [],
        poses=poses,
        image_points={v.name: v.corners.astype(np.float32) for v in used},
        corner_ids={v.name: v.corner_ids for v in used if len(v.corner_ids) != full},
        rejected_corners={v.name: list(v.rejected_corners) for v in used if v.rejected_corners},
    )
    if board is not None and len(used) >= 3 and set(result.per_view_error) == {v.name for v in used}:
        obj = board.object_points()
        views = {v.name: ViewPoints(v.name, v.corners, obj[v.corner_ids], v.corner_ids) for v in used}
        names = sorted(views)
        fit = Fit(model, names, result.rms, result.camera_matrix, result.dist, result.std,
                  np.array([result.per_view_error[n] for n in names]),
                  [np.asarray(result.poses[n][0]) for n in names],
                  [np.asarray(result.poses[n][1]) for n in names])
        result.uncertainty = projection_uncertainty(fit, views, result.image_size)
    return result


def load_calibration(survey, calibration_id: int) -> tuple[CalibrationResult, list[tuple[str, bytes]]]:
    """A stored calibration as a :class:`CalibrationResult` and its images."""
    data = survey.calibration_data(calibration_id)
    return from_calibration_data(data), survey.calibration_images(calibration_id)
