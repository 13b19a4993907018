"""COLMAP text models (``cameras.txt``, ``images.txt``) ↔ survey files.

Poses in ``images.txt`` are world-to-camera: ``QW QX QY QZ`` is ``R_cw`` as a quaternion and
``TX TY TZ`` is ``t = -R_cw C_w``. Positions keep the model's units: a COLMAP reconstruction is
metric only if it was scaled or geo-registered, so the import says so.

Camera models (``cameras.txt`` params → OpenCV distortion ``(k1, k2, p1, p2[, k3, k4, k5, k6])``):

==================  =====================================  =========================
model               params                                 distortion
==================  =====================================  =========================
SIMPLE_PINHOLE      f, cx, cy                              none
PINHOLE             fx, fy, cx, cy                         none
SIMPLE_RADIAL       f, cx, cy, k                           (k, 0, 0, 0, 0)
RADIAL              f, cx, cy, k1, k2                      (k1, k2, 0, 0, 0)
OPENCV              fx, fy, cx, cy, k1, k2, p1, p2         (k1, k2, p1, p2, 0)
FULL_OPENCV         fx, fy, cx, cy, k1, k2, p1, p2,        (k1, k2, p1, p2, k3, k4, k5, k6)
                    k3, k4, k5, k6
==================  =====================================  =========================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from db.models import NewCapture
from db.repository import Survey, probe_image, validate_pose, writing_survey
from surveyor.errors import UserInputError
from surveyor.fileio import write_bytes_atomic
from surveyor.geometry.attitude import colmap_from_pose, pose_from_colmap
from surveyor.geometry.camera import CameraModel

PARAM_COUNT = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8,
               "FULL_OPENCV": 12}


def camera_from_colmap(model: str, width: int, height: int, params: list[float]) -> CameraModel:
    """A :class:`CameraModel` from one ``cameras.txt`` entry (see the module table)."""
    if model not in PARAM_COUNT:
        raise UserInputError(f"camera model {model} is not supported (use one of {', '.join(PARAM_COUNT)})")
    if len(params) != PARAM_COUNT[model]:
        raise UserInputError(f"camera model {model} takes {PARAM_COUNT[model]} parameters, got {len(params)}")
    p = params
    if model == "SIMPLE_PINHOLE":
        fx = fy = p[0]
        cx, cy, dist = p[1], p[2], (0.0,) * 5
    elif model == "PINHOLE":
        fx, fy, cx, cy, dist = p[0], p[1], p[2], p[3], (0.0,) * 5
    elif model == "SIMPLE_RADIAL":
        fx = fy = p[0]
        cx, cy, dist = p[1], p[2], (p[3], 0.0, 0.0, 0.0, 0.0)
    elif model == "RADIAL":
        fx = fy = p[0]
        cx, cy, dist = p[1], p[2], (p[3], p[4], 0.0, 0.0, 0.0)
    elif model == "OPENCV":
        fx, fy, cx, cy = p[:4]
        dist = (*p[4:8], 0.0)
    else:
        fx, fy, cx, cy = p[:4]
        dist = tuple(p[4:12])
    try:
        return CameraModel(width, height, fx, fy, cx, cy, tuple(float(v) for v in dist))
    except ValueError as error:
        raise UserInputError(f"camera {model}: {error}") from None


def colmap_params(model: str, camera: CameraModel) -> tuple[str, list[float]]:
    """``(model, params)`` writing ``camera`` exactly: ``model`` if it can, else (FULL_)OPENCV."""
    d = list(camera.dist) + [0.0] * (8 - len(camera.dist))
    if len(camera.dist) > 8 and any(camera.dist[8:]):
        raise UserInputError("a COLMAP camera holds at most 8 distortion coefficients (FULL_OPENCV)")
    k1, k2, p1, p2, k3, k4, k5, k6 = d[:8]
    same_f = camera.fx == camera.fy
    radial_only = p1 == p2 == k3 == k4 == k5 == k6 == 0.0
    exact = {
        "SIMPLE_PINHOLE": same_f and radial_only and k1 == k2 == 0.0,
        "PINHOLE": radial_only and k1 == k2 == 0.0,
        "SIMPLE_RADIAL": same_f and radial_only and k2 == 0.0,
        "RADIAL": same_f and radial_only,
        "OPENCV": k3 == k4 == k5 == k6 == 0.0,
        "FULL_OPENCV": True,
    }
    if not exact.get(model, False):
        model = "OPENCV" if exact["OPENCV"] else "FULL_OPENCV"
    f4 = [camera.fx, camera.fy, camera.cx, camera.cy]
    params = {
        "SIMPLE_PINHOLE": [camera.fx, camera.cx, camera.cy],
        "PINHOLE": f4,
        "SIMPLE_RADIAL": [camera.fx, camera.cx, camera.cy, k1],
        "RADIAL": [camera.fx, camera.cx, camera.cy, k1, k2],
        "OPENCV": [*f4, k1, k2, p1, p2],
        "FULL_OPENCV": [*f4, k1, k2, p1, p2, k3, k4, k5, k6],
    }[model]
    return model, params


@dataclass(frozen=True)
class ColmapCamera:
    id: int
    model: str
    camera: CameraModel


@dataclass(frozen=True)
class ColmapImage:
    id: int
    name: str
    camera_id: int
    R_wc: np.ndarray
    C_w: np.ndarray


def _content_lines(path: Path) -> list[tuple[int, str]]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserInputError(
            f"{path}: missing (a COLMAP text model needs cameras.txt and images.txt)") from None
    except (OSError, UnicodeDecodeError) as error:
        raise UserInputError(f"{path}: cannot read ({error})") from None
    return [(n, line.rstrip("\r\n")) for n, line in enumerate(text.splitlines(), 1)
            if not line.startswith("#")]


def _numbers(path: Path, line_no: int, tokens: list[str], kinds: str) -> list:
    out = []
    for token, kind in zip(tokens, kinds, strict=True):
        try:
            value = int(token) if kind == "i" else float(token)
        except ValueError:
            raise UserInputError(f"{path} line {line_no}: {token!r} is not a number") from None
        if kind == "f" and not np.isfinite(value):
            raise UserInputError(f"{path} line {line_no}: {token!r} is not a finite number")
        out.append(value)
    return out


def read_cameras(path: Path) -> dict[int, ColmapCamera]:
    """Parse ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``."""
    cameras: dict[int, ColmapCamera] = {}
    for line_no, line in _content_lines(path):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) < 5:
            raise UserInputError(f"{path} line {line_no}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS…")
        camera_id, width, height = _numbers(path, line_no, [tokens[0], tokens[2], tokens[3]], "iii")
        params = _numbers(path, line_no, tokens[4:], "f" * (len(tokens) - 4))
        if camera_id in cameras:
            raise UserInputError(f"{path} line {line_no}: camera {camera_id} defined twice")
        try:
            camera = camera_from_colmap(tokens[1], width, height, params)
        except UserInputError as error:
            raise UserInputError(f"{path} line {line_no}: {error}") from None
        cameras[camera_id] = ColmapCamera(camera_id, tokens[1], camera)
    if not cameras:
        raise UserInputError(f"{path}: no cameras")
    return cameras


def _image_header(tokens: list[str], cameras: dict | None = None) -> bool:
    """Whether ``tokens`` look like an ``IMAGE_ID QW … CAMERA_ID NAME`` line.

    With ``cameras`` (used to tell whether the line after a header is its POINTS2D line or already
    the next image) the test is strict: a known camera and a unit quaternion, which a row of
    ``X Y POINT3D_ID`` triples practically never is.
    """
    if len(tokens) < 10:
        return False
    try:
        numbers = [float(t) for t in tokens[1:8]]
        int(tokens[0])
        camera_id = int(tokens[8])
    except ValueError:
        return False
    if cameras is not None and (camera_id not in cameras
                                or abs(math.sqrt(sum(v * v for v in numbers[:4])) - 1.0) > 1e-3):
        return False
    try:
        float(" ".join(tokens[9:]))
    except ValueError:
        return True
    return False  # a purely numeric "name" is a POINTS2D line


def read_images(path: Path, cameras: dict[int, ColmapCamera]) -> list[ColmapImage]:
    """Parse ``images.txt``: per image ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` + a POINTS2D line.

    The POINTS2D line may be empty or (in hand-written models) missing.
    """
    lines = _content_lines(path)
    images: list[ColmapImage] = []
    names: set[str] = set()
    i = 0
    while i < len(lines):
        line_no, line = lines[i]
        tokens = line.split()
        i += 1
        if not tokens:
            continue
        if not _image_header(tokens):
            raise UserInputError(
                f"{path} line {line_no}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        if i < len(lines) and not _image_header(lines[i][1].split(), cameras):
            i += 1  # its POINTS2D line (possibly empty)
        image_id = int(tokens[0])
        q = _numbers(path, line_no, tokens[1:5], "ffff")
        t = _numbers(path, line_no, tokens[5:8], "fff")
        camera_id = int(tokens[8])
        name = " ".join(tokens[9:])
        if camera_id not in cameras:
            raise UserInputError(f"{path} line {line_no}: image {name} uses undefined camera {camera_id}")
        if name in names:
            raise UserInputError(f"{path} line {line_no}: duplicate image name {name}")
        names.add(name)
        try:
            R_wc, C_w = pose_from_colmap(q, t)
        except ValueError as error:
            raise UserInputError(f"{path} line {line_no}: {error}") from None
        images.append(ColmapImage(image_id, name, camera_id, R_wc, C_w))
    if not images:
        raise UserInputError(f"{path}: no images")
    return images


def read_image_file(path: Path, name: str, camera: CameraModel | None = None) -> bytes:
    """The bytes of an image file to import, after proving they decode (and fit ``camera``'s size).

    Raises
    ------
    UserInputError
        Missing or unreadable file, bytes that do not decode, or an image whose size is not the
        camera's (intrinsics for another resolution would silently spoil every pose).
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise UserInputError(f"{name}: image file not found ({path})") from None
    except OSError as error:
        raise UserInputError(f"{name}: cannot read {path} ({error.strerror})") from None
    _fmt, width, height = probe_image(data, f"{name} ({path})")
    if camera is not None and (width, height) != camera.size:
        raise UserInputError(f"{name}: the image is {width}×{height} but its camera is "
                             f"{camera.width}×{camera.height}")
    return data


@dataclass(frozen=True)
class ImportSummary:
    """What an import added."""

    cameras: int
    captures: int
    units_note: str


def import_colmap(model_dir: str | Path, images_dir: str | Path, db_path: str | Path, *,
                  role: str = "reference") -> ImportSummary:
    """Import a COLMAP text model into ``db_path`` (created if missing) as cameras, calibrations and captures.

    Everything (model, every image file and its decoding, name clashes) is validated before the
    first write; the write is one transaction.
    """
    model_dir, images_dir = Path(model_dir), Path(images_dir)
    if not model_dir.is_dir():
        raise UserInputError(f"{model_dir}: not a folder (expected a COLMAP text model folder)")
    if not images_dir.is_dir():
        raise UserInputError(f"{images_dir}: no such image folder")
    cameras = read_cameras(model_dir / "cameras.txt")
    images = read_images(model_dir / "images.txt", cameras)
    for image in images:
        validate_pose(image.C_w, image.R_wc, image.name)
    data = {image.name: read_image_file(images_dir / image.name, image.name, cameras[image.camera_id].camera)
            for image in images}
    if Path(db_path).exists():
        # Clashes with captures already in the file, before any write.
        from db.repository import open_survey

        with open_survey(db_path, readonly=True) as survey:
            clash = sorted(survey.capture_names() & set(data))
        if clash:
            raise UserInputError(f"{db_path}: already holds captures named {', '.join(clash[:5])}"
                                 + (" …" if len(clash) > 5 else ""))
    used = {image.camera_id for image in images}
    with writing_survey(db_path) as survey:
        camera_rows, calibration_rows = {}, {}
        for cid in sorted(used):
            cam = cameras[cid]
            camera_rows[cid] = survey.add_camera(cam.camera, name=unique_camera_name(survey, f"colmap-{cid}"),
                                                 model=cam.model)
            calibration_rows[cid] = survey.add_calibration(
                image_size=cam.camera.size, fx=cam.camera.fx, fy=cam.camera.fy, cx=cam.camera.cx,
                cy=cam.camera.cy, dist=cam.camera.dist, camera_id=camera_rows[cid], accepted=True,
                source=f"colmap:{model_dir / 'cameras.txt'}")
        for image in images:
            survey.add_capture(NewCapture(
                name=image.name, image=data[image.name], camera_id=camera_rows[image.camera_id],
                calibration_id=calibration_rows[image.camera_id], position=image.C_w,
                rotation_wc=image.R_wc, role=role, source=f"colmap:{model_dir}"))
    return ImportSummary(len(used), len(images),
                         "positions are in the COLMAP model's units (metres only if the model is metric)")


def unique_camera_name(survey: Survey, base: str) -> str:
    """``base``, or ``base-2``, ``base-3``, … if a camera of the survey already has that name."""
    taken = {c.name for c in survey.cameras()}
    name, n = base, 2
    while name in taken:
        name, n = f"{base}-{n}", n + 1
    return name


def export_colmap(survey: Survey, out_dir: str | Path, *, role: str | None = None,
                  write_images: bool = True) -> int:
    """Write ``cameras.txt``, ``images.txt``, an empty ``points3D.txt`` and ``images/NAME``.

    Floats are written with ``repr`` so an import of the export gives the same poses bit for bit
    (up to the quaternion round trip, ~1e-16). Returns the number of images written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    captures = survey.captures(role)
    records = {c.id: c for c in survey.cameras()}
    used = sorted({c.camera_id for c in captures})
    colmap_ids = {cid: i + 1 for i, cid in enumerate(used)}
    cam_lines = ["# Camera list with one line of data per camera:",
                 "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]", f"# Number of cameras: {len(used)}"]
    for cid in used:
        model, params = colmap_params(records[cid].model, records[cid].camera)
        cam = records[cid].camera
        cam_lines.append(" ".join([str(colmap_ids[cid]), model, str(cam.width), str(cam.height),
                                   *(repr(float(p)) for p in params)]))
    img_lines = ["# Image list with two lines of data per image:",
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                 "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(captures)}"]
    for i, capture in enumerate(captures, 1):
        q, t = colmap_from_pose(capture.rotation_wc, capture.position)
        img_lines.append(" ".join([str(i), *(repr(float(v)) for v in (*q, *t)),
                                   str(colmap_ids[capture.camera_id]), capture.name]))
        img_lines.append("")
    if write_images:
        for capture in captures:
            target = out_dir / "images" / capture.name
            target.parent.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(target, survey.image_bytes(capture.id))
    write_bytes_atomic(out_dir / "cameras.txt", ("\n".join(cam_lines) + "\n").encode())
    write_bytes_atomic(out_dir / "images.txt", ("\n".join(img_lines) + "\n").encode())
    empty_points = b"# 3D point list (empty: Surveyor stores posed images only)\n"
    write_bytes_atomic(out_dir / "points3D.txt", empty_points)
    return len(captures)
