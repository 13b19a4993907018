"""The board model: inner corners (OpenCV convention), the square size, the kind of board.

A board with ``S_c × S_r`` black-and-white squares has ``(S_c - 1) × (S_r - 1)`` *inner corners*
(the points where four squares meet). OpenCV's detectors and ``--corners`` count inner corners:
the paper's 13×9-square, 15 mm board is ``Board(12, 8, 15.0)``.

A ChArUco board (``kind="charuco"``) is a checkerboard with an ArUco marker in each white square,
so every corner is identified on its own and a view that shows only part of the board counts
(OpenCV's ``cv2.aruco.CharucoBoard`` layout: the same inner corners, in the same order).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from surveyor.errors import UserInputError

_SIZE_RE = re.compile(r"^\s*(\d+)\s*[x×X*,]\s*(\d+)\s*$")

#: Smallest number of inner corners along one side that the detectors handle reliably.
MIN_CORNERS = 3
#: Largest: a board of 100 inner corners a side has squares of a few pixels in any photo of it.
MAX_CORNERS = 100
KINDS = ("checkerboard", "charuco")
#: OpenCV's dictionary for ChArUco boards unless told otherwise (5×5 bits, 100 markers).
DEFAULT_DICTIONARY = "DICT_5X5_100"
#: Plausible square sides, millimetres (a microscope target to a wall-sized board).
SQUARE_MM_RANGE = (0.1, 1000.0)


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
    kind: str = "checkerboard"
    marker_mm: float | None = None
    dictionary: str = DEFAULT_DICTIONARY

    def __post_init__(self) -> None:
        if self.cols < MIN_CORNERS or self.rows < MIN_CORNERS:
            raise UserInputError(
                f"a board needs at least {MIN_CORNERS}×{MIN_CORNERS} inner corners, "
                f"got {self.cols}×{self.rows}"
            )
        if self.cols > MAX_CORNERS or self.rows > MAX_CORNERS:
            raise UserInputError(
                f"{self.cols}×{self.rows} inner corners is not a usable board (at most {MAX_CORNERS} "
                "a side); --corners counts inner corners, e.g. 9x6"
            )
        low, high = SQUARE_MM_RANGE
        if not (np.isfinite(self.square_mm) and self.square_mm > 0):
            raise UserInputError(f"the square size must be a positive number of mm, got {self.square_mm}")
        if not low <= self.square_mm <= high:
            raise UserInputError(
                f"a square of {self.square_mm:g} mm is not plausible (expected {low:g} to {high:g} mm; "
                "--square is in millimetres)"
            )
        if self.kind not in KINDS:
            raise UserInputError(f"unknown board kind {self.kind!r}; choose one of {', '.join(KINDS)}")
        if self.kind == "charuco":
            self._check_charuco()

    def _check_charuco(self) -> None:
        marker = self.marker_mm if self.marker_mm is not None else 0.75 * self.square_mm
        if not (np.isfinite(marker) and 0 < marker < self.square_mm):
            raise UserInputError(f"the marker side must be smaller than the square ({self.square_mm:g} mm), "
                                 f"got {marker:g} mm")
        object.__setattr__(self, "marker_mm", float(marker))
        if not hasattr(cv2.aruco, self.dictionary):
            raise UserInputError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. {DEFAULT_DICTIONARY})")
        markers = (self.squares[0] * self.squares[1]) // 2
        capacity = int(self.dictionary.rsplit("_", 1)[-1]) if self.dictionary[-1].isdigit() else 1000
        if markers > capacity:
            raise UserInputError(f"a {self.squares[0]}×{self.squares[1]}-square ChArUco board needs "
                                 f"{markers} markers; {self.dictionary} has {capacity}")

    @property
    def is_charuco(self) -> bool:
        return self.kind == "charuco"

    def charuco(self):
        """The ``cv2.aruco.CharucoBoard`` (square and marker sides in mm)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, float(self.square_mm), float(self.marker_mm), dictionary)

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
        """E.g. ``"9×6 inner corners (10×7 squares), 30 mm"`` (ChArUco: markers and dictionary too)."""
        text = f"{describe_size(self.cols, self.rows)}, {self.square_mm:g} mm"
        if self.is_charuco:
            text = f"ChArUco {text}, markers {self.marker_mm:g} mm {self.dictionary}"
        return text


def describe_size(cols: int, rows: int) -> str:
    """``"9×6 inner corners (10×7 squares)"``."""
    return f"{cols}×{rows} inner corners ({cols + 1}×{rows + 1} squares)"


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"9x6"`` (also ``9×6``, ``9,6``) into ``(9, 6)``; raise UserInputError otherwise."""
    match = _SIZE_RE.match(str(text))
    if not match:
        raise UserInputError(f"expected a size like 9x6, got {text!r}")
    return int(match.group(1)), int(match.group(2))
