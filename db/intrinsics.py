"""Camera intrinsics for Surveyor's pinhole camera, from the files people have.

Accepted (``--intrinsics FILE`` of ``surveyor import csv`` and ``surveyor localize``): the
calibration JSON of ``cli-json.md``, OpenCV ``FileStorage`` YAML/XML (OpenCV's calibration
sample's keys, OpenCV 2.4's capitalised ones too) and ROS ``camera_info`` YAML — read and checked
by :func:`calib_wizard.io.read_intrinsics`, one reader for the command line and the wizard.

Every file carries its lens model; Surveyor localizes with OpenCV's pinhole model only, so a
fisheye (equidistant) file or any other model is refused by name, never read as pinhole.
"""

from __future__ import annotations

from pathlib import Path

from calib_wizard.io import Intrinsics, read_intrinsics
from db.sidecar import checked_text
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel

#: Distortion vector lengths :class:`CameraModel` holds; a shorter pinhole vector is padded with zeros.
_DIST_LENGTHS = (5, 8, 12, 14)


def pinhole_camera(info: Intrinsics, source: str) -> CameraModel:
    """``info`` as a :class:`CameraModel`, refusing any lens model but pinhole (named in the message)."""
    if info.model != "pinhole":
        said = info.declared if info.declared is not None else info.model
        raise UserInputError(
            f"{source}: a {said!r} lens model with {len(info.dist)} coefficients; Surveyor's camera is "
            "pinhole (plumb_bob, OpenCV k1 k2 p1 p2 k3): calibrate with a pinhole model or undistort first")
    dist = list(info.dist)
    target = next((n for n in _DIST_LENGTHS if n >= len(dist)), None)
    if target is None:
        raise UserInputError(f"{source}: {len(dist)} distortion coefficients; OpenCV's pinhole model "
                             "has at most 14")
    dist += [0.0] * (target - len(dist))
    K = info.camera_matrix
    width, height = info.image_size
    return CameraModel(width, height, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                       tuple(dist))


def load_named_intrinsics(path: str | Path) -> tuple[CameraModel, str | None]:
    """:func:`load_intrinsics` and the camera name the file gives (ROS ``camera_name``), if any."""
    info = read_intrinsics(path)
    name = None if info.camera_name is None else checked_text(info.camera_name, f"{path}: camera_name")
    return pinhole_camera(info, str(path)), name


def load_intrinsics(path: str | Path) -> CameraModel:
    """The pinhole camera of a calibration JSON, OpenCV FileStorage YAML/XML or ROS camera_info YAML.

    Raises
    ------
    UserInputError
        Missing or unparseable file, no image size or camera matrix, non-finite values, fx or
        fy ≤ 0, a principal point outside the image, or a lens model other than pinhole.
    """
    return pinhole_camera(read_intrinsics(path), str(path))
