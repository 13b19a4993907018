"""Captures: one shot = image, pose labels, samples and features in one transaction."""

from __future__ import annotations

import gc
import json
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np

from db.caches import CachesMixin
from db.core import _json, damaged, probe_image, sha256_hex, utc_now, validate_pose
from db.listing import LISTING_COLUMNS, ListedCapture, lazy_listing_ok, rotations_end_right
from db.models import (
    ROLES,
    Capture,
    NewCapture,
)
from db.samples import SamplesMixin
from db.sites import SitesMixin
from surveyor.errors import UserInputError
from surveyor.fileio import safe_relative_path

#: The listing queries' tables: each capture with its image row and grid point (either may be missing).
_FROM = ("FROM captures c LEFT JOIN images i ON i.id = c.image_id "
         "LEFT JOIN grid_points g ON g.id = c.point_id")


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off while a listing builds its many small objects (none of
    them cyclic): at 20,000 captures its passes over the growing heap cost more than the listing."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class CapturesMixin(SitesMixin, SamplesMixin, CachesMixin):
    """Captures and their listing."""

    # -- captures --------------------------------------------------------------------------------
    def add_capture(self, capture: NewCapture) -> int:
        """Store a capture — image, labels, sensor samples, features — in ONE transaction.

        Everything is validated first (name safe as a file name, image decodes, pose is a proper
        rotation, name unique, point exists), so a bad capture raises :class:`UserInputError` and
        writes nothing. A reference at a point and heading that already has one is a retake: it
        becomes the current reference and the earlier one is kept as history only
        (``replaced_by``; :meth:`captures` lists current captures). A deleted reference
        (:meth:`delete_capture`) holds no slot: the new shot is then a fresh one, not a retake.

        Returns
        -------
        int
            The capture id.
        """
        safe_relative_path(capture.name)
        C, R = validate_pose(capture.position, capture.rotation_wc, capture.name)
        if capture.role not in ROLES:
            raise UserInputError(f"{capture.name}: role must be one of {ROLES}, got {capture.role!r}")
        if capture.heading is not None and not 1 <= int(capture.heading) <= 8:
            raise UserInputError(f"{capture.name}: heading must be 1…8, got {capture.heading}")
        if capture.euler_deg is None:
            from surveyor.geometry.attitude import matrix_to_euler

            euler = tuple(float(v) for v in np.degrees(matrix_to_euler(R)))
        else:
            euler = tuple(float(v) for v in capture.euler_deg)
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
            replaced = self._current_reference(capture.role, point_id, capture.heading)
            if replaced is not None:  # leave the slot of the one-current-reference index first
                self.conn.execute("UPDATE captures SET replaced_by=id WHERE id=?", (replaced,))
            capture_id = self._insert("captures", {
                "name": capture.name, "role": capture.role, "floor_id": floor_id, "point_id": point_id,
                "heading": None if capture.heading is None else int(capture.heading),
                "camera_id": capture.camera_id, "calibration_id": capture.calibration_id,
                "image_id": image_id, "x": C[0], "y": C[1], "z": C[2], "rotation_wc": _json(R.tolist()),
                "roll_deg": euler[0], "pitch_deg": euler[1], "yaw_deg": euler[2],
                "rangefinder": _json(dict(capture.rangefinder)), "quality": _json(dict(capture.quality)),
                "operator": capture.operator, "captured_at": capture.captured_at or utc_now(),
                "source": capture.source,
            })
            if replaced is not None:
                self.conn.execute("UPDATE captures SET replaced_by=? WHERE id=?", (capture_id, replaced))
            self._insert_samples(capture.sensor_samples, capture_id, "")
            for detector, data in capture.features.items():
                self.put_features(capture_id, detector, data)
        return int(capture_id)

    def _current_reference(self, role: str, point_id: int | None, heading: int | None) -> int | None:
        if role != "reference" or point_id is None or heading is None:
            return None
        return self._scalar("SELECT id FROM captures WHERE role='reference' AND point_id=? AND heading=? "
                            "AND replaced_by IS NULL AND deleted_at IS NULL", (point_id, int(heading)))

    _CAPTURE_COLUMNS = (
        "c.id", "c.name", "c.role", "c.floor_id", "c.point_id", "g.label", "c.heading", "c.camera_id",
        "c.calibration_id", "c.image_id", "c.x", "c.y", "c.z", "c.rotation_wc", "c.roll_deg", "c.pitch_deg",
        "c.yaw_deg", "c.rangefinder", "c.quality", "c.operator", "c.captured_at", "c.source", "i.sha256",
        "i.format", "i.size_bytes", "i.width", "i.height", "c.replaced_by", "c.deleted_at")

    def _select_captures(self, where: str = "", params: Sequence = ()) -> list[Capture]:
        """Captures of one query. Listing 20,000 should take under 200 ms, so each is a
        :class:`~db.listing.ListedCapture` (pose, JSON and image fields decoded on first access) and
        the garbage collector waits until the listing is built. A listing failing the cheap checks
        is built the full way, which names the damaged capture and column."""
        with _gc_paused():
            if lazy_listing_ok(self.conn, where, params):
                rows = self.conn.execute(
                    f"SELECT {', '.join(LISTING_COLUMNS)} {_FROM} {where} ORDER BY c.id", params).fetchall()
                if rotations_end_right(rows):
                    path = self.path
                    return [ListedCapture(r, path) for r in rows]
            return self._build_captures(where, params)

    def _build_captures(self, where: str, params: Sequence) -> list[Capture]:
        rows = self.conn.execute(
            f"SELECT {', '.join(self._CAPTURE_COLUMNS)} {_FROM} {where} ORDER BY c.id", params).fetchall()
        if not rows:
            return []
        # Only the columns decoded in bulk are transposed (the pose and the JSON columns).
        columns: list[Sequence] = [[r[i] for r in rows] if i in (10, 11, 12, 13, 17, 18) else ()
                                   for i in range(len(self._CAPTURE_COLUMNS))]
        try:
            rotations, positions, rangefinders, qualities = self._decode_columns(columns)
        except (TypeError, ValueError):
            # Hand-edited or damaged JSON: decode row by row to name the capture (one clear line).
            for r in rows:
                self._decode_columns([(value,) for value in r], named=f"capture {r[0]} ({r[1]!r})")
            raise damaged(self.path, "a capture's JSON columns do not decode") from None
        missing = [r for r in rows if r[22] is None]
        if missing:
            raise damaged(self.path, f"capture {missing[0][0]} ({missing[0][1]!r}): its image row is missing")
        # Each capture's position and rotation are its own rows of the listing's two arrays (views,
        # not copies: changing one capture's array changes no other capture, nor the file).
        return [Capture(
            r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], position, rotation,
            None if r[14] is None else (r[14], r[15], r[16]), rangefinder, quality, r[19], r[20],
            r[21], r[22], r[23], r[24], r[25], r[26], r[27], r[28])
            for r, position, rotation, rangefinder, quality
            in zip(rows, positions, rotations, rangefinders, qualities, strict=True)]

    def _decode_columns(self, columns: Sequence[Sequence], named: str | None = None):
        """Rotations (n, 3, 3), positions (n, 3), rangefinder and quality dicts of the listed rows."""
        n = len(columns[13])

        def decode(index: int, what: str) -> list:
            try:
                values = json.loads("[" + ",".join(columns[index]) + "]")
            except (TypeError, ValueError):
                if named:
                    raise damaged(self.path, f"{named}: {what} is not valid JSON") from None
                raise
            if len(values) != n:  # a value like "1],[2" would shift every later row
                raise damaged(self.path, f"{named}: {what} is not one JSON value") if named else ValueError
            return values

        rotations = decode(13, "rotation_wc")
        rangefinders, qualities = decode(17, "rangefinder"), decode(18, "quality")
        try:
            rotations_array = np.array(rotations, dtype=np.float64).reshape(n, 3, 3)
            positions = np.ascontiguousarray(np.array(columns[10:13], dtype=np.float64).T)
        except (TypeError, ValueError):
            if named:
                raise damaged(self.path, f"{named}: the pose is not 3 numbers and a 3×3 matrix") from None
            raise
        for what, values in (("rangefinder", rangefinders), ("quality", qualities)):
            if not all(isinstance(v, dict) for v in values):
                raise damaged(self.path, f"{named}: {what} is not a JSON object") if named else ValueError
        return rotations_array, positions, rangefinders, qualities

    def captures(self, role: str | None = None, *, history: bool = False,
                 deleted: bool = False, point: tuple[int | None, str] | None = None) -> list[Capture]:
        """The current captures (``role`` ``"reference"``/``"query"`` to filter), by id, without image
        bytes; ``history=True`` adds the references replaced by a retake, ``deleted=True`` the
        deleted captures (every capture of the file with both); ``point=(floor id, label)`` only
        those at that grid point (in SQL: the Capture tab asks on every target change). Filtering by
        role, floor, point and heading reads plain values; the pose, JSON and image fields of a
        capture are decoded when first read (:mod:`db.listing`)."""
        clauses = [] if history else ["c.replaced_by IS NULL"]
        clauses += ([] if deleted else ["c.deleted_at IS NULL"]) + (["c.role=?"] if role else [])
        params: list = [role] if role else []
        if point is not None:
            clauses += ["c.floor_id IS ?", "c.point_id IN (SELECT id FROM grid_points WHERE label=?)"]
            params += list(point)
        where = "WHERE " + " AND ".join(clauses) if clauses else ""
        return self._select_captures(where, params)

    def coverage_rows(self, floor_id: int) -> list[tuple[int, str | None, int | None, dict]]:
        """``(id, point label, heading, quality dict)`` of the current references of the floor and of
        those stored without a floor, by id: what coverage reads, without building full
        :class:`Capture` objects (the same rows and quality dicts as :meth:`captures`)."""
        where = ("WHERE c.replaced_by IS NULL AND c.deleted_at IS NULL AND c.role='reference' "
                 "AND (c.floor_id=? OR c.floor_id IS NULL)")
        with _gc_paused():
            rows = self.conn.execute(
                f"SELECT c.id, c.name, g.label, c.heading, c.quality, i.id {_FROM} {where} ORDER BY c.id",
                (floor_id,)).fetchall()
            if not rows:
                return []
            try:
                qualities = json.loads("[" + ",".join(r[4] for r in rows) + "]")
                if len(qualities) != len(rows) or not all(isinstance(q, dict) for q in qualities):
                    raise ValueError
            except (TypeError, ValueError):
                self._select_captures(where, (floor_id,))  # names the damaged capture and column
                raise damaged(self.path, "a capture's JSON columns do not decode") from None
            missing = [r for r in rows if r[5] is None]
            if missing:
                first = missing[0]
                raise damaged(self.path, f"capture {first[0]} ({first[1]!r}): its image row is missing")
            return [(r[0], r[2], r[3], q) for r, q in zip(rows, qualities, strict=True)]

    def deleted_captures(self, role: str | None = None) -> list[Capture]:
        """The deleted captures (kept in the file, restorable), by id."""
        return self._select_captures("WHERE c.deleted_at IS NOT NULL" + (" AND c.role=?" if role else ""),
                                     (role,) if role else ())

    def retaken(self, capture_id: int) -> list[Capture]:
        """The earlier references a capture replaced (its retake history, deleted ones left out),
        oldest first."""
        return self._select_captures("WHERE c.replaced_by=? AND c.deleted_at IS NULL", (capture_id,))

    def delete_capture(self, capture_id: int, *, at: str | None = None) -> None:
        """Delete a capture softly: it is marked deleted (``at``, default now, UTC) and kept with its
        image, samples and features, so :meth:`restore_capture` brings it back; it is no longer a
        current capture anywhere (:meth:`captures`). A reference it replaced stays history: deleting
        a retake leaves its point and heading without a reference, it does not bring the old one back.

        Raises
        ------
        UserInputError
            No such capture, or it is deleted already.
        """
        with self.transaction():
            row = self.conn.execute("SELECT name, deleted_at FROM captures WHERE id=?",
                                    (capture_id,)).fetchone()
            if row is None:
                raise UserInputError(f"no capture {capture_id}")
            if row[1] is not None:
                raise UserInputError(f"{row[0]}: already deleted (at {row[1]})")
            self.conn.execute("UPDATE captures SET deleted_at=? WHERE id=?", (at or utc_now(), capture_id))

    def restore_capture(self, capture_id: int) -> None:
        """Undo :meth:`delete_capture`: the capture is what it was before (current, or history of a
        retake). A reference whose point and heading has got another current reference since is
        refused, naming it: nothing is displaced silently.

        Raises
        ------
        UserInputError
            No such capture, it is not deleted, or its slot is taken.
        """
        with self.transaction():
            row = self.conn.execute("SELECT name, role, point_id, heading, replaced_by, deleted_at "
                                    "FROM captures WHERE id=?", (capture_id,)).fetchone()
            if row is None:
                raise UserInputError(f"no capture {capture_id}")
            name, role, point_id, heading, replaced_by, deleted_at = row
            if deleted_at is None:
                raise UserInputError(f"{name}: is not deleted")
            current = None if replaced_by is not None else self._current_reference(role, point_id, heading)
            if current is not None:
                other = self._scalar("SELECT name FROM captures WHERE id=?", (current,))
                raise UserInputError(
                    f"{name}: cannot be restored, {other} is the reference of its point and heading now "
                    "(delete that one first)")
            self.conn.execute("UPDATE captures SET deleted_at=NULL WHERE id=?", (capture_id,))

    def make_current_reference(self, capture_id: int) -> int | None:
        """Make a reference that a retake replaced current again (undo of the retake; redo is the
        same call with the retake's id). The reference it displaces is kept as its history, so
        nothing is deleted and one current reference per point and heading stays; returns the
        displaced capture's id (``None``: the slot was empty, or it is current already)."""
        with self.transaction():
            row = self.conn.execute("SELECT role, point_id, heading, replaced_by, name, deleted_at "
                                    "FROM captures WHERE id=?", (capture_id,)).fetchone()
            if row is None:
                raise KeyError(f"no capture {capture_id}")
            role, point_id, heading, replaced_by, name, deleted_at = row
            if role != "reference" or point_id is None or heading is None:
                raise UserInputError(f"capture {capture_id} is not a reference at a grid point and heading")
            if deleted_at is not None:
                raise UserInputError(f"{name}: is deleted (restore it first)")
            if replaced_by is None:
                return None
            current = self._current_reference(role, point_id, heading)
            if current is not None:  # leave the slot of the one-current-reference index first
                self.conn.execute("UPDATE captures SET replaced_by=? WHERE id=?", (capture_id, current))
            self.conn.execute("UPDATE captures SET replaced_by=NULL WHERE id=?", (capture_id,))
        return current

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
