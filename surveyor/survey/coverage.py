"""Coverage of a survey: each grid point × heading is missing, poor or good.

Pure data in, data out: the plan and a list of capture summaries (point label, heading, the
quality verdict and reasons, the capture id) in capture order give a :class:`CoverageReport`.
The most recent capture of a target decides its state (a retake replaces the shot before it).
A capture is *poor* when its verdict is in ``poor_verdicts`` (default: ``fail``; a warning is
advice at the shutter, not a reason to go back). ``complete`` is the fraction of targets with a
good capture, so a survey is complete only when nothing is missing or poor.

:meth:`CoverageReport.to_json` writes the ``surveyor coverage --json`` object of
``protocols/cli-json.md``.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from numbers import Integral, Real

from surveyor.errors import UserInputError
from surveyor.survey.plan import HEADINGS, GridPlan, GridPoint
from surveyor.survey.quality import Verdict
from surveyor.survey.walk import Target

#: Verdict by its value (``Verdict(value)`` without the enum machinery, once per capture).
_VERDICT_OF: dict[str, Verdict] = {v.value: v for v in Verdict}
_VERDICTS = tuple(Verdict)


class CellState(StrEnum):
    """State of one grid point × heading."""

    MISSING = "missing"
    POOR = "poor"
    GOOD = "good"


@dataclass(frozen=True)
class CaptureSummary:
    """What coverage needs of one capture.

    Attributes
    ----------
    point:
        Grid point label (``None``: not taken at a grid point, e.g. a query).
    heading:
        1…8 (``None`` when off-heading).
    verdict:
        Quality verdict at the shutter.
    reasons:
        Short reasons from the quality report (``"blurred"``, ``"heading off"``, …).
    capture_id:
        The project file's capture id, if stored.
    """

    point: str | None
    heading: int | None
    verdict: Verdict = Verdict.PASS
    reasons: tuple[str, ...] = ()
    capture_id: int | None = None

    @classmethod
    def from_quality(cls, point: str | None, heading: int | None, quality: Mapping[str, object] | None,
                     capture_id: int | None = None) -> CaptureSummary:
        """From a stored quality dict (:meth:`~surveyor.survey.quality.QualityReport.to_dict`).

        A capture stored without quality data counts as passed (e.g. imported references).
        """
        quality = quality or {}
        verdict = _VERDICT_OF.get(str(quality.get("verdict", Verdict.PASS)))
        if verdict is None:
            raise UserInputError(f"capture {capture_id}: unknown quality verdict "
                                 f"{quality.get('verdict')!r}")
        raw = quality.get("reasons") or ()
        reasons = tuple(str(r) for r in raw) if isinstance(raw, list | tuple) else (str(raw),)
        return cls(point, heading, verdict, reasons, capture_id)


@dataclass(frozen=True)
class Cell:
    """Coverage of one target: its state and the deciding capture (if any)."""

    target: Target
    state: CellState
    capture: CaptureSummary | None = None
    attempts: int = 0

    @property
    def reasons(self) -> tuple[str, ...]:
        return () if self.capture is None else self.capture.reasons


@dataclass(frozen=True)
class CoverageReport:
    """Coverage of a plan.

    Attributes
    ----------
    cells:
        Every target in plan order (point by point, headings 1…8).
    unplanned:
        Captures whose point/heading is not in the plan (still stored, not counted).
    headings:
        Headings per point (8).
    """

    cells: tuple[Cell, ...]
    unplanned: tuple[CaptureSummary, ...] = ()
    headings: tuple[int, ...] = HEADINGS
    _by_target: dict[Target, Cell] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._by_target.update({c.target: c for c in self.cells})

    @property
    def points(self) -> list[str]:
        return list(dict.fromkeys(c.target.label for c in self.cells))

    def cell(self, label: str, heading: int) -> Cell:
        try:
            return self._by_target[Target(label, heading)]
        except KeyError:
            raise UserInputError(f"{label!r} heading {heading} is not in the plan") from None

    def count(self, state: CellState) -> int:
        return sum(c.state == state for c in self.cells)

    @property
    def complete(self) -> float:
        """Fraction of targets with a good capture, 0…1 (1.0 for an empty plan: nothing to do)."""
        return self.count(CellState.GOOD) / len(self.cells) if self.cells else 1.0

    @property
    def captured(self) -> float:
        """Fraction of targets with any capture (good or poor), 0…1."""
        return 1.0 - self.count(CellState.MISSING) / len(self.cells) if self.cells else 1.0

    @property
    def missing(self) -> list[Target]:
        return [c.target for c in self.cells if c.state == CellState.MISSING]

    @property
    def poor(self) -> list[Cell]:
        return [c for c in self.cells if c.state == CellState.POOR]

    @property
    def done(self) -> set[Target]:
        """Targets that need no more shots (good), for :meth:`WalkOrder.next_target`."""
        return {c.target for c in self.cells if c.state == CellState.GOOD}

    def rose(self, label: str) -> tuple[CellState, ...]:
        """The point's states for headings 1…8, for the 8-sector rose on the plan."""
        return tuple(self.cell(label, h).state for h in self.headings)

    def point_state(self, label: str) -> CellState:
        """Worst state of the point's headings (missing < poor < good)."""
        states = self.rose(label)
        for state in (CellState.MISSING, CellState.POOR):
            if state in states:
                return state
        return CellState.GOOD

    def summary(self) -> str:
        """One line for a status bar."""
        n = len(self.cells)
        return (f"{self.count(CellState.GOOD)}/{n} good ({100 * self.complete:.0f} %), "
                f"{self.count(CellState.POOR)} poor, {self.count(CellState.MISSING)} missing")

    def to_json(self, localizability: Mapping[str, object] | None = None) -> dict[str, object]:
        """The ``surveyor coverage --json`` object (protocols/cli-json.md) plus extra fields.

        ``localizability`` is the ``{"mean_3d", "p90_3d"}`` summary of a leave-one-out run, or
        ``None`` when none was run. Poor captures without a stored id list ``point`` and
        ``heading`` so they can still be found.
        """
        def value(v: object) -> object:
            """JSON-safe: NaN/inf become null, numpy numbers plain Python ones."""
            if isinstance(v, bool | str) or v is None:
                return v
            if isinstance(v, Integral):
                return int(v)
            if isinstance(v, Real):
                return float(v) if math.isfinite(v) else None
            return v

        return {
            "points": len(self.points),
            "headings": len(self.headings),
            "complete": self.complete,
            "missing": [{"point": t.label, "heading": t.heading} for t in self.missing],
            "poor": [{"capture": c.capture.capture_id if c.capture else None, "point": c.target.label,
                      "heading": c.target.heading, "reasons": list(c.reasons)} for c in self.poor],
            "localizability": None if localizability is None else {
                k: value(v) for k, v in localizability.items()},
            "good": self.count(CellState.GOOD),
            "captured": self.captured,
            "unplanned": [{"capture": u.capture_id, "point": u.point, "heading": u.heading}
                          for u in self.unplanned],
        }


def compute_coverage(plan: GridPlan | Iterable[GridPoint], captures: Iterable[CaptureSummary],
                     headings: Sequence[int] = HEADINGS,
                     poor_verdicts: Collection[Verdict] = (Verdict.FAIL,)) -> CoverageReport:
    """Coverage of ``plan`` by ``captures`` (in capture order; the last one of a target decides).

    Parameters
    ----------
    plan:
        The grid points.
    captures:
        Capture summaries, oldest first.
    headings:
        Headings expected at every point.
    poor_verdicts:
        Verdicts that make a capture poor (add ``Verdict.WARN`` for a strict survey).

    Raises
    ------
    UserInputError
        A capture has a heading outside 1…8 or an unknown verdict.
    """
    labels = [p.label for p in plan]
    if len(set(labels)) != len(labels):
        raise UserInputError("coverage needs unique grid point labels")
    # Plain (label, heading) tuples as keys: they hash and compare as Target does, at a tenth of
    # the cost (20,000 captures and cells at building scale).
    cell_targets = [((label, h), Target(label, h)) for label in labels for h in headings]
    planned = {key for key, _ in cell_targets}
    latest: dict[tuple, CaptureSummary] = {}
    attempts: dict[tuple, int] = {}
    unplanned: list[CaptureSummary] = []
    for capture in captures:
        if capture.heading is not None and capture.heading not in HEADINGS:
            raise UserInputError(f"capture {capture.capture_id}: heading must be 1…8, got {capture.heading}")
        if capture.verdict not in _VERDICTS:
            raise UserInputError(f"capture {capture.capture_id}: unknown quality verdict {capture.verdict!r}")
        key = (capture.point, capture.heading)
        if capture.point is None or capture.heading is None or key not in planned:
            unplanned.append(capture)
            continue
        latest[key] = capture
        attempts[key] = attempts.get(key, 0) + 1
    state_of: dict[object, CellState] = {}  # verdict -> state, decided once per distinct verdict
    cells = []
    for key, target in cell_targets:
        deciding = latest.get(key)
        if deciding is None:
            state = CellState.MISSING
        elif deciding.verdict in state_of:
            state = state_of[deciding.verdict]
        else:
            state = CellState.POOR if Verdict(deciding.verdict) in poor_verdicts else CellState.GOOD
            state_of[deciding.verdict] = state
        cells.append(Cell(target, state, deciding, attempts.get(key, 0)))
    return CoverageReport(tuple(cells), tuple(unplanned), tuple(headings))
