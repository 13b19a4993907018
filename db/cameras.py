"""Cameras: name, model and current intrinsics."""

from __future__ import annotations

from collections.abc import Mapping

from db.core import SurveyBase, _json, damaged, decode_json
from db.models import (
    CameraRecord,
)
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel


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

    def camera(self, camera_id: int) -> CameraModel:
        rows = self._rows("SELECT * FROM cameras WHERE id=?", (camera_id,))
        if not rows:
            raise KeyError(f"no camera {camera_id}")
        return self._camera_model(rows[0])


    def _unique_camera_name(self, base: str) -> str:
        taken = {r[0] for r in self.conn.execute("SELECT name FROM cameras")}
        name, n = base, 2
        while name in taken:
            name, n = f"{base}-{n}", n + 1
        return name
