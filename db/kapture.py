"""kapture (NAVER LABS' localization-dataset format) ↔ survey files.

A kapture folder holds ``sensors/sensors.txt`` (``sensor_id, name, sensor_type, params…``; a
camera's params are a COLMAP model, width, height and its parameters), ``sensors/records_camera.txt``
(``timestamp, device_id, image_path``), ``sensors/trajectories.txt`` (``timestamp, device_id, qw, qx,
qy, qz, tx, ty, tz``, world → device like COLMAP's images.txt) and the images under
``sensors/records_data/``. A localization dataset splits it into ``mapping/`` (the references) and
``query/`` (the queries), each a kapture folder of its own; a folder with ``sensors/`` directly is
one set (references unless a role is given).

Import keeps roles (mapping → reference, query → query), sensors (one camera each, named by the
sensor's name) and trajectories (the poses; a camera in a rig gets the rig's pose composed with
its place in the rig, ``rigs.txt``, as kapture's ``rigs_remove`` does). Export writes the same,
one pose per camera (no rigs), with ``surveyor.json`` (:mod:`db.sidecar`) for what kapture has
no place for (grid points, headings). Lines are split at commas as kapture does, so names holding
a comma or a line break are refused on export.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_wizard.io import read_text_file
from db.colmap import (
    ColmapCamera,
    ColmapImage,
    ImportSummary,
    camera_from_colmap,
    check_quaternion,
    checked_image,
    colmap_params,
    read_image_file,
    refuse_clashes,
    unique_camera_name,
    write_capture_images,
)
from db.models import NewCapture
from db.repository import Survey, validate_pose, writing_survey
from db.sidecar import CaptureLabels, Labels, add_missing_points, read_labels, survey_labels, write_labels
from surveyor.errors import UserInputError
from surveyor.fileio import safe_relative_path, write_text_atomic
from surveyor.geometry.attitude import colmap_from_pose, matrix_to_quaternion, quaternion_to_matrix

SPLITS = {"mapping": "reference", "query": "query"}
_HEADER = "# kapture format: 1.1"
_VERSIONS = ("1.0", "1.1")


@dataclass(frozen=True)
class KaptureSet:
    """One kapture folder read and checked: cameras by sensor id and posed images."""

    root: Path
    cameras: dict[str, ColmapCamera]
    names: dict[str, str]  # sensor id → sensor name
    images: list[ColmapImage]


def _table(path: Path, columns: int, *, required: bool = True) -> list[tuple[int, list[str]]]:
    """The rows of a kapture CSV file (``#`` lines are comments), each with at least ``columns`` fields."""
    if not required and not path.exists():
        return []
    text = read_text_file(path, "missing (a kapture folder needs sensors/sensors.txt, records_camera.txt "
                                "and trajectories.txt)")
    lines = text.splitlines()
    if lines and lines[0].startswith("# kapture format:"):
        version = lines[0].split(":", 1)[1].strip()
        if version not in _VERSIONS:
            raise UserInputError(f"{path}: kapture format {version} (this reader knows "
                                 f"{', '.join(_VERSIONS)})")
    rows = []
    for number, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = [field.strip() for field in line.split(",")]
        if len(fields) < columns:
            raise UserInputError(f"{path} line {number}: expected {columns} comma-separated values")
        rows.append((number, fields))
    return rows


def _number(path: Path, line: int, token: str, kind: type = float) -> float:
    try:
        return kind(token)
    except ValueError:
        raise UserInputError(f"{path} line {line}: {token!r} is not a number") from None


def _cameras(sensors: Path) -> tuple[dict[str, ColmapCamera], dict[str, str]]:
    cameras: dict[str, ColmapCamera] = {}
    names: dict[str, str] = {}
    path = sensors / "sensors.txt"
    for line, fields in _table(path, 3):
        sensor_id, name, kind, params = fields[0], fields[1], fields[2], fields[3:]
        if kind != "camera":
            continue  # depth, gnss, wifi, …: not a survey's
        where = f"{path} line {line}: camera {sensor_id}"
        if sensor_id in cameras:
            raise UserInputError(f"{where} defined twice")
        if len(params) < 3:
            raise UserInputError(f"{where} needs a model, width, height and parameters")
        width, height = (int(_number(path, line, v, int)) for v in params[1:3])
        values = [_number(path, line, v) for v in params[3:]]
        if not np.isfinite(values).all():
            raise UserInputError(f"{where}: a parameter is not finite")
        try:
            camera = camera_from_colmap(params[0], width, height, values)
        except UserInputError as error:
            raise UserInputError(f"{where}: {error}") from None
        cameras[sensor_id] = ColmapCamera(len(cameras) + 1, params[0], camera)
        names[sensor_id] = name or sensor_id
    if not cameras:
        raise UserInputError(f"{path}: no camera sensors")
    return cameras, names


def _poses(path: Path, columns: int = 9) -> dict[tuple[str, str], list[float]]:
    """``(key 1, key 2) → [qw, qx, qy, qz, tx, ty, tz]`` of a trajectories or rigs file (checked finite,
    a quaternion that is not zero)."""
    poses = {}
    for line, fields in _table(path, columns, required=path.name != "rigs.txt"):
        values = [_number(path, line, v) for v in fields[2:9]]
        if not np.isfinite(values).all():
            raise UserInputError(f"{path} line {line}: the pose is not finite")
        check_quaternion(values[:4], f"{path} line {line}")
        poses[(fields[0], fields[1])] = values
    return poses


def _compose(device_from_rig: list[float], rig_from_world: list[float]) -> list[float]:
    """``device_from_world = device_from_rig ∘ rig_from_world`` (kapture's ``rigs_remove``)."""
    R_dr, R_rw = quaternion_to_matrix(device_from_rig[:4]), quaternion_to_matrix(rig_from_world[:4])
    t = R_dr @ np.asarray(rig_from_world[4:]) + np.asarray(device_from_rig[4:])
    return [*matrix_to_quaternion(R_dr @ R_rw).tolist(), *t.tolist()]


def _device_pose(poses: dict, rigs: dict, timestamp: str, device: str) -> list[float] | None:
    """The device's world-to-device pose at ``timestamp``: its own, or its rig's composed with the rig."""
    if (timestamp, device) in poses:
        return poses[(timestamp, device)]
    for (rig, sensor), device_from_rig in rigs.items():
        if sensor == device and (timestamp, rig) in poses:
            return _compose(device_from_rig, poses[(timestamp, rig)])
    return None


def read_kapture_set(root: Path) -> KaptureSet:
    """One kapture folder (``root/sensors/…``), every record posed (directly or through its rig),
    named uniquely and checked."""
    sensors = root / "sensors"
    cameras, names = _cameras(sensors)
    rigs = _poses(sensors / "rigs.txt")
    nested = {rig for rig, _sensor in rigs} & {sensor for _rig, sensor in rigs}
    if nested:
        raise UserInputError(f"{sensors / 'rigs.txt'}: rigs inside rigs ({', '.join(sorted(nested))}) are "
                             "not supported")
    poses = _poses(sensors / "trajectories.txt")
    path = sensors / "records_camera.txt"
    by_number = {c.id: c for c in cameras.values()}
    seen: set[str] = set()
    images: list[ColmapImage] = []
    for line, fields in _table(path, 3):
        timestamp, device, name = fields[0], fields[1], ",".join(fields[2:])
        if device not in cameras:
            raise UserInputError(f"{path} line {line}: {name} is recorded by {device!r}, not a camera of "
                                 "sensors.txt")
        pose = _device_pose(poses, rigs, timestamp, device)
        if pose is None:
            raise UserInputError(f"{path} line {line}: {name} has no pose in trajectories.txt (Surveyor "
                                 "stores posed images; queries need their ground truth)")
        images.append(checked_image(f"{path} line {line}", len(images) + 1, pose[:4], pose[4:],
                                    cameras[device].id, name, by_number, seen))
    if not images:
        raise UserInputError(f"{path}: no images")
    return KaptureSet(root, cameras, names, images)


def _sets(root: Path, role: str | None) -> list[tuple[KaptureSet, str]]:
    splits = [(root / split, default) for split, default in SPLITS.items()
              if (root / split / "sensors").is_dir()]
    if not splits and (root / "sensors").is_dir():
        splits = [(root, "reference")]
    if not splits:
        raise UserInputError(f"{root}: not a kapture folder (needs sensors/, or mapping/sensors and "
                             "query/sensors)")
    return [(read_kapture_set(path), role or default) for path, default in splits]


def import_kapture(root: str | Path, db_path: str | Path, *, role: str | None = None) -> ImportSummary:
    """Import a kapture folder (or a mapping/query split) into ``db_path`` (created if missing).

    Everything is read, checked and decoded before the first write; the write is one transaction.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserInputError(f"{root}: not a folder (expected a kapture folder)")
    sets = _sets(root, role)
    labels = read_labels(root, {image.name for kset, _role in sets for image in kset.images})
    data: dict[str, bytes] = {}
    for kset, _role in sets:
        by_id = {c.id: c for c in kset.cameras.values()}
        for image in kset.images:
            if image.name in data:
                raise UserInputError(f"{root}: image {image.name} appears in more than one split")
            validate_pose(image.C_w, image.R_wc, image.name)
            path = kset.root / "sensors" / "records_data" / safe_relative_path(image.name, "image name")
            data[image.name] = read_image_file(path, image.name, by_id[image.camera_id].camera)
    refuse_clashes(db_path, set(data))
    with writing_survey(db_path) as survey:
        _write_sets(survey, sets, labels, data, root)
    return ImportSummary(sum(len(k.cameras) for k, _ in sets), len(data),
                         "positions are in the kapture dataset's units (metres for the usual datasets)")


def _write_sets(survey: Survey, sets: list[tuple[KaptureSet, str]], labels: Labels | None,
                data: dict[str, bytes], root: Path) -> None:
    tags = labels.captures if labels else {}
    first: dict[str, np.ndarray] = {}
    for kset, _role in sets:
        for image in kset.images:
            point = tags.get(image.name, CaptureLabels()).point
            if point is not None:
                first.setdefault(point, image.C_w)
    add_missing_points(survey, labels, first)
    for kset, role in sets:
        rows = {}
        for sensor_id, cam in kset.cameras.items():
            camera_id = survey.add_camera(cam.camera, name=unique_camera_name(survey, kset.names[sensor_id]),
                                          model=cam.model)
            calibration_id = survey.add_calibration(
                image_size=cam.camera.size, fx=cam.camera.fx, fy=cam.camera.fy, cx=cam.camera.cx,
                cy=cam.camera.cy, dist=cam.camera.dist, camera_id=camera_id, accepted=True,
                source=f"kapture:{kset.root}")
            rows[cam.id] = (camera_id, calibration_id)
        for image in kset.images:
            tag = tags.get(image.name, CaptureLabels())
            camera_id, calibration_id = rows[image.camera_id]
            survey.add_capture(NewCapture(
                name=image.name, image=data[image.name], camera_id=camera_id, calibration_id=calibration_id,
                position=image.C_w, rotation_wc=image.R_wc, role=role, point_label=tag.point,
                heading=tag.heading, source=f"kapture:{root}"))


def _plain(text: str, what: str) -> str:
    if any(ch in text for ch in ",\r\n"):
        raise UserInputError(f"{what} {text!r} holds a comma or a line break, which kapture cannot hold")
    return text


def export_kapture(survey: Survey, out_dir: str | Path, *, write_images: bool = True) -> dict[str, int]:
    """Write ``OUT/mapping`` (references) and ``OUT/query`` (queries) as kapture 1.1, plus
    ``OUT/surveyor.json``. Returns the number of images per split."""
    out_dir = Path(out_dir)
    records = {c.id: c for c in survey.cameras()}
    splits = {split: survey.captures(role) for split, role in SPLITS.items()}
    everything = [c for captures in splits.values() for c in captures]
    if not everything:
        raise UserInputError(f"{survey.path}: no captures to export")
    for capture in everything:  # before the first write
        safe_relative_path(_plain(capture.name, "image name"), "capture name")
        _plain(records[capture.camera_id].name, "camera name")
    for split, captures in splits.items():
        if not captures:
            continue
        sensors = out_dir / split / "sensors"
        (sensors / "records_data").mkdir(parents=True, exist_ok=True)
        used = sorted({c.camera_id for c in captures})
        sensor_ids = {cid: f"cam{cid}" for cid in used}
        lines = [_HEADER, "# sensor_id, name, sensor_type, [sensor_params]+"]
        for cid in used:
            model, params = colmap_params(records[cid].model, records[cid].camera)
            cam = records[cid].camera
            lines.append(", ".join([sensor_ids[cid], records[cid].name, "camera", model,
                                    str(cam.width), str(cam.height), *(repr(float(p)) for p in params)]))
        write_text_atomic(sensors / "sensors.txt", "\n".join(lines) + "\n")
        records_lines = [_HEADER, "# timestamp, device_id, image_path"]
        poses = [_HEADER, "# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz"]
        for timestamp, capture in enumerate(captures):
            device = sensor_ids[capture.camera_id]
            records_lines.append(f"{timestamp}, {device}, {capture.name}")
            q, t = colmap_from_pose(capture.rotation_wc, capture.position)
            poses.append(", ".join([str(timestamp), device, *(repr(float(v)) for v in (*q, *t))]))
        if write_images:
            write_capture_images(survey, captures, sensors / "records_data")
        write_text_atomic(sensors / "records_camera.txt", "\n".join(records_lines) + "\n")
        write_text_atomic(sensors / "trajectories.txt", "\n".join(poses) + "\n")
    write_labels(out_dir, survey_labels(survey, everything, {}))
    return {split: len(captures) for split, captures in splits.items()}
