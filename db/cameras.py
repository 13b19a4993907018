"""Cameras: name, model and current intrinsics."""

from __future__ import annotations

from collections.abc import Mapping

from db.core import SurveyBase, _json, damaged, decode_json
from db.models import (
    CameraRecord,
)
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel

#: COLMAP model names a pinhole :class:`CameraModel` (OpenCV distortion) holds exactly; the others
#: (``OPENCV_FISHEYE`` from a fisheye calibration, an import's ``FOV``…) it would silently misread.
PINHOLE_MODELS = frozenset({"SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV"})


class CamerasMixin(SurveyBase):
    """Cameras and their current intrinsics."""

    # -- cameras and calibrations ----------------------------------------------------------------
    def add_camera(self, camera: CameraModel, *, name: str, model: str = "OPENCV",
                   device_url: str | None = None) -> int:
        """Add a camera (intrinsics in pixels, OpenCV distortion); ``model`` is a COLMAP model name."""
        with self.transaction():
            if self._scalar("SELECT id FROM cameras WHERE name=?", (name,)) is not None:
                raise UserInputError(f"camera {name!r} already exists")
            return self._insert("cameras", {
                "name": name, "model": model, "device_url": device_url, **self._intrinsics(camera)
            })

    @staticmethod
    def _intrinsics(camera: CameraModel) -> dict:
        return {"width": camera.width, "height": camera.height, "fx": camera.fx, "fy": camera.fy,
                "cx": camera.cx, "cy": camera.cy, "dist": _json(list(camera.dist))}

    def _camera_model(self, row: Mapping) -> CameraModel:
        what = f"{'calibration' if 'camera_id' in row else 'camera'} {row['id']}"
        dist = decode_json(row["dist"], f"{what}: dist", self.path, list)
        try:
            return CameraModel(int(row["width"]), int(row["height"]), float(row["fx"]), float(row["fy"]),
                               float(row["cx"]), float(row["cy"]), tuple(float(v) for v in dist))
        except (TypeError, ValueError) as error:
            raise damaged(self.path, f"{what}: {error}") from None

    def cameras(self) -> list[CameraRecord]:
        return [CameraRecord(r["id"], r["name"], r["model"], self._camera_model(r), r["device_url"])
                for r in self._rows("SELECT * FROM cameras ORDER BY id")]

    def pinhole_cameras(self) -> list[CameraRecord]:
        """The cameras localization can use (model in :data:`PINHOLE_MODELS`; no fisheye)."""
        return [record for record in self.cameras() if record.model in PINHOLE_MODELS]

    def camera(self, camera_id: int) -> CameraModel:
        """Camera ``camera_id`` as the pinhole model localization projects with.

        Raises
        ------
        UserInputError
            Its model is not pinhole (a fisheye camera): read as pinhole its k1..k4 would be
            taken as k1 k2 p1 p2, a silently wrong camera.
        """
        row = self._camera_row(camera_id)
        if row["model"] not in PINHOLE_MODELS:
            raise UserInputError(
                f"{self.path}: camera {camera_id} ({row['name']}) has the {row['model']} model; "
                "localization takes pinhole cameras only (calibrate it with --model auto or k1k2p1p2k3)")
        return self._camera_model(row)

    def _camera_row(self, camera_id: int) -> Mapping:
        rows = self._rows("SELECT * FROM cameras WHERE id=?", (camera_id,))
        if not rows:
            raise KeyError(f"no camera {camera_id}")
        return rows[0]


    def _unique_camera_name(self, base: str) -> str:
        taken = {r[0] for r in self.conn.execute("SELECT name FROM cameras")}
        name, n = base, 2
        while name in taken:
            name, n = f"{base}-{n}", n + 1
        return name
