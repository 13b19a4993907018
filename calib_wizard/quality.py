"""Guidance while capturing: coverage, the X/Y/Size/Skew bars, the paper's checklist, readiness.

- Coverage: the image is cut into a grid of cells; a cell is covered when some view put a corner
  in it. Distortion is only pinned down where corners were seen, so the corners matter most.
- Bars after ROS ``camera_calibration``: per view ``X`` and ``Y`` (board position, 0..1), ``Size``
  (sqrt of the board's area over the image area) and ``Skew`` (how far the board's corner angle
  is from 90°, ×2, capped at 1); each bar is the spread seen so far over a target range
  (0.7, 0.7, 0.4, 0.5). A view within L1 distance 0.2 of an earlier one in these four numbers
  adds nothing new (ROS's ``is_good_sample``).
- The paper's pattern (§2.2): board at the four corners and the centre of the image, seen from
  the front, left, right, above and below, tilt ≤ 45°; tilt and direction come from the board
  pose (with a guessed camera until a calibration exists).
- Ready: enough views, enough coverage, and a preliminary calibration with a small RMS and
  relative standard deviations of fx, fy, cx, cy under a few per cent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib_wizard.board import Board

BAR_NAMES = ("X", "Y", "Size", "Skew")
BAR_RANGES = (0.7, 0.7, 0.4, 0.5)
#: L1 distance in (X, Y, Size, Skew) under which a view adds nothing new.
REDUNDANT_DISTANCE = 0.2
POSITIONS = ("top-left", "top-right", "bottom-left", "bottom-right", "centre")
DIRECTIONS = ("front", "left", "right", "above", "below")
#: The paper's largest angle between the board and the image plane, degrees.
MAX_TILT_DEG = 45.0
#: Below this tilt a view counts as "front", degrees.
FRONT_TILT_DEG = 15.0


@dataclass(frozen=True)
class ViewQuality:
    """What one view contributes.

    Attributes
    ----------
    params:
        ``(X, Y, Size, Skew)``, each in [0, 1].
    position:
        One of :data:`POSITIONS`, or ``"edge"`` between them.
    direction:
        One of :data:`DIRECTIONS`.
    tilt_deg:
        Angle between the board plane and the image plane, degrees.
    """

    params: tuple[float, float, float, float]
    position: str
    direction: str
    tilt_deg: float


def _outer_corners(corners: np.ndarray, board: Board, ids: np.ndarray | None) -> np.ndarray:
    """The board's four outer inner corners in the image (through the homography of the visible
    corners when some are missing)."""
    if ids is None:
        grid = np.asarray(corners, np.float64).reshape(board.rows, board.cols, 2)
        return np.array([grid[0, 0], grid[0, -1], grid[-1, -1], grid[-1, 0]])
    plane = board.object_points()[:, :2].astype(np.float64)
    homography, _ = cv2.findHomography(plane[ids], np.asarray(corners, np.float64), 0)
    outer = plane[[0, board.cols - 1, board.n_corners - 1, board.n_corners - board.cols]]
    return cv2.perspectiveTransform(outer.reshape(-1, 1, 2), homography).reshape(-1, 2)


def _cross(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def guess_camera_matrix(image_size: tuple[int, int]) -> np.ndarray:
    """A stand-in K before any calibration: centred, focal length = image width (≈53° HFOV)."""
    width, height = image_size
    return np.array([[width, 0, width / 2], [0, width, height / 2], [0, 0, 1]], np.float64)


def view_quality(corners: np.ndarray, board: Board, image_size: tuple[int, int],
                 camera_matrix: np.ndarray | None = None, dist: np.ndarray | None = None,
                 ids: np.ndarray | None = None) -> ViewQuality:
    """Position, size, skew, tilt and viewing direction of one view (corners ``(M, 2)`` px, the
    board corners ``ids``, or all of them in order when ``None``)."""
    width, height = image_size
    a, b, c, d = _outer_corners(corners, board, ids)
    area = 0.5 * abs(_cross(b - a, c - a)) + 0.5 * abs(_cross(c - a, d - a))
    border = np.sqrt(area)
    mean = np.asarray(corners).reshape(-1, 2).mean(axis=0)
    px = min(1.0, max(0.0, (mean[0] - border / 2) / max(width - border, 1.0)))
    py = min(1.0, max(0.0, (mean[1] - border / 2) / max(height - border, 1.0)))
    size = float(np.sqrt(area / (width * height)))
    ab, cb = a - b, c - b
    angle = np.arccos(np.clip(ab @ cb / (np.linalg.norm(ab) * np.linalg.norm(cb)), -1, 1))
    skew = min(1.0, 2.0 * abs(np.pi / 2 - angle))

    K = camera_matrix if camera_matrix is not None else guess_camera_matrix(image_size)
    dist = np.zeros(5) if dist is None else dist
    obj = board.object_points() if ids is None else board.object_points()[ids]
    ok, rvec, _ = cv2.solvePnP(obj, np.asarray(corners, np.float64).reshape(-1, 1, 2),
                               K, dist, flags=cv2.SOLVEPNP_IPPE)
    normal = cv2.Rodrigues(rvec)[0][:, 2] if ok else np.array([0.0, 0.0, 1.0])
    normal = -normal if normal[2] > 0 else normal  # the board normal pointing back to the camera
    tilt = float(np.degrees(np.arccos(min(1.0, -normal[2]))))
    if tilt < FRONT_TILT_DEG:
        direction = "front"
    elif abs(normal[0]) >= abs(normal[1]):
        # A camera to the board's left sees the normal turned toward +x (camera frame).
        direction = "left" if normal[0] > 0 else "right"
    else:
        direction = "above" if normal[1] > 0 else "below"

    fx, fy = mean[0] / width, mean[1] / height
    column = "left" if fx < 1 / 3 else "right" if fx > 2 / 3 else "middle"
    row = "top" if fy < 1 / 3 else "bottom" if fy > 2 / 3 else "middle"
    if column == "middle" and row == "middle":
        position = "centre"
    elif column != "middle" and row != "middle":
        position = f"{row}-{column}"
    else:
        position = "edge"
    return ViewQuality((float(px), float(py), size, float(skew)), position, direction, tilt)


def is_redundant(new: ViewQuality, existing: Sequence[ViewQuality]) -> bool:
    """True when ``new`` is within :data:`REDUNDANT_DISTANCE` (L1) of an existing view."""
    if not existing:
        return False
    distances = [sum(abs(p - q) for p, q in zip(new.params, old.params, strict=True)) for old in existing]
    return bool(min(distances) <= REDUNDANT_DISTANCE)


def bars(views: Sequence[ViewQuality]) -> dict[str, float]:
    """ROS-style progress per bar (X, Y, Size, Skew), each in [0, 1]."""
    if not views:
        return dict.fromkeys(BAR_NAMES, 0.0)
    params = np.array([v.params for v in views])
    low, high = params.min(axis=0), params.max(axis=0)
    low[2:] = 0.0  # size and skew count from zero: one large, skewed view fills them
    return {name: float(min((h - lo) / r, 1.0))
            for name, lo, h, r in zip(BAR_NAMES, low, high, BAR_RANGES, strict=True)}


def coverage_grid(corner_sets: Sequence[np.ndarray], image_size: tuple[int, int],
                  cells: tuple[int, int] = (8, 6)) -> np.ndarray:
    """Corner counts per image cell, shape ``(cells_y, cells_x)`` (int)."""
    width, height = image_size
    nx, ny = cells
    grid = np.zeros((ny, nx), int)
    for corners in corner_sets:
        pts = np.asarray(corners).reshape(-1, 2)
        ix = np.clip((pts[:, 0] / width * nx).astype(int), 0, nx - 1)
        iy = np.clip((pts[:, 1] / height * ny).astype(int), 0, ny - 1)
        np.add.at(grid, (iy, ix), 1)
    return grid


def coverage_fraction(grid: np.ndarray) -> float:
    """Fraction of cells with at least one corner."""
    return float((grid > 0).mean())


@dataclass(frozen=True)
class ChecklistItem:
    label: str
    done: bool
    detail: str = ""


def checklist(views: Sequence[ViewQuality]) -> list[ChecklistItem]:
    """The paper's pattern as ticks: 5 positions, 5 directions, all tilts ≤ 45°."""
    items = []
    for position in POSITIONS:
        n = sum(v.position == position for v in views)
        items.append(ChecklistItem(f"board at the {position}", n > 0, f"{n} view(s)"))
    for direction in DIRECTIONS:
        n = sum(v.direction == direction for v in views)
        label = "seen from the front" if direction == "front" else f"seen from the {direction}"
        if direction in ("above", "below"):
            label = f"seen from {direction}"
        items.append(ChecklistItem(label, n > 0, f"{n} view(s)"))
    steep = [v for v in views if v.tilt_deg > MAX_TILT_DEG]
    items.append(ChecklistItem(f"tilt ≤ {MAX_TILT_DEG:g}°", bool(views) and not steep,
                               f"{len(steep)} view(s) steeper" if steep else ""))
    return items


def next_hint(views: Sequence[ViewQuality]) -> str:
    """Where to put the board next: the first missing (position, direction) pair of the pattern."""
    seen = {(v.position, v.direction) for v in views}
    positions_seen = {v.position for v in views}
    for position in POSITIONS:  # fill positions first: coverage matters most
        if position not in positions_seen:
            return f"Put the board at the {position} of the image, facing the camera."
    for direction in DIRECTIONS:
        for position in POSITIONS:
            if (position, direction) not in seen:
                turn = ("facing the camera" if direction == "front"
                        else f"seen from the {direction}, tilted about 30°")
                return f"Put the board at the {position}, {turn}."
    return "The paper's 25-view pattern is complete; add views where the coverage map is empty."


@dataclass(frozen=True)
class ReadyRule:
    """Thresholds of the ready rule (defaults follow the paper and ROS camera_calibration)."""

    min_views: int = 10
    min_coverage: float = 0.5
    max_rms_px: float = 1.0
    max_relative_std: float = 0.02


@dataclass(frozen=True)
class Readiness:
    ready: bool
    reasons: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return "ready to calibrate" if self.ready else "; ".join(self.reasons)


def readiness(n_views: int, coverage: float, rms: float | None, relative_std: dict[str, float] | None,
              rule: ReadyRule = ReadyRule()) -> Readiness:
    """Apply the ready rule; ``rms``/``relative_std`` come from a preliminary calibration (or None)."""
    reasons = []
    if n_views < rule.min_views:
        reasons.append(f"need at least {rule.min_views} views with the board found, have {n_views}")
    if coverage < rule.min_coverage:
        reasons.append(f"corners cover {100 * coverage:.0f} % of the image, "
                       f"need {100 * rule.min_coverage:.0f} %")
    if n_views >= rule.min_views:
        if rms is None:
            reasons.append("no preliminary calibration yet")
        elif rms > rule.max_rms_px:
            reasons.append(f"preliminary RMS {rms:.2f} px is above {rule.max_rms_px:g} px")
        for key, value in sorted((relative_std or {}).items()):
            if value > rule.max_relative_std:
                reasons.append(f"{key} uncertain: σ is {100 * value:.1f} % "
                               f"(need ≤ {100 * rule.max_relative_std:g} %)")
    return Readiness(not reasons, reasons)
