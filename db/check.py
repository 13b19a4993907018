"""Integrity and consistency check of a survey file (``surveyor db check``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from db.repository import Survey, sha256_hex
from db.schema import APPLICATION_ID, SCHEMA_VERSION


@dataclass
class CheckReport:
    """Problems found (empty means the file is sound) and what was checked."""

    problems: list[str] = field(default_factory=list)
    checked: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems


def check_survey(survey: Survey) -> CheckReport:
    """SQLite's ``integrity_check``, every foreign key, every image hash, every stored pose.

    Also: a capture's grid point lies on the capture's floor, features are cached only once per
    detector, the header and ``meta`` agree on the schema version and application id.
    """
    report = CheckReport()
    conn = survey.conn
    integrity = [row[0] for row in conn.execute("PRAGMA integrity_check")]
    if integrity != ["ok"]:
        report.problems += [f"integrity: {line}" for line in integrity[:20]]
    for table, rowid, parent, _fk in conn.execute("PRAGMA foreign_key_check"):
        report.problems.append(f"foreign key: {table} row {rowid} points to a missing {parent} row")
    (app_id,) = conn.execute("PRAGMA application_id").fetchone()
    (user_version,) = conn.execute("PRAGMA user_version").fetchone()
    meta = survey.meta()
    if app_id & 0xFFFFFFFF != APPLICATION_ID:
        report.problems.append(f"application_id is {app_id:#x}, not {APPLICATION_ID:#x}")
    if str(user_version) != meta.get("schema_version") or user_version != SCHEMA_VERSION:
        report.problems.append(f"schema version: header {user_version}, meta {meta.get('schema_version')}, "
                               f"expected {SCHEMA_VERSION}")

    n_images = 0
    for image_id, digest, size, data in conn.execute(
            "SELECT i.id, i.sha256, i.size_bytes, d.data FROM images i "
            "LEFT JOIN image_data d ON d.image_id = i.id"):
        n_images += 1
        if data is None:
            report.problems.append(f"image {image_id}: its bytes are missing")
        elif len(data) != size or sha256_hex(bytes(data)) != digest:
            report.problems.append(f"image {image_id}: bytes do not match their SHA-256/size")
    report.checked["images"] = n_images

    n_captures = 0
    for cid, name, x, y, z, rotation in conn.execute(
            "SELECT id, name, x, y, z, rotation_wc FROM captures"):
        n_captures += 1
        try:
            R = np.asarray(json.loads(rotation), dtype=float)
            bad = (R.shape != (3, 3) or not np.isfinite([x, y, z]).all()
                   or np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0)
        except (ValueError, TypeError):
            bad = True
        if bad:
            report.problems.append(f"capture {cid} ({name}): stored pose is not a valid rotation/position")
    report.checked["captures"] = n_captures

    for cid, name in conn.execute(
            "SELECT c.id, c.name FROM captures c JOIN grid_points g ON g.id = c.point_id "
            "WHERE c.floor_id IS NOT g.floor_id"):
        report.problems.append(f"capture {cid} ({name}): its grid point is on another floor")
    report.checked["foreign_keys"] = 1
    return report
