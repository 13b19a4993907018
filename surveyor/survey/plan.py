"""Grid plans: survey points, the 8 headings, and the floor-plan image ↔ world mapping.

Heading ``h`` (1…8) looks along the floor at yaw ``(h - 1) · 45°`` counter-clockwise from +X_w
(the paper's Table 3: heading 1 along +X_w).

A :class:`GridPlan` is the editable list of planned points of one floor (unique labels, finite
coordinates, always valid: every edit checks). Points are laid out as rectangular blocks
(:func:`rectangular_block`, e.g. the paper's 0.6 m dense block, :func:`paper_dense_block`), along
corridor lines at a spacing (:func:`line_of_points`, 3.6 m in the paper) or one at a time.
:class:`FloorPlan` maps plan-image pixels to world metres: a scale from two clicked pixels and a
typed distance, an origin pixel, the angle of world +X in the image and an optional mirror.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from surveyor.errors import UserInputError
from surveyor.fileio import write_text_atomic

HEADINGS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8)
POINT_KINDS: tuple[str, ...] = ("corridor", "dense", "manual")
CSV_COLUMNS: tuple[str, ...] = ("label", "x", "y", "z", "kind")
DEFAULT_CAMERA_HEIGHT_M = 1.5
CORRIDOR_SPACING_M = 3.6
DENSE_SPACING_M = 0.6


def heading_yaw(heading: int) -> float:
    """Yaw in radians (counter-clockwise from +X_w about +Z_w) of heading 1…8."""
    if heading not in HEADINGS:
        raise ValueError(f"heading must be 1…8, got {heading}")
    return math.radians(45.0 * (heading - 1))


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [-π, π)."""
    return (float(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi


def angle_difference(a_rad: float, b_rad: float) -> float:
    """Signed smallest rotation ``a - b`` in radians, in [-π, π) (so 179° vs -179° is -2°)."""
    return wrap_angle(float(a_rad) - float(b_rad))


def nearest_heading(yaw_rad: float) -> int:
    """The heading 1…8 whose yaw is closest to ``yaw_rad`` (radians, any range)."""
    step = math.pi / 4.0
    return round((float(yaw_rad) % (2.0 * math.pi)) / step) % 8 + 1


@dataclass(frozen=True)
class GridPoint:
    """A planned survey position.

    Attributes
    ----------
    label:
        Unique name on the floor, e.g. ``"k"`` or ``"C03"``.
    x, y, z:
        Planned camera centre in world metres (z: camera height above the floor datum).
    kind:
        ``"corridor"`` (the 3.6 m grid), ``"dense"`` (the 0.6 m block) or ``"manual"``.
    """

    label: str
    x: float
    y: float
    z: float = DEFAULT_CAMERA_HEIGHT_M
    kind: str = "manual"

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z], dtype=np.float64)


def validate_point(point: GridPoint) -> GridPoint:
    """Return ``point`` with a stripped label and float coordinates, or raise :class:`UserInputError`."""
    label = str(point.label).strip()
    if not label:
        raise UserInputError("grid point label is empty")
    if any(ch in label for ch in ",\n\r\""):
        raise UserInputError(f"grid point label {label!r} contains a comma, quote or line break")
    coords = []
    for name in ("x", "y", "z"):
        try:
            value = float(getattr(point, name))
        except (TypeError, ValueError):
            raise UserInputError(f"grid point {label}: {name} is not a number") from None
        if not math.isfinite(value):
            raise UserInputError(f"grid point {label}: {name} must be finite, got {value}")
        coords.append(value)
    if point.kind not in POINT_KINDS:
        raise UserInputError(f"grid point {label}: kind must be one of {', '.join(POINT_KINDS)}, "
                             f"got {point.kind!r}")
    return GridPoint(label, coords[0], coords[1], coords[2], point.kind)


# --- labels -----------------------------------------------------------------------------------

def letter_label(index: int) -> str:
    """Spreadsheet-style letters for a 0-based index: 0 → ``a``, 25 → ``z``, 26 → ``aa``."""
    if index < 0:
        raise ValueError(f"label index must be ≥ 0, got {index}")
    letters = ""
    n = index + 1
    while n:
        n, rem = divmod(n - 1, 26)
        letters = chr(ord("a") + rem) + letters
    return letters


def make_labels(count: int, prefix: str = "P", start: int = 1, width: int = 2,
                style: str = "numbers") -> list[str]:
    """``count`` labels: ``P01, P02, …`` (style ``"numbers"``) or ``a, b, …`` (style ``"letters"``).

    ``start`` is the first number (numbers) or the 0-based first letter index (letters);
    ``prefix`` goes before either.
    """
    if count < 0:
        raise UserInputError(f"label count must be ≥ 0, got {count}")
    if style == "numbers":
        return [f"{prefix}{start + i:0{width}d}" for i in range(count)]
    if style == "letters":
        return [f"{prefix}{letter_label(start + i)}" for i in range(count)]
    raise UserInputError(f"label style must be 'numbers' or 'letters', got {style!r}")


# --- layouts ----------------------------------------------------------------------------------

def rectangular_block(origin_xy: Sequence[float], n_x: int, n_y: int, spacing_m: float,
                      spacing_y_m: float | None = None, z: float = DEFAULT_CAMERA_HEIGHT_M,
                      kind: str = "dense", labels: Sequence[str] | None = None,
                      x_first: bool = True) -> list[GridPoint]:
    """A rectangular block of ``n_x × n_y`` points starting at ``origin_xy`` (metres).

    Points step by ``+spacing_m`` along X and ``+spacing_y_m`` (default ``spacing_m``) along Y; use
    negative spacings to grow the other way. Labels are assigned with X varying fastest
    (``x_first``) or Y fastest; by default ``P01…``.
    """
    if n_x < 1 or n_y < 1:
        raise UserInputError(f"a block needs at least 1×1 points, got {n_x}×{n_y}")
    spacing_y_m = spacing_m if spacing_y_m is None else spacing_y_m
    for name, value in (("spacing", spacing_m), ("Y spacing", spacing_y_m)):
        if not math.isfinite(value) or value == 0.0:
            raise UserInputError(f"block {name} must be a finite non-zero distance, got {value}")
    count = n_x * n_y
    labels = make_labels(count) if labels is None else list(labels)
    if len(labels) != count:
        raise UserInputError(f"block of {n_x}×{n_y} needs {count} labels, got {len(labels)}")
    x0, y0 = float(origin_xy[0]), float(origin_xy[1])
    cells = ([(i, j) for j in range(n_y) for i in range(n_x)] if x_first
             else [(i, j) for i in range(n_x) for j in range(n_y)])
    return [validate_point(GridPoint(label, x0 + i * spacing_m, y0 + j * spacing_y_m, z, kind))
            for label, (i, j) in zip(labels, cells, strict=True)]


def paper_dense_block(origin_xy: Sequence[float] = (0.0, 0.0), z: float = DEFAULT_CAMERA_HEIGHT_M,
                      prefix: str = "", along: str = "x") -> list[GridPoint]:
    """The paper's scene-II block: 8 along the corridor × 3 across at 0.6 m, labelled ``a…x``.

    ``along`` is the corridor's world axis (``"x"``: the virtual building's corridor runs along
    +X). Labels run across the corridor first, from ``origin_xy`` growing along +X and +Y, so
    ``k`` is on the centre line with ``j``/``l`` beside it and ``h``/``n`` 0.6 m before and after
    it, as in the paper's Fig. 19a; the test points ``e, h, k, n, q, t`` are all on the centre line.
    """
    if along not in ("x", "y"):
        raise UserInputError(f"the block runs along 'x' or 'y', got {along!r}")
    labels = make_labels(24, prefix=prefix, start=0, style="letters")
    if along == "x":
        return rectangular_block(origin_xy, 8, 3, DENSE_SPACING_M, z=z, kind="dense", labels=labels,
                                 x_first=False)
    return rectangular_block(origin_xy, 3, 8, DENSE_SPACING_M, z=z, kind="dense", labels=labels)


def line_of_points(start_xy: Sequence[float], end_xy: Sequence[float],
                   spacing_m: float = CORRIDOR_SPACING_M, z: float = DEFAULT_CAMERA_HEIGHT_M,
                   kind: str = "corridor", prefix: str = "C", first_number: int = 1) -> list[GridPoint]:
    """Points from ``start_xy`` towards ``end_xy`` every ``spacing_m`` metres (start included).

    The end is included when the length is a whole number of spacings (to 1 mm); a shorter
    remainder is left unsurveyed rather than squeezed.
    """
    start = np.asarray(start_xy, dtype=np.float64)[:2]
    end = np.asarray(end_xy, dtype=np.float64)[:2]
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(end))):
        raise UserInputError("corridor line end points must be finite")
    if not math.isfinite(spacing_m) or spacing_m <= 0.0:
        raise UserInputError(f"corridor spacing must be a positive distance, got {spacing_m}")
    length = float(np.linalg.norm(end - start))
    if length == 0.0:
        raise UserInputError("corridor line start and end are the same point")
    count = math.floor((length + 1e-3) / spacing_m) + 1
    direction = (end - start) / length
    labels = make_labels(count, prefix=prefix, start=first_number)
    points = []
    for k, label in enumerate(labels):
        x, y = start + k * spacing_m * direction
        points.append(validate_point(GridPoint(label, float(x), float(y), z=z, kind=kind)))
    return points


# --- the plan ---------------------------------------------------------------------------------

class GridPlan:
    """The ordered, editable set of planned points of one floor.

    Invariants, checked on every edit: labels are unique (case-sensitive, stripped), coordinates
    are finite, kinds are known. Edits that would break them raise :class:`UserInputError` and
    leave the plan unchanged.
    """

    def __init__(self, points: Iterable[GridPoint] = ()) -> None:
        self._points: list[GridPoint] = []
        self.extend(points)

    def __len__(self) -> int:
        return len(self._points)

    def __iter__(self) -> Iterator[GridPoint]:
        return iter(self._points)

    def __contains__(self, label: object) -> bool:
        return any(p.label == label for p in self._points)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, GridPlan) and self._points == other._points

    def __repr__(self) -> str:
        return f"GridPlan({len(self)} points)"

    @property
    def points(self) -> tuple[GridPoint, ...]:
        return tuple(self._points)

    @property
    def labels(self) -> list[str]:
        return [p.label for p in self._points]

    def get(self, label: str) -> GridPoint:
        """The point called ``label``; :class:`UserInputError` if there is none."""
        for point in self._points:
            if point.label == label:
                return point
        raise UserInputError(f"no grid point called {label!r}")

    def index(self, label: str) -> int:
        for i, point in enumerate(self._points):
            if point.label == label:
                return i
        raise UserInputError(f"no grid point called {label!r}")

    def positions(self) -> np.ndarray:
        """Planned camera centres, shape (N, 3), metres."""
        return np.array([p.position for p in self._points], dtype=np.float64).reshape(-1, 3)

    def add(self, point: GridPoint) -> GridPoint:
        """Append ``point`` (validated); returns the stored point."""
        return self.extend([point])[0]

    def extend(self, points: Iterable[GridPoint]) -> list[GridPoint]:
        """Append several points atomically: all or none."""
        new = [validate_point(p) for p in points]
        seen = set(self.labels)
        for point in new:
            if point.label in seen:
                raise UserInputError(f"duplicate grid point label {point.label!r}")
            seen.add(point.label)
        self._points.extend(new)
        return new

    def add_at(self, x: float, y: float, z: float = DEFAULT_CAMERA_HEIGHT_M, kind: str = "manual",
               prefix: str = "M") -> GridPoint:
        """Click-to-add: a point at (x, y, z) with the next free label ``prefix<n>``."""
        return self.add(GridPoint(self.next_free_label(prefix), x, y, z, kind))

    def next_free_label(self, prefix: str = "M", width: int = 2) -> str:
        """The first ``prefix01, prefix02, …`` not yet used."""
        used = set(self.labels)
        n = 1
        while f"{prefix}{n:0{width}d}" in used:
            n += 1
        return f"{prefix}{n:0{width}d}"

    def update(self, label: str, /, **changes: object) -> GridPoint:
        """Change fields of the point ``label`` (``label=``, ``x=``, ``y=``, ``z=``, ``kind=``)."""
        unknown = set(changes) - set(CSV_COLUMNS)
        if unknown:
            raise UserInputError(f"unknown grid point field(s): {', '.join(sorted(unknown))}")
        i = self.index(label)
        new = validate_point(replace(self._points[i], **changes))  # type: ignore[arg-type]
        if new.label != label and new.label in self:
            raise UserInputError(f"duplicate grid point label {new.label!r}")
        self._points[i] = new
        return new

    def remove(self, label: str) -> GridPoint:
        return self._points.pop(self.index(label))

    def nearest(self, x: float, y: float, max_distance_m: float = math.inf) -> GridPoint | None:
        """The point nearest to (x, y) on the floor within ``max_distance_m``, for clicks on the plan."""
        if not self._points:
            return None
        xy = self.positions()[:, :2]
        d = np.hypot(xy[:, 0] - x, xy[:, 1] - y)
        i = int(np.argmin(d))
        return self._points[i] if d[i] <= max_distance_m else None

    # --- CSV ----------------------------------------------------------------------------------

    def to_csv(self) -> str:
        """The plan as CSV text with header ``label,x,y,z,kind`` (metres, to the micrometre)."""
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        for p in self._points:
            writer.writerow([p.label, *(_format_m(v) for v in (p.x, p.y, p.z)), p.kind])
        return out.getvalue()

    @classmethod
    def from_csv(cls, text: str, source: str = "plan CSV") -> GridPlan:
        """Parse CSV text with columns ``label,x,y[,z][,kind]`` (header required, any order).

        Missing ``z`` defaults to 1.5 m, missing ``kind`` to ``manual``. Errors name the line.
        """
        reader = csv.DictReader(io.StringIO(text.lstrip("\ufeff")))
        header = [h.strip().lower() for h in (reader.fieldnames or [])]
        missing = [c for c in ("label", "x", "y") if c not in header]
        if missing:
            raise UserInputError(f"{source}: missing column(s) {', '.join(missing)} "
                                 f"(expected header {','.join(CSV_COLUMNS)})")
        plan = cls()
        for line_no, row in enumerate(reader, start=2):
            row = {str(k).strip().lower(): (v or "").strip() for k, v in row.items() if k is not None}
            if not any(row.values()):
                continue
            try:
                point = GridPoint(row["label"], _parse_float(row["x"], "x"), _parse_float(row["y"], "y"),
                                  _parse_float(row.get("z") or str(DEFAULT_CAMERA_HEIGHT_M), "z"),
                                  row.get("kind") or "manual")
                plan.add(point)
            except UserInputError as error:
                raise UserInputError(f"{source} line {line_no}: {error}") from None
        return plan

    def save_csv(self, path: str | os.PathLike[str]) -> None:
        """Write :meth:`to_csv` atomically (temp file + rename)."""
        # newline="": the csv module's own line endings are written as they are.
        write_text_atomic(path, self.to_csv(), newline="")

    @classmethod
    def load_csv(cls, path: str | os.PathLike[str]) -> GridPlan:
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise UserInputError(f"cannot read plan CSV {path}: {error}") from None
        return cls.from_csv(text, source=str(path))


def _format_m(value: float) -> str:
    """Metres without float noise: ``1.2`` rather than ``1.2000000000000002``."""
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text == "-0" else text


def _parse_float(text: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise UserInputError(f"{name} is not a number: {text!r}") from None


# --- floor-plan image ↔ world -----------------------------------------------------------------

def scale_from_points(p1_px: Sequence[float], p2_px: Sequence[float], distance_m: float) -> float:
    """Scale in pixels per metre from two clicked pixels ``(u, v)`` that are ``distance_m`` apart."""
    a = np.asarray(p1_px, dtype=np.float64)
    b = np.asarray(p2_px, dtype=np.float64)
    if a.shape != (2,) or b.shape != (2,):
        raise UserInputError("scale points must be two (u, v) pixel positions")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise UserInputError("scale points must be finite pixel positions")
    try:
        distance_m = float(distance_m)
    except (TypeError, ValueError):
        raise UserInputError(f"scale distance is not a number: {distance_m!r}") from None
    if not math.isfinite(distance_m) or distance_m <= 0.0:
        raise UserInputError(f"scale distance must be a positive number of metres, got {distance_m}")
    length_px = float(np.linalg.norm(b - a))
    if length_px < 1.0:
        raise UserInputError("the two scale points are the same pixel: click two points apart")
    return length_px / distance_m


@dataclass(frozen=True)
class FloorPlan:
    """A floor-plan image and its mapping to world metres.

    Image pixels ``(u, v)``: u to the right, v down, origin at the top-left pixel corner.
    World +X points at ``rotation_rad`` counter-clockwise from the image's rightward direction
    (as seen on screen); world +Y is +X turned 90° counter-clockwise on screen (Y up for
    ``rotation_rad = 0``), or clockwise when ``mirror`` is set (plans drawn mirrored).

    Attributes
    ----------
    image_size:
        ``(width, height)`` in pixels.
    scale_px_per_m:
        Pixels per metre, > 0.
    origin_px:
        Pixel ``(u, v)`` of the world origin.
    rotation_rad:
        Angle of world +X on screen, radians.
    mirror:
        World +Y is clockwise of +X on screen.
    """

    image_size: tuple[int, int]
    scale_px_per_m: float
    origin_px: tuple[float, float] = (0.0, 0.0)
    rotation_rad: float = 0.0
    mirror: bool = False

    def __post_init__(self) -> None:
        w, h = self.image_size
        if int(w) != w or int(h) != h or w < 1 or h < 1:
            raise UserInputError(f"floor plan image size must be positive pixels, got {self.image_size}")
        if not math.isfinite(self.scale_px_per_m) or self.scale_px_per_m <= 0.0:
            raise UserInputError(f"floor plan scale must be positive px/m, got {self.scale_px_per_m}")
        if not all(math.isfinite(c) for c in (*self.origin_px, self.rotation_rad)):
            raise UserInputError("floor plan origin and rotation must be finite")

    @classmethod
    def from_clicks(cls, image_size: tuple[int, int], scale_p1_px: Sequence[float],
                    scale_p2_px: Sequence[float], distance_m: float,
                    origin_px: Sequence[float] = (0.0, 0.0), x_axis_px: Sequence[float] | None = None,
                    mirror: bool = False) -> FloorPlan:
        """Build from the operator's clicks: two scale points + distance, the origin, a point on +X.

        Without ``x_axis_px`` world +X is the image's rightward direction.
        """
        scale = scale_from_points(scale_p1_px, scale_p2_px, distance_m)
        origin = (float(origin_px[0]), float(origin_px[1]))
        rotation = 0.0 if x_axis_px is None else axis_rotation(origin, x_axis_px)
        return cls((int(image_size[0]), int(image_size[1])), scale, origin, rotation, mirror)

    def _axes(self) -> np.ndarray:
        """Rows: the pixel direction of world +X and +Y, shape (2, 2)."""
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        ex = np.array([c, -s])  # on screen v grows downward, so counter-clockwise is -v
        ey = np.array([-s, -c])
        return np.stack([ex, -ey if self.mirror else ey])

    def world_to_pixel(self, xy: np.ndarray | Sequence[float]) -> np.ndarray:
        """World ``(x, y)`` metres, shape (2,) or (N, 2) → pixels ``(u, v)`` of the same shape."""
        pts = _as_xy(xy, "world point")
        return (np.asarray(self.origin_px) + self.scale_px_per_m * pts[..., :2] @ self._axes())

    def pixel_to_world(self, uv: np.ndarray | Sequence[float]) -> np.ndarray:
        """Pixels ``(u, v)``, shape (2,) or (N, 2) → world ``(x, y)`` metres of the same shape."""
        pts = _as_xy(uv, "pixel")
        return (pts - np.asarray(self.origin_px)) @ self._axes().T / self.scale_px_per_m

    def world_extent(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` in metres of the image's corners, for plot ranges."""
        w, h = self.image_size
        corners = self.pixel_to_world(np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64))
        return (float(corners[:, 0].min()), float(corners[:, 0].max()),
                float(corners[:, 1].min()), float(corners[:, 1].max()))

    def to_dict(self) -> dict[str, object]:
        """JSON-ready (angles in degrees, as in files)."""
        return {"image_size": list(self.image_size), "scale_px_per_m": self.scale_px_per_m,
                "origin_px": list(self.origin_px), "rotation_deg": math.degrees(self.rotation_rad),
                "mirror": self.mirror}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> FloorPlan:
        known = {"image_size", "scale_px_per_m", "origin_px", "rotation_deg", "mirror"}
        unknown = set(data) - known
        if unknown:
            raise UserInputError(f"floor plan: unknown field(s) {', '.join(sorted(unknown))}")
        try:
            size = data["image_size"]
            origin = data.get("origin_px", (0.0, 0.0))
            return cls((int(size[0]), int(size[1])), float(data["scale_px_per_m"]),  # type: ignore[index,arg-type]
                       (float(origin[0]), float(origin[1])),  # type: ignore[index]
                       math.radians(float(data.get("rotation_deg", 0.0))),  # type: ignore[arg-type]
                       bool(data.get("mirror", False)))
        except (KeyError, TypeError, ValueError, IndexError) as error:
            raise UserInputError(f"floor plan: bad or missing field ({error})") from None


def axis_rotation(origin_px: Sequence[float], x_axis_px: Sequence[float]) -> float:
    """On-screen angle (radians, counter-clockwise) of the direction origin → ``x_axis_px``."""
    o = np.asarray(origin_px, dtype=np.float64)
    p = np.asarray(x_axis_px, dtype=np.float64)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(p))):
        raise UserInputError("axis points must be finite pixel positions")
    d = p - o
    if float(np.hypot(*d)) < 1.0:
        raise UserInputError("the +X axis point is on the origin: click a point away from it")
    return math.atan2(-d[1], d[0])


def _as_xy(points: np.ndarray | Sequence[float], what: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[-1:] not in ((2,), (3,)) or pts.ndim > 2:
        raise UserInputError(f"{what} must have shape (2,) or (N, 2), got {pts.shape}")
    pts = pts[..., :2]
    if not np.all(np.isfinite(pts)):
        raise UserInputError(f"{what} coordinates must be finite")
    return pts
