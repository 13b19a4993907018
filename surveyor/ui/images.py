"""numpy images and stored thumbnails to Qt pixmaps."""

from __future__ import annotations

import cv2
import numpy as np
from PySide6.QtCore import QSize, Qt
from PySide6.QtGui import QImage, QPixmap

from surveyor.errors import UserInputError


def to_pixmap(image: np.ndarray, size: QSize | None = None) -> QPixmap:
    """A BGR/gray uint8 image as a QPixmap (optionally scaled to fit ``size``)."""
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    rgb = np.ascontiguousarray(image[:, :, ::-1])
    h, w = rgb.shape[:2]
    qimage = QImage(rgb.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()
    return fit(QPixmap.fromImage(qimage), size)


def fit(pixmap: QPixmap, size: QSize | None) -> QPixmap:
    """``pixmap`` scaled to fit ``size`` (kept as it is for ``None``)."""
    if size is None:
        return pixmap
    return pixmap.scaled(size, Qt.AspectRatioMode.KeepAspectRatio, Qt.TransformationMode.SmoothTransformation)


def thumbnail_pixmap(store, capture_id: int, size: QSize | None = None) -> QPixmap:
    """The capture's stored thumbnail (:meth:`db.Survey.thumbnail`, a small JPEG made once) as a
    pixmap: lists of captures never decode the full images. ``KeyError`` for no such capture."""
    pixmap = QPixmap()
    if not pixmap.loadFromData(store.thumbnail(capture_id), "JPEG"):
        raise UserInputError(f"capture {capture_id}: its stored thumbnail cannot be decoded")
    return fit(pixmap, size)
