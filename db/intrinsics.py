"""Read camera intrinsics from the files people have: calibration JSON, OpenCV or ROS YAML.

Accepted (``--intrinsics FILE`` of ``surveyor import csv`` and ``surveyor localize``):

- the ``surveyor calibrate --json`` format of ``cli-json.md`` (``image_size``, ``camera_matrix`` or
  ``fx fy cx cy``, ``dist``);
- OpenCV ``FileStorage`` YAML/XML as OpenCV's calibration sample writes it (``image_width``,
  ``image_height``, ``camera_matrix``, ``distortion_coefficients`` as ``!!opencv-matrix``);
- ROS ``camera_info`` YAML (the same keys, matrices as ``{rows, cols, data}``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel

_K_KEYS = ("camera_matrix", "cameraMatrix", "K", "intrinsic_matrix")
_DIST_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "dist", "D")


def _camera(path: Path, size: Sequence[float] | None, K: np.ndarray | None, dist) -> CameraModel:
    if size is None or len(size) != 2:
        raise UserInputError(f"{path}: no image size (image_width/image_height or image_size)")
    if K is None or K.size != 9:
        raise UserInputError(f"{path}: no 3×3 camera matrix (camera_matrix or fx, fy, cx, cy)")
    K = K.reshape(3, 3)
    dist = [] if dist is None else [float(v) for v in np.asarray(dist, float).reshape(-1)]
    dist = dist + [0.0] * (5 - len(dist)) if len(dist) < 5 else dist
    try:
        return CameraModel(int(size[0]), int(size[1]), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                           float(K[1, 2]), tuple(dist))
    except (TypeError, ValueError) as error:
        raise UserInputError(f"{path}: bad intrinsics ({error})") from None


def _from_json(path: Path, data: dict) -> CameraModel:
    if not isinstance(data, dict):
        raise UserInputError(f"{path}: expected a JSON object with intrinsics")
    size = data.get("image_size")
    if size is None and "width" in data:
        size = (data["width"], data.get("height"))
    if "camera_matrix" in data:
        K = np.asarray(data["camera_matrix"], dtype=float)
    elif all(k in data for k in ("fx", "fy", "cx", "cy")):
        K = np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]], float)
    else:
        K = None
    return _camera(path, size, K, data.get("dist", data.get("distortion_coefficients")))


def _node_values(node) -> np.ndarray | None:
    """A FileStorage node as a flat float array: ``!!opencv-matrix``, ``{rows, cols, data}`` or a list."""
    if node.empty() or node.isNone():
        return None
    if node.isMap():
        data = node.getNode("data")
        if not data.empty() and data.isSeq():
            return _node_values(data)
        return np.asarray(node.mat(), dtype=float).reshape(-1)
    if node.isSeq():
        values = []
        for i in range(node.size()):
            item = node.at(i)
            values.extend(_node_values(item).tolist() if item.isSeq() else [item.real()])
        return np.asarray(values, dtype=float)
    return np.asarray([node.real()], dtype=float)


def _from_filestorage(path: Path, text: str) -> CameraModel:
    # OpenCV's parser needs its %YAML header; ROS files have none.
    if path.suffix.lower() in (".yaml", ".yml") and not text.lstrip().startswith("%YAML"):
        text = "%YAML:1.0\n---\n" + text
    try:
        storage = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        root = storage.root()
        if not root.isMap():
            raise UserInputError(f"{path}: not an intrinsics file (no key/value map)")

        def first(keys):
            for key in keys:
                values = _node_values(storage.getNode(key))
                if values is not None:
                    return values
            return None

        width, height = first(("image_width", "width")), first(("image_height", "height"))
        size = (width[0], height[0]) if width is not None and height is not None else first(("image_size",))
        K = first(_K_KEYS)
        dist = first(_DIST_KEYS)
        storage.release()
    except (cv2.error, SystemError) as error:
        # OpenCV's Python binding sometimes wraps a parse error in SystemError.
        reason = getattr(error, "err", None) or getattr(error.__cause__, "err", None) or "syntax error"
        raise UserInputError(f"{path}: cannot parse as YAML/XML ({reason})") from None
    return _camera(path, size, K, dist)


def load_intrinsics(path: str | Path) -> CameraModel:
    """Intrinsics from a calibration JSON, OpenCV FileStorage YAML/XML or ROS camera_info YAML.

    Raises
    ------
    UserInputError
        Missing file, unparseable content, or no image size / camera matrix in it.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserInputError(f"{path}: no such intrinsics file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise UserInputError(f"{path}: cannot read intrinsics ({error})") from None
    if path.suffix.lower() == ".json" or text.lstrip().startswith("{"):
        try:
            return _from_json(path, json.loads(text))
        except json.JSONDecodeError as error:
            raise UserInputError(f"{path}: not valid JSON ({error.msg}, line {error.lineno})") from None
    return _from_filestorage(path, text)
