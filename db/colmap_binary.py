"""COLMAP binary models (``cameras.bin``, ``images.bin``, ``points3D.bin``): COLMAP's default output.

The layout is COLMAP's ``reconstruction_io.cc`` (little-endian, unchanged from COLMAP 3.x to 4.2;
4.x writes ``rigs.bin`` and ``frames.bin`` beside them, which are not needed to read a model
of single cameras):

- ``cameras.bin``: ``uint64 n``, then per camera ``uint32 camera_id, int32 model_id,
  uint64 width, uint64 height, float64 params[k]`` (k fixed by the model);
- ``images.bin``: ``uint64 n``, then per image ``uint32 image_id, float64 qw qx qy qz tx ty tz,
  uint32 camera_id, name`` (NUL-terminated) ``, uint64 m`` and m × ``(float64 x, float64 y,
  int64 point3D_id)``;
- ``points3D.bin``: ``uint64 n`` and the points (ignored here, written empty).

Every count and length is checked against the bytes left, so a damaged or hostile file gives one
clear message, never a huge allocation or a traceback.
"""

from __future__ import annotations

import struct
from pathlib import Path

from calib_wizard.io import read_file_bytes
from surveyor.errors import UserInputError

#: COLMAP's model ids (``colmap/sensor/models.h``) and their parameter counts.
MODEL_IDS = {0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
             4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
             8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12),
             11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16)}
MODEL_ID_OF = {name: model_id for model_id, (name, _count) in MODEL_IDS.items()}

_CAMERA = struct.Struct("<IiQQ")
_IMAGE = struct.Struct("<I7dI")
_COUNT = struct.Struct("<Q")
_POINT2D_SIZE = 24


class _Reader:
    """Bounds-checked reads from one file's bytes."""

    def __init__(self, path: Path):
        self.path = path
        self.data = read_file_bytes(path, "missing")
        self.offset = 0

    def take(self, size: int, what: str) -> bytes:
        if self.offset + size > len(self.data):
            raise UserInputError(f"{self.path}: truncated in {what} (byte {self.offset} of {len(self.data)})")
        chunk = self.data[self.offset:self.offset + size]
        self.offset += size
        return chunk

    def unpack(self, layout: struct.Struct, what: str) -> tuple:
        return layout.unpack(self.take(layout.size, what))

    def count(self, what: str, min_item_size: int) -> int:
        (n,) = self.unpack(_COUNT, f"the number of {what}")
        if n * min_item_size > len(self.data) - self.offset:
            raise UserInputError(f"{self.path}: claims {n} {what}, more than its {len(self.data)} bytes hold")
        return n

    def name(self, what: str) -> str:
        end = self.data.find(b"\0", self.offset)
        if end < 0:
            raise UserInputError(f"{self.path}: truncated in {what} (no end of name)")
        raw = self.data[self.offset:end]
        self.offset = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise UserInputError(f"{self.path}: {what} is not UTF-8 ({raw[:40]!r})") from None

    def finish(self) -> None:
        if self.offset != len(self.data):
            raise UserInputError(f"{self.path}: {len(self.data) - self.offset} unexpected bytes at the end")


def read_cameras_bin(path: Path) -> list[tuple[int, str, int, int, list[float]]]:
    """``(camera_id, model name, width, height, params)`` per camera of ``cameras.bin``."""
    reader = _Reader(path)
    cameras = []
    for i in range(reader.count("cameras", _CAMERA.size)):
        camera_id, model_id, width, height = reader.unpack(_CAMERA, f"camera {i + 1}")
        if model_id not in MODEL_IDS:
            raise UserInputError(f"{path}: camera {camera_id} has unknown model id {model_id}")
        model, n_params = MODEL_IDS[model_id]
        params = struct.unpack(f"<{n_params}d", reader.take(8 * n_params, f"camera {camera_id} parameters"))
        cameras.append((camera_id, model, width, height, list(params)))
    reader.finish()
    return cameras


def read_images_bin(path: Path) -> list[tuple[int, list[float], list[float], int, str]]:
    """``(image_id, [qw qx qy qz], [tx ty tz], camera_id, name)`` per image of ``images.bin``."""
    reader = _Reader(path)
    images = []
    for i in range(reader.count("images", _IMAGE.size + 1 + _COUNT.size)):
        image_id, qw, qx, qy, qz, tx, ty, tz, camera_id = reader.unpack(_IMAGE, f"image {i + 1}")
        name = reader.name(f"the name of image {image_id}")
        n_points = reader.count(f"2D points of image {image_id}", _POINT2D_SIZE)
        reader.take(n_points * _POINT2D_SIZE, f"the 2D points of image {image_id}")
        images.append((image_id, [qw, qx, qy, qz], [tx, ty, tz], camera_id, name))
    reader.finish()
    return images


def cameras_bin(cameras: list[tuple[int, str, int, int, list[float]]]) -> bytes:
    """The bytes of ``cameras.bin`` for ``(camera_id, model, width, height, params)`` entries."""
    out = [_COUNT.pack(len(cameras))]
    for camera_id, model, width, height, params in cameras:
        out.append(_CAMERA.pack(camera_id, MODEL_ID_OF[model], width, height))
        out.append(struct.pack(f"<{len(params)}d", *params))
    return b"".join(out)


def images_bin(images: list[tuple[int, list[float], list[float], int, str]]) -> bytes:
    """The bytes of ``images.bin`` (no 2D points) for ``(image_id, q, t, camera_id, name)`` entries."""
    out = [_COUNT.pack(len(images))]
    for image_id, q, t, camera_id, name in images:
        out.append(_IMAGE.pack(image_id, *q, *t, camera_id))
        out.append(name.encode("utf-8") + b"\0")
        out.append(_COUNT.pack(0))
    return b"".join(out)


EMPTY_POINTS3D_BIN = _COUNT.pack(0)
