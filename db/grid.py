"""Grid points: planned and measured positions, per floor."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from db.core import damaged
from db.models import (
    GridPointRecord,
)
from db.sites import SitesMixin
from surveyor.errors import UserInputError


class GridMixin(SitesMixin):
    """Planned grid points of the floors."""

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
            return self._insert("grid_points", {
                "floor_id": floor_id, "label": label, "kind": kind, "planned_x": float(x),
                "planned_y": float(y), "planned_z": float(z),
                "measured_x": m[0], "measured_y": m[1], "measured_z": m[2],
            })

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
                self._update("grid_points", point_id, row)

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
            self._update("grid_points", point_id, {"measured_x": x, "measured_y": y, "measured_z": z})

    def grid_points(self, floor_id: int | None = None) -> list[GridPointRecord]:
        where, params = ("WHERE floor_id=?", (floor_id,)) if floor_id is not None else ("", ())
        out = []
        for r in self._rows(f"SELECT * FROM grid_points {where} ORDER BY id", params):
            try:
                measured = None if r["measured_x"] is None else np.array(
                    [r["measured_x"], r["measured_y"], r["measured_z"]], dtype=np.float64)
                planned = np.array([r["planned_x"], r["planned_y"], r["planned_z"]], dtype=np.float64)
            except (TypeError, ValueError):
                what = f"grid point {r['id']} ({r['label']!r})"
                raise damaged(self.path, f"{what}: position is not numbers") from None
            out.append(GridPointRecord(r["id"], r["floor_id"], r["label"], r["kind"], planned, measured))
        return out
