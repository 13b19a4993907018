"""Calibrations: results of the wizard / ``surveyor calibrate`` with their views."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from db.cameras import CamerasMixin
from db.core import _json, _opt_float, decode_json, utc_now
from db.models import (
    CalibrationRecord,
)
from db.sites import SitesMixin
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel


class CalibrationsMixin(CamerasMixin, SitesMixin):
    """Stored calibrations and the camera's active one."""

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
            per_view_error=self._column(row, "per_view_error"), used=self._column(row, "used", list),
            rejected=self._column(row, "rejected"), board=board,
            square_mm=row["square_mm"], std_intrinsics=self._column(row, "std_intrinsics"),
            accepted=bool(row["accepted"]), source=row["source"],
        )

    def _column(self, row: Mapping, column: str, kind: type = dict):
        return decode_json(row[column], f"calibration {row['id']}: {column}", self.path, kind)

    def calibration_images(self, calibration_id: int) -> list[tuple[str, bytes]]:
        """``(name, encoded bytes)`` of a calibration's stored views, in insertion order."""
        return [(name, bytes(data)) for name, data in self.conn.execute(
            "SELECT ci.name, d.data FROM calibration_images ci JOIN image_data d ON d.image_id = ci.image_id "
            "WHERE ci.calibration_id=? ORDER BY ci.id", (calibration_id,))]
