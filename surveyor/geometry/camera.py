"""Pinhole camera with OpenCV lens distortion, and the paper's Table 1 camera."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one camera.

    Attributes
    ----------
    width, height:
        Image size in pixels.
    fx, fy, cx, cy:
        Focal lengths and principal point in pixels.
    dist:
        OpenCV distortion coefficients ``(k1, k2, p1, p2, k3)`` (length 4, 5, 8, 12 or 14).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not (np.isfinite([self.fx, self.fy, self.cx, self.cy]).all() and self.fx > 0 < self.fy):
            raise ValueError("focal lengths must be positive and finite")
        if len(self.dist) not in (4, 5, 8, 12, 14):
            raise ValueError(f"distortion needs 4, 5, 8, 12 or 14 coefficients, got {len(self.dist)}")

    @property
    def K(self) -> np.ndarray:
        """The 3×3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    @property
    def dist_array(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` as OpenCV takes it."""
        return (self.width, self.height)

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same lens at another image resolution (distortion is resolution-free).

        OpenCV puts pixel centres at integer coordinates, so the principal point maps as
        ``(c + 0.5) · s − 0.5``, as ``cv2.resize`` moves image content.
        """
        sx, sy = width / self.width, height / self.height
        cx, cy = (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5
        return CameraModel(width, height, self.fx * sx, self.fy * sy, cx, cy, self.dist)

    def to_dict(self) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "dist": list(self.dist),
        }

    @classmethod
    def from_dict(cls, data: dict) -> CameraModel:
        return cls(
            int(data["width"]),
            int(data["height"]),
            float(data["fx"]),
            float(data["fy"]),
            float(data["cx"]),
            float(data["cy"]),
            tuple(float(v) for v in data.get("dist", (0.0,) * 5)),
        )


def paper_camera() -> CameraModel:
    """The DJI Pocket 2 of the paper's Table 1 at 912×684 (the size its principal point fits)."""
    return CameraModel(
        width=912,
        height=684,
        fx=563.1549,
        fy=561.96807,
        cx=457.5447,
        cy=344.0597,
        dist=(0.2042, -0.9537, 2.6321e-4, -4.0797e-4, 1.0331),
    )
