"""Live camera preview off the GUI thread.

A :class:`FrameGrabber` runs on its own ``QThread``: it pulls frames with the camera's blocking
``read_frame`` (the device renders / decodes on its own thread), converts them to a ``QImage``
scaled for display there too, and hands the newest one to the GUI. It never queues more than
one frame: while the GUI has not shown the previous frame, new ones replace it, so a slow
display drops frames instead of lagging behind.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
from PySide6.QtCore import QObject, QSize, Qt, QThread, Signal
from PySide6.QtGui import QImage, QPainter, QPixmap
from PySide6.QtWidgets import QSizePolicy, QWidget

log = logging.getLogger(__name__)


def to_qimage(image: np.ndarray) -> QImage:
    """A BGR (or gray) uint8 image as an RGB ``QImage`` that owns its pixels."""
    if image.ndim == 2:
        h, w = image.shape
        return QImage(np.ascontiguousarray(image).data, w, h, w, QImage.Format.Format_Grayscale8).copy()
    rgb = np.ascontiguousarray(image[:, :, 2::-1])
    h, w = rgb.shape[:2]
    return QImage(rgb.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


class FrameGrabber(QThread):
    """Pulls frames from a camera in a loop on its own thread (``run`` is the loop; no event loop).

    Signals
    -------
    frame(QImage, object, float):
        Display image, the raw frame (BGR ndarray) and its host timestamp (s).
    failed(str):
        The camera gave an error (the loop keeps trying; the status bar shows the device state).
    """

    frame = Signal(QImage, object, float)
    failed = Signal(str)

    def __init__(self, camera, max_fps: float = 30.0, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("preview")
        self.camera = camera
        self.min_interval_s = 1.0 / max_fps
        self._stop = threading.Event()
        self._shown = threading.Event()
        self._shown.set()

    def stop(self) -> None:
        self._stop.set()

    def shown(self) -> None:
        """The GUI displayed the last frame: the next one may be sent."""
        self._shown.set()

    def run(self) -> None:  # the grabber thread
        last = 0.0
        while not self._stop.is_set():
            try:
                frame = self.camera.read_frame(timeout_s=0.5)
            except Exception as error:  # the camera's state says what is wrong; keep the loop alive
                self.failed.emit(str(error))
                self._stop.wait(0.2)
                continue
            now = time.monotonic()
            if now - last < self.min_interval_s:
                self._stop.wait(self.min_interval_s - (now - last))
            if not self._shown.is_set():
                continue  # the GUI is behind: drop this frame
            last = time.monotonic()
            self._shown.clear()
            self.frame.emit(to_qimage(frame.image), frame.image, frame.timestamp)


class PreviewWidget(QWidget):
    """Shows the newest frame scaled to fit, with an overlay line of text (target, fps)."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("preview")
        self.setMinimumSize(320, 240)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self._pixmap: QPixmap | None = None
        self.overlay = ""
        self.frames_shown = 0
        self._fps_times: list[float] = []
        self.fps = 0.0

    def sizeHint(self) -> QSize:
        return QSize(912, 684)

    def show_image(self, image: QImage) -> None:
        self._pixmap = QPixmap.fromImage(image)
        self.frames_shown += 1
        now = time.monotonic()
        self._fps_times = [t for t in self._fps_times if now - t < 2.0] + [now]
        if len(self._fps_times) > 1:
            self.fps = (len(self._fps_times) - 1) / (self._fps_times[-1] - self._fps_times[0])
        self.update()

    def paintEvent(self, event) -> None:
        painter = QPainter(self)
        painter.fillRect(self.rect(), Qt.GlobalColor.black)
        if self._pixmap is not None:
            scaled = self._pixmap.scaled(
                self.size(), Qt.AspectRatioMode.KeepAspectRatio, Qt.TransformationMode.FastTransformation
            )
            x = (self.width() - scaled.width()) // 2
            y = (self.height() - scaled.height()) // 2
            painter.drawPixmap(x, y, scaled)
        else:
            painter.setPen(Qt.GlobalColor.white)
            painter.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter, "no camera frame yet")
        if self.overlay:
            painter.setPen(Qt.GlobalColor.yellow)
            font = painter.font()
            font.setPointSize(12)
            font.setBold(True)
            painter.setFont(font)
            painter.drawText(
                self.rect().adjusted(10, 8, -10, -8),
                Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop,
                self.overlay,
            )
        painter.end()


class LivePreview(QObject):
    """Owns the grabber thread for one camera and feeds a :class:`PreviewWidget`.

    Signals
    -------
    new_frame(object, float):
        The raw BGR frame just shown and its timestamp (for quality checks and live queries).
    """

    new_frame = Signal(object, float)

    def __init__(self, widget: PreviewWidget, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.widget = widget
        self._grabber: FrameGrabber | None = None

    @property
    def running(self) -> bool:
        return self._grabber is not None

    def start(self, camera, max_fps: float = 30.0) -> None:
        self.stop()
        self._grabber = FrameGrabber(camera, max_fps, self)
        self._grabber.frame.connect(self._on_frame)
        self._grabber.failed.connect(lambda text: log.debug("preview: %s", text))
        self._grabber.start()

    def _on_frame(self, image: QImage, raw, timestamp: float) -> None:
        self.widget.show_image(image)
        self.new_frame.emit(raw, timestamp)
        if self._grabber is not None:
            self._grabber.shown()

    def stop(self) -> None:
        """Stop the loop and join the thread (returns within the camera's read timeout)."""
        if self._grabber is None:
            return
        self._grabber.stop()
        self._grabber.wait()
        self._grabber.deleteLater()
        self._grabber = None
