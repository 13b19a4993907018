"""Small views of the calibration wizard: images with overlays, the board picture, coverage, bars,
checklist. Each one only draws what it is given; the numbers come from the pure core."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from PySide6.QtCore import QRectF, QSize, Qt
from PySide6.QtGui import QColor, QFont, QImage, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (
    QFormLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QProgressBar,
    QSizePolicy,
    QWidget,
)

from calib_wizard.board import Board
from calib_wizard.quality import BAR_NAMES, ChecklistItem


def to_qimage(image: np.ndarray) -> QImage:
    """A deep-copied QImage of a grey ``(H, W)`` or BGR ``(H, W, 3)`` uint8 array."""
    image = np.ascontiguousarray(image)
    height, width = image.shape[:2]
    if image.ndim == 2:
        qimage = QImage(image.data, width, height, image.strides[0], QImage.Format.Format_Grayscale8)
    else:
        qimage = QImage(image.data, width, height, image.strides[0], QImage.Format.Format_BGR888)
    return qimage.copy()


def draw_corners(gray: np.ndarray, corners: np.ndarray | None, board: Board | None,
                 residuals: np.ndarray | None = None, scale: float = 40.0) -> np.ndarray:
    """BGR copy of ``gray`` with the detected corners (and residual vectors × ``scale``) drawn."""
    image = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR) if gray.ndim == 2 else gray.copy()
    if corners is None:
        return image
    radius = max(2, round(image.shape[1] / 320))
    if board is not None and residuals is None and len(corners) == board.n_corners:
        points = corners.reshape(-1, 1, 2).astype(np.float32)
        cv2.drawChessboardCorners(image, board.pattern_size, points, True)
        return image
    for (x, y) in corners:
        cv2.circle(image, (round(x), round(y)), radius, (0, 200, 0), 1, cv2.LINE_AA)
    if residuals is not None:
        for (x, y), (dx, dy) in zip(corners, residuals, strict=True):
            cv2.line(image, (round(x), round(y)), (round(x + scale * dx), round(y + scale * dy)),
                     (0, 0, 255), 2, cv2.LINE_AA)
    return image


class ImageView(QLabel):
    """Shows a numpy image scaled to fit, keeping its aspect ratio."""

    def __init__(self, placeholder: str = "", parent: QWidget | None = None) -> None:
        super().__init__(placeholder, parent)
        self.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.setMinimumSize(240, 180)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setStyleSheet("background: #202020; color: #d0d0d0;")
        self._pixmap: QPixmap | None = None

    def set_image(self, image: np.ndarray | None, placeholder: str = "") -> None:
        self._pixmap = QPixmap.fromImage(to_qimage(image)) if image is not None else None
        if self._pixmap is None:
            self.setPixmap(QPixmap())
            self.setText(placeholder)
        self._rescale()

    def has_image(self) -> bool:
        return self._pixmap is not None

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        self._rescale()

    def _rescale(self) -> None:
        if self._pixmap is not None:
            self.setPixmap(self._pixmap.scaled(self.size(), Qt.AspectRatioMode.KeepAspectRatio,
                                               Qt.TransformationMode.SmoothTransformation))


class BoardDiagram(QWidget):
    """A checkerboard drawn with its inner corners marked: what "inner corners" means."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._board: Board | None = None
        self.setMinimumSize(260, 200)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)

    def set_board(self, board: Board | None) -> None:
        self._board = board
        self.update()

    def sizeHint(self) -> QSize:
        return QSize(320, 240)

    def paintEvent(self, event) -> None:
        board = self._board
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.fillRect(self.rect(), QColor("white"))
        if board is None:
            return
        squares_x, squares_y = board.squares
        caption = 34
        side = min((self.width() - 20) / squares_x, (self.height() - 20 - caption) / squares_y)
        x0 = (self.width() - side * squares_x) / 2
        y0 = 10
        for j in range(squares_y):
            for i in range(squares_x):
                if (i + j) % 2 == 0:
                    painter.fillRect(QRectF(x0 + i * side, y0 + j * side, side, side), QColor("black"))
        # The outer white squares would vanish into the white background: outline the board.
        painter.setPen(QPen(QColor("#808080"), 1))
        painter.drawRect(QRectF(x0, y0, side * squares_x, side * squares_y))
        painter.setPen(QPen(QColor("#e02020"), 1))
        painter.setBrush(QColor("#e02020"))
        r = min(6.0, max(2.5, side / 10))
        for j in range(1, squares_y):
            for i in range(1, squares_x):
                painter.drawEllipse(QRectF(x0 + i * side - r, y0 + j * side - r, 2 * r, 2 * r))
        painter.setPen(QColor("black"))
        font = QFont(self.font())
        font.setPointSizeF(max(8.0, font.pointSizeF()))
        painter.setFont(font)
        text = (f"red dots: {board.cols}×{board.rows} inner corners "
                f"= {squares_x}×{squares_y} squares of {board.square_mm:g} mm")
        painter.drawText(QRectF(0, y0 + squares_y * side + 4, self.width(), caption),
                         Qt.AlignmentFlag.AlignHCenter | Qt.AlignmentFlag.AlignTop, text)


class CoverageMap(QWidget):
    """The image cells shaded by how many corners fell in them (white: none yet)."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._grid = np.zeros((6, 8), int)
        self.setMinimumSize(160, 120)
        self.setToolTip("Corners seen per image cell: fill every cell, the corners matter most")

    def set_grid(self, grid: np.ndarray) -> None:
        self._grid = np.asarray(grid)
        self.update()

    def grid(self) -> np.ndarray:
        return self._grid

    def paintEvent(self, event) -> None:
        painter = QPainter(self)
        rows, cols = self._grid.shape
        w, h = self.width() / cols, self.height() / rows
        peak = max(int(self._grid.max()), 1)
        for j in range(rows):
            for i in range(cols):
                n = int(self._grid[j, i])
                saturation = min(1.0, 0.25 + 0.75 * n / peak)
                colour = QColor("white") if n == 0 else QColor.fromHsvF(0.33, saturation, 0.8)
                painter.fillRect(QRectF(i * w, j * h, w, h), colour)
                painter.setPen(QColor("#a0a0a0"))
                painter.drawRect(QRectF(i * w, j * h, w, h))


class QualityBars(QWidget):
    """ROS camera_calibration's X / Y / Size / Skew bars."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        layout = QFormLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.bars: dict[str, QProgressBar] = {}
        tips = {"X": "spread of board positions left↔right", "Y": "spread of positions top↔bottom",
                "Size": "board near and far", "Skew": "board tilted"}
        for name in BAR_NAMES:
            bar = QProgressBar()
            bar.setRange(0, 100)
            bar.setToolTip(tips[name])
            layout.addRow(name, bar)
            self.bars[name] = bar

    def set_values(self, values: dict[str, float]) -> None:
        for name, bar in self.bars.items():
            bar.setValue(round(100 * values.get(name, 0.0)))


class ChecklistView(QListWidget):
    """The paper's pattern as a ticked list."""

    def set_items(self, items: Sequence[ChecklistItem]) -> None:
        self.clear()
        for item in items:
            mark = "✔" if item.done else "✘"
            text = f"{mark} {item.label}" + (f" — {item.detail}" if item.detail else "")
            entry = QListWidgetItem(text)
            entry.setForeground(QColor("#1a7f1a") if item.done else QColor("#a02020"))
            self.addItem(entry)
