"""How well the data pin the fitted lens down, over the image (in the spirit of mrcal).

- :func:`projection_uncertainty`: the covariance of the intrinsics (from the Jacobian of all
  views' reprojections, the extrinsics marginalised out, scaled by the residual variance) pushed
  through the projection of a pixel grid's viewing rays. A perturbation of the intrinsics that a
  small rotation of the camera would undo is not uncertainty about the lens, so that part is
  projected out (as mrcal does by refitting the rotation). The map is the worst-direction σ in
  pixels; it is large where no corners were seen — the regions to fill next.
- :func:`cross_validate`: the views split in two halves, each calibrated alone; a pixel grid
  mapped from one half's model to the other's after the best common rotation (Kabsch).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib_wizard.fitting import CRITERIA, FREE_DISTORTION, Fit, ViewPoints, project_points

#: Names of the 3×3 image regions, row-major (for the "where next" hint).
REGIONS = ("top-left", "top", "top-right", "left", "centre", "right",
           "bottom-left", "bottom", "bottom-right")


def pixel_grid(image_size: tuple[int, int], cells: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Regular grid over the image: ``(cols,)`` x and ``(rows,)`` y pixel coordinates."""
    width, height = image_size
    rows = max(2, round(cells * height / width))
    return np.linspace(0, width - 1, cells), np.linspace(0, height - 1, rows)


def pixel_rays(pixels: np.ndarray, K: np.ndarray, dist: np.ndarray, model: str) -> np.ndarray:
    """Unit viewing rays ``(N, 3)`` of pixels ``(N, 2)`` under a model."""
    pixels = np.asarray(pixels, np.float64).reshape(-1, 1, 2)
    if model == "fisheye":
        normalized = cv2.fisheye.undistortPoints(pixels, K, dist)
    else:
        normalized = cv2.undistortPoints(pixels, K, dist, R=np.eye(3), P=np.eye(3), criteria=CRITERIA)
    rays = np.concatenate([normalized.reshape(-1, 2), np.ones((len(pixels), 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _jacobians(points: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
               fit: Fit) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian of the projections of ``points`` ``(N, 3)``: ``(intrinsics, pose)`` columns,
    ``(2N, n_free)`` and ``(2N, 6)`` (rotation first)."""
    if fit.model == "fisheye":
        _, jac = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3).astype(np.float64), rvec, tvec,
                                           fit.K, fit.dist)
        return jac[:, :8], jac[:, 8:14]
    _, jac = cv2.projectPoints(points.astype(np.float64), rvec, tvec, fit.K, fit.dist)
    free = [6, 7, 8, 9] + [10 + i for i in FREE_DISTORTION[fit.model]]
    return jac[:, free], jac[:, :6]


def intrinsics_covariance(fit: Fit, views: dict[str, ViewPoints]) -> np.ndarray:
    """Covariance of the free intrinsics (fx fy cx cy, then the free distortion terms)."""
    blocks = []
    normal = None
    squared, count = 0.0, 0
    for name, rvec, tvec in zip(fit.names, fit.rvecs, fit.tvecs, strict=True):
        view = views[name]
        j_in, j_pose = _jacobians(view.board, rvec, tvec, fit)
        normal = j_in.T @ j_in if normal is None else normal + j_in.T @ j_in
        blocks.append((j_in.T @ j_pose, j_pose.T @ j_pose))
        projected = project_points(view.board, rvec, tvec, fit.K, fit.dist, fit.model)
        squared += float(((projected - view.image) ** 2).sum())
        count += 2 * len(view.image)
    assert normal is not None
    for cross, pose in blocks:  # Schur complement: the poses marginalised out
        normal = normal - cross @ np.linalg.solve(pose, cross.T)
    dof = max(count - normal.shape[0] - 6 * len(blocks), 1)
    return squared / dof * np.linalg.pinv(normal)


@dataclass
class PixelMap:
    """A value in pixels over a regular pixel grid: ``grid`` ``(rows, cols)`` at
    ``grid_y[i], grid_x[j]``."""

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
class UncertaintyMap(PixelMap):
    """Worst-direction σ (px) of the projection over a pixel grid (``grid``)."""

    def regions(self) -> dict[str, float]:
        """Mean σ per 3×3 image region, by name (:data:`REGIONS`)."""
        rows, cols = self.grid.shape
        out = {}
        for index, name in enumerate(REGIONS):
            r, c = divmod(index, 3)
            block = self.grid[r * rows // 3:(r + 1) * rows // 3, c * cols // 3:(c + 1) * cols // 3]
            out[name] = float(block.mean())
        return out

    def least_certain(self) -> tuple[str, float]:
        """The region where the model is least certain and its mean σ."""
        regions = self.regions()
        name = max(regions, key=regions.__getitem__)
        return name, regions[name]

    def hint(self) -> str:
        name, sigma = self.least_certain()
        where = "the centre" if name == "centre" else f"the {name}"
        return (f"The lens model is least certain at {where} of the image (±{sigma:.2f} px): "
                f"put the board there next.")

    def to_dict(self) -> dict:
        return {"median_px": self.median_px, "max_px": self.max_px,
                "grid_x": self.grid_x.tolist(), "grid_y": self.grid_y.tolist(),
                "sigma_px": np.round(self.grid, 4).tolist(), "regions_px": self.regions()}


def projection_uncertainty(fit: Fit, views: dict[str, ViewPoints], image_size: tuple[int, int],
                           cells: int = 24) -> UncertaintyMap:
    """The map of :class:`UncertaintyMap` for a fit (see the module docstring)."""
    covariance = intrinsics_covariance(fit, views)
    xs, ys = pixel_grid(image_size, cells)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    rays = pixel_rays(grid, fit.K, fit.dist, fit.model)
    j_in, j_pose = _jacobians(rays, np.zeros(3), np.zeros(3), fit)
    rotation = j_pose[:, :3]
    # Leave out what a common small rotation of the camera explains.
    projector = np.eye(len(rotation)) - rotation @ np.linalg.pinv(rotation)
    field = projector @ j_in  # (2G, n_free)
    per_pixel = field.reshape(-1, 2, field.shape[1])
    cov_q = np.einsum("gik,kl,gjl->gij", per_pixel, covariance, per_pixel)
    worst = np.sqrt(np.maximum(np.linalg.eigvalsh(cov_q)[:, -1], 0.0))
    return UncertaintyMap(worst.reshape(len(ys), len(xs)), xs, ys)


@dataclass
class CrossValidation(PixelMap):
    """Two halves of the views calibrated apart and compared.

    Attributes
    ----------
    grid:
        Displacement in pixels when mapping a pixel through half A's model into half B's.
    halves:
        The view names of each half.
    """

    halves: tuple[list[str], list[str]] = ([], [])


def compare_halves(a: Fit, b: Fit, image_size: tuple[int, int],
                   halves: tuple[list[str], list[str]], cells: int = 24) -> CrossValidation:
    """Map a pixel grid through half A's model into half B's (after the best rotation)."""
    xs, ys = pixel_grid(image_size, cells)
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
    shift = np.linalg.norm(mapped.reshape(-1, 2) - grid, axis=1).reshape(len(ys), len(xs))
    return CrossValidation(shift, xs, ys, halves=(list(halves[0]), list(halves[1])))
