"""Zhang calibration with model selection, outlier-view rejection and cross-validation.

:func:`calibrate` takes the detections of a session and returns a :class:`CalibrationResult`:

- ``cv2.calibrateCameraExtended`` everywhere, so every fit carries the standard deviation of each
  parameter and the per-view RMS errors.
- Distortion model ``"auto"``: start from radial k1, k2; add tangential p1, p2 and k3 (greedy
  forward selection), each only when it is *significant* (some coefficient above 3 σ) **and**
  *useful* (the RMS drops by at least 1 %) **and** the fit stays well conditioned (no
  intrinsic's σ more than doubles). Freeing k3 on few views gives degenerate fits whose RMS
  barely changes (measured on the shared Bouguet sets), which only the standard deviations
  reveal.
- Outliers: first single corners beyond 5× the median corner residual (≥ 0.5 px) are left out (the view
  stays); then whole views, one at a time (worst first), while their error exceeds
  ``max(2 × median, median + 3 robust σ, 0.3 px)``, at most 20 % of the views, never below the minimum.
  Views may use any subset of the board's corners (partial ChArUco views, dropped corners).
- Views are calibrated in name order, so the input order never changes the result.
- A cross-validation figure in the spirit of mrcal: calibrate the two halves of the views (even /
  odd in name order) and map a pixel grid from one half's model to the other's after the best
  common rotation; the displacement (px) says how well the data pin the model down.
- A projection-uncertainty map from the parameter covariance (:mod:`calib_wizard.uncertainty`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib_wizard.board import Board
from calib_wizard.detect import Detection
from calib_wizard.fitting import (
    MODELS,
    Fit,
    ViewPoints,
    corner_outliers,
    fit_model,
    project_points,
    select_model,
    view_outlier,
)
from calib_wizard.uncertainty import CrossValidation, UncertaintyMap, compare_halves, projection_uncertainty
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel
from surveyor.progress import Progress, report

#: The fewest views a calibration is attempted with (Zhang's method needs 3 poses).
MIN_VIEWS = 3
#: The fewest corners a view is used with (the pose of a plane needs 4; a few more keep it stable).
MIN_CORNERS = 6
#: Mean reprojection error (px) under which a calibration is accepted (the paper's §2.2).
ACCEPTANCE_PX = 0.5

@dataclass(frozen=True)
class CalibrationOptions:
    """How to calibrate.

    Attributes
    ----------
    model:
        ``"auto"`` (model selection), a fixed pinhole model (``"k1k2"``, ``"k1k2p1p2"``,
        ``"k1k2k3"``, ``"k1k2p1p2k3"``) or ``"fisheye"`` (OpenCV's equidistant model, k1..k4).
    reject_outliers:
        Drop outlier views iteratively (see module docstring).
    exclude:
        View names the user dropped; reported as rejected "dropped by the user".
    acceptance_px:
        Bar for ``accepted`` on the mean per-view error, pixels.
    cross_validate:
        Compute the two-halves cross-validation figure.
    """

    model: str = "auto"
    reject_outliers: bool = True
    exclude: frozenset[str] = frozenset()
    acceptance_px: float = ACCEPTANCE_PX
    cross_validate: bool = True
    max_rejected_fraction: float = 0.2

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise UserInputError(
                f"unknown distortion model {self.model!r}; choose one of {', '.join(MODELS)}"
            )


@dataclass
class CalibrationResult:
    """One calibration: intrinsics, distortion, errors, uncertainty and the evidence.

    Attributes
    ----------
    image_size:
        ``(width, height)`` in pixels.
    board:
        The board (``None`` for an import from a format that does not record it).
    camera_matrix:
        ``(3, 3)`` K.
    dist:
        Pinhole: ``(k1, k2, p1, p2, k3)``; fisheye: ``(k1, k2, k3, k4)``.
    model:
        The distortion model actually used (one of :data:`MODELS` except ``"auto"``).
    rms:
        OpenCV's overall RMS reprojection error, px.
    per_view_error:
        Per-view RMS reprojection error, px, by view name (used views only).
    rejected:
        View name → why it was not used (not found, outlier, dropped by the user).
    std:
        Standard deviations of ``fx fy cx cy k1 k2 p1 p2 k3`` (0 for fixed terms); empty for
        fisheye, whose OpenCV solver does not report them.
    poses:
        View name → ``(rvec (3,), tvec (3,) mm)`` board-to-camera.
    image_points:
        View name → detected corners ``(M, 2)`` (the ones used).
    corner_ids:
        View name → board indices of ``image_points`` for views that do not use every corner
        (a partial ChArUco view, dropped corners); views not listed use all, in board order.
    rejected_corners:
        View name → board indices of the corners dropped as outliers (the view itself is used).
    uncertainty:
        The projection-uncertainty map (pinhole and fisheye), ``None`` if not computed.
    notes:
        Why the model is what it is, what was rejected, in plain words.
    """

    image_size: tuple[int, int]
    board: Board | None
    camera_matrix: np.ndarray
    dist: np.ndarray
    model: str
    rms: float
    per_view_error: dict[str, float]
    rejected: dict[str, str] = field(default_factory=dict)
    std: dict[str, float] = field(default_factory=dict)
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)
    image_points: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    notes: list[str] = field(default_factory=list)
    cross_validation: CrossValidation | None = None
    acceptance_px: float = ACCEPTANCE_PX
    corner_ids: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    rejected_corners: dict[str, list[int]] = field(default_factory=dict)
    uncertainty: UncertaintyMap | None = None

    @property
    def used(self) -> list[str]:
        return list(self.per_view_error)

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    @property
    def mean_error(self) -> float:
        """Mean of the per-view errors, px (what the paper's 0.5 px bar applies to)."""
        return float(np.mean(list(self.per_view_error.values()))) if self.per_view_error else float("nan")

    @property
    def accepted(self) -> bool:
        return bool(self.mean_error < self.acceptance_px)

    @property
    def is_fisheye(self) -> bool:
        return self.model == "fisheye"

    def relative_std(self) -> dict[str, float]:
        """σ/value of fx, fy, cx, cy (empty when σ is unknown)."""
        values = {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}
        return {k: self.std[k] / abs(v) for k, v in values.items() if k in self.std and v}

    def ids(self, name: str) -> np.ndarray:
        """Board indices of the corners view ``name`` uses, ``(M,)``."""
        if name in self.corner_ids:
            return np.asarray(self.corner_ids[name], np.int64)
        return np.arange(len(self.image_points[name]))

    def has_residuals(self, name: str) -> bool:
        """Whether view ``name`` has what :meth:`residuals` needs (a pose, corners that are known
        to be which board corners, the board)."""
        if self.board is None or name not in self.poses or name not in self.image_points:
            return False
        return name in self.corner_ids or len(self.image_points[name]) == self.board.n_corners

    def project(self, name: str) -> np.ndarray:
        """The corners view ``name`` uses, projected with this model, ``(M, 2)`` px."""
        if self.board is None:
            raise KeyError(name)
        rvec, tvec = self.poses[name]
        obj = self.board.object_points()[self.ids(name)]
        return project_points(obj, rvec, tvec, self.camera_matrix, self.dist, self.model)

    def residuals(self, name: str) -> np.ndarray:
        """Projected minus detected corners of view ``name``, ``(M, 2)`` px."""
        return self.project(name) - self.image_points[name]

    def camera_model(self) -> CameraModel:
        """The pinhole :class:`CameraModel` (raises ValueError for fisheye, which it cannot hold)."""
        if self.is_fisheye:
            raise ValueError("a fisheye calibration has no pinhole CameraModel")
        width, height = self.image_size
        return CameraModel(width, height, self.fx, self.fy, self.cx, self.cy,
                           tuple(float(v) for v in self.dist))


def _usable_views(detections: Sequence[Detection], board: Board, exclude: frozenset[str],
                  rejected: dict[str, str]) -> tuple[dict[str, ViewPoints], tuple[int, int]]:
    """The views with enough corners, by name, and their common image size; the others go to
    ``rejected`` with their reason."""
    names = [d.name for d in detections]
    if len(set(names)) != len(names):
        raise UserInputError("two views have the same name; view names must be unique")
    obj = board.object_points()
    views: dict[str, ViewPoints] = {}
    sizes: set[tuple[int, int]] = set()
    for detection in sorted(detections, key=lambda d: d.name):
        ids = detection.corner_ids(board) if detection.found else None
        if detection.name in exclude:
            rejected[detection.name] = "dropped by the user"
        elif ids is None or detection.corners is None or detection.image_size is None:
            rejected[detection.name] = detection.reason or "board not found"
        elif len(ids) != len(detection.corners) or len(ids) < MIN_CORNERS or ids.max() >= board.n_corners:
            rejected[detection.name] = f"wrong number of corners ({len(detection.corners)})"
        else:
            views[detection.name] = ViewPoints(detection.name, np.asarray(detection.corners, np.float32),
                                               obj[ids], ids)
            width, height = detection.image_size
            sizes.add((width, height))
    if len(sizes) > 1:
        shown = ", ".join(f"{w}×{h}" for w, h in sorted(sizes))
        raise UserInputError(
            f"the views have different image sizes ({shown}); calibrate one camera mode at a time"
        )
    if len(views) < MIN_VIEWS:
        raise UserInputError(
            f"need at least {MIN_VIEWS} views with the board found, have {len(views)}"
            + (f" ({len(detections)} images)" if detections else "")
        )
    return views, sizes.pop()


def _drop_corner_outliers(fit: Fit, views: dict[str, ViewPoints], notes: list[str]) -> dict[str, list[int]]:
    """Leave out single corners far off the fit (in ``views``); their board indices by view."""
    outliers, threshold = corner_outliers(fit, views)
    dropped: dict[str, list[int]] = {}
    for name, mask in outliers.items():
        view = views[name]
        if len(view.ids) - int(mask.sum()) < MIN_CORNERS:
            continue  # nearly every corner off: a bad view, for the view-level test
        dropped[name] = [int(i) for i in view.ids[mask]]
        views[name] = view.without(mask)
    if dropped:
        total = sum(len(v) for v in dropped.values())
        notes.append(f"dropped {total} single corner(s) in {len(dropped)} view(s): residual above "
                     f"{threshold:.2f} px")
    return dropped


def calibrate(
    detections: Sequence[Detection],
    board: Board,
    options: CalibrationOptions | None = None,
    *,
    progress: Progress | None = None,
) -> CalibrationResult:
    """Calibrate a camera from board detections.

    Parameters
    ----------
    detections:
        One per image; those without corners are reported in ``rejected`` with their reason.
        All found views must share one image size.
    board:
        The board the corners belong to.
    options:
        See :class:`CalibrationOptions`.
    progress:
        Progress and cancellation (``Cancelled`` is raised between fits).

    Raises
    ------
    UserInputError
        Fewer than :data:`MIN_VIEWS` usable views, mixed image sizes, duplicate view names.
    """
    options = options or CalibrationOptions()
    rejected: dict[str, str] = {}
    views, image_size = _usable_views(detections, board, options.exclude, rejected)
    used = sorted(views)
    max_rejections = int(options.max_rejected_fraction * len(used))
    notes: list[str] = []

    def fit(names_: list[str], with_notes: bool = False) -> Fit:
        if options.model == "auto":
            return select_model(names_, views, image_size, notes if with_notes else None)
        return fit_model(options.model, names_, views, image_size)

    report(progress, 0.05, f"calibrating {len(used)} views")
    result_fit = fit(used)
    rejected_corners: dict[str, list[int]] = {}
    if options.reject_outliers:
        rejected_corners = _drop_corner_outliers(result_fit, views, notes)
        if rejected_corners:
            result_fit = fit(used)
    n_rejected = 0
    while options.reject_outliers and n_rejected < max_rejections and len(used) > MIN_VIEWS + 1:
        found = view_outlier(result_fit)
        if found is None:
            break
        index, reason = found
        rejected[used[index]] = reason
        rejected_corners.pop(used[index], None)
        used = used[:index] + used[index + 1 :]
        n_rejected += 1
        report(progress, 0.05 + 0.5 * n_rejected / max(max_rejections, 1), f"dropped {len(rejected)} view(s)")
        result_fit = fit(used)
    # Explain the final model on the final views.
    result_fit = fit(used, with_notes=True)
    if options.model != "auto":
        notes.append(f"distortion model fixed to {options.model}")
    report(progress, 0.6, "cross-validating")
    result = CalibrationResult(
        image_size=image_size, board=board, camera_matrix=result_fit.K, dist=result_fit.dist,
        model=result_fit.model, rms=result_fit.rms,
        per_view_error={n: float(e) for n, e in zip(used, result_fit.errors, strict=True)},
        rejected=rejected, std=result_fit.std,
        poses={n: (r, t) for n, r, t in zip(used, result_fit.rvecs, result_fit.tvecs, strict=True)},
        image_points={n: views[n].image for n in used}, notes=notes,
        acceptance_px=options.acceptance_px,
        corner_ids={n: views[n].ids for n in used if len(views[n].ids) != board.n_corners},
        rejected_corners=rejected_corners,
        uncertainty=projection_uncertainty(result_fit, views, image_size),
    )
    if options.cross_validate:
        result.cross_validation = _cross_validate(result, views, notes, progress)
    report(progress, 1.0, "calibrated")
    return result


def _cross_validate(result: CalibrationResult, views: dict[str, ViewPoints], notes: list[str],
                    progress: Progress | None) -> CrossValidation | None:
    """The two halves of the used views (even / odd in name order), each fitted alone."""
    used = result.used
    if len(used) < 2 * (MIN_VIEWS + 1):
        notes.append(f"no cross-validation: needs {2 * (MIN_VIEWS + 1)} views")
        return None
    halves = (used[0::2], used[1::2])
    fit_a = fit_model(result.model, halves[0], views, result.image_size)
    report(progress, 0.8, "cross-validating")
    fit_b = fit_model(result.model, halves[1], views, result.image_size)
    return compare_halves(fit_a, fit_b, result.image_size, halves)


def undistort_image(image: np.ndarray, result: CalibrationResult, alpha: float = 0.0) -> np.ndarray:
    """The image with the lens distortion removed (same size; ``alpha`` as in
    ``getOptimalNewCameraMatrix``: 0 crops to valid pixels, 1 keeps all source pixels)."""
    size = result.image_size
    if result.is_fisheye:
        new_k = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
            result.camera_matrix, result.dist, size, np.eye(3), balance=alpha
        )
        return cv2.fisheye.undistortImage(image, result.camera_matrix, result.dist, Knew=new_k)
    new_k, _ = cv2.getOptimalNewCameraMatrix(result.camera_matrix, result.dist, size, alpha, size)
    return cv2.undistort(image, result.camera_matrix, result.dist, None, new_k)

