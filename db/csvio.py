"""Pose CSV files ↔ survey files, and the query CSV of ``surveyor evaluate``.

Columns: ``image,x,y,z`` (camera centre, metres) plus optionally either ``roll,pitch,yaw`` (the
paper's Euler angles α, β, γ in degrees, ``R_wc = Rx(α) Ry(β) Rz(γ)`` of Eq. 5) or ``qw,qx,qy,qz``
(the camera-to-world rotation ``R_wc`` as a unit quaternion). When both are present the quaternion
is used (it is exact). Optional: ``role`` (reference/query), ``point`` (grid point label),
``heading`` (1…8). Image paths are relative to the CSV's folder unless an images folder is given.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_wizard.io import read_text_file
from db.colmap import check_quaternion, read_image_file, unique_camera_name, write_capture_images
from db.models import ROLES, NewCapture
from db.repository import Survey, open_survey, writing_survey
from db.sidecar import checked_text
from surveyor.errors import UserInputError
from surveyor.fileio import safe_path_component, safe_relative_path, write_bytes_atomic
from surveyor.geometry.attitude import (
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quaternion,
    quaternion_to_matrix,
)
from surveyor.geometry.camera import CameraModel

EULER = ("roll", "pitch", "yaw")
QUATERNION = ("qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class PoseRow:
    """One CSV row: image name and file, ``C_w`` (3,) metres, ``R_wc`` (3, 3) or ``None``."""

    line: int
    name: str
    path: Path
    position: np.ndarray
    rotation_wc: np.ndarray | None
    role: str
    point: str | None
    heading: int | None


def read_pose_csv(csv_path: str | Path, images_dir: str | Path | None = None, *,
                  require_attitude: bool = True) -> list[PoseRow]:
    """Parse and validate a pose CSV (see the module docstring).

    Raises
    ------
    UserInputError
        Missing file or columns, non-numeric or non-finite values, duplicate image names, a
        quaternion of zero length, a bad role/heading. The message names the line and column.
    """
    csv_path = Path(csv_path)
    base = Path(images_dir) if images_dir is not None else csv_path.parent
    return _read(csv_path, lambda reader, columns: _rows(csv_path, base, reader, columns, require_attitude))


def read_attitude_csv(csv_path: str | Path) -> dict[str, np.ndarray]:
    """The query phone's attitude per image: ``image`` plus ``roll,pitch,yaw`` (degrees) or
    ``qw,qx,qy,qz`` (``R_wc``), no position. Returns image file name → ``(3, 3)`` ``R_wc``.

    The rows are checked as :func:`read_pose_csv` checks them (one parser for both).
    """
    csv_path = Path(csv_path)

    def attitudes(reader: csv.DictReader, columns: list[str]) -> dict[str, np.ndarray]:
        if "image" not in columns or not (set(QUATERNION) <= set(columns) or set(EULER) <= set(columns)):
            raise UserInputError(f"{csv_path}: needs columns image,roll,pitch,yaw (degrees) or "
                                 f"image,qw,qx,qy,qz; found {','.join(columns) or 'nothing'}")
        table = _RowParser(csv_path, columns)
        out: dict[str, np.ndarray] = {}
        for line, row in enumerate(reader, start=2):
            name = table.name(row, line)
            rotation = table.rotation(row, line) if name is not None else None
            if name is not None and rotation is not None:  # the columns are checked above
                out[Path(name).name] = rotation
        if not out:
            raise UserInputError(f"{csv_path}: no rows")
        return out

    return _read(csv_path, attitudes)


def read_pressure_csv(csv_path: str | Path) -> dict[str, tuple[float, float | None]]:
    """The query phone's barometer per image: ``image,pressure_hpa[,time]`` (hPa; time in POSIX
    seconds, optional). Returns image file name → ``(hPa, time or None)``.

    The rows are checked as :func:`read_pose_csv` checks them (one parser for every CSV); the
    pressure's plausibility is the caller's (:func:`surveyor.workflows.localize.with_pressures`).
    """
    csv_path = Path(csv_path)

    def pressures(reader: csv.DictReader, columns: list[str]) -> dict[str, tuple[float, float | None]]:
        if "image" not in columns or "pressure_hpa" not in columns:
            raise UserInputError(f"{csv_path}: needs columns image,pressure_hpa[,time]; "
                                 f"found {','.join(columns) or 'nothing'}")
        table = _RowParser(csv_path, columns)
        out: dict[str, tuple[float, float | None]] = {}
        for line, row in enumerate(reader, start=2):
            name = table.name(row, line)
            if name is not None:
                when = table.number(row, "time", line) if (row.get("time") or "").strip() else None
                out[Path(name).name] = (table.number(row, "pressure_hpa", line), when)
        if not out:
            raise UserInputError(f"{csv_path}: no rows")
        return out

    return _read(csv_path, pressures)


def _read(csv_path: Path, parse):
    reader = csv.DictReader(io.StringIO(read_text_file(csv_path, "no such CSV file")))
    try:
        columns = [c.strip() for c in (reader.fieldnames or [])]
        reader.fieldnames = columns
        return parse(reader, columns)
    except csv.Error as error:
        # line_num counts the lines read before the record that failed.
        raise UserInputError(f"{csv_path} line {reader.line_num + 1}: not a valid CSV ({error})") from None


#: Longest field accepted: image names and numbers are short, so a longer one is a damaged file.
MAX_FIELD = 4096


class _RowParser:
    """The checks every row of a pose, attitude or pressure CSV gets: numbers, names, attitudes."""

    def __init__(self, csv_path: Path, columns: list[str]) -> None:
        self.csv_path = csv_path
        self.has_q = all(c in columns for c in QUATERNION)
        self.has_e = all(c in columns for c in EULER)
        self.seen: dict[str, int] = {}

    def number(self, row: dict, column: str, line: int) -> float:
        raw = (row.get(column) or "").strip()
        try:
            value = float(raw)
        except ValueError:
            raise UserInputError(
                f"{self.csv_path} line {line}: column {column!r} is not a number: {raw!r}") from None
        if not math.isfinite(value):
            raise UserInputError(f"{self.csv_path} line {line}: column {column!r} is not finite: {raw!r}")
        return value

    def name(self, row: dict, line: int) -> str | None:
        """The row's image name (checked, not seen before), or ``None`` for a blank line."""
        if None in row:
            raise UserInputError(f"{self.csv_path} line {line}: more values than columns")
        if any(len(value or "") > MAX_FIELD for value in row.values()):
            raise UserInputError(f"{self.csv_path} line {line}: a value longer than {MAX_FIELD} characters")
        name = (row.get("image") or "").strip()
        if not name:
            if not any((v or "").strip() for v in row.values()):
                return None
            raise UserInputError(f"{self.csv_path} line {line}: empty image name")
        if name in self.seen:
            raise UserInputError(f"{self.csv_path} line {line}: duplicate image name {name!r} (first on "
                                 f"line {self.seen[name]})")
        self.seen[name] = line
        return name

    def rotation(self, row: dict, line: int) -> np.ndarray | None:
        """``R_wc`` from the quaternion (exact, preferred) or the Euler angles; ``None`` without."""
        if self.has_q:
            q = [self.number(row, c, line) for c in QUATERNION]
            check_quaternion(q, f"{self.csv_path} line {line}")
            return quaternion_to_matrix(q)
        if self.has_e:
            angles = [self.number(row, c, line) for c in EULER]
            if any(abs(a) > 360 for a in angles):
                shown = ", ".join(f"{a:g}" for a in angles)
                raise UserInputError(f"{self.csv_path} line {line}: roll, pitch, yaw are degrees within "
                                     f"±360, got {shown} (radians? another unit?)")
            return euler_to_matrix(*(math.radians(a) for a in angles))
        return None


def _rows(csv_path: Path, base: Path, reader: csv.DictReader, columns: list[str],
          require_attitude: bool) -> list[PoseRow]:
    missing = [c for c in ("image", "x", "y", "z") if c not in columns]
    if missing:
        raise UserInputError(f"{csv_path}: missing column(s) {', '.join(missing)} "
                             f"(needs image,x,y,z; found {','.join(columns) or 'nothing'})")
    table = _RowParser(csv_path, columns)
    if require_attitude and not (table.has_q or table.has_e):
        raise UserInputError(f"{csv_path}: needs attitude columns roll,pitch,yaw (degrees) or qw,qx,qy,qz")
    rows: list[PoseRow] = []
    for line, row in enumerate(reader, start=2):
        name = table.name(row, line)
        if name is None:
            continue  # blank line
        try:
            relative = safe_relative_path(name, "image name")
        except UserInputError as error:
            raise UserInputError(f"{csv_path} line {line}: {error}") from None
        position = np.array([table.number(row, c, line) for c in ("x", "y", "z")])
        rotation = table.rotation(row, line)
        role = (row.get("role") or "reference").strip() or "reference"
        if role not in ROLES:
            raise UserInputError(f"{csv_path} line {line}: role must be reference or query, got {role!r}")
        point = (row.get("point") or "").strip() or None
        heading: int | None = None
        if (row.get("heading") or "").strip():
            value = table.number(row, "heading", line)
            if value not in range(1, 9):
                raise UserInputError(f"{csv_path} line {line}: heading must be 1…8, got {row['heading']!r}")
            heading = int(value)
        if point is not None:
            try:
                point = checked_text(point, "point label")
            except UserInputError as error:
                raise UserInputError(f"{csv_path} line {line}: {error}") from None
        rows.append(PoseRow(line, name, base / relative, position, rotation, role, point, heading))
    if not rows:
        raise UserInputError(f"{csv_path}: no rows")
    return rows


def import_csv(csv_path: str | Path, db_path: str | Path, intrinsics: CameraModel, *,
               images_dir: str | Path | None = None, camera_name: str = "csv-camera",
               intrinsics_source: str = "") -> int:
    """Import a pose CSV into ``db_path`` (created if missing); returns the number of captures.

    All rows, image files (they must decode) and name clashes are checked before the first write;
    the write is one transaction. Grid points named in a ``point`` column are created at the
    first capture's position when the survey does not have them yet.
    """
    rows = read_pose_csv(csv_path, images_dir)
    data = {row.name: read_image_file(row.path, row.name, intrinsics) for row in rows}
    if Path(db_path).exists():
        with open_survey(db_path, readonly=True) as survey:
            clash = sorted(survey.capture_names() & set(data))
        if clash:
            raise UserInputError(f"{db_path}: already holds captures named {', '.join(clash[:5])}"
                                 + (" …" if len(clash) > 5 else ""))
    with writing_survey(db_path) as survey:
        camera_id = survey.add_camera(intrinsics, name=unique_camera_name(survey, camera_name))
        calibration_id = survey.add_calibration(
            image_size=intrinsics.size, fx=intrinsics.fx, fy=intrinsics.fy, cx=intrinsics.cx,
            cy=intrinsics.cy, dist=intrinsics.dist, camera_id=camera_id, accepted=True,
            source=intrinsics_source)
        labels = {p.label for p in survey.grid_points(survey.default_floor_id())}
        for row in rows:
            if row.rotation_wc is None:  # read_pose_csv requires an attitude by default
                raise ValueError(f"{csv_path} line {row.line}: a pose row without an attitude")
            if row.point is not None and row.point not in labels:
                survey.add_grid_point(row.point, *row.position, kind="imported")
                labels.add(row.point)
            survey.add_capture(NewCapture(
                name=row.name, image=data[row.name], camera_id=camera_id, calibration_id=calibration_id,
                position=row.position, rotation_wc=row.rotation_wc, role=row.role,
                point_label=row.point, heading=row.heading, source=f"csv:{csv_path}"))
    return len(rows)


def export_csv(survey: Survey, out_dir: str | Path, *, role: str | None = None,
               write_images: bool = True) -> Path:
    """Write ``OUT_DIR/poses.csv`` (+ ``intrinsics-CAMERA.json`` per camera, images beside the CSV).

    Columns ``image,x,y,z,qw,qx,qy,qz,roll,pitch,yaw,role,point,heading,camera``; floats with
    ``repr`` so the round trip is exact. The intrinsics files say their model (``pinhole``, ``fisheye``).
    Names from the survey are checked before the first write, so none can leave ``OUT_DIR``.
    """
    out_dir = Path(out_dir)
    captures = survey.captures(role)
    cameras = {c.id: c for c in survey.cameras()}
    for capture in captures:
        safe_relative_path(capture.name, "capture name")
    files = {record.id: safe_path_component(f"intrinsics-{record.name}.json", "camera name")
             for record in cameras.values()}
    out_dir.mkdir(parents=True, exist_ok=True)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["image", "x", "y", "z", *QUATERNION, *EULER, "role", "point", "heading", "camera"])
    for capture in captures:
        q = matrix_to_quaternion(capture.rotation_wc)
        euler = np.degrees(matrix_to_euler(capture.rotation_wc))
        writer.writerow([capture.name, *(repr(float(v)) for v in (*capture.position, *q, *euler)),
                         capture.role, capture.point_label or "", capture.heading or "",
                         cameras[capture.camera_id].name])
    if write_images:
        write_capture_images(survey, captures, out_dir)
    for record in cameras.values():
        cam = record.camera
        lens = "fisheye" if record.model == "OPENCV_FISHEYE" else "pinhole"  # readers refuse, not misread
        payload = {"image_size": [cam.width, cam.height], "model": lens, "camera_matrix": cam.K.tolist(),
                   "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "dist": list(cam.dist)}
        write_bytes_atomic(out_dir / files[record.id], (json.dumps(payload, indent=1) + "\n").encode())
    path = out_dir / "poses.csv"
    write_bytes_atomic(path, buffer.getvalue().encode())
    return path
