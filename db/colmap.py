"""COLMAP models (text ``cameras.txt``, ``images.txt``; binary ``cameras.bin``, ``images.bin``) ↔ surveys.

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

Other models (fisheye and the rest) are refused by name. A ``surveyor.json`` beside the model
(:mod:`db.sidecar`) carries roles, grid points, headings and camera names through a round trip.
Image names become paths only through :func:`surveyor.fileio.safe_relative_path`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_wizard.io import read_file_bytes, read_text_file
from db.colmap_binary import EMPTY_POINTS3D_BIN, cameras_bin, images_bin, read_cameras_bin, read_images_bin
from db.models import NewCapture
from db.repository import Survey, probe_image, validate_pose, writing_survey
from db.sidecar import (
    CaptureLabels,
    add_missing_points,
    read_labels,
    survey_labels,
    write_labels,
)
from surveyor.errors import UserInputError
from surveyor.fileio import safe_relative_path, write_bytes_atomic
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
    dist: tuple[float, ...]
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
    """``(model, params)`` writing ``camera`` exactly: ``model`` if it can, else (FULL_)OPENCV.

    An ``OPENCV_FISHEYE`` camera (a fisheye calibration's) is written as such, its k1..k4 in
    COLMAP's order; never as OPENCV, which would read them as k1 k2 p1 p2.
    """
    if model == "OPENCV_FISHEYE":
        if len(camera.dist) != 4:
            raise UserInputError(f"OPENCV_FISHEYE takes 4 distortion coefficients, not {len(camera.dist)}")
        return model, [camera.fx, camera.fy, camera.cx, camera.cy, *camera.dist]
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
    text = read_text_file(path, "missing (a COLMAP text model needs cameras.txt and images.txt)")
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
        q = _numbers(path, line_no, tokens[1:5], "ffff")
        t = _numbers(path, line_no, tokens[5:8], "fff")
        images.append(checked_image(f"{path} line {line_no}", int(tokens[0]), q, t, int(tokens[8]),
                                     " ".join(tokens[9:]), cameras, names))
    if not images:
        raise UserInputError(f"{path}: no images")
    return images


def check_quaternion(q: list[float], where: str) -> None:
    """Refuse a zero quaternion or one so long or short that normalising it overflows (it would
    silently become no rotation at all)."""
    length = float(np.hypot.reduce(np.asarray(q, dtype=np.float64)))
    if not 1e-6 < length < 1e6:
        what = "zero quaternion" if length == 0 else f"quaternion of length {length:g}"
        raise UserInputError(f"{where}: {what}, not a rotation")


def checked_image(where: str, image_id: int, q: list[float], t: list[float], camera_id: int, name: str,
                   cameras: dict[int, ColmapCamera], names: set[str]) -> ColmapImage:
    """One image entry (text or binary) checked: safe unique name, known camera, finite proper pose."""
    try:
        safe_relative_path(name, "image name")
    except UserInputError as error:
        raise UserInputError(f"{where}: {error}") from None
    if camera_id not in cameras:
        raise UserInputError(f"{where}: image {name} uses undefined camera {camera_id}")
    if name in names:
        raise UserInputError(f"{where}: duplicate image name {name}")
    names.add(name)
    if not np.isfinite([*q, *t]).all():
        raise UserInputError(f"{where}: image {name} has a pose that is not finite")
    check_quaternion(q, f"{where}: image {name}")
    try:
        R_wc, C_w = pose_from_colmap(q, t)
    except ValueError as error:
        raise UserInputError(f"{where}: {error}") from None
    return ColmapImage(image_id, name, camera_id, R_wc, C_w)


def read_binary_model(model_dir: Path) -> tuple[dict[int, ColmapCamera], list[ColmapImage]]:
    """``cameras.bin`` and ``images.bin`` (see :mod:`db.colmap_binary`), checked as the text model is."""
    cameras: dict[int, ColmapCamera] = {}
    path = model_dir / "cameras.bin"
    for camera_id, model, width, height, params in read_cameras_bin(path):
        if camera_id in cameras:
            raise UserInputError(f"{path}: camera {camera_id} defined twice")
        try:
            camera = camera_from_colmap(model, width, height, params)
        except UserInputError as error:
            raise UserInputError(f"{path}: camera {camera_id}: {error}") from None
        cameras[camera_id] = ColmapCamera(camera_id, model, camera)
    if not cameras:
        raise UserInputError(f"{path}: no cameras")
    path = model_dir / "images.bin"
    names: set[str] = set()
    images = [checked_image(str(path), image_id, q, t, camera_id, name, cameras, names)
              for image_id, q, t, camera_id, name in read_images_bin(path)]
    if not images:
        raise UserInputError(f"{path}: no images")
    return cameras, images


def read_model(model_dir: Path) -> tuple[dict[int, ColmapCamera], list[ColmapImage]]:
    """A COLMAP model folder, binary (``cameras.bin``, ``images.bin``: preferred, as COLMAP does) or text."""
    if (model_dir / "cameras.bin").exists() or (model_dir / "images.bin").exists():
        return read_binary_model(model_dir)
    if not (model_dir / "cameras.txt").exists() and not (model_dir / "images.txt").exists():
        raise UserInputError(f"{model_dir}: no COLMAP model (needs cameras.bin and images.bin, or "
                             "cameras.txt and images.txt)")
    cameras = read_cameras(model_dir / "cameras.txt")
    return cameras, read_images(model_dir / "images.txt", cameras)


def read_image_file(path: Path, name: str, camera: CameraModel | None = None) -> bytes:
    """The bytes of an image file to import, after proving they decode (and fit ``camera``'s size).

    Raises
    ------
    UserInputError
        Missing or unreadable file, bytes that do not decode, or an image whose size is not the
        camera's (intrinsics for another resolution would silently spoil every pose).
    """
    data = read_file_bytes(path, f"image file of {name} not found")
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


def _existing_names(db_path: str | Path) -> set[str]:
    if not Path(db_path).exists():
        return set()
    from db.repository import open_survey

    with open_survey(db_path, readonly=True) as survey:
        return survey.capture_names()


def refuse_clashes(db_path: str | Path, names: set[str]) -> None:
    """Refuse (before any write) names that captures of the existing ``db_path`` already have."""
    clash = sorted(_existing_names(db_path) & names)
    if clash:
        raise UserInputError(f"{db_path}: already holds captures named {', '.join(clash[:5])}"
                             + (" …" if len(clash) > 5 else ""))


def import_colmap(model_dir: str | Path, images_dir: str | Path, db_path: str | Path, *,
                  role: str | None = None) -> ImportSummary:
    """Import a COLMAP model (binary or text) into ``db_path`` (created if missing).

    Each COLMAP camera becomes a camera and a calibration, each image a capture. A ``surveyor.json``
    beside the model (:mod:`db.sidecar`, written by :func:`export_colmap`) gives back roles, grid
    points, headings and camera names; ``role`` (when given) overrides the roles for all images.
    Everything (model, labels, every image file and its decoding, name clashes) is validated
    before the first write; the write is one transaction.
    """
    model_dir, images_dir = Path(model_dir), Path(images_dir)
    if not model_dir.is_dir():
        raise UserInputError(f"{model_dir}: not a folder (expected a COLMAP model folder)")
    if not images_dir.is_dir():
        raise UserInputError(f"{images_dir}: no such image folder")
    cameras, images = read_model(model_dir)
    names = {image.name for image in images}
    labels = read_labels(model_dir, names)
    for image in images:
        validate_pose(image.C_w, image.R_wc, image.name)
    data = {image.name: read_image_file(images_dir / safe_relative_path(image.name, "image name"), image.name,
                                        cameras[image.camera_id].camera) for image in images}
    refuse_clashes(db_path, names)
    used = {image.camera_id for image in images}
    with writing_survey(db_path) as survey:
        camera_rows, calibration_rows = {}, {}
        for cid in sorted(used):
            cam = cameras[cid]
            base = labels.cameras.get(str(cid), f"colmap-{cid}") if labels else f"colmap-{cid}"
            camera_rows[cid] = survey.add_camera(cam.camera, name=unique_camera_name(survey, base),
                                                 model=cam.model)
            calibration_rows[cid] = survey.add_calibration(
                image_size=cam.camera.size, fx=cam.camera.fx, fy=cam.camera.fy, cx=cam.camera.cx,
                cy=cam.camera.cy, dist=cam.camera.dist, camera_id=camera_rows[cid], accepted=True,
                source=f"colmap:{model_dir}")
        tags = {image.name: labels.captures.get(image.name, CaptureLabels()) if labels else CaptureLabels()
                for image in images}
        first: dict[str, np.ndarray] = {}
        for image in images:
            point = tags[image.name].point
            if point is not None:
                first.setdefault(point, image.C_w)
        add_missing_points(survey, labels, first)
        for image in images:
            tag = tags[image.name]
            survey.add_capture(NewCapture(
                name=image.name, image=data[image.name], camera_id=camera_rows[image.camera_id],
                calibration_id=calibration_rows[image.camera_id], position=image.C_w,
                rotation_wc=image.R_wc, role=role or tag.role or "reference", point_label=tag.point,
                heading=tag.heading, source=f"colmap:{model_dir}"))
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
                  write_images: bool = True, binary: bool = False) -> int:
    """Write a COLMAP model (text: ``cameras.txt``, ``images.txt``, an empty ``points3D.txt``; or
    ``binary``: the same as ``.bin``), ``surveyor.json`` (roles, grid points, headings, camera
    names; :mod:`db.sidecar`) and ``images/NAME``.

    Floats are written with ``repr`` (or as float64) so an import of the export gives the same poses
    bit for bit (up to the quaternion round trip, ~1e-16). Returns the number of images written.
    """
    out_dir = Path(out_dir)
    captures = survey.captures(role)
    for capture in captures:  # a hostile survey's names, before the first write
        safe_relative_path(capture.name, "capture name")
    out_dir.mkdir(parents=True, exist_ok=True)
    records = {c.id: c for c in survey.cameras()}
    colmap_ids = {cid: i + 1 for i, cid in enumerate(sorted({c.camera_id for c in captures}))}
    cameras = []
    for cid, colmap_id in colmap_ids.items():
        model, params = colmap_params(records[cid].model, records[cid].camera)
        cam = records[cid].camera
        cameras.append((colmap_id, model, cam.width, cam.height, [float(p) for p in params]))
    images = []
    for i, capture in enumerate(captures, 1):
        q, t = colmap_from_pose(capture.rotation_wc, capture.position)
        images.append((i, [float(v) for v in q], [float(v) for v in t], colmap_ids[capture.camera_id],
                       capture.name))
    if write_images:
        write_capture_images(survey, captures, out_dir / "images")
    if binary:
        write_bytes_atomic(out_dir / "cameras.bin", cameras_bin(cameras))
        write_bytes_atomic(out_dir / "images.bin", images_bin(images))
        write_bytes_atomic(out_dir / "points3D.bin", EMPTY_POINTS3D_BIN)
    else:
        _write_text_model(out_dir, cameras, images)
    write_labels(out_dir, survey_labels(survey, captures, colmap_ids))
    return len(captures)


def write_capture_images(survey: Survey, captures: list, folder: Path) -> None:
    """Each capture's stored bytes as ``folder/NAME`` (names through ``fileio.safe_relative_path``)."""
    for capture in captures:
        target = folder / safe_relative_path(capture.name, "capture name")
        target.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(target, survey.image_bytes(capture.id))


def _write_text_model(out_dir: Path, cameras: list, images: list) -> None:
    cam_lines = ["# Camera list with one line of data per camera:",
                 "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]", f"# Number of cameras: {len(cameras)}"]
    for colmap_id, model, width, height, params in cameras:
        cam_lines.append(" ".join([str(colmap_id), model, str(width), str(height), *map(repr, params)]))
    img_lines = ["# Image list with two lines of data per image:",
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                 "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(images)}"]
    for image_id, q, t, camera_id, name in images:
        img_lines.append(" ".join([str(image_id), *map(repr, (*q, *t)), str(camera_id), name]))
        img_lines.append("")
    write_bytes_atomic(out_dir / "cameras.txt", ("\n".join(cam_lines) + "\n").encode())
    write_bytes_atomic(out_dir / "images.txt", ("\n".join(img_lines) + "\n").encode())
    write_bytes_atomic(out_dir / "points3D.txt",
                       b"# 3D point list (empty: Surveyor stores posed images only)\n")
