"""The checkerboard model: inner corners (OpenCV convention) and the square size.

A board with ``S_c × S_r`` black-and-white squares has ``(S_c - 1) × (S_r - 1)`` *inner corners*
(the points where four squares meet). OpenCV's detectors and ``--corners`` count inner corners:
the paper's 13×9-square, 15 mm board is ``Board(12, 8, 15.0)``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from surveyor.errors import UserInputError

_SIZE_RE = re.compile(r"^\s*(\d+)\s*[x×X*,]\s*(\d+)\s*$")

#: Smallest number of inner corners along one side that the detectors handle reliably.
MIN_CORNERS = 3


@dataclass(frozen=True)
class Board:
    """A planar checkerboard.

    Attributes
    ----------
    cols, rows:
        Inner corners along the board's long and short direction (any order is accepted).
    square_mm:
        Side of one square in millimetres.
    """

    cols: int
    rows: int
    square_mm: float

    def __post_init__(self) -> None:
        if self.cols < MIN_CORNERS or self.rows < MIN_CORNERS:
            raise UserInputError(
                f"a board needs at least {MIN_CORNERS}×{MIN_CORNERS} inner corners, "
                f"got {self.cols}×{self.rows}"
            )
        if not (np.isfinite(self.square_mm) and self.square_mm > 0):
            raise UserInputError(f"the square size must be positive, got {self.square_mm} mm")

    @classmethod
    def from_squares(cls, square_cols: int, square_rows: int, square_mm: float) -> Board:
        """A board given by its number of squares (what people count on a printed board)."""
        return cls(int(square_cols) - 1, int(square_rows) - 1, float(square_mm))

    @property
    def pattern_size(self) -> tuple[int, int]:
        """``(cols, rows)`` as OpenCV's ``patternSize`` takes it."""
        return (self.cols, self.rows)

    @property
    def squares(self) -> tuple[int, int]:
        """Number of squares ``(cols + 1, rows + 1)``."""
        return (self.cols + 1, self.rows + 1)

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    @property
    def size_mm(self) -> tuple[float, float]:
        """Printed size of the squared area ``(width, height)`` in millimetres."""
        return (self.squares[0] * self.square_mm, self.squares[1] * self.square_mm)

    def object_points(self) -> np.ndarray:
        """Corner positions on the board plane, shape ``(rows * cols, 3)``, float32, millimetres.

        Row-major in the order OpenCV's detectors return corners: x runs along ``cols``.
        """
        grid = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        points = np.zeros((self.n_corners, 3), np.float32)
        points[:, :2] = grid * self.square_mm
        return points

    def same_size(self, cols: int, rows: int) -> bool:
        """True if ``cols × rows`` inner corners is this board, in either orientation."""
        return sorted((self.cols, self.rows)) == sorted((cols, rows))

    def describe(self) -> str:
        """E.g. ``"9×6 inner corners (10×7 squares), 30 mm"``."""
        return f"{describe_size(self.cols, self.rows)}, {self.square_mm:g} mm"


def describe_size(cols: int, rows: int) -> str:
    """``"9×6 inner corners (10×7 squares)"``."""
    return f"{cols}×{rows} inner corners ({cols + 1}×{rows + 1} squares)"


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"9x6"`` (also ``9×6``, ``9,6``) into ``(9, 6)``; raise UserInputError otherwise."""
    match = _SIZE_RE.match(str(text))
    if not match:
        raise UserInputError(f"expected a size like 9x6, got {text!r}")
    return int(match.group(1)), int(match.group(2))
