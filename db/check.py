"""Integrity and consistency check of a survey file (``surveyor db check``).

Beyond SQLite's own checks, every JSON column is decoded and every numeric invariant the program
relies on is verified (positive focal lengths, finite poses and proper rotations, each capture
has its image), so a hand-edited or damaged file is named here rather than met as a crash later.
:func:`require_sound` is the gate for commands that build on a file (``db merge``,
``calibrate --db``).
"""

from __future__ import annotations

import functools
import json
import math
import sqlite3
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from db.core import sha256_hex
from db.schema import APPLICATION_ID, SCHEMA_VERSION
from db.survey import Survey
from surveyor.errors import UserInputError

#: JSON columns and the kind each must decode to.
JSON_COLUMNS: dict[str, dict[str, type]] = {
    "cameras": {"dist": list},
    "calibrations": {"dist": list, "per_view_error": dict, "used": list, "std_intrinsics": dict,
                     "rejected": dict, "std": dict},
    "calibration_views": {"corner_ids": list, "corners": list, "residuals": list, "rejected_corners": list},
    "captures": {"rotation_wc": list, "rangefinder": dict, "quality": dict},
    "runs": {"params": dict, "summary": dict},
    "results": {"timings": dict, "data": dict},
}


@dataclass
class CheckReport:
    """Problems found (empty means the file is sound) and what was checked."""

    problems: list[str] = field(default_factory=list)
    checked: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems


def _finite(*values) -> bool:
    try:
        return all(v is not None and math.isfinite(float(v)) for v in values)
    except (TypeError, ValueError):
        return False


def _json_value(raw, kind: type):
    """The decoded value, or ``None`` when ``raw`` is not JSON of ``kind``."""
    try:
        value = json.loads(raw)
    except (TypeError, ValueError):
        return None
    return value if isinstance(value, kind) else None


def _check_json_columns(conn, report: CheckReport) -> None:
    for table, columns in JSON_COLUMNS.items():
        names = ", ".join(columns)
        for row in conn.execute(f"SELECT id, {names} FROM {table}"):
            for (column, kind), raw in zip(columns.items(), row[1:], strict=True):
                if _json_value(raw, kind) is None:
                    shape = "object" if kind is dict else "array"
                    report.problems.append(f"{table} row {row[0]}: {column} is not a JSON {shape}")
    for key, raw in conn.execute("SELECT key, value FROM settings"):
        try:
            json.loads(raw)
        except (TypeError, ValueError):
            report.problems.append(f"setting {key!r}: not valid JSON")


def _check_intrinsics(conn, report: CheckReport) -> None:
    for table in ("cameras", "calibrations"):
        for rid, width, height, fx, fy, cx, cy, dist in conn.execute(
                f"SELECT id, width, height, fx, fy, cx, cy, dist FROM {table}"):
            if not (_finite(fx, fy, cx, cy) and float(fx) > 0 and float(fy) > 0):
                report.problems.append(f"{table} row {rid}: focal lengths must be positive and finite "
                                       f"(fx={fx}, fy={fy}, cx={cx}, cy={cy})")
            if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
                report.problems.append(f"{table} row {rid}: image size {width}×{height} is not positive")
            coefficients = _json_value(dist, list)
            if coefficients is not None and (len(coefficients) not in (4, 5, 8, 12, 14)
                                             or not _finite(*coefficients)):
                report.problems.append(
                    f"{table} row {rid}: distortion must be 4, 5, 8, 12 or 14 finite numbers")


def _points(raw) -> np.ndarray | None:
    """A JSON list of finite ``[x, y]`` pairs as an (n, 2) array, else ``None``."""
    try:
        points = np.asarray(_json_value(raw, list), dtype=float)
    except (TypeError, ValueError):
        return None
    if points.size == 0:
        return points.reshape(0, 2)
    return points if points.ndim == 2 and points.shape[1] == 2 and np.isfinite(points).all() else None


def _check_calibration_views(conn, report: CheckReport) -> None:
    """Each view's corners, ids, residuals and pose agree in shape and are finite (JSON decoding is
    :func:`_check_json_columns`'s; this is what the residual overlay and the merge rely on)."""
    for vid, name, ids_raw, corners_raw, residuals_raw, rvec, tvec in conn.execute(
            "SELECT id, name, corner_ids, corners, residuals, rvec, tvec_mm FROM calibration_views"):
        if any(_json_value(raw, list) is None for raw in (ids_raw, corners_raw, residuals_raw)):
            continue  # not JSON arrays: _check_json_columns names them
        ids, corners, residuals = json.loads(ids_raw), _points(corners_raw), _points(residuals_raw)
        what = f"calibration view {vid} ({name})"
        if not all(isinstance(i, int) and i >= 0 for i in ids):
            report.problems.append(f"{what}: corner_ids are not corner numbers")
        if corners is None or residuals is None:
            report.problems.append(f"{what}: corners/residuals are not finite [x, y] pairs")
        elif len(corners) != len(ids) or len(residuals) not in (0, len(ids)):
            report.problems.append(f"{what}: {len(ids)} corner ids, {len(corners)} corners, "
                                   f"{len(residuals)} residuals")
        for column, raw in (("rvec", rvec), ("tvec_mm", tvec)):
            vector = _json_value(raw, list) if raw is not None else [0.0, 0.0, 0.0]
            if vector is None or len(vector) != 3 or not _finite(*vector):
                report.problems.append(f"{what}: {column} is not three finite numbers")


def _proper_rotation(raw) -> bool:
    value = _json_value(raw, list)
    try:
        R = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return bool(R.shape == (3, 3) and np.isfinite(R).all() and np.abs(R.T @ R - np.eye(3)).max() <= 1e-6
                and np.linalg.det(R) > 0)


def _check_captures(conn, report: CheckReport) -> None:
    n_captures = 0
    for cid, name, x, y, z, rotation, heading, has_image in conn.execute(
            "SELECT c.id, c.name, c.x, c.y, c.z, c.rotation_wc, c.heading, i.id IS NOT NULL "
            "FROM captures c LEFT JOIN images i ON i.id = c.image_id"):
        n_captures += 1
        if not (_finite(x, y, z) and _proper_rotation(rotation)):
            report.problems.append(f"capture {cid} ({name}): stored pose is not a valid rotation/position")
        if not has_image:
            report.problems.append(f"capture {cid} ({name}): its image row is missing")
        if heading is not None and not (isinstance(heading, int) and 1 <= heading <= 8):
            report.problems.append(f"capture {cid} ({name}): heading {heading!r} is not 1…8")
    report.checked["captures"] = n_captures
    for cid, name in conn.execute(
            "SELECT c.id, c.name FROM captures c JOIN grid_points g ON g.id = c.point_id "
            "WHERE c.floor_id IS NOT g.floor_id"):
        report.problems.append(f"capture {cid} ({name}): its grid point is on another floor")


def _check_places(conn, report: CheckReport) -> None:
    for pid, label, *xyz in conn.execute(
            "SELECT id, label, planned_x, planned_y, planned_z, measured_x, measured_y, measured_z "
            "FROM grid_points"):
        measured = xyz[3:]
        if not _finite(*xyz[:3]) or (any(v is not None for v in measured) and not _finite(*measured)):
            report.problems.append(f"grid point {pid} ({label}): position is not finite")
    for fid, name, scale, *placement in conn.execute(
            "SELECT id, name, scale_px_per_m, origin_px_x, origin_px_y, rotation_deg FROM floors"):
        if (scale is not None and not (_finite(scale) and float(scale) > 0)) or not _finite(*placement):
            report.problems.append(f"floor {fid} ({name}): plan scale/origin/rotation is not valid")


def _check_images(conn, report: CheckReport, *, hashes: bool = True) -> None:
    n_images = 0
    for image_id, digest, size, width, height, data in conn.execute(
            "SELECT i.id, i.sha256, i.size_bytes, i.width, i.height, d.data FROM images i "
            "LEFT JOIN image_data d ON d.image_id = i.id"):
        n_images += 1
        if data is None:
            report.problems.append(f"image {image_id}: its bytes are missing")
        elif not isinstance(data, bytes) or len(data) != size or (hashes and sha256_hex(data) != digest):
            report.problems.append(f"image {image_id}: bytes do not match their SHA-256/size")
        if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
            report.problems.append(f"image {image_id}: size {width}×{height} is not positive")
    report.checked["images"] = n_images


def _check_settings(survey: Survey, report: CheckReport) -> None:
    from db.localization import survey_params  # the solver's own validation of its stored settings

    try:
        survey_params(survey)
    except (UserInputError, TypeError, ValueError) as error:
        report.problems.append(f"setting 'localizer': {error}")


def _check_header(survey: Survey, report: CheckReport) -> None:
    conn = survey.conn
    integrity = [row[0] for row in conn.execute("PRAGMA integrity_check")]
    if integrity != ["ok"]:
        report.problems += [f"integrity: {line}" for line in integrity[:20]]
    for table, rowid, parent, _fk in conn.execute("PRAGMA foreign_key_check"):
        report.problems.append(f"foreign key: {table} row {rowid} points to a missing {parent} row")
    report.checked["foreign_keys"] = 1
    (app_id,) = conn.execute("PRAGMA application_id").fetchone()
    (user_version,) = conn.execute("PRAGMA user_version").fetchone()
    meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
    if app_id & 0xFFFFFFFF != APPLICATION_ID:
        report.problems.append(f"application_id is {app_id:#x}, not {APPLICATION_ID:#x}")
    if str(user_version) != meta.get("schema_version") or user_version != SCHEMA_VERSION:
        report.problems.append(f"schema version: header {user_version}, meta {meta.get('schema_version')}, "
                               f"expected {SCHEMA_VERSION}")


CHECKS: tuple[Callable, ...] = (_check_json_columns, _check_intrinsics, _check_calibration_views,
                                _check_captures, _check_places)


def check_survey(survey: Survey, *, hashes: bool = True) -> CheckReport:
    """SQLite's ``integrity_check``, every foreign key, every JSON column, every numeric invariant,
    every stored pose and (with ``hashes``) every image hash.

    Also: a capture's grid point lies on the capture's floor, the header and ``meta`` agree on the
    schema version and application id, the stored solver settings are valid.
    """
    report = CheckReport()
    _check_header(survey, report)
    checks: Iterable[Callable] = (*CHECKS, functools.partial(_check_images, hashes=hashes))
    for check in checks:
        try:
            check(survey.conn, report)
        except sqlite3.DatabaseError as error:  # a damaged b-tree: integrity_check already said so
            name = getattr(check, "__name__", getattr(check, "func", check).__name__)
            report.problems.append(f"{name.removeprefix('_check_')}: cannot be read ({error})")
    _check_settings(survey, report)
    return report


def require_sound(survey: Survey, *, hashes: bool = False) -> None:
    """Refuse a file :func:`check_survey` calls malformed, before a command builds on it.

    Raises
    ------
    UserInputError
        One line: the file, how many problems, the first, and ``surveyor db check`` for the rest.
    """
    report = check_survey(survey, hashes=hashes)
    if not report.ok:
        more = f" (and {len(report.problems) - 1} more)" if len(report.problems) > 1 else ""
        raise UserInputError(f"{survey.path}: damaged survey file: {report.problems[0]}{more}; "
                             f"`surveyor db check {survey.path}` lists every problem")
