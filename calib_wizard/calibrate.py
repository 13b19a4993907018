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
- Outlier views are rejected one at a time (worst first) while their error exceeds
  ``max(2 × median, median + 3 robust σ)``, at most 20 % of the views, never below the minimum.
- Views are calibrated in name order, so the input order never changes the result.
- A cross-validation figure in the spirit of mrcal: calibrate the two halves of the views (even /
  odd in name order) and map a pixel grid from one half's model to the other's after the best
  common rotation; the displacement (px) says how well the data pin the model down.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib_wizard.board import Board
from calib_wizard.detect import Detection
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel
from surveyor.progress import Progress, report

#: The fewest views a calibration is attempted with (Zhang's method needs 3 poses).
MIN_VIEWS = 3
#: Mean reprojection error (px) under which a calibration is accepted (the paper's §2.2).
ACCEPTANCE_PX = 0.5

MODELS = ("auto", "k1k2", "k1k2p1p2", "k1k2k3", "k1k2p1p2k3", "fisheye")
_PINHOLE_FLAGS = {
    "k1k2": cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3,
    "k1k2p1p2": cv2.CALIB_FIX_K3,
    "k1k2k3": cv2.CALIB_ZERO_TANGENT_DIST,
    "k1k2p1p2k3": 0,
}
#: The optional groups of distortion terms and the model of each combination of them.
_GROUPS = (("p1", "p2"), ("k3",))
_MODEL_OF = {
    frozenset(): "k1k2",
    frozenset({("p1", "p2")}): "k1k2p1p2",
    frozenset({("k3",)}): "k1k2k3",
    frozenset({("p1", "p2"), ("k3",)}): "k1k2p1p2k3",
}
_STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
#: A coefficient is significant above this many standard deviations.
SIGNIFICANT_SIGMA = 3.0
#: ... and useful when the RMS drops by at least this fraction.
USEFUL_RMS_DROP = 0.01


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
class CrossValidation:
    """Two halves of the views calibrated apart and compared.

    Attributes
    ----------
    halves:
        The view names of each half.
    grid:
        Displacement in pixels when mapping a pixel through half A's model into half B's, on a
        regular grid over the image, shape ``(rows, cols)``; ``grid_x``/``grid_y`` its pixel
        coordinates (``(cols,)`` and ``(rows,)``).
    """

    halves: tuple[list[str], list[str]]
    grid: np.ndarray
    grid_x: np.ndarray
    grid_y: np.ndarray

    @property
    def median_px(self) -> float:
        return float(np.median(self.grid))

    @property
    def p95_px(self) -> float:
        return float(np.percentile(self.grid, 95))

    @property
    def max_px(self) -> float:
        return float(self.grid.max())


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
        View name → detected corners ``(N, 2)``.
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

    def project(self, name: str) -> np.ndarray:
        """Board corners of view ``name`` projected with this model, ``(N, 2)`` px."""
        if self.board is None:
            raise KeyError(name)
        rvec, tvec = self.poses[name]
        return _project(self.board.object_points(), rvec, tvec, self.camera_matrix, self.dist, self.model)

    def residuals(self, name: str) -> np.ndarray:
        """Projected minus detected corners of view ``name``, ``(N, 2)`` px."""
        return self.project(name) - self.image_points[name]

    def camera_model(self) -> CameraModel:
        """The pinhole :class:`CameraModel` (raises ValueError for fisheye, which it cannot hold)."""
        if self.is_fisheye:
            raise ValueError("a fisheye calibration has no pinhole CameraModel")
        width, height = self.image_size
        return CameraModel(width, height, self.fx, self.fy, self.cx, self.cy,
                           tuple(float(v) for v in self.dist))


# --- fitting ----------------------------------------------------------------------------------


@dataclass
class _Fit:
    model: str
    names: list[str]
    rms: float
    K: np.ndarray
    dist: np.ndarray
    std: dict[str, float]
    errors: np.ndarray
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]


def _project(obj, rvec, tvec, K, dist, model) -> np.ndarray:
    if model == "fisheye":
        projected, _ = cv2.fisheye.projectPoints(
            np.asarray(obj, np.float64).reshape(-1, 1, 3), rvec, tvec, K, dist
        )
    else:
        projected, _ = cv2.projectPoints(np.asarray(obj, np.float64), rvec, tvec, K, dist)
    return projected.reshape(-1, 2)


def _fit(model: str, names: list[str], points: dict[str, np.ndarray], board: Board,
         image_size: tuple[int, int]) -> _Fit:
    obj = board.object_points()
    if model == "fisheye":
        objs = [obj.reshape(-1, 1, 3).astype(np.float64) for _ in names]
        imgs = [points[n].reshape(-1, 1, 2).astype(np.float64) for n in names]
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        try:
            rms, K, dist, rvecs, tvecs = cv2.fisheye.calibrate(
                objs, imgs, image_size, None, None, flags=flags, criteria=_CRITERIA
            )
        except cv2.error as error:
            raise UserInputError(f"the fisheye calibration did not converge ({error.err})") from None
        dist = dist.ravel()
        errors = np.array([
            np.sqrt(np.mean(np.sum((_project(obj, r, t, K, dist, model) - points[n]) ** 2, axis=1)))
            for n, r, t in zip(names, rvecs, tvecs, strict=True)
        ])
        return _Fit(model, names, float(rms), K, dist, {}, errors,
                    [np.ravel(r) for r in rvecs], [np.ravel(t) for t in tvecs])
    objs = [obj for _ in names]
    imgs = [points[n].reshape(-1, 1, 2).astype(np.float32) for n in names]
    rms, K, dist, rvecs, tvecs, std_in, _, errors = cv2.calibrateCameraExtended(
        objs, imgs, image_size, None, None, flags=_PINHOLE_FLAGS[model], criteria=_CRITERIA
    )
    std = dict(zip(_STD_NAMES, (float(v) for v in std_in.ravel()[: len(_STD_NAMES)]), strict=True))
    return _Fit(model, names, float(rms), K, dist.ravel()[:5].copy(), std, errors.ravel(),
                [np.ravel(r) for r in rvecs], [np.ravel(t) for t in tvecs])


def _worse_conditioned(simple: _Fit, richer: _Fit) -> bool:
    """True when freeing terms more than doubles the σ of any of fx, fy, cx, cy."""
    return any(richer.std[k] > 2.0 * max(simple.std[k], 1e-12) for k in ("fx", "fy", "cx", "cy"))


def _judge(current: _Fit, richer: _Fit, terms: tuple[str, ...]) -> tuple[bool, str]:
    """Whether adding ``terms`` (current → richer) is significant, useful and stable, and why."""
    sigmas = max(abs(richer.dist[_STD_NAMES.index(t) - 4]) / max(richer.std[t], 1e-12) for t in terms)
    drop = 1.0 - richer.rms / current.rms
    label = " and ".join(terms)
    if sigmas < SIGNIFICANT_SIGMA:
        return False, f"{label} left out: not significant ({sigmas:.1f} σ)"
    if drop < USEFUL_RMS_DROP:
        return False, f"{label} left out: RMS improves only {100 * drop:.1f} %"
    if _worse_conditioned(current, richer):
        return False, f"{label} left out: the fit becomes degenerate (σ of the intrinsics more than doubles)"
    return True, f"{label} used ({sigmas:.0f} σ, RMS −{100 * drop:.1f} %)"


def _select_model(names, points, board, image_size, notes: list[str] | None) -> _Fit:
    """The ``"auto"`` model: greedy forward selection from k1 k2.

    Each round tries every remaining group (tangential p1 p2; k3) on top of the current model and
    adds the accepted one with the lowest RMS; trying both keeps a large missing k3 from hiding
    real tangential terms (and the reverse). The verdicts of the last round explain the rest.
    """
    current = _fit("k1k2", names, points, board, image_size)
    added: frozenset[tuple[str, ...]] = frozenset()
    verdicts: dict[tuple[str, ...], str] = {}
    while True:
        accepted = []
        for terms in _GROUPS:
            if terms in added:
                continue
            richer = _fit(_MODEL_OF[added | {terms}], names, points, board, image_size)
            ok, verdicts[terms] = _judge(current, richer, terms)
            if ok:
                accepted.append((richer.rms, terms, richer))
        if not accepted:
            break
        _, terms, current = min(accepted, key=lambda item: item[0])
        added = added | {terms}
        if notes is not None:
            notes.append(verdicts.pop(terms))
    if notes is not None:
        notes.extend(verdicts[t] for t in _GROUPS if t not in added)
    return current


def _outlier(fit: _Fit) -> tuple[int, str] | None:
    """Index and reason of the worst view if it is an outlier (see module docstring)."""
    errors = fit.errors
    median = float(np.median(errors))
    robust_sigma = 1.4826 * float(np.median(np.abs(errors - median)))
    threshold = max(2.0 * median, median + 3.0 * robust_sigma)
    worst = int(np.argmax(errors))
    if errors[worst] <= threshold:
        return None
    return worst, (
        f"outlier: reprojection error {errors[worst]:.2f} px, {errors[worst] / median:.1f}× the "
        f"median {median:.2f} px"
    )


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
    names = [d.name for d in detections]
    if len(set(names)) != len(names):
        raise UserInputError("two views have the same name; view names must be unique")
    rejected: dict[str, str] = {}
    points: dict[str, np.ndarray] = {}
    sizes = set()
    for detection in sorted(detections, key=lambda d: d.name):
        if detection.name in options.exclude:
            rejected[detection.name] = "dropped by the user"
        elif not detection.found:
            rejected[detection.name] = detection.reason or "board not found"
        elif detection.corners.shape != (board.n_corners, 2):
            rejected[detection.name] = f"wrong number of corners ({len(detection.corners)})"
        else:
            points[detection.name] = np.asarray(detection.corners, np.float32)
            sizes.add(tuple(detection.image_size))
    if len(sizes) > 1:
        shown = ", ".join(f"{w}×{h}" for w, h in sorted(sizes))
        raise UserInputError(
            f"the views have different image sizes ({shown}); calibrate one camera mode at a time"
        )
    if len(points) < MIN_VIEWS:
        raise UserInputError(
            f"need at least {MIN_VIEWS} views with the board found, have {len(points)}"
            + (f" ({len(detections)} images)" if detections else "")
        )
    image_size = sizes.pop()
    used = sorted(points)
    max_rejections = int(options.max_rejected_fraction * len(used))
    notes: list[str] = []

    def fit(names_: list[str], with_notes: bool) -> _Fit:
        if options.model == "auto":
            return _select_model(names_, points, board, image_size, notes if with_notes else None)
        return _fit(options.model, names_, points, board, image_size)

    report(progress, 0.05, f"calibrating {len(used)} views")
    result_fit = fit(used, with_notes=False)
    n_rejected = 0
    while options.reject_outliers and n_rejected < max_rejections and len(used) > MIN_VIEWS + 1:
        found = _outlier(result_fit)
        if found is None:
            break
        index, reason = found
        rejected[used[index]] = reason
        used = used[:index] + used[index + 1 :]
        n_rejected += 1
        report(progress, 0.05 + 0.5 * n_rejected / max(max_rejections, 1), f"dropped {len(rejected)} view(s)")
        result_fit = fit(used, with_notes=False)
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
        image_points={n: points[n] for n in used}, notes=notes,
        acceptance_px=options.acceptance_px,
    )
    if options.cross_validate:
        if len(used) >= 2 * (MIN_VIEWS + 1):
            halves = (used[0::2], used[1::2])
            fit_a = _fit(result.model, halves[0], points, board, image_size)
            report(progress, 0.8, "cross-validating")
            fit_b = _fit(result.model, halves[1], points, board, image_size)
            result.cross_validation = _compare(fit_a, fit_b, image_size, halves)
        else:
            notes.append(f"no cross-validation: needs {2 * (MIN_VIEWS + 1)} views")
    report(progress, 1.0, "calibrated")
    return result


# --- cross-validation -----------------------------------------------------------------------


def pixel_rays(pixels: np.ndarray, K: np.ndarray, dist: np.ndarray, model: str) -> np.ndarray:
    """Unit viewing rays ``(N, 3)`` of pixels ``(N, 2)`` under a model."""
    pixels = np.asarray(pixels, np.float64).reshape(-1, 1, 2)
    if model == "fisheye":
        normalized = cv2.fisheye.undistortPoints(pixels, K, dist)
    else:
        normalized = cv2.undistortPoints(pixels, K, dist, R=np.eye(3), P=np.eye(3), criteria=_CRITERIA)
    rays = np.concatenate([normalized.reshape(-1, 2), np.ones((len(pixels), 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _compare(a: _Fit, b: _Fit, image_size, halves, cells: int = 24) -> CrossValidation:
    width, height = image_size
    cols = cells
    rows = max(2, round(cells * height / width))
    xs = np.linspace(0, width - 1, cols)
    ys = np.linspace(0, height - 1, rows)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    rays_a = pixel_rays(grid, a.K, a.dist, a.model)
    rays_b = pixel_rays(grid, b.K, b.dist, b.model)
    # Best rotation taking A's rays onto B's (Kabsch): a small rotation is not a disagreement
    # about the lens, only about where the camera points.
    u, _, vt = np.linalg.svd(rays_a.T @ rays_b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    rotated = rays_a @ rotation.T
    rvec, _ = cv2.Rodrigues(np.eye(3))
    if b.model == "fisheye":
        mapped, _ = cv2.fisheye.projectPoints(rotated.reshape(-1, 1, 3), rvec, np.zeros(3), b.K, b.dist)
    else:
        mapped, _ = cv2.projectPoints(rotated, rvec, np.zeros(3), b.K, b.dist)
    shift = np.linalg.norm(mapped.reshape(-1, 2) - grid, axis=1).reshape(rows, cols)
    return CrossValidation((list(halves[0]), list(halves[1])), shift, xs, ys)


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

