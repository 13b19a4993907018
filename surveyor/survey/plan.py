"""Grid plans: survey points and the 8 headings.

Heading ``h`` (1…8) looks along the floor at yaw ``(h - 1) · 45°`` counter-clockwise from +X_w
(the paper's Table 3: heading 1 along +X_w).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HEADINGS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8)


def heading_yaw(heading: int) -> float:
    """Yaw in radians (counter-clockwise from +X_w about +Z_w) of heading 1…8."""
    if heading not in HEADINGS:
        raise ValueError(f"heading must be 1…8, got {heading}")
    return math.radians(45.0 * (heading - 1))


@dataclass(frozen=True)
class GridPoint:
    """A planned survey position.

    Attributes
    ----------
    label:
        Unique name on the floor, e.g. ``"k"`` or ``"C03"``.
    x, y, z:
        Planned camera centre in world metres (z: camera height above the floor datum).
    kind:
        ``"corridor"`` (the 3.6 m grid), ``"dense"`` (the 0.6 m block) or ``"manual"``.
    """

    label: str
    x: float
    y: float
    z: float = 1.5
    kind: str = "manual"

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z], dtype=np.float64)
