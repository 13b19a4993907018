"""Rendered checkerboard views with a known camera and distortion (tests, benchmarks, demo).

The board is drawn once as a texture; each view maps every output pixel through the exact
inverse of the lens (``undistortPoints``, computed once per camera) and the inverse
board-to-image homography onto the texture. Rendering at 2× and area-downsampling anti-aliases
the edges, so corner positions are unbiased to well below 0.1 px.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib_wizard.board import Board
from surveyor.geometry.camera import CameraModel

_SUPERSAMPLE = 2
_TEXTURE_PX_PER_SQUARE = 64


def board_texture(board: Board, margin_squares: float = 1.0) -> tuple[np.ndarray, float, float]:
    """The board as an 8-bit image with a white margin.

    Returns
    -------
    texture, px_per_mm, margin_mm:
        ``(H, W)`` uint8; texture pixel ``(u, v)`` is board point
        ``((u + 0.5) / px_per_mm - margin_mm, (v + 0.5) / px_per_mm - margin_mm)`` in millimetres,
        where board point ``(0, 0)`` is the first inner corner.
    """
    s = _TEXTURE_PX_PER_SQUARE
    squares_x, squares_y = board.squares
    margin = round(margin_squares * s)
    size = (squares_x * s + 2 * margin, squares_y * s + 2 * margin)
    if board.is_charuco:  # OpenCV draws its own layout: squares of exactly s px inside the margin
        texture = board.charuco().generateImage(size, marginSize=margin, borderBits=1)
    else:
        texture = np.full((size[1], size[0]), 255, np.uint8)
        for j in range(squares_y):
            for i in range(squares_x):
                if (i + j) % 2 == 0:
                    y0, x0 = margin + j * s, margin + i * s
                    texture[y0 : y0 + s, x0 : x0 + s] = 0
    px_per_mm = s / board.square_mm
    # Inner corner (0, 0) sits one square in from the outer edge of the squares.
    margin_mm = (margin + s) / px_per_mm
    return texture, px_per_mm, margin_mm


@dataclass
class Renderer:
    """Renders ``board`` as seen by ``camera`` (pinhole + OpenCV distortion)."""

    camera: CameraModel
    board: Board

    def __post_init__(self) -> None:
        self._texture, self._px_per_mm, self._margin_mm = board_texture(self.board)
        width, height = self.camera.width * _SUPERSAMPLE, self.camera.height * _SUPERSAMPLE
        # Pixel centres of the supersampled grid, in original-image pixel coordinates.
        xs = (np.arange(width) + 0.5) / _SUPERSAMPLE - 0.5
        ys = (np.arange(height) + 0.5) / _SUPERSAMPLE - 0.5
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        normalized = cv2.undistortPoints(grid, self.camera.K, self.camera.dist_array,
                                         R=np.eye(3), P=np.eye(3), criteria=criteria)
        self._rays = normalized.reshape(height, width, 2)

    def render(self, rvec: np.ndarray, tvec: np.ndarray, *, noise: float = 1.5,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """One grey view, ``(height, width)`` uint8, board pose ``rvec``/``tvec`` (mm).

        ``noise`` is the σ of added Gaussian sensor noise in grey levels (needs ``rng``).
        """
        rotation, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
        # Board plane (x, y, 1) -> normalized image: H = [r1 r2 t]; invert it per pixel.
        h_inv = np.linalg.inv(np.column_stack([rotation[:, 0], rotation[:, 1], np.ravel(tvec)]))
        x, y = self._rays[..., 0], self._rays[..., 1]
        bx = h_inv[0, 0] * x + h_inv[0, 1] * y + h_inv[0, 2]
        by = h_inv[1, 0] * x + h_inv[1, 1] * y + h_inv[1, 2]
        bw = h_inv[2, 0] * x + h_inv[2, 1] * y + h_inv[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            map_x = ((bx / bw + self._margin_mm) * self._px_per_mm - 0.5).astype(np.float32)
            map_y = ((by / bw + self._margin_mm) * self._px_per_mm - 0.5).astype(np.float32)
        behind = bw <= 0  # the plane behind the camera is not visible
        map_x[behind] = -1e6
        # Grey surroundings so the board's white margin stands out as in a real photo.
        big = cv2.remap(self._texture, map_x, map_y, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=110)
        image = cv2.resize(big, self.camera.size, interpolation=cv2.INTER_AREA).astype(np.float32)
        if noise > 0:
            if rng is None:
                raise ValueError("noise needs rng= (a numpy Generator)")
            image += rng.normal(0.0, noise, image.shape)
        return np.clip(image * 0.8 + 25, 0, 255).astype(np.uint8)

    def project(self, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
        """True inner-corner positions ``(N, 2)`` px for the pose."""
        return project_corners(self.camera, self.board, rvec, tvec)


def project_corners(camera: CameraModel, board: Board, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """Inner corners of ``board`` at pose ``rvec``/``tvec`` (mm) in ``camera``, ``(N, 2)`` px."""
    projected, _ = cv2.projectPoints(board.object_points().astype(np.float64), rvec, tvec,
                                     camera.K, camera.dist_array)
    return projected.reshape(-1, 2)


#: The paper's pattern (§2.2): board at the four corners and the centre of the image ...
PAPER_POSITIONS = {"top-left": (0.27, 0.27), "top-right": (0.73, 0.27), "bottom-left": (0.27, 0.73),
                   "bottom-right": (0.73, 0.73), "centre": (0.5, 0.5)}
#: ... seen from the front, left, right, above and below: (rotation axis in camera frame, sign);
#: turning the board by +θ about camera y brings its right edge closer: the camera is on its right.
PAPER_VIEWS = {"front": None, "left": (1, -1.0), "right": (1, 1.0), "above": (0, 1.0), "below": (0, -1.0)}


def paper_poses(camera: CameraModel, board: Board, *, tilt_deg: float = 30.0, fill: float = 0.4,
                rng: np.random.Generator) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The paper's 25 board poses: 5 image positions × 5 viewing directions.

    Parameters
    ----------
    fill:
        Board width as a fraction of the image width (sets the distance).
    rng:
        Jitters each pose a little (in-plane rotation ±8°, tilt ±5°, position ±2 %).

    Returns
    -------
    list of ``(name, rvec (3,), tvec (3,) mm)``; every corner is inside the image.
    """
    width_mm = board.size_mm[0]
    centre_b = np.array([(board.cols - 1) * board.square_mm / 2, (board.rows - 1) * board.square_mm / 2, 0])
    distance = camera.fx * width_mm / (fill * camera.width)
    poses = []
    for position, (fu, fv) in PAPER_POSITIONS.items():
        for view, axis in PAPER_VIEWS.items():
            spin = np.deg2rad(rng.uniform(-8, 8))
            rotation = cv2.Rodrigues(np.array([0.0, 0.0, spin]))[0]
            if axis is not None:
                tilt = np.zeros(3)
                tilt[axis[0]] = axis[1] * np.deg2rad(tilt_deg + rng.uniform(-5, 5))
                rotation = cv2.Rodrigues(tilt)[0] @ rotation
            rvec = cv2.Rodrigues(rotation)[0].ravel()
            for shrink in np.linspace(1.0, 0.0, 11):  # pull toward the centre until it fits
                u = camera.width * (0.5 + shrink * (fu - 0.5 + rng.uniform(-0.02, 0.02)))
                v = camera.height * (0.5 + shrink * (fv - 0.5 + rng.uniform(-0.02, 0.02)))
                ray = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
                tvec = ray * distance - rotation @ centre_b
                corners = project_corners(camera, board, rvec, tvec)
                margin = board.square_mm * camera.fx / distance  # one square of margin
                inside = ((corners >= margin) & (corners <= np.array(camera.size) - margin)).all()
                if inside:
                    break
            poses.append((f"{position}_{view}", rvec, tvec))
    return poses


def tilted_pose(camera: CameraModel, board: Board, tilt_deg: float, *, fill: float = 0.5,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A board pose tilted by ``tilt_deg`` about a random in-plane axis, near the image centre.

    ``fill`` is the board's width over the image width when seen face-on (sets the distance);
    the in-plane spin (±17°) and the position (±15 % of the image) are random. Returns
    ``(rvec, tvec mm)``.
    """
    azimuth = rng.uniform(0.0, 2 * np.pi)
    axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    spin = cv2.Rodrigues(np.array([0.0, 0.0, rng.uniform(-0.3, 0.3)]))[0]
    rotation = cv2.Rodrigues(axis * np.deg2rad(tilt_deg))[0] @ spin
    distance = camera.fx * board.size_mm[0] / (fill * camera.width)
    u = camera.width * (0.5 + rng.uniform(-0.15, 0.15))
    v = camera.height * (0.5 + rng.uniform(-0.15, 0.15))
    ray = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    centre = np.array([(board.cols - 1) * board.square_mm / 2, (board.rows - 1) * board.square_mm / 2, 0.0])
    return cv2.Rodrigues(rotation)[0].ravel(), ray * distance - rotation @ centre
