"""Sites, floors, their plan images, and the deduplicated image store."""

from __future__ import annotations

import math
from collections.abc import Sequence

from db.core import probe_image
from db.images import ImagesMixin
from surveyor.errors import UserInputError
from surveyor.survey.position import FloorReferences, ReferencePlane


class SitesMixin(ImagesMixin):
    """Sites and floors, floor plans and their placement, stored images."""

    # -- sites and floors ------------------------------------------------------------------------
    def add_site(self, name: str, *, declination_deg: float = 0.0, notes: str = "") -> int:
        """Add a site (building); ``declination_deg`` is its magnetic declination (east positive)."""
        with self.transaction():
            if self._scalar("SELECT id FROM sites WHERE name=?", (name,)) is not None:
                raise UserInputError(f"site {name!r} already exists")
            return self._insert("sites",
                {"name": name, "declination_deg": float(declination_deg), "notes": notes}
            )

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
            return self._insert("floors", {
                "site_id": site_id, "name": name, "level": int(level), "plan_image_id": plan_id,
                "scale_px_per_m": scale_px_per_m, "origin_px_x": float(origin_px[0]),
                "origin_px_y": float(origin_px[1]), "rotation_deg": float(rotation_deg),
            })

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
        u, v, _ = _placement(scale_px_per_m, origin_px, rotation_deg)
        probed = probe_image(plan_image, "floor plan") if plan_image is not None else None
        with self.transaction():
            if self._scalar("SELECT id FROM floors WHERE id=?", (floor_id,)) is None:
                raise UserInputError(f"no floor {floor_id} in {self.path}")
            plan_id = self._add_image(plan_image, "floor plan", probed) if plan_image is not None else None
            self._update("floors", floor_id, {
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

    def set_floor_placement(self, floor_id: int, *, scale_px_per_m: float | None,
                            origin_px: Sequence[float] = (0.0, 0.0), rotation_deg: float = 0.0) -> None:
        """Change where a floor's plan sits in the world (scale, origin, rotation) and nothing else:
        the plan image is not re-encoded or rewritten (a click on the plan costs one small UPDATE)."""
        u, v, rotation = _placement(scale_px_per_m, origin_px, rotation_deg)
        with self.transaction():
            if self._scalar("SELECT id FROM floors WHERE id=?", (floor_id,)) is None:
                raise UserInputError(f"no floor {floor_id} in {self.path}")
            self._update("floors", floor_id, {
                "scale_px_per_m": None if scale_px_per_m is None else float(scale_px_per_m),
                "origin_px_x": u, "origin_px_y": v, "rotation_deg": rotation,
            })

    # -- reference planes ------------------------------------------------------------------------
    def reference_planes(self, floor_id: int) -> FloorReferences | None:
        """The floor's reference planes (walls at a known x or y, the floor height), or ``None``
        when none were stored."""
        rows = self.conn.execute(
            "SELECT name, axis, coordinate_m, extent_from_m, extent_to_m FROM reference_planes "
            "WHERE floor_id=? ORDER BY id", (floor_id,)).fetchall()
        if not rows:
            return None
        return FloorReferences([ReferencePlane(name, axis, float(at), None if lo is None else (lo, hi))
                                for name, axis, at, lo, hi in rows])

    def set_reference_planes(self, floor_id: int, references: FloorReferences) -> None:
        """Replace the floor's reference planes, in one transaction."""
        with self.transaction():
            if self._scalar("SELECT id FROM floors WHERE id=?", (floor_id,)) is None:
                raise UserInputError(f"no floor {floor_id} in {self.path}")
            self.conn.execute("DELETE FROM reference_planes WHERE floor_id=?", (floor_id,))
            self.conn.executemany(
                "INSERT INTO reference_planes(floor_id, name, axis, coordinate_m, extent_from_m, "
                "extent_to_m) VALUES (?, ?, ?, ?, ?, ?)",
                [(floor_id, p.name, p.axis, float(p.coordinate_m),
                  *((None, None) if p.extent_m is None else (float(p.extent_m[0]), float(p.extent_m[1]))))
                 for p in references.planes.values()])


def _placement(scale_px_per_m: float | None, origin_px: Sequence[float],
               rotation_deg: float) -> tuple[float, float, float]:
    """Validated ``(u, v, rotation_deg)`` of a plan placement."""
    if scale_px_per_m is not None and not (math.isfinite(scale_px_per_m) and scale_px_per_m > 0):
        raise UserInputError(f"floor plan scale must be a positive number of px/m, got {scale_px_per_m}")
    u, v = (float(c) for c in origin_px)
    if not all(math.isfinite(c) for c in (u, v, float(rotation_deg))):
        raise UserInputError("floor plan origin and rotation must be finite")
    return u, v, float(rotation_deg)
