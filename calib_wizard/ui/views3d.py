"""Pictures of a calibration beyond the numbers: heat maps over the image (cross-validation,
projection uncertainty) and the extrinsics view — every board pose around the camera, as MATLAB's
Camera Calibrator shows it. The extrinsics are drawn as a 2D axonometric projection in a
pyqtgraph plot, which draws on every platform (an OpenGL view draws nothing on offscreen or
software-rendered displays)."""

from __future__ import annotations

import cv2
import numpy as np
import pyqtgraph as pg

from calib_wizard.calibrate import CalibrationResult

#: Viewpoint of the extrinsics view: turned about the camera's y axis, then tilted down (degrees).
AZIMUTH_DEG = -35.0
ELEVATION_DEG = 25.0


def heat_map(grid: np.ndarray, image_size: tuple[int, int], top: float, width: int = 240) -> np.ndarray:
    """A BGR picture of ``grid`` ``(rows, cols)`` over the image, 0 dark to ``top`` yellow."""
    scaled = np.clip(np.asarray(grid) / max(top, 1e-6) * 255, 0, 255).astype(np.uint8)
    height = round(width * image_size[1] / image_size[0])
    return cv2.applyColorMap(cv2.resize(scaled, (width, height), interpolation=cv2.INTER_CUBIC),
                             cv2.COLORMAP_VIRIDIS)


def _view_rotation() -> np.ndarray:
    """Camera frame (x right, y down, z forward) to the picture (x right, y up, depth)."""
    a, e = np.deg2rad(AZIMUTH_DEG), np.deg2rad(ELEVATION_DEG)
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    tilt = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    # The picture's up is the camera's −y; its right the camera's x; looking along +z, from above.
    to_picture = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    return tilt @ to_picture @ turn


def board_outlines(result: CalibrationResult) -> dict[str, np.ndarray]:
    """Each used view's board outline in the camera frame, ``(5, 3)`` mm (closed)."""
    board = result.board
    if board is None:
        return {}
    w, h = (board.cols - 1) * board.square_mm, (board.rows - 1) * board.square_mm
    outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0], [0, 0, 0]], float)
    out = {}
    for name, (rvec, tvec) in result.poses.items():
        rotation = cv2.Rodrigues(np.asarray(rvec, np.float64))[0]
        out[name] = outline @ rotation.T + np.ravel(tvec)
    return out


def camera_glyph(size_mm: float) -> list[np.ndarray]:
    """Lines of a small camera pyramid at the origin looking along +z (camera frame, mm)."""
    s = size_mm
    apex = np.zeros(3)
    corners = np.array([[-s, -0.75 * s, 2 * s], [s, -0.75 * s, 2 * s], [s, 0.75 * s, 2 * s],
                        [-s, 0.75 * s, 2 * s]])
    lines = [np.array([apex, c]) for c in corners]
    lines.append(np.vstack([corners, corners[:1]]))
    return lines


class ExtrinsicsView(pg.PlotWidget):
    """The board poses around the camera (camera-centred), the selected one highlighted."""

    def __init__(self, parent=None) -> None:
        super().__init__(parent, background="w")
        self.setAspectLocked(True)
        self.hideAxis("left")
        self.hideAxis("bottom")
        self.setMouseEnabled(x=True, y=True)
        self._outlines: dict[str, np.ndarray] = {}
        self._items: dict[str, pg.PlotDataItem] = {}

    def set_result(self, result: CalibrationResult) -> None:
        self.clear()
        self._items = {}
        self._outlines = board_outlines(result)
        if not self._outlines:
            return
        rotation = _view_rotation()
        reach = max(float(np.linalg.norm(o, axis=1).max()) for o in self._outlines.values())
        for line in camera_glyph(0.06 * reach):
            picture = line @ rotation.T
            self.plot(picture[:, 0], picture[:, 1], pen=pg.mkPen("#303030", width=2))
        for name, outline in self._outlines.items():
            picture = outline @ rotation.T
            self._items[name] = self.plot(picture[:, 0], picture[:, 1], pen=pg.mkPen("#4a7ebb", width=1.5))
        self.autoRange()

    def select(self, name: str) -> None:
        for other, item in self._items.items():
            selected = other == name
            item.setPen(pg.mkPen("#d08020" if selected else "#4a7ebb", width=3 if selected else 1.5))
            item.setZValue(1 if selected else 0)

    def board_count(self) -> int:
        return len(self._items)

    def picture_extent(self) -> tuple[float, float]:
        """Width and height of what is drawn (plot units, mm)."""
        rect = self.plotItem.vb.childrenBoundingRect()
        return float(rect.width()), float(rect.height())

