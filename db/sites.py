"""Sites, floors, their plan images, and the deduplicated image store."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from db.core import SurveyBase, probe_image, sha256_hex
from surveyor.errors import UserInputError


class SitesMixin(SurveyBase):
    """Sites and floors, floor plans and their placement, stored images."""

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
