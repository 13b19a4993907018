"""Calibrations: results of the wizard / ``surveyor calibrate`` with their evidence.

A calibration is written as one :class:`~calib_wizard.store.CalibrationData` record
(:meth:`CalibrationsMixin.store_calibration`) with its views
(:class:`~calib_wizard.store.CalibrationView`: pose, corners with their board indices,
residuals, corners dropped) and their images;
:meth:`CalibrationsMixin.add_calibration` is the keyword form for importers that have only the
intrinsics. Fisheye calibrations are stored with ``lens_model="fisheye"``; a camera created for
one has COLMAP's ``OPENCV_FISHEYE`` model, and an
existing (pinhole) camera does not take fisheye intrinsics.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from calib_wizard.store import CalibrationData, CalibrationView
from db.cameras import CamerasMixin
from db.core import _json, _opt_float, damaged, decode_json, utc_now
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
        images: Sequence[tuple[str, bytes]] = (),
        camera_id: int | None = None,
        camera_name: str = "camera",
        apply_to_camera: bool = True,
        **fields,
    ) -> int:
        """Store a calibration given by keywords (importers that have the intrinsics only):
        ``image_size``, ``fx fy cx cy dist`` and any :class:`CalibrationData` field; see
        :meth:`store_calibration` for the rest."""
        width, height = (int(v) for v in image_size)
        camera = CameraModel(width, height, float(fx), float(fy), float(cx), float(cy),
                             tuple(float(v) for v in dist))
        return self.store_calibration(CalibrationData(camera=camera, **fields), images=images,
                                      camera_id=camera_id, camera_name=camera_name,
                                      apply_to_camera=apply_to_camera)

    def store_calibration(self, calibration: CalibrationData, *,
                          images: Sequence[tuple[str, bytes]] = (), camera_id: int | None = None,
                          camera_name: str = "camera", apply_to_camera: bool = True) -> int:
        """Store one calibration with its views and images, in one transaction.

        Parameters
        ----------
        images:
            ``(name, encoded image bytes)`` of every view (used or rejected).
        camera_id:
            The camera calibrated; ``None`` creates a camera named ``camera_name`` (made unique).
        apply_to_camera:
            Make these intrinsics the camera's current ones (never for a fisheye calibration on
            an existing camera: the project's cameras are pinhole).

        Returns
        -------
        int
            The calibration id.
        """
        camera = calibration.camera
        names = [name for name, _ in images]
        if len(set(names)) != len(names):
            raise UserInputError("calibration images: duplicate image names")
        fisheye = calibration.lens_model == "fisheye"
        with self.transaction():
            if camera_id is None:
                camera_id = self.add_camera(camera, name=self._unique_camera_name(camera_name),
                                            model="OPENCV_FISHEYE" if fisheye else "OPENCV")
            elif apply_to_camera and not fisheye:
                self._update("cameras", camera_id, self._intrinsics(camera))
            calibration_id = self._insert("calibrations", {
                "camera_id": camera_id, "created_at": utc_now(), **self._intrinsics(camera),
                **_calibration_columns(calibration)})
            for view in calibration.views:
                self._insert("calibration_views", {"calibration_id": calibration_id, **_view_columns(view)})
            for name, data in images:
                self._insert("calibration_images", {
                    "calibration_id": calibration_id, "name": name, "image_id": self._add_image(data, name),
                })
        return calibration_id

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
            self._update("cameras", camera_id, self._intrinsics(self.calibration(calibration_id).camera))

    def active_calibration(self, camera_id: int) -> CalibrationRecord | None:
        """The calibration whose intrinsics ``camera_id`` uses now (the newest if several match),
        or ``None`` (e.g. intrinsics imported from a COLMAP model)."""
        current = self._intrinsics(self._camera_model(self._camera_row(camera_id)))  # fisheye too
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

    def calibration_data(self, calibration_id: int) -> CalibrationData:
        """A stored calibration with its evidence (views, lens and distortion model, every σ)."""
        record = self.calibration(calibration_id)
        row = self._rows("SELECT * FROM calibrations WHERE id=?", (calibration_id,))[0]
        views = [self._view(v) for v in self._rows(
            "SELECT * FROM calibration_views WHERE calibration_id=? ORDER BY id", (calibration_id,))]
        return CalibrationData(
            camera=record.camera, lens_model=row["lens_model"], distortion_model=row["distortion_model"],
            rms=record.rms, mean_error=record.mean_error, per_view_error=record.per_view_error,
            used=record.used, rejected=record.rejected, board=record.board, square_mm=record.square_mm,
            board_kind=row["board_kind"], marker_mm=row["marker_mm"], dictionary=row["dictionary"],
            std_intrinsics=record.std_intrinsics, std=self._column(row, "std"), accepted=record.accepted,
            source=record.source, views=views,
        )

    def _view(self, row: Mapping) -> CalibrationView:
        what = f"calibration view {row['id']} ({row['name']})"

        def column(name: str, kind: type = list):
            return decode_json(row[name], f"{what}: {name}", self.path, kind)

        try:
            return CalibrationView(
                name=row["name"], used=bool(row["used"]), error_px=row["error_px"],
                rvec=np.array(column("rvec"), np.float64) if row["rvec"] is not None else None,
                tvec_mm=np.array(column("tvec_mm"), np.float64) if row["tvec_mm"] is not None else None,
                corner_ids=np.array(column("corner_ids"), np.int64),
                corners=np.array(column("corners"), np.float64).reshape(-1, 2),
                residuals=np.array(column("residuals"), np.float64).reshape(-1, 2),
                rejected_corners=tuple(int(i) for i in column("rejected_corners")),
            )
        except (TypeError, ValueError) as error:
            raise damaged(self.path, f"{what}: {error}") from None

    def calibration_images(self, calibration_id: int) -> list[tuple[str, bytes]]:
        """``(name, encoded bytes)`` of a calibration's stored views, in insertion order."""
        return [(name, bytes(data)) for name, data in self.conn.execute(
            "SELECT ci.name, d.data FROM calibration_images ci JOIN image_data d ON d.image_id = ci.image_id "
            "WHERE ci.calibration_id=? ORDER BY ci.id", (calibration_id,))]


def _calibration_columns(calibration: CalibrationData) -> dict:
    board = calibration.board
    return {
        "rms": _opt_float(calibration.rms), "mean_error": _opt_float(calibration.mean_error),
        "per_view_error": _json({str(k): float(v) for k, v in calibration.per_view_error.items()}),
        "used": _json([str(name) for name in calibration.used]),
        "board_cols": int(board[0]) if board else None,
        "board_rows": int(board[1]) if board else None,
        "square_mm": _opt_float(calibration.square_mm),
        "std_intrinsics": _json({str(k): float(v) for k, v in calibration.std_intrinsics.items()}),
        "rejected": _json({str(k): str(v) for k, v in calibration.rejected.items()}),
        "accepted": int(bool(calibration.accepted)), "source": calibration.source,
        "lens_model": calibration.lens_model, "distortion_model": calibration.distortion_model,
        "std": _json({str(k): float(v) for k, v in calibration.std.items()}),
        "board_kind": calibration.board_kind, "marker_mm": _opt_float(calibration.marker_mm),
        "dictionary": calibration.dictionary,
    }


def _view_columns(view: CalibrationView) -> dict:
    return {
        "name": view.name, "used": int(view.used), "error_px": _opt_float(view.error_px),
        "rvec": None if view.rvec is None else _json(np.ravel(view.rvec)),
        "tvec_mm": None if view.tvec_mm is None else _json(np.ravel(view.tvec_mm)),
        "corner_ids": _json(np.asarray(view.corner_ids, np.int64)),
        "corners": _json(np.round(np.asarray(view.corners, np.float64), 4)),
        "residuals": _json(np.round(np.asarray(view.residuals, np.float64), 5)),
        "rejected_corners": _json([int(i) for i in view.rejected_corners]),
    }
