"""Coverage of one floor (``surveyor coverage``, the Coverage and Capture tabs, the report).

Coverage counts the reference captures *of the floor* (and those stored without a floor) against
that floor's plan; the CLI and the GUI both call :func:`floor_coverage`, so they agree per floor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from db import Survey
from surveyor.errors import UserInputError
from surveyor.progress import Progress
from surveyor.survey.coverage import CaptureSummary, CoverageReport, compute_coverage
from surveyor.survey.localizability import LocalizabilityReport
from surveyor.survey.plan import GridPlan, GridPoint
from surveyor.workflows.distributed import ClusterOptions
from surveyor.workflows.localizability import check_localizability, enough_references
from surveyor.workflows.settings import solver_params


def floor_id_named(survey: Survey, name: str | int | None) -> int:
    """The floor called ``name`` (``FLOOR`` or ``SITE/FLOOR``, or an id); ``None``: the first floor."""
    if name is None:
        return survey.default_floor_id()
    floors = survey.floors()
    for floor in floors:
        if name == floor["id"] or name in (floor["name"], f"{floor['site']}/{floor['name']}"):
            return int(floor["id"])
    known = ", ".join(f"{f['site']}/{f['name']}" for f in floors)
    raise UserInputError(f"no floor {name!r} in {survey.path} (floors: {known})")


def grid_plan(survey: Survey, floor_id: int) -> GridPlan:
    """The floor's planned points as a :class:`GridPlan` (each point checked)."""
    points = survey.grid_points(floor_id)
    return GridPlan(GridPoint(p.label, float(p.planned[0]), float(p.planned[1]), float(p.planned[2]), p.kind)
                    for p in points)


@dataclass(frozen=True)
class FloorCoverage:
    """Coverage of one floor.

    Attributes
    ----------
    floor_id:
        The floor.
    plan:
        Its grid plan.
    report:
        Missing / poor / good per point and heading.
    """

    floor_id: int
    plan: GridPlan
    report: CoverageReport

    @property
    def points(self) -> list[GridPoint]:
        return list(self.plan.points)


def capture_summaries(survey: Survey, floor_id: int) -> list[CaptureSummary]:
    """What coverage needs of the floor's reference captures (oldest first)."""
    return [CaptureSummary.from_quality(label, heading, quality, capture_id)
            for capture_id, label, heading, quality in survey.coverage_rows(floor_id)]


def floor_coverage(survey: Survey, floor: str | int | None = None) -> FloorCoverage:
    """Coverage of ``floor`` (name, ``SITE/FLOOR``, id; default the first floor). Cheap: no images
    are read."""
    floor_id = floor_id_named(survey, floor)
    plan = grid_plan(survey, floor_id)
    return FloorCoverage(floor_id, plan, compute_coverage(plan, capture_summaries(survey, floor_id)))


@dataclass(frozen=True)
class CoverageCheck:
    """Coverage of a floor plus, when it was run, the leave-one-out localizability check.

    ``note`` says why the check was skipped (``""`` when it ran or was not asked for).
    """

    coverage: FloorCoverage
    localizability: LocalizabilityReport | None
    leave_out: str
    note: str = ""

    def to_json(self) -> dict[str, object]:
        """The ``surveyor coverage --json`` object (protocols/cli-json.md)."""
        loo = self.localizability
        data = self.coverage.report.to_json(None if loo is None else loo.coverage_summary())
        if self.note:
            data["note"] = self.note
        return data

    def record(self, survey: Survey) -> int | None:
        """Store the check as a ``coverage`` run (not on a read-only survey)."""
        if survey.readonly:
            return None
        return survey.add_run("coverage", {"leave_out": self.leave_out, "floor_id": self.coverage.floor_id},
                              summary=self.to_json())


def coverage_check(survey: Survey, floor: str | int | None = None, *, localizability: bool = True,
                   leave_out: str = "point", progress: Progress | None = None,
                   cluster: ClusterOptions | None = None, **overrides: Any) -> CoverageCheck:
    """:func:`floor_coverage`, then (``localizability``) the leave-one-out check of the floor's
    references with the survey's stored settings plus ``overrides``, when there are enough
    (``cluster``: on Dask, :mod:`surveyor.workflows.distributed`)."""
    coverage = floor_coverage(survey, floor)
    if not localizability:
        return CoverageCheck(coverage, None, leave_out)
    params = solver_params(survey, **overrides)
    if not enough_references(survey, params, coverage.floor_id):
        return CoverageCheck(coverage, None, leave_out, "localizability skipped: too few references")
    run = check_localizability(survey, params=params, floor_id=coverage.floor_id, leave_out=leave_out,
                               progress=progress, cluster=cluster)
    return CoverageCheck(coverage, run.report, leave_out)
