"""The fast listing of captures (issue 14: 20,000 captures opened and listed in under 200 ms).

A listing builds one :class:`~db.models.Capture` per row, but most callers read only a few of its
fields: the GUI and the workflows filter by role, floor, point and heading and read the pose,
quality or image details of a handful of captures. So a listed capture is a
:class:`ListedCapture`: the fields callers filter on are plain values from the query; the others
(pose arrays, JSON dicts, ids, image details) arrive as few values per row, as SQL packed them, and
are decoded together on the first access of any of them (one JSON decode of the capture's own
text). The row is the capture's own copy: decoding needs no connection (the file may be closed, or
the capture handed to another thread) and sees what the file held when it was listed.

Measured at 20,000 captures (``benchmarks/results/db_size_20k.md``, process CPU): open + list
136 ms (586 ms with the bulk decode it replaced); a listing whose every capture's pose, quality and
image details are then read, 469 ms.

The listing checks at once what it can check cheaply (image rows, JSON validity and kinds, the
position's type in SQL; the rotation's closing brackets in Python); a listing that fails a check is
built the full way, which names the damaged capture and column
(:meth:`db.captures.CapturesMixin._build_captures`) as before."""

from __future__ import annotations

import gc
import itertools
import json
import sqlite3
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from db.core import damaged
from db.models import Capture
from surveyor.errors import UserInputError

# The JSON decoder's C scanner itself (json.loads adds two regular-expression matches and two
# Python calls per value).
_scan_json = json.JSONDecoder().scan_once  # type: ignore[attr-defined]

#: The order of :meth:`ListedCapture._decode`'s values.
_DECODED = ("position", "rotation_wc", "euler_deg", "rangefinder", "quality", "operator", "captured_at",
            "source", "image_sha256", "image_format", "camera_id", "calibration_id", "image_id",
            "image_size_bytes", "width", "height")
LAZY_FIELDS = frozenset(_DECODED)

#: The plain columns, in :class:`ListedCapture`'s order (the fields callers filter on).
_PLAIN = ("c.id", "c.name", "c.role", "c.floor_id", "c.point_id", "g.label", "c.heading", "c.replaced_by",
          "c.deleted_at")
# Each value crosses from SQLite to Python at a cost (per row and column), so the lazy fields come
# as few values: the REALs as themselves (SQLite's text of a REAL has 15 digits, not the stored
# double), the free text as itself, and the rest as ONE text joined by SQL with the ASCII unit
# separator, which valid JSON, hex digests and numbers never hold.
_SEP = "\x1f"
_JOINED = ("c.rotation_wc", "c.rangefinder", "c.quality", "c.camera_id", "c.calibration_id", "c.image_id",
           "i.sha256", "i.format", "i.size_bytes", "i.width", "i.height")
_STORED = ("c.x", "c.y", "c.z", "c.roll_deg", "c.pitch_deg", "c.yaw_deg", "c.operator", "c.captured_at",
           "c.source", f"printf('{_SEP.join(['%s'] * len(_JOINED))}', {', '.join(_JOINED)})")
LISTING_COLUMNS = (*_PLAIN, *_STORED)

# A listing is lazy only when every row has its image row, two JSON objects (text from "{" on that
# is valid JSON) and a position of three REALs (quick in SQL), and a rotation that ends as a nested
# array ("]]", checked in Python: cheaper than a JSON parse in SQL). Anything else is listed the full
# way, which names the damage; what these checks let through (a rotation that is not 3×3 numbers
# inside its brackets) is named, with the same one-line error, when the capture's pose is first read.
_ROW_DAMAGED = ("i.id IS NULL OR NOT json_valid(c.quality) OR c.quality < '{'"
                " OR NOT json_valid(c.rangefinder) OR c.rangefinder < '{'"
                " OR typeof(c.x) <> 'real' OR typeof(c.y) <> 'real' OR typeof(c.z) <> 'real'")
_ROTATION_END = "]]" + _SEP


class ListedCapture(Capture):
    """A :class:`Capture` of a listing whose fields in :data:`LAZY_FIELDS` are decoded on first
    access (then they are plain attributes, changed and kept like any other)."""

    __slots__ = ("_path", "_row")

    def __init__(self, row: Sequence, path: Path) -> None:  # one row of LISTING_COLUMNS
        (self.id, self.name, self.role, self.floor_id, self.point_id, self.point_label, self.heading,
         self.replaced_by, self.deleted_at) = row[:9]
        self._row = row
        self._path = path

    def __getattr__(self, name: str) -> Any:
        if name not in LAZY_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        values = self._decode()
        # A lazy field given a value before its first decode keeps it. Whether there is one is seen
        # without raising an AttributeError per field: the object refers to its type and to the
        # values of its set slots only (the plain fields and the row until the first decode).
        if len(gc.get_referents(self)) == _UNDECODED_REFERENTS:
            (self.position, self.rotation_wc, self.euler_deg, self.rangefinder, self.quality, self.operator,
             self.captured_at, self.source, self.image_sha256, self.image_format, self.camera_id,
             self.calibration_id, self.image_id, self.image_size_bytes, self.width, self.height) = values
        else:
            for field, value in zip(_DECODED, values, strict=True):
                if not _is_set(self, field):
                    object.__setattr__(self, field, value)
        return object.__getattribute__(self, name)

    def _decode(self) -> tuple:
        """The values of :data:`_DECODED` from the capture's row."""
        x, y, z, roll, pitch, yaw, operator, captured_at, source, joined = self._row[9:]
        fields = joined.split(_SEP)
        if len(fields) != len(_JOINED):
            raise self._damaged("its stored fields do not decode")
        rotation, rangefinder, quality, camera, calibration, image, sha, fmt, size, width, height = fields
        text = f"[{rotation},{rangefinder},{quality}]"
        try:  # one JSON decode for the three (the dicts are JSON objects: the listing checked)
            (matrix, rangefinder_dict, quality_dict), end = _scan_json(text, 0)
        except (ValueError, StopIteration):  # not JSON, or not three values ("1],[2" would shift them)
            self._name_bad_json(rotation, rangefinder, quality)
        if end != len(text):
            self._name_bad_json(rotation, rangefinder, quality)
        if not isinstance(rangefinder_dict, dict) or not isinstance(quality_dict, dict):
            self._name_bad_json(rotation, rangefinder, quality)
        try:
            rotation_wc = np.array(matrix, dtype=np.float64)
            position = np.array((x, y, z), dtype=np.float64)
        except (TypeError, ValueError):
            rotation_wc = position = np.zeros(0)
        if rotation_wc.shape != (3, 3) or position.shape != (3,):
            raise self._damaged("the pose is not 3 numbers and a 3×3 matrix")
        try:
            numbers = (int(camera), int(calibration) if calibration else None, int(image), int(size),
                       int(width), int(height))
        except ValueError:
            raise self._damaged("its ids or image size are not whole numbers") from None
        return (position, rotation_wc, None if roll is None else (roll, pitch, yaw), rangefinder_dict,
                quality_dict, operator, captured_at, source, sha, fmt, *numbers)

    def _name_bad_json(self, rotation: str, rangefinder: str, quality: str) -> NoReturn:
        for what, text in (("rotation_wc", rotation), ("rangefinder", rangefinder), ("quality", quality)):
            try:
                value = json.loads(text)
            except ValueError:
                raise self._damaged(f"{what} is not valid JSON") from None
            if what != "rotation_wc" and not isinstance(value, dict):
                raise self._damaged(f"{what} is not a JSON object")
        raise self._damaged("the pose is not 3 numbers and a 3×3 matrix")  # e.g. "1],[2": not one value

    def _damaged(self, what: str) -> UserInputError:
        return damaged(self._path, f"capture {self.id} ({self.name!r}): {what}")

    def __repr__(self) -> str:
        return "Capture" + Capture.__repr__(self)[len(type(self).__qualname__):]


def _is_set(capture: Capture, field: str) -> bool:
    try:
        object.__getattribute__(capture, field)
    except AttributeError:
        return False
    return True


#: ``gc.get_referents`` of a ListedCapture before its first decode: its type, the plain fields, the
#: row and the path.
_UNDECODED_REFERENTS = 1 + len(_PLAIN) + len(ListedCapture.__slots__)


def lazy_listing_ok(conn: sqlite3.Connection, where: str, params: Sequence) -> bool:
    """Whether the listing of ``where`` may be lazy: no row fails :data:`_ROW_DAMAGED`."""
    check = f"{where} AND ({_ROW_DAMAGED})" if where else f"WHERE {_ROW_DAMAGED}"
    return conn.execute("SELECT c.id FROM captures c LEFT JOIN images i ON i.id = c.image_id "
                        f"{check} LIMIT 1", params).fetchone() is None


def rotations_end_right(rows: Sequence[Sequence]) -> bool:
    """Whether every listed row's rotation ends as a nested array (its first joined field)."""
    return all(map(str.__contains__, [r[-1] for r in rows], itertools.repeat(_ROTATION_END)))
