"""Camera position from handheld laser rangefinder readings against a floor's reference planes.

Each floor has reference planes: walls perpendicular to X or Y at a known coordinate, and the
floor (perpendicular to Z). The operator points the rangefinder along a world axis at a plane:

    camera coordinate = plane coordinate − s · (distance + offset)

with ``s = +1`` when the laser points along +axis and ``−1`` along −axis (a downward reading to
the floor has ``s = −1``, so height = floor + distance + offset). ``offset`` is the distance
along the beam from the rangefinder's measuring edge back to the camera centre (mount geometry;
negative when the camera centre is in front of the edge).

Two walls and the floor give (x, y, z). Several readings on one axis are combined by
inverse-variance weighting and checked against each other. Each reading has the instrument's
accuracy ``±(1.5 mm + d · 5·10⁻⁵)`` (paper §3.1), used as its standard deviation. An axis with no
reading falls back to the planned coordinate (and says so). A reading that contradicts the plan
by more than :attr:`RangefinderSetup.plan_tolerance_m` is flagged: the usual causes are the wrong
wall, a person or a door in the beam, or the point set up in the wrong place.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from surveyor.errors import UserInputError
from surveyor.survey.quality import Check, Verdict

#: The longest distance a handheld rangefinder measures (m); a longer typed one is a unit slip.
MAX_TYPED_DISTANCE_M = 250.0
_TYPED_DISTANCE = re.compile(r"^\s*([+-]?\d+(?:[.,]\d*)?|[+-]?[.,]\d+)\s*(mm|cm|m|ft|')?\s*$", re.IGNORECASE)
_METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "ft": 0.3048, "'": 0.3048}


def parse_distance_m(text: str, default_unit: str = "m") -> float:
    """A typed distance in metres: ``"3.217"``, ``"3,217 m"``, ``"3217mm"``, ``"321.7 cm"``.

    A number without a unit is in ``default_unit`` (the display unit). Raises
    :class:`UserInputError` for text that is not a distance or a distance no rangefinder measures.
    """
    match = _TYPED_DISTANCE.match(text)
    unit = (match.group(2) if match else None) or default_unit
    if not match or unit.lower() not in _METRES_PER_UNIT:
        raise UserInputError(f"{text.strip()!r} is not a distance (e.g. 3.217, 3217 mm, 3.217 m)")
    value = float(match.group(1).replace(",", ".")) * _METRES_PER_UNIT[unit.lower()]
    if not 0.0 < value <= MAX_TYPED_DISTANCE_M:
        raise UserInputError(
            f"{text.strip()!r} is {value:.3f} m: a rangefinder reading is between 0 and "
            f"{MAX_TYPED_DISTANCE_M:.0f} m (wrong unit?)"
        )
    return value


AXES: tuple[str, ...] = ("x", "y", "z")
DIRECTIONS: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")
ACCURACY_BASE_M = 1.5e-3
ACCURACY_PER_M = 5e-5


def rangefinder_accuracy_m(distance_m: float | np.ndarray) -> float | np.ndarray:
    """The instrument accuracy ``1.5 mm + d · 5·10⁻⁵`` (metres) at distance ``d`` (metres)."""
    return ACCURACY_BASE_M + ACCURACY_PER_M * np.abs(distance_m)


@dataclass(frozen=True)
class ReferencePlane:
    """A plane perpendicular to a world axis at a known coordinate (a wall, or the floor).

    Attributes
    ----------
    name:
        Unique on the floor, e.g. ``"north wall"``, ``"floor"``.
    axis:
        ``"x"`` or ``"y"`` (walls) or ``"z"`` (floor / ceiling).
    coordinate_m:
        The plane's coordinate on ``axis``, metres.
    extent_m:
        For a wall, the ``(min, max)`` of the other floor coordinate along which it stands (a
        wall perpendicular to X spans a range of Y), or ``None`` for "everywhere". Suggestions
        only offer walls whose extent covers the point, so an L-shaped floor works.
    """

    name: str
    axis: str
    coordinate_m: float
    extent_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not str(self.name).strip():
            raise UserInputError("a reference plane needs a name")
        if self.axis not in AXES:
            raise UserInputError(f"plane {self.name!r}: axis must be x, y or z, got {self.axis!r}")
        if not isinstance(self.coordinate_m, int | float) or not math.isfinite(self.coordinate_m):
            raise UserInputError(f"plane {self.name!r}: coordinate must be a finite number of metres")
        if self.extent_m is not None:
            lo, hi = (float(v) for v in self.extent_m)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise UserInputError(f"plane {self.name!r}: extent must be finite (min, max) with min < max")
            object.__setattr__(self, "extent_m", (lo, hi))

    def covers(self, point_xyz: Sequence[float]) -> bool:
        """Whether a beam from ``point_xyz`` along this plane's axis can hit it (inside its extent)."""
        if self.extent_m is None or self.axis == "z":
            return True
        other = float(point_xyz[1] if self.axis == "x" else point_xyz[0])
        return self.extent_m[0] <= other <= self.extent_m[1]


@dataclass(frozen=True)
class RangefinderSetup:
    """How the rangefinder sits relative to the camera, and the tolerances of the checks.

    Attributes
    ----------
    horizontal_offset_m:
        Beam-direction distance from the measuring edge back to the camera centre for wall
        readings (m).
    vertical_offset_m:
        The same for readings to the floor or ceiling (m): camera centre above the edge for a
        downward reading.
    max_range_m:
        Readings beyond this are rejected (the paper's instrument: 50 m).
    plan_tolerance_m:
        A coordinate farther than this from the planned one is flagged as contradicting the plan.
    consistency_tolerance_m:
        Two readings of one axis that disagree by more than this are flagged.
    """

    horizontal_offset_m: float = 0.0
    vertical_offset_m: float = 0.0
    max_range_m: float = 50.0
    plan_tolerance_m: float = 0.25
    consistency_tolerance_m: float = 0.03

    def __post_init__(self) -> None:
        for name in ("horizontal_offset_m", "vertical_offset_m", "max_range_m", "plan_tolerance_m",
                     "consistency_tolerance_m"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise UserInputError(f"rangefinder setup: {name} must be finite, got {value}")
        if self.max_range_m <= 0 or self.plan_tolerance_m <= 0 or self.consistency_tolerance_m <= 0:
            raise UserInputError("rangefinder setup: range and tolerances must be positive")

    def offset_for(self, axis: str) -> float:
        return self.vertical_offset_m if axis == "z" else self.horizontal_offset_m


class FloorReferences:
    """The reference planes of one floor, by name.

    Parameters
    ----------
    planes:
        Walls and floor; names must be unique. Without a ``z`` plane, a floor plane named
        ``"floor"`` at ``floor_z_m`` is added.
    floor_z_m:
        Height of the floor datum (m) for the default floor plane.
    """

    def __init__(self, planes: Iterable[ReferencePlane] = (), floor_z_m: float = 0.0) -> None:
        planes = list(planes)
        if not any(p.axis == "z" for p in planes):
            planes.append(ReferencePlane("floor", "z", float(floor_z_m)))
        self.planes: dict[str, ReferencePlane] = {}
        for plane in planes:
            if plane.name in self.planes:
                raise UserInputError(f"duplicate reference plane name {plane.name!r}")
            self.planes[plane.name] = plane

    def __getitem__(self, name: str) -> ReferencePlane:
        try:
            return self.planes[name]
        except KeyError:
            known = ", ".join(sorted(self.planes)) or "none"
            raise UserInputError(f"no reference plane called {name!r} (known: {known})") from None

    def on_axis(self, axis: str) -> list[ReferencePlane]:
        return [p for p in self.planes.values() if p.axis == axis]

    def to_dict(self) -> dict[str, object]:
        return {"planes": [{"name": p.name, "axis": p.axis, "coordinate_m": p.coordinate_m,
                            "extent_m": None if p.extent_m is None else list(p.extent_m)}
                           for p in self.planes.values()]}

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> FloorReferences:
        try:
            planes = [ReferencePlane(str(p["name"]), str(p["axis"]), float(p["coordinate_m"]),
                                     None if p.get("extent_m") is None else tuple(p["extent_m"]))
                      for p in data["planes"]]  # type: ignore[attr-defined]
        except (KeyError, TypeError, ValueError) as error:
            raise UserInputError(f"reference planes: bad or missing field ({error})") from None
        return cls(planes)


@dataclass(frozen=True)
class RangeReading:
    """One distance measured along a world axis to a named reference plane.

    Attributes
    ----------
    plane:
        Name of the plane hit.
    direction:
        Where the laser points: ``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``, ``"-z"`` (down) or ``"+z"``.
    distance_m:
        The displayed distance, metres.
    timestamp:
        Host clock (s) when it was read, or ``None`` for a typed-in value.
    offset_m:
        Overrides the setup's offset for this reading (m).
    """

    plane: str
    direction: str
    distance_m: float
    timestamp: float | None = None
    offset_m: float | None = None

    @property
    def axis(self) -> str:
        return self.direction[1]

    @property
    def sign(self) -> int:
        return 1 if self.direction[0] == "+" else -1

    def to_dict(self) -> dict[str, object]:
        return {"plane": self.plane, "direction": self.direction, "distance_m": self.distance_m,
                "timestamp": self.timestamp, "offset_m": self.offset_m}

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> RangeReading:
        try:
            return cls(str(data["plane"]), str(data["direction"]), float(data["distance_m"]),  # type: ignore[arg-type]
                       None if data.get("timestamp") is None else float(data["timestamp"]),  # type: ignore[arg-type]
                       None if data.get("offset_m") is None else float(data["offset_m"]))  # type: ignore[arg-type]
        except (KeyError, TypeError, ValueError) as error:
            raise UserInputError(f"rangefinder reading: bad or missing field ({error})") from None


@dataclass(frozen=True)
class AxisFix:
    """One coordinate from one reading: value and standard deviation (m)."""

    axis: str
    value_m: float
    sigma_m: float
    reading: RangeReading


def validate_reading(reading: RangeReading, references: FloorReferences,
                     setup: RangefinderSetup) -> ReferencePlane:
    """The plane ``reading`` refers to, or :class:`UserInputError` saying what is wrong with it."""
    if reading.direction not in DIRECTIONS:
        raise UserInputError(f"reading to {reading.plane!r}: direction must be one of "
                             f"{', '.join(DIRECTIONS)}, got {reading.direction!r}")
    plane = references[reading.plane]
    if plane.axis != reading.axis:
        raise UserInputError(f"reading along {reading.direction} cannot hit {plane.name!r}, which is "
                             f"perpendicular to {plane.axis.upper()}")
    d = reading.distance_m
    if not isinstance(d, int | float) or not math.isfinite(d):
        raise UserInputError(f"reading to {plane.name!r} is not a number ({d!r})")
    if d <= 0.0:
        raise UserInputError(f"reading to {plane.name!r} must be a positive distance, got {d} m")
    if d > setup.max_range_m:
        raise UserInputError(f"reading to {plane.name!r} of {d} m is beyond the rangefinder's "
                             f"{setup.max_range_m:g} m range")
    if reading.offset_m is not None and not math.isfinite(reading.offset_m):
        raise UserInputError(f"reading to {plane.name!r}: offset must be finite")
    return plane


def coordinate_from_reading(reading: RangeReading, references: FloorReferences,
                            setup: RangefinderSetup | None = None) -> AxisFix:
    """The camera-centre coordinate one reading gives (validated; see the module docstring)."""
    setup = setup or RangefinderSetup()
    plane = validate_reading(reading, references, setup)
    offset = setup.offset_for(plane.axis) if reading.offset_m is None else reading.offset_m
    value = plane.coordinate_m - reading.sign * (reading.distance_m + offset)
    return AxisFix(plane.axis, value, float(rangefinder_accuracy_m(reading.distance_m)), reading)


def expected_distance_m(point_xyz: Sequence[float], plane: ReferencePlane, direction: str,
                        setup: RangefinderSetup | None = None) -> float:
    """The distance the rangefinder should show from ``point_xyz`` (m) along ``direction`` to ``plane``.

    Negative when the plane is behind the beam (point the other way).
    """
    setup = setup or RangefinderSetup()
    if direction not in DIRECTIONS or direction[1] != plane.axis:
        raise UserInputError(f"direction {direction!r} does not reach plane {plane.name!r}")
    sign = 1 if direction[0] == "+" else -1
    coordinate = float(point_xyz[AXES.index(plane.axis)])
    return sign * (plane.coordinate_m - coordinate) - setup.offset_for(plane.axis)


def suggested_readings(point_xyz: Sequence[float], references: FloorReferences,
                       setup: RangefinderSetup | None = None) -> list[tuple[ReferencePlane, str, float]]:
    """For each axis, the nearest plane in front that covers the point: ``(plane, direction, distance m)``.

    What the Capture tab tells the operator to measure at a planned point (short beams are the
    most accurate and least likely to be blocked).
    """
    setup = setup or RangefinderSetup()
    out = []
    for axis in AXES:
        directions = [f"+{axis}", f"-{axis}"]
        if axis == "z" and any(p.coordinate_m < point_xyz[2] for p in references.on_axis("z")):
            directions = ["-z"]  # height is measured down to the floor when there is one below
        options = [(plane, direction, expected_distance_m(point_xyz, plane, direction, setup))
                   for plane in references.on_axis(axis) if plane.covers(point_xyz)
                   for direction in directions]
        in_front = [o for o in options if o[2] > 0]
        if in_front:
            out.append(min(in_front, key=lambda o: o[2]))
    return out


@dataclass(frozen=True)
class PositionFix:
    """The camera centre from the readings of one shot.

    Attributes
    ----------
    position:
        ``(3,)`` metres.
    sigma_m:
        ``(3,)`` standard deviation per axis, metres (0 for an axis taken from the plan).
    sources:
        Per axis: ``"rangefinder"`` or ``"planned"``.
    planned:
        ``(3,)`` planned position, or ``None``.
    issues:
        Readable problems: contradictions with the plan, readings that disagree.
    fixes:
        The per-reading coordinates that went into it.
    """

    position: np.ndarray
    sigma_m: np.ndarray
    sources: tuple[str, str, str]
    planned: np.ndarray | None
    issues: tuple[str, ...]
    fixes: tuple[AxisFix, ...]

    @property
    def deviation_m(self) -> np.ndarray | None:
        """Measured minus planned position, ``(3,)`` metres (``None`` without a plan)."""
        return None if self.planned is None else self.position - self.planned

    @property
    def horizontal_deviation_m(self) -> float:
        d = self.deviation_m
        return math.nan if d is None else float(math.hypot(d[0], d[1]))

    @property
    def uncertainty_m(self) -> float:
        """Length of the per-axis standard deviations, metres."""
        return float(np.linalg.norm(self.sigma_m))

    @property
    def fully_measured(self) -> bool:
        return all(s == "rangefinder" for s in self.sources)

    def check(self) -> Check:
        """A shutter check: fails when a reading contradicts the plan or the readings disagree."""
        missing = [a for a, s in zip(AXES, self.sources, strict=True) if s != "rangefinder"]
        if self.issues:
            return Check("readings", Verdict.FAIL, float(len(self.issues)), "issues",
                         "readings contradict", "; ".join(self.issues))
        if missing:
            return Check("readings", Verdict.WARN, float(len(missing)), "axes", "not measured",
                         f"{', '.join(missing)} taken from the plan (no rangefinder reading)")
        return Check("readings", Verdict.PASS, 0.0, "issues", "",
                     f"position measured (uncertainty {1000 * self.uncertainty_m:.1f} mm, 1 σ)")

    def to_dict(self) -> dict[str, object]:
        """JSON-ready, for the capture's ``rangefinder`` field."""
        return {"position": self.position.tolist(), "sigma_m": self.sigma_m.tolist(),
                "sources": list(self.sources),
                "planned": None if self.planned is None else self.planned.tolist(),
                "issues": list(self.issues), "readings": [f.reading.to_dict() for f in self.fixes]}


def position_from_readings(readings: Iterable[RangeReading], references: FloorReferences,
                           setup: RangefinderSetup | None = None,
                           planned: Sequence[float] | np.ndarray | None = None) -> PositionFix:
    """Combine the readings of one shot into the camera centre.

    Parameters
    ----------
    readings:
        Any number per axis (typically one wall along X, one along Y, one down to the floor).
    references:
        The floor's planes.
    setup:
        Mount offsets and tolerances.
    planned:
        ``(3,)`` planned camera centre (m): fills unmeasured axes and is checked against.

    Raises
    ------
    UserInputError
        A reading is NaN, non-positive, beyond range, to an unknown plane or along the wrong axis;
        or an axis has no reading and there is no plan to fall back on.
    """
    setup = setup or RangefinderSetup()
    fixes = tuple(coordinate_from_reading(r, references, setup) for r in readings)
    plan = None
    if planned is not None:
        plan = np.asarray(planned, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(plan)):
            raise UserInputError("planned position must be finite")
    position = np.zeros(3)
    sigma = np.zeros(3)
    sources: list[str] = []
    issues: list[str] = []
    for k, axis in enumerate(AXES):
        on_axis = [f for f in fixes if f.axis == axis]
        if not on_axis:
            if plan is None:
                raise UserInputError(f"no reading gives {axis} and there is no planned point to use")
            position[k] = plan[k]
            sources.append("planned")
            continue
        values = np.array([f.value_m for f in on_axis])
        weights = 1.0 / np.array([f.sigma_m for f in on_axis]) ** 2
        position[k] = float(np.sum(weights * values) / np.sum(weights))
        sigma[k] = float(1.0 / math.sqrt(np.sum(weights)))
        sources.append("rangefinder")
        if values.max() - values.min() > setup.consistency_tolerance_m:
            names = " and ".join(repr(f.reading.plane) for f in on_axis)
            issues.append(f"readings to {names} disagree on {axis} by "
                          f"{100 * (values.max() - values.min()):.1f} cm")
        if plan is not None:
            for f in on_axis:
                off = f.value_m - plan[k]
                if abs(off) > setup.plan_tolerance_m:
                    issues.append(f"reading to {f.reading.plane!r} puts {axis} {100 * off:+.0f} cm from the "
                                  f"plan: wrong plane, something in the beam, or wrong point?")
    for f in fixes:
        plane = references[f.reading.plane]
        if plane.extent_m is not None and not plane.covers(position.tolist()):
            lo, hi = plane.extent_m
            issues.append(f"{plane.name!r} does not reach this point (it spans {lo:g}…{hi:g} m): "
                          f"did the beam hit another wall?")
    return PositionFix(position, sigma, (sources[0], sources[1], sources[2]), plan, tuple(issues), fixes)
