"""Cameras: OpenCV VideoCapture (``opencv:0``, ``opencv:/dev/video2?width=1920&height=1080``) and a
folder replay (``file:DIR``).

The OpenCV camera grabs on its own thread and keeps the newest frame; :meth:`read_frame`
returns it (waiting up to the timeout for a fresh one) and :meth:`capture_still` returns the next
frame grabbed after the call at the configured (full) resolution — V4L2/DirectShow backends
cannot switch to a separate still pipe, so the preview stream *is* full resolution here. A camera
that stops delivering (unplugged) turns ``disconnected`` and is reopened.
"""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np

from surveyor.devices.base import Clock, DeviceBase, DeviceError, DeviceState, DeviceTimeout, Frame
from surveyor.devices.registry import DeviceURL
from surveyor.devices.worker import ReconnectingWorker
from surveyor.errors import UserInputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class OpenCVCamera(DeviceBase):
    """A camera through ``cv2.VideoCapture`` (index or device path)."""

    kind = "camera"

    def __init__(
        self,
        url: str,
        source: int | str,
        clock: Clock | None = None,
        *,
        width: int | None = None,
        height: int | None = None,
        retry_s: float = 1.0,
    ) -> None:
        super().__init__(url, clock)
        self.source = source
        self.size = (width, height)
        self._capture: cv2.VideoCapture | None = None
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._count = 0
        self._failures = 0
        self._worker = ReconnectingWorker(
            self, self._connect, self._serve_once, self._disconnect, retry_s=retry_s, describe=str(source)
        )
        self._worker.start()

    def _connect(self) -> None:
        capture = cv2.VideoCapture(self.source)
        if not capture.isOpened():
            capture.release()
            raise DeviceError(f"cannot open camera {self.source}")
        width, height = self.size
        if width and height:
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._capture = capture
        self._failures = 0

    def _disconnect(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _serve_once(self) -> None:
        capture = self._capture
        if capture is None:  # the worker serves only after _connect succeeded
            raise DeviceError(f"camera {self.source} not open")
        ok, image = capture.read()
        if not ok:
            self._failures += 1
            if self._failures > 10:
                raise DeviceError("the camera stopped delivering frames")
            self._worker.stop_event.wait(0.05)
            return
        self._failures = 0
        with self._cond:
            self._frame = Frame(image, self.clock())
            self._count += 1
            self._cond.notify_all()

    def _wait(self, after: int, timeout_s: float) -> Frame:
        with self._cond:
            if not self._cond.wait_for(lambda: self._count > after, timeout_s):
                raise DeviceTimeout(f"no camera frame within {timeout_s:g} s ({self.status})")
            frame = self._frame
            if frame is None:  # a count above zero means a frame was stored with it
                raise DeviceError("camera frame count without a frame")
            return frame

    def read_frame(self, timeout_s: float = 1.0) -> Frame:
        with self._cond:
            frame, count = self._frame, self._count
        if frame is not None and self.clock() - frame.timestamp < 0.5:
            return frame
        return self._wait(count, timeout_s)

    def capture_still(self, timeout_s: float = 5.0) -> Frame:
        with self._cond:
            count = self._count
        frame = self._wait(count, timeout_s)
        return Frame(frame.image, frame.timestamp, still=True)

    def close(self) -> None:
        self._worker.stop()
        super().close()


class FolderCamera(DeviceBase):
    """Replays the images of a folder in name order, looping; stills and previews alike."""

    kind = "camera"

    def __init__(self, url: str, folder: Path, clock: Clock | None = None) -> None:
        super().__init__(url, clock)
        if not folder.is_dir():
            raise UserInputError(f"{folder}: not a folder of images")
        self.files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise UserInputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self._index = 0
        self._lock = threading.Lock()
        self._set_status(DeviceState.READY, f"{len(self.files)} images")

    def _next(self, still: bool) -> Frame:
        with self._lock:
            path = self.files[self._index % len(self.files)]
            self._index += 1
        image = cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            self.rejects.reject("unreadable image", path.name)
            raise DeviceError(f"{path}: not a readable image")
        return Frame(image, self.clock(), still)

    def read_frame(self, timeout_s: float = 1.0) -> Frame:
        return self._next(False)

    def capture_still(self, timeout_s: float = 5.0) -> Frame:
        return self._next(True)


def open_opencv_camera(url: DeviceURL, clock: Clock | None = None, **_context) -> OpenCVCamera:
    """Factory for ``opencv:INDEX`` or ``opencv:/dev/videoN?width=W&height=H``."""
    url.check_params(frozenset({"width", "height"}))
    if not url.target:
        raise UserInputError(f"{url.text}: expected opencv:0 or opencv:/dev/video0")
    source: int | str = int(url.target) if url.target.isdigit() else url.target
    width, height = url.get_int("width", 0) or None, url.get_int("height", 0) or None
    return OpenCVCamera(url.text, source, clock, width=width, height=height)


def open_file_camera(url: DeviceURL, clock: Clock | None = None, **_context) -> FolderCamera:
    """Factory for ``file:DIR``."""
    url.check_params(frozenset())
    return FolderCamera(url.text, Path(url.target).expanduser(), clock)
