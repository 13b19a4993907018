"""Small helpers shared by the project-file and command-line tests."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

from db import NewCapture
from surveyor.cli import main
from surveyor.geometry.attitude import look_rotation

# A COLMAP model written by hand. Poses worked out on paper (R_cw from the quaternion, C = -R_cwᵀ t):
#   1: q = 1, t = 0                        → R_wc = I, C = (0, 0, 0)
#   2: q = 1, t = (-1, 0, 0)               → R_wc = I, C = (1, 0, 0)
#   3: q = (cos45°, 0, 0, sin45°) = Rz(90°), t = (0, 0, -2) → C = (0, 0, 2)
#   4: q = (0.5, 0.5, -0.5, 0.5): R_cw = [[0,-1,0],[0,0,-1],[1,0,0]], so R_wc sends the optical
#      axis z_c to +X_w, x_c to -Y_w, y_c to -Z_w (an upright camera looking along +X_w);
#      t = (3, 1.5, -2) → C = (2, 3, 1.5)
#   5: as 4 with camera 5 (OPENCV), C = (2, 3, 1.5) as well.
CAMERAS_TXT = """\
# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
1 SIMPLE_PINHOLE 64 48 50 32 24
2 PINHOLE 64 48 50 51 32.5 24.5
3 SIMPLE_RADIAL 64 48 50 32 24 0.01
4 RADIAL 64 48 50 32 24 0.01 -0.002
5 OPENCV 64 48 50 51 32 24 0.01 -0.002 0.0001 -0.0002
"""
IMAGES_TXT = """\
# Image list with two lines of data per image:
1 1 0 0 0 0 0 0 1 a.jpg
10 20 -1
2 1 0 0 0 -1 0 0 2 b.jpg

3 0.7071067811865476 0 0 0.7071067811865476 0 0 -2 3 c.jpg
1.0 2.0 -1 3.0 4.0 -1
4 0.5 0.5 -0.5 0.5 3 1.5 -2 4 sub/d.jpg

5 0.5 0.5 -0.5 0.5 3 1.5 -2 5 e.jpg
"""
EXPECTED = {
    "a.jpg": (np.eye(3), [0, 0, 0]),
    "b.jpg": (np.eye(3), [1, 0, 0]),
    "c.jpg": (np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]]), [0, 0, 2]),
    "sub/d.jpg": (np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]]), [2, 3, 1.5]),
    "e.jpg": (np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]]), [2, 3, 1.5]),
}


def write_colmap_model(root: Path) -> tuple[Path, Path]:
    """The hand-written model above as ``root/model`` (text files) and ``root/images``."""
    model, images = root / "model", root / "images"
    model.mkdir()
    (images / "sub").mkdir(parents=True)
    (model / "cameras.txt").write_text(CAMERAS_TXT)
    (model / "images.txt").write_text(IMAGES_TXT)
    for i, name in enumerate(EXPECTED):
        (images / name).write_bytes(jpeg(i))
    return model, images


def jpeg(seed: int, size: tuple[int, int] = (48, 64)) -> bytes:
    """A small noise image, JPEG-encoded; different for every ``seed``."""
    rng = np.random.default_rng(seed)
    return cv2.imencode(".jpg", (rng.random(size) * 255).astype(np.uint8))[1].tobytes()


def digest(path: Path) -> str:
    """SHA-256 of a file's bytes (to show a command left it untouched)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def run(capsys, *argv) -> tuple[int, str, str]:
    """Run ``surveyor ARGV…`` in-process: ``(exit code, stdout, stderr)``."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def shot(name: str, cam: int, seed: int, heading: int | None = 1, point: str | None = "P1",
         role: str = "reference", spread_m: float = 0.0) -> NewCapture:
    """A small capture at (1, 2 + spread_m·seed, 1.5) looking along yaw 0.2·seed, image ``jpeg(seed)``."""
    return NewCapture(name=name, image=jpeg(seed), camera_id=cam, position=[1.0, 2.0 + spread_m * seed, 1.5],
                      rotation_wc=look_rotation(0.2 * seed), point_label=point, heading=heading, role=role)
