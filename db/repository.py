"""The repository API over one ``*.survey`` file: the only place with SQL.

Usage::

    from db import create_survey, open_survey, NewCapture

    with create_survey("site.survey", site="HQ", floor="F2") as survey:
        cam = survey.add_camera(paper_camera(), name="pocket2")
        survey.add_grid_point("P01", 1.2, 3.6, 1.5, kind="corridor")
        survey.add_capture(NewCapture(name="P01_h1.jpg", image=jpeg, camera_id=cam,
                                      position=C_w, rotation_wc=R_wc, point_label="P01", heading=1))

Concurrency model: WAL journal, a busy timeout, every write inside :meth:`Survey.transaction`
(``BEGIN IMMEDIATE``, so a writer takes the write lock up front instead of failing on a read→write
upgrade) and kept short. One :class:`Survey` per thread: a background worker opens its own.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import math
import os
import sqlite3
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import sqlite_utils

from db.models import (
    ROLES,
    CalibrationRecord,
    CameraRecord,
    Capture,
    GridPointRecord,
    NewCapture,
    ResultRow,
    SensorSample,
)
from db.schema import APPLICATION_ID, SCHEMA_VERSION, check_openable, migrate, read_header, refuse_newer
from surveyor import __version__
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel

BUSY_TIMEOUT_MS = 15000

_IMAGE_MAGIC = (
    (b"\xff\xd8\xff", "jpeg"),
    (b"\x89PNG\r\n\x1a\n", "png"),
    (b"II*\x00", "tiff"),
    (b"MM\x00*", "tiff"),
    (b"BM", "bmp"),
)


def utc_now() -> str:
    """The current time as ISO 8601 UTC with milliseconds (how times are stored)."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds")


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def probe_image(data: bytes, name: str = "image") -> tuple[str, int, int]:
    """Decode ``data`` to prove it is an image; return ``(format, width, height)``.

    Raises
    ------
    UserInputError
        The bytes do not decode as an image.
    """
    array = np.frombuffer(data, dtype=np.uint8)
    image = cv2.imdecode(array, cv2.IMREAD_GRAYSCALE) if array.size else None
    if image is None:
        raise UserInputError(f"{name}: not a readable image (it does not decode)")
    fmt = next((f for magic, f in _IMAGE_MAGIC if data.startswith(magic)), None)
    if fmt is None:
        fmt = "webp" if data[8:12] == b"WEBP" else "other"
    return fmt, int(image.shape[1]), int(image.shape[0])


def validate_pose(position, rotation_wc, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Check a pose label: finite ``C_w`` (3,) and a proper rotation ``R_wc`` (3, 3) within 1e-6."""
    C = np.asarray(position, dtype=np.float64).reshape(-1)
    R = np.asarray(rotation_wc, dtype=np.float64)
    if C.shape != (3,) or not np.isfinite(C).all():
        raise UserInputError(f"{name}: position must be 3 finite numbers, got {position!r}")
    if R.shape != (3, 3) or not np.isfinite(R).all():
        raise UserInputError(f"{name}: rotation must be a finite 3×3 matrix")
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise UserInputError(f"{name}: rotation is not a proper rotation matrix")
    return C, R


def _opt_float(value) -> float | None:
    """``float(value)``, keeping ``None`` (numpy scalars do not all bind as SQLite values)."""
    return None if value is None else float(value)


def _json(value) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False, default=_json_default)


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


class Survey:
    """An open survey file. Create with :func:`create_survey`, open with :func:`open_survey`."""

    def __init__(self, path: Path, conn: sqlite3.Connection, *, readonly: bool) -> None:
        self.path = path
        self.readonly = readonly
        self.conn = conn
        self.db = sqlite_utils.Database(conn, execute_plugins=False)
        self._depth = 0

    # -- lifecycle -------------------------------------------------------------------------------
    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Survey:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[Survey]:
        """One write transaction (``BEGIN IMMEDIATE``); nested calls join the outer one."""
        if self.readonly:
            raise UserInputError(f"{self.path}: opened read-only")
        if self._depth:
            self._depth += 1
            try:
                yield self
            finally:
                self._depth -= 1
            return
        self.conn.execute("BEGIN IMMEDIATE")
        self._depth = 1
        try:
            yield self
        except BaseException:
            self._depth = 0
            if self.conn.in_transaction:
                self.conn.execute("ROLLBACK")
            raise
        self._depth = 0
        self.conn.execute("COMMIT")

    def _rows(self, sql: str, params: Sequence | Mapping = ()) -> list[dict]:
        cursor = self.conn.execute(sql, params)
        keys = [d[0] for d in cursor.description]
        return [dict(zip(keys, row, strict=True)) for row in cursor]

    def _scalar(self, sql: str, params: Sequence = ()):
        row = self.conn.execute(sql, params).fetchone()
        return None if row is None else row[0]

    # -- meta ------------------------------------------------------------------------------------
    def meta(self) -> dict[str, str]:
        """The ``meta`` table: ``application``, ``schema_version``, ``program_version``, ``created_with``."""
        return dict(self.conn.execute("SELECT key, value FROM meta").fetchall())

    def set_setting(self, key: str, value) -> None:
        """Store a JSON-able survey-wide setting (e.g. ``"localizer"``: default solver parameters)."""
        with self.transaction():
            self.conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)",
                              (f"setting:{key}", _json(value)))

    def setting(self, key: str, default=None):
        """A setting stored by :meth:`set_setting`, or ``default``."""
        raw = self._scalar("SELECT value FROM meta WHERE key=?", (f"setting:{key}",))
        return default if raw is None else json.loads(raw)

    def counts(self) -> dict[str, int]:
        """Rows per table (sites, floors, cameras, calibrations, grid_points, captures, …)."""
        tables = ("sites", "floors", "cameras", "calibrations", "calibration_images", "grid_points",
                  "captures", "images", "sensor_samples", "features", "runs", "results")
        counts = {t: int(self._scalar(f"SELECT count(*) FROM {t}")) for t in tables}
        counts["references"] = int(self._scalar("SELECT count(*) FROM captures WHERE role='reference'"))
        counts["queries"] = counts["captures"] - counts["references"]
        return counts

    # -- sites and floors ------------------------------------------------------------------------
    def add_site(self, name: str, *, declination_deg: float = 0.0, notes: str = "") -> int:
        """Add a site (building); ``declination_deg`` is its magnetic declination (east positive)."""
        with self.transaction():
            if self._scalar("SELECT id FROM sites WHERE name=?", (name,)) is not None:
                raise UserInputError(f"site {name!r} already exists")
            return self.db["sites"].insert(
                {"name": name, "declination_deg": float(declination_deg), "notes": notes}
            ).last_pk

    def add_floor(self, name: str, *, site_id: int | None = None, level: int = 0,
                  plan_image: bytes | None = None, scale_px_per_m: float | None = None,
                  origin_px: tuple[float, float] = (0.0, 0.0), rotation_deg: float = 0.0) -> int:
        """Add a floor of ``site_id`` (default: the first site) with an optional plan image.

        ``scale_px_per_m`` is the plan's scale, ``origin_px`` the pixel of the world origin,
        ``rotation_deg`` the angle of +X_w on the plan (counter-clockwise).
        """
        with self.transaction():
            site_id = site_id if site_id is not None else self._first_id("sites")
            if site_id is None:
                raise UserInputError("add a site before its floors")
            plan_id = self._add_image(plan_image, "floor plan") if plan_image is not None else None
            return self.db["floors"].insert({
                "site_id": site_id, "name": name, "level": int(level), "plan_image_id": plan_id,
                "scale_px_per_m": scale_px_per_m, "origin_px_x": float(origin_px[0]),
                "origin_px_y": float(origin_px[1]), "rotation_deg": float(rotation_deg),
            }).last_pk

    def sites(self) -> list[dict]:
        return self._rows("SELECT id, name, declination_deg, notes FROM sites ORDER BY id")

    def floors(self) -> list[dict]:
        """Floors with their site name: ``id, site_id, site, name, level, scale_px_per_m, …``."""
        return self._rows(
            "SELECT f.id, f.site_id, s.name AS site, f.name, f.level, f.plan_image_id, "
            "f.scale_px_per_m, f.origin_px_x, f.origin_px_y, f.rotation_deg "
            "FROM floors f JOIN sites s ON s.id = f.site_id ORDER BY f.id"
        )

    def _first_id(self, table: str) -> int | None:
        return self._scalar(f"SELECT min(id) FROM {table}")

    def default_floor_id(self) -> int:
        """The first floor (created by :func:`create_survey`)."""
        floor_id = self._first_id("floors")
        if floor_id is None:
            raise UserInputError(f"{self.path}: the survey has no floor")
        return int(floor_id)

    # -- images ----------------------------------------------------------------------------------
    def _add_image(self, data: bytes, name: str, probed: tuple[str, int, int] | None = None,
                   digest: str | None = None) -> int:
        """Store encoded image bytes (deduplicated by SHA-256); returns the ``images`` row id.

        ``probed`` (from :func:`probe_image`) and ``digest`` may be computed by the caller before
        its transaction, so the write lock is not held while an image decodes.
        """
        digest = digest or sha256_hex(data)
        existing = self._scalar("SELECT id FROM images WHERE sha256=? AND size_bytes=?", (digest, len(data)))
        if existing is not None:
            return int(existing)
        fmt, width, height = probed or probe_image(data, name)
        image_id = self.db["images"].insert({
            "sha256": digest, "format": fmt, "width": width, "height": height, "size_bytes": len(data),
        }).last_pk
        self.conn.execute("INSERT INTO image_data(image_id, data) VALUES (?, ?)", (image_id, data))
        return int(image_id)

    def image_bytes(self, capture_id: int) -> bytes:
        """The original encoded bytes of a capture's image."""
        data = self._scalar(
            "SELECT d.data FROM captures c JOIN image_data d ON d.image_id = c.image_id WHERE c.id=?",
            (capture_id,)
        )
        if data is None:
            raise KeyError(f"no capture {capture_id}")
        return bytes(data)

    def image(self, capture_id: int, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
        """A capture's image decoded by OpenCV (BGR by default)."""
        return cv2.imdecode(np.frombuffer(self.image_bytes(capture_id), np.uint8), flags)

    def set_floor_plan(self, floor_id: int, plan_image: bytes | None, *, scale_px_per_m: float | None,
                       origin_px: Sequence[float] = (0.0, 0.0), rotation_deg: float = 0.0) -> None:
        """Replace a floor's plan image and its placement in the world, in one transaction.

        Parameters
        ----------
        floor_id:
            The floor.
        plan_image:
            Encoded image bytes (PNG/JPEG…), or ``None`` to remove the plan image.
        scale_px_per_m:
            Plan pixels per metre (``None``: not scaled yet).
        origin_px:
            ``(u, v)`` pixel of the world origin.
        rotation_deg:
            Angle of +X_w on the plan, counter-clockwise from the image's rightward direction.
        """
        if scale_px_per_m is not None and not (math.isfinite(scale_px_per_m) and scale_px_per_m > 0):
            raise UserInputError(f"floor plan scale must be a positive number of px/m, got {scale_px_per_m}")
        u, v = (float(c) for c in origin_px)
        if not all(math.isfinite(c) for c in (u, v, float(rotation_deg))):
            raise UserInputError("floor plan origin and rotation must be finite")
        probed = probe_image(plan_image, "floor plan") if plan_image is not None else None
        with self.transaction():
            if self._scalar("SELECT id FROM floors WHERE id=?", (floor_id,)) is None:
                raise UserInputError(f"no floor {floor_id} in {self.path}")
            plan_id = self._add_image(plan_image, "floor plan", probed) if plan_image is not None else None
            self.db["floors"].update(floor_id, {
                "plan_image_id": plan_id,
                "scale_px_per_m": None if scale_px_per_m is None else float(scale_px_per_m),
                "origin_px_x": u, "origin_px_y": v, "rotation_deg": float(rotation_deg),
            })

    def floor_plan(self, floor_id: int) -> bytes | None:
        """The encoded plan image of a floor (``None`` without one); its placement is in :meth:`floors`."""
        data = self._scalar(
            "SELECT d.data FROM floors f JOIN image_data d ON d.image_id = f.plan_image_id WHERE f.id=?",
            (floor_id,)
        )
        return None if data is None else bytes(data)

    # -- cameras and calibrations ----------------------------------------------------------------
    def add_camera(self, camera: CameraModel, *, name: str, model: str = "OPENCV",
                   device_url: str | None = None) -> int:
        """Add a camera (intrinsics in pixels, OpenCV distortion); ``model`` is a COLMAP model name."""
        with self.transaction():
            if self._scalar("SELECT id FROM cameras WHERE name=?", (name,)) is not None:
                raise UserInputError(f"camera {name!r} already exists")
            return self.db["cameras"].insert({
                "name": name, "model": model, "device_url": device_url, **self._intrinsics(camera)
            }).last_pk

    @staticmethod
    def _intrinsics(camera: CameraModel) -> dict:
        return {"width": camera.width, "height": camera.height, "fx": camera.fx, "fy": camera.fy,
                "cx": camera.cx, "cy": camera.cy, "dist": _json(list(camera.dist))}

    @staticmethod
    def _camera_model(row: Mapping) -> CameraModel:
        return CameraModel(int(row["width"]), int(row["height"]), float(row["fx"]), float(row["fy"]),
                           float(row["cx"]), float(row["cy"]), tuple(json.loads(row["dist"])))

    def cameras(self) -> list[CameraRecord]:
        return [CameraRecord(r["id"], r["name"], r["model"], self._camera_model(r), r["device_url"])
                for r in self._rows("SELECT * FROM cameras ORDER BY id")]

    def camera(self, camera_id: int) -> CameraModel:
        rows = self._rows("SELECT * FROM cameras WHERE id=?", (camera_id,))
        if not rows:
            raise KeyError(f"no camera {camera_id}")
        return self._camera_model(rows[0])

    def add_calibration(
        self,
        *,
        image_size: tuple[int, int],
        fx: float, fy: float, cx: float, cy: float,
        dist: Sequence[float],
        rms: float | None = None,
        mean_error: float | None = None,
        per_view_error: Mapping[str, float] | None = None,
        used: Sequence[str] = (),
        rejected: Mapping[str, str] | None = None,
        board: tuple[int, int] | None = None,
        square_mm: float | None = None,
        std_intrinsics: Mapping[str, float] | None = None,
        images: Sequence[tuple[str, bytes]] = (),
        accepted: bool = False,
        camera_id: int | None = None,
        camera_name: str = "camera",
        apply_to_camera: bool = True,
        source: str = "",
    ) -> int:
        """Store one calibration result with its images, in one transaction.

        Parameters
        ----------
        image_size:
            ``(width, height)`` in pixels.
        fx, fy, cx, cy, dist:
            Intrinsics in pixels and OpenCV distortion ``(k1, k2, p1, p2[, k3, …])``.
        rms, mean_error, per_view_error:
            OpenCV's RMS, mean of the per-view errors, and image name → error (px).
        used, rejected:
            Names of the views used; name → reason for the views dropped.
        board, square_mm:
            Inner corners ``(cols, rows)`` and square size in mm.
        std_intrinsics:
            Standard deviations ``{"fx":…, "fy":…, "cx":…, "cy":…}`` (px).
        images:
            ``(name, encoded image bytes)`` of every view (used or rejected).
        camera_id:
            The camera calibrated; ``None`` creates a camera named ``camera_name`` (made unique).
        apply_to_camera:
            Make these intrinsics the camera's current ones.

        Returns
        -------
        int
            The calibration id.
        """
        width, height = (int(v) for v in image_size)
        camera = CameraModel(width, height, float(fx), float(fy), float(cx), float(cy),
                             tuple(float(v) for v in dist))
        per_view_error = dict(per_view_error or {})
        names = [name for name, _ in images]
        if len(set(names)) != len(names):
            raise UserInputError("calibration images: duplicate image names")
        with self.transaction():
            if camera_id is None:
                camera_id = self.add_camera(camera, name=self._unique_camera_name(camera_name))
            elif apply_to_camera:
                self.db["cameras"].update(camera_id, self._intrinsics(camera))
            calibration_id = self.db["calibrations"].insert({
                "camera_id": camera_id, "created_at": utc_now(), **self._intrinsics(camera),
                "rms": _opt_float(rms), "mean_error": _opt_float(mean_error),
                "per_view_error": _json({str(k): float(v) for k, v in per_view_error.items()}),
                "used": _json([str(name) for name in used]),
                "board_cols": int(board[0]) if board else None,
                "board_rows": int(board[1]) if board else None,
                "square_mm": _opt_float(square_mm),
                "std_intrinsics": _json({str(k): float(v) for k, v in (std_intrinsics or {}).items()}),
                "rejected": _json({str(k): str(v) for k, v in (rejected or {}).items()}),
                "accepted": int(bool(accepted)), "source": source,
            }).last_pk
            for name, data in images:
                self.db["calibration_images"].insert({
                    "calibration_id": calibration_id, "name": name, "image_id": self._add_image(data, name),
                })
        return int(calibration_id)

    def set_active_calibration(self, camera_id: int, calibration_id: int) -> None:
        """Make a stored calibration the one ``camera_id`` uses for new captures.

        The camera's intrinsics become the calibration's (as :meth:`add_calibration` does with
        ``apply_to_camera``); captures already taken keep the calibration they were taken with.
        """
        with self.transaction():
            owner = self._scalar("SELECT camera_id FROM calibrations WHERE id=?", (calibration_id,))
            if owner is None:
                raise UserInputError(f"no calibration {calibration_id}")
            if owner != camera_id:
                raise UserInputError(f"calibration {calibration_id} belongs to another camera")
            self.db["cameras"].update(camera_id, self._intrinsics(self.calibration(calibration_id).camera))

    def active_calibration(self, camera_id: int) -> CalibrationRecord | None:
        """The calibration whose intrinsics ``camera_id`` uses now (the newest if several match),
        or ``None`` (e.g. intrinsics imported from a COLMAP model)."""
        current = self._intrinsics(self.camera(camera_id))
        for record in reversed(self.calibrations(camera_id)):
            if self._intrinsics(record.camera) == current:
                return record
        return None

    def _unique_camera_name(self, base: str) -> str:
        taken = {r[0] for r in self.conn.execute("SELECT name FROM cameras")}
        name, n = base, 2
        while name in taken:
            name, n = f"{base}-{n}", n + 1
        return name

    def calibrations(self, camera_id: int | None = None) -> list[CalibrationRecord]:
        where, params = ("WHERE camera_id=?", (camera_id,)) if camera_id is not None else ("", ())
        return [self._calibration(r) for r in self._rows(f"SELECT * FROM calibrations {where} ORDER BY id",
                                                          params)]

    def calibration(self, calibration_id: int) -> CalibrationRecord:
        rows = self._rows("SELECT * FROM calibrations WHERE id=?", (calibration_id,))
        if not rows:
            raise KeyError(f"no calibration {calibration_id}")
        return self._calibration(rows[0])

    def _calibration(self, row: Mapping) -> CalibrationRecord:
        board = (row["board_cols"], row["board_rows"]) if row["board_cols"] is not None else None
        return CalibrationRecord(
            id=row["id"], camera_id=row["camera_id"], created_at=row["created_at"],
            camera=self._camera_model(row), rms=row["rms"], mean_error=row["mean_error"],
            per_view_error=json.loads(row["per_view_error"]), used=json.loads(row["used"]),
            rejected=json.loads(row["rejected"]), board=board,
            square_mm=row["square_mm"], std_intrinsics=json.loads(row["std_intrinsics"]),
            accepted=bool(row["accepted"]), source=row["source"],
        )

    def calibration_images(self, calibration_id: int) -> list[tuple[str, bytes]]:
        """``(name, encoded bytes)`` of a calibration's stored views, in insertion order."""
        return [(name, bytes(data)) for name, data in self.conn.execute(
            "SELECT ci.name, d.data FROM calibration_images ci JOIN image_data d ON d.image_id = ci.image_id "
            "WHERE ci.calibration_id=? ORDER BY ci.id", (calibration_id,))]

    # -- grid points -----------------------------------------------------------------------------
    def add_grid_point(self, label: str, x: float, y: float, z: float = 1.5, *, kind: str = "manual",
                       floor_id: int | None = None, measured: Sequence[float] | None = None) -> int:
        """Add a planned grid point (world metres) on ``floor_id`` (default: the first floor)."""
        with self.transaction():
            floor_id = floor_id if floor_id is not None else self.default_floor_id()
            if self._scalar("SELECT id FROM grid_points WHERE floor_id=? AND label=?",
                            (floor_id, label)) is not None:
                raise UserInputError(f"grid point {label!r} already exists on this floor")
            m = (None, None, None) if measured is None else tuple(float(v) for v in measured)
            return self.db["grid_points"].insert({
                "floor_id": floor_id, "label": label, "kind": kind, "planned_x": float(x),
                "planned_y": float(y), "planned_z": float(z),
                "measured_x": m[0], "measured_y": m[1], "measured_z": m[2],
            }).last_pk

    def add_grid_points(self, points: Iterable, *, floor_id: int | None = None) -> list[int]:
        """Add several :class:`surveyor.survey.plan.GridPoint` in one transaction."""
        with self.transaction():
            return [self.add_grid_point(p.label, p.x, p.y, p.z, kind=p.kind, floor_id=floor_id)
                    for p in points]

    def _grid_point_id(self, label: str, floor_id: int | None) -> tuple[int, int]:
        floor_id = floor_id if floor_id is not None else self.default_floor_id()
        point_id = self._scalar("SELECT id FROM grid_points WHERE floor_id=? AND label=?", (floor_id, label))
        if point_id is None:
            raise UserInputError(f"no grid point {label!r} on this floor")
        return int(point_id), floor_id

    def update_grid_point(self, label: str, /, *, floor_id: int | None = None, **changes) -> None:
        """Change a stored point's ``label``, planned ``x``/``y``/``z`` (metres) or ``kind``.

        Captures keep pointing at the point (they reference it by id), so relabelling a point
        relabels its captures. A label taken by another point of the floor, an empty label, a
        non-finite coordinate or an unknown field is a :class:`UserInputError`; nothing is written.
        """
        unknown = set(changes) - {"label", "x", "y", "z", "kind"}
        if unknown:
            raise UserInputError(f"grid point: unknown field(s) {', '.join(sorted(unknown))}")
        row: dict[str, object] = {}
        for axis in ("x", "y", "z"):
            if axis in changes:
                try:
                    value = float(changes[axis])
                except (TypeError, ValueError):
                    raise UserInputError(f"grid point {label!r}: {axis} must be a number") from None
                if not math.isfinite(value):
                    raise UserInputError(f"grid point {label!r}: {axis} must be finite")
                row[f"planned_{axis}"] = value
        if "kind" in changes:
            row["kind"] = str(changes["kind"]).strip()
            if not row["kind"]:
                raise UserInputError(f"grid point {label!r}: empty kind")
        with self.transaction():
            point_id, floor_id = self._grid_point_id(label, floor_id)
            if "label" in changes:
                new_label = str(changes["label"]).strip()
                if not new_label:
                    raise UserInputError(f"grid point {label!r}: the label cannot be empty")
                other = self._scalar("SELECT id FROM grid_points WHERE floor_id=? AND label=?",
                                     (floor_id, new_label))
                if other is not None and other != point_id:
                    raise UserInputError(f"grid point {new_label!r} already exists on this floor")
                row["label"] = new_label
            if row:
                self.db["grid_points"].update(point_id, row)

    def remove_grid_point(self, label: str, *, floor_id: int | None = None) -> None:
        """Delete a planned point; refused (:class:`UserInputError`) while captures belong to it."""
        with self.transaction():
            point_id, _ = self._grid_point_id(label, floor_id)
            shots = int(self._scalar("SELECT count(*) FROM captures WHERE point_id=?", (point_id,)))
            if shots:
                raise UserInputError(
                    f"grid point {label!r} has {shots} capture(s): it cannot be removed "
                    "(relabel or move it instead)")
            self.conn.execute("DELETE FROM grid_points WHERE id=?", (point_id,))

    def set_measured_position(self, point_id: int, position: Sequence[float]) -> None:
        """Record where the point really is (from the rangefinder), metres."""
        x, y, z = (float(v) for v in position)
        with self.transaction():
            self.db["grid_points"].update(point_id, {"measured_x": x, "measured_y": y, "measured_z": z})

    def grid_points(self, floor_id: int | None = None) -> list[GridPointRecord]:
        where, params = ("WHERE floor_id=?", (floor_id,)) if floor_id is not None else ("", ())
        out = []
        for r in self._rows(f"SELECT * FROM grid_points {where} ORDER BY id", params):
            measured = None if r["measured_x"] is None else np.array(
                [r["measured_x"], r["measured_y"], r["measured_z"]])
            out.append(GridPointRecord(r["id"], r["floor_id"], r["label"], r["kind"],
                                       np.array([r["planned_x"], r["planned_y"], r["planned_z"]]), measured))
        return out

    # -- captures --------------------------------------------------------------------------------
    def add_capture(self, capture: NewCapture) -> int:
        """Store a capture — image, labels, sensor samples, features — in ONE transaction.

        Everything is validated first (image decodes, pose is a proper rotation, name unique, point
        exists), so a bad capture raises :class:`UserInputError` and writes nothing.

        Returns
        -------
        int
            The capture id.
        """
        C, R = validate_pose(capture.position, capture.rotation_wc, capture.name)
        if capture.role not in ROLES:
            raise UserInputError(f"{capture.name}: role must be one of {ROLES}, got {capture.role!r}")
        if capture.heading is not None and not 1 <= int(capture.heading) <= 8:
            raise UserInputError(f"{capture.name}: heading must be 1…8, got {capture.heading}")
        euler = capture.euler_deg
        if euler is None:
            from surveyor.geometry.attitude import matrix_to_euler

            euler = np.degrees(matrix_to_euler(R))
        euler = tuple(float(v) for v in euler)
        probed, digest = probe_image(capture.image, capture.name), sha256_hex(capture.image)
        with self.transaction():
            if self._scalar("SELECT id FROM captures WHERE name=?", (capture.name,)) is not None:
                raise UserInputError(f"{capture.name}: a capture of that name already exists")
            floor_id = capture.floor_id
            point_id = None
            if capture.point_label is not None:
                floor_id = floor_id if floor_id is not None else self.default_floor_id()
                point_id = self._scalar("SELECT id FROM grid_points WHERE floor_id=? AND label=?",
                                        (floor_id, capture.point_label))
                if point_id is None:
                    raise UserInputError(f"{capture.name}: no grid point {capture.point_label!r}")
            image_id = self._add_image(capture.image, capture.name, probed, digest)
            capture_id = self.db["captures"].insert({
                "name": capture.name, "role": capture.role, "floor_id": floor_id, "point_id": point_id,
                "heading": None if capture.heading is None else int(capture.heading),
                "camera_id": capture.camera_id, "calibration_id": capture.calibration_id,
                "image_id": image_id, "x": C[0], "y": C[1], "z": C[2], "rotation_wc": _json(R.tolist()),
                "roll_deg": euler[0], "pitch_deg": euler[1], "yaw_deg": euler[2],
                "rangefinder": _json(dict(capture.rangefinder)), "quality": _json(dict(capture.quality)),
                "operator": capture.operator, "captured_at": capture.captured_at or utc_now(),
                "source": capture.source,
            }).last_pk
            self._insert_samples(capture.sensor_samples, capture_id, "")
            for detector, data in capture.features.items():
                self.put_features(capture_id, detector, data)
        return int(capture_id)

    _CAPTURE_COLUMNS = (
        "c.id", "c.name", "c.role", "c.floor_id", "c.point_id", "g.label", "c.heading", "c.camera_id",
        "c.calibration_id", "c.image_id", "c.x", "c.y", "c.z", "c.rotation_wc", "c.roll_deg", "c.pitch_deg",
        "c.yaw_deg", "c.rangefinder", "c.quality", "c.operator", "c.captured_at", "c.source", "i.sha256",
        "i.format", "i.size_bytes", "i.width", "i.height")

    def _select_captures(self, where: str = "", params: Sequence = ()) -> list[Capture]:
        """Captures of one query. Listing 2,000 must stay well under 200 ms, so the JSON columns are
        decoded in one ``json.loads`` per column rather than one per row."""
        rows = self.conn.execute(
            f"SELECT {', '.join(self._CAPTURE_COLUMNS)} FROM captures c JOIN images i ON i.id = c.image_id "
            f"LEFT JOIN grid_points g ON g.id = c.point_id {where} ORDER BY c.id", params).fetchall()
        if not rows:
            return []
        columns = list(zip(*rows, strict=True))

        def decode(index: int) -> list:
            return json.loads("[" + ",".join(columns[index]) + "]")

        rotations = np.array(decode(13), dtype=np.float64).reshape(-1, 3, 3)
        positions = np.array(columns[10:13], dtype=np.float64).T
        rangefinders, qualities = decode(17), decode(18)
        out = []
        for k, r in enumerate(rows):
            out.append(Capture(
                id=r[0], name=r[1], role=r[2], floor_id=r[3], point_id=r[4], point_label=r[5], heading=r[6],
                camera_id=r[7], calibration_id=r[8], image_id=r[9], position=positions[k].copy(),
                rotation_wc=rotations[k].copy(), euler_deg=None if r[14] is None else (r[14], r[15], r[16]),
                rangefinder=rangefinders[k], quality=qualities[k], operator=r[19], captured_at=r[20],
                source=r[21], image_sha256=r[22], image_format=r[23], image_size_bytes=r[24], width=r[25],
                height=r[26]))
        return out

    def captures(self, role: str | None = None) -> list[Capture]:
        """All captures (``role`` ``"reference"``/``"query"`` to filter), by id, without image bytes."""
        return self._select_captures("WHERE c.role=?", (role,)) if role else self._select_captures()

    def capture(self, capture_id: int) -> Capture:
        found = self._select_captures("WHERE c.id=?", (capture_id,))
        if not found:
            raise KeyError(f"no capture {capture_id}")
        return found[0]

    def capture_by_name(self, name: str) -> Capture | None:
        found = self._select_captures("WHERE c.name=?", (name,))
        return found[0] if found else None

    def capture_names(self) -> set[str]:
        return {r[0] for r in self.conn.execute("SELECT name FROM captures")}

    # -- sensor samples --------------------------------------------------------------------------
    def _insert_samples(self, samples: Iterable[SensorSample], capture_id: int | None, session: str) -> None:
        self.conn.executemany(
            "INSERT INTO sensor_samples(capture_id, session, sensor, t, x, y, z, source) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            [(capture_id, session, s.sensor, float(s.t), s.x, s.y, s.z, s.source) for s in samples],
        )

    def add_sensor_samples(self, samples: Iterable[SensorSample], *, session: str = "",
                           capture_id: int | None = None) -> None:
        """Append a batch of logged samples (the Sensors tab's log) in one transaction."""
        with self.transaction():
            self._insert_samples(samples, capture_id, session)

    def sensor_samples(self, *, capture_id: int | None = None, session: str | None = None,
                       sensor: str | None = None) -> list[SensorSample]:
        """Samples of one capture or one logging session (optionally one sensor), by time."""
        clauses, params = [], []
        for column, value in (("capture_id", capture_id), ("session", session), ("sensor", sensor)):
            if value is not None:
                clauses.append(f"{column}=?")
                params.append(value)
        where = "WHERE " + " AND ".join(clauses) if clauses else ""
        return [SensorSample(r[0], r[1], r[2], r[3], r[4], r[5]) for r in self.conn.execute(
            f"SELECT sensor, t, x, y, z, source FROM sensor_samples {where} ORDER BY t, id", params)]

    # -- feature cache and opaque caches ---------------------------------------------------------
    def put_features(self, capture_id: int, detector: str, data: bytes, count: int = -1) -> None:
        """Cache serialised features (``Features.to_bytes()``) of a capture for one detector."""
        with self.transaction():
            self.conn.execute(
                "INSERT OR REPLACE INTO features(capture_id, detector, count, created_at, data) "
                "VALUES (?, ?, ?, ?, ?)", (capture_id, detector, int(count), utc_now(), data))

    def features(self, capture_id: int, detector: str) -> bytes | None:
        data = self._scalar("SELECT data FROM features WHERE capture_id=? AND detector=?",
                            (capture_id, detector))
        return None if data is None else bytes(data)

    def features_of(self, capture_id: int) -> dict[str, bytes]:
        """Detector → cached feature bytes of one capture."""
        return {detector: bytes(data) for detector, data in self.conn.execute(
            "SELECT detector, data FROM features WHERE capture_id=?", (capture_id,))}

    def features_for(self, detector: str) -> dict[int, bytes]:
        """Capture id → cached feature bytes for ``detector`` (one query)."""
        return {cid: bytes(data) for cid, data in self.conn.execute(
            "SELECT capture_id, data FROM features WHERE detector=?", (detector,))}

    def put_cache(self, key: str, data: bytes) -> None:
        """Store an opaque cache entry (e.g. a serialised retrieval index)."""
        with self.transaction():
            self.conn.execute("INSERT OR REPLACE INTO caches(key, created_at, data) VALUES (?, ?, ?)",
                              (key, utc_now(), data))

    def cache(self, key: str) -> bytes | None:
        data = self._scalar("SELECT data FROM caches WHERE key=?", (key,))
        return None if data is None else bytes(data)

    # -- localization runs -----------------------------------------------------------------------
    def add_run(self, kind: str, params: Mapping, results: Iterable[ResultRow] = (),
                summary: Mapping | None = None) -> int:
        """Store a localization/evaluation/coverage run and its per-query results in one transaction.

        Errors (``error_3d``/``error_2d``, metres) are computed from ``estimate`` and ``truth``.
        """
        with self.transaction():
            run_id = self.db["runs"].insert({
                "kind": kind, "created_at": utc_now(), "program_version": __version__,
                "params": _json(dict(params)), "summary": _json(dict(summary or {})),
            }).last_pk
            rows = []
            for r in results:
                est = None if r.estimate is None else np.asarray(r.estimate, float)
                truth = None if r.truth is None else np.asarray(r.truth, float)
                e3 = e2 = None
                if est is not None and truth is not None:
                    e3 = float(np.linalg.norm(est - truth))
                    e2 = float(np.linalg.norm(est[:2] - truth[:2]))
                rows.append((run_id, r.query, r.capture_id, r.method,
                             *(est.tolist() if est is not None else (None,) * 3),
                             *(truth.tolist() if truth is not None else (None,) * 3),
                             e3, e2, r.error, _json(dict(r.timings_ms)), _json(dict(r.data))))
            self.conn.executemany(
                "INSERT INTO results(run_id, query, capture_id, method, x, y, z, truth_x, truth_y, "
                "truth_z, error_3d, error_2d, error, timings, data) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
        return int(run_id)

    def runs(self, kind: str | None = None) -> list[dict]:
        where, params = ("WHERE kind=?", (kind,)) if kind else ("", ())
        rows = self._rows(f"SELECT * FROM runs {where} ORDER BY id", params)
        for r in rows:
            r["params"], r["summary"] = json.loads(r["params"]), json.loads(r["summary"])
        return rows

    def results(self, run_id: int) -> list[dict]:
        rows = self._rows("SELECT * FROM results WHERE run_id=? ORDER BY id", (run_id,))
        for r in rows:
            r["timings"], r["data"] = json.loads(r["timings"]), json.loads(r["data"])
        return rows


# -- opening and creating -------------------------------------------------------------------------
def _connect(path: Path, *, readonly: bool) -> sqlite3.Connection:
    uri = path.resolve().as_uri() + ("?mode=ro" if readonly else "?mode=rw")
    # isolation_level=None: no implicit transactions; Survey.transaction() is the only way to write.
    conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=BUSY_TIMEOUT_MS / 1000,
                           check_same_thread=False)
    conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
    conn.execute("PRAGMA foreign_keys = ON")
    if not readonly:
        # NORMAL is durable against a killed process in WAL mode (only power loss can drop the last
        # commits), and much faster than FULL for a capture loop.
        conn.execute("PRAGMA synchronous = NORMAL")
    return conn


def _stored_version(conn: sqlite3.Connection) -> int:
    (user_version,) = conn.execute("PRAGMA user_version").fetchone()
    return int(user_version)


def open_survey(path: str | os.PathLike, *, readonly: bool = False) -> Survey:
    """Open an existing survey file, upgrading an older schema (unless ``readonly``).

    A file that is missing, not SQLite, truncated, not a survey, or from a newer Surveyor is refused
    with :class:`UserInputError` before any connection touches it.
    """
    path = Path(path)
    check_openable(path, read_header(path))
    try:
        # The header may lag behind a WAL that was never checkpointed: ask SQLite itself, read-only,
        # before anything can write.
        probe = _connect(path, readonly=True)
        try:
            version = _stored_version(probe)
            (app_id,) = probe.execute("PRAGMA application_id").fetchone()
        finally:
            probe.close()
        refuse_newer(path, version)
        if (app_id & 0xFFFFFFFF) != APPLICATION_ID:
            raise UserInputError(f"{path}: not a survey file (an SQLite database of another application)")
        if readonly and version < SCHEMA_VERSION:
            raise UserInputError(
                f"{path}: written by an older Surveyor (schema {version} < {SCHEMA_VERSION}); "
                f"run `surveyor db upgrade {path}` first")
        conn = _connect(path, readonly=readonly)
        if not readonly:
            conn.execute("PRAGMA journal_mode = WAL")
            version = _stored_version(conn)
            refuse_newer(path, version)
            if version < SCHEMA_VERSION:
                migrate(conn, version, program_version=__version__)
        survey = Survey(path, conn, readonly=readonly)
        survey.meta()  # fails early on a damaged schema
        return survey
    except sqlite3.DatabaseError as error:
        raise UserInputError(f"{path}: damaged survey file ({error})") from None


def create_survey(path: str | os.PathLike, *, site: str = "site", floor: str = "floor",
                  declination_deg: float = 0.0, overwrite: bool = False) -> Survey:
    """Create a new survey file with one site and one floor, and open it.

    The file is built under a temporary name in the same folder and moved into place with
    :func:`os.replace`, so ``path`` never holds a half-made survey.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise UserInputError(f"{path}: already exists")
    if not path.parent.is_dir():
        raise UserInputError(f"{path.parent}: no such folder")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a survey is a normal user file
    try:
        conn = sqlite3.connect(tmp, isolation_level=None)
        try:
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute("PRAGMA foreign_keys = ON")
            migrate(conn, 0, program_version=__version__)
            survey = Survey(tmp, conn, readonly=False)
            survey.add_site(site, declination_deg=declination_deg)
            survey.add_floor(floor)
        finally:
            conn.close()  # the last connection checkpoints and removes the WAL
        for suffix in ("-wal", "-shm"):
            Path(str(path) + suffix).unlink(missing_ok=True)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        for suffix in ("-wal", "-shm"):
            Path(str(tmp) + suffix).unlink(missing_ok=True)
        raise
    return open_survey(path)


@contextlib.contextmanager
def damage_as_user_error(path: str | os.PathLike) -> Iterator[None]:
    """Turn SQLite's "malformed/not a database" errors met while working on ``path`` into one clear
    :class:`UserInputError` (a damaged file is the user's data problem, not a crash)."""
    try:
        yield
    except sqlite3.DatabaseError as error:
        if isinstance(error, sqlite3.ProgrammingError | sqlite3.InterfaceError):
            raise
        raise UserInputError(f"{path}: damaged survey file ({error})") from None



@contextlib.contextmanager
def new_survey_in_place(path: str | os.PathLike, *, site: str = "site", floor: str = "floor",
                        declination_deg: float = 0.0) -> Iterator[Survey]:
    """A new survey built under a temporary name, filled in one transaction, moved onto ``path``
    only when the block succeeds (an existing ``path`` is replaced then, never before)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.new")
    survey = create_survey(tmp, site=site, floor=floor, declination_deg=declination_deg, overwrite=True)
    try:
        with survey.transaction():
            yield survey
        survey.close()
        os.replace(tmp, path)
    except BaseException:
        survey.close()
        for p in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
            p.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def writing_survey(path: str | os.PathLike, *, site: str = "site", floor: str = "floor") -> Iterator[Survey]:
    """A survey to write a batch into, all or nothing.

    An existing file is opened and the whole block runs in one transaction (rolled back on error).
    A new file is built under a temporary name and moved into place only when the block succeeds,
    so a failed import never leaves a file behind.
    """
    path = Path(path)
    if path.exists():
        with open_survey(path) as survey, survey.transaction():
            yield survey
        return
    with new_survey_in_place(path, site=site, floor=floor) as survey:
        yield survey
