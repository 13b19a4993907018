"""Floor from the barometer: restrict a query's retrieval to the floor its pressure says.

The survey's pressure-to-floor table (:class:`~surveyor.survey.barometer.FloorTable`) is
calibrated from the ``"pressure"`` samples (hPa) stored with the reference captures. A query
with a pressure reading is then localized against the references of its candidate floors only:
the other floors' references go into the solver's ``exclude`` (the same mechanism as the
leave-one-out check). Floors without any pressure reading in the survey are never excluded.

**The query phone's offset.** Another phone's barometer is off by ±0.5…1 hPa (one or two
floors), and the weather has moved since the survey. So absolute pressure is never compared
with the table as it is. :class:`BarometerSettings` ``offset_hpa``:

* ``None`` (default) — **estimated from the session**: every query is first localized from its
  images alone; each confident answer implies an offset (its pressure minus the table's
  pressure of the floor the images chose, at its time); a vote over the session's queries near
  in time (:func:`~surveyor.survey.barometer.session_offsets`) picks the offset most agree on.
  It needs a few confident queries (``min_support``); until then the barometer is reported as
  not calibrated and the images' answer stands. Queries whose first answer used another
  floor's references are localized again on the barometer's floors.
* a number — **given**: the query phone minus the survey phone, e.g. ``0`` for the survey phone
  itself (leave-one-out, a spot check right after the survey). Retrieval is restricted at once
  (one pass). Outside the survey's time span the table's drift is unknown and the uncertainty
  grows, so the candidates widen: a given offset is for the survey's day.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any

from db import Capture, Survey
from surveyor.geometry.pipeline import LocalizationResult
from surveyor.sim.floors import MultiFloorBuilding
from surveyor.sim.world import VirtualCapture, VirtualQuery
from surveyor.survey.barometer import (
    FloorEstimate,
    FloorTable,
    PressureObservation,
    session_offsets,
    window_pressure,
)
from surveyor.workflows.virtual import add_virtual_captures

Results = dict[str, LocalizationResult]
"""One localization's results by method."""
LocalizeBatch = Callable[[Sequence[tuple[int, Collection[object] | None]]], list[Results]]
"""``[(query index, reference ids to exclude or None), …] → each job's results by method, in order``:
one call per pass, so a cluster can run a pass's localizations at once."""
Outcome = tuple[Results, "FloorDecision"]


@dataclass(frozen=True)
class BarometerSettings:
    """How query pressure restricts retrieval (see the module docstring).

    ``query_sigma_hpa``: a query reading's uncertainty (noise and a hand-held height ±0.3 m);
    ``z_max``: candidates are the floors within this many σ; ``min_quality``: visual answers
    at least this sure vote on the session offset; ``tau_s``: time scale of that vote.
    """

    offset_hpa: float | None = None
    query_sigma_hpa: float = 0.05
    z_max: float = 3.0
    min_quality: float = 0.5
    min_support: float = 3.0
    tau_s: float = 1200.0


@dataclass
class FloorDecision:
    """What the barometer and the images said about one query's floor.

    ``status``: ``"single floor"`` (nothing to decide), ``"no barometer"`` (the query has no
    reading), ``"no table"`` (the survey has none), ``"not calibrated"`` (the session offset is
    not known yet), ``"outside"`` (the reading fits no surveyed floor: not restricted),
    ``"agrees"``, ``"disagrees"`` (the images alone chose another floor: restricted to the
    barometer's) or ``"restricted"`` (given offset: restricted at once, the images' own choice
    not computed).
    """

    status: str
    pressure_hpa: float | None = None
    barometer: tuple[str, ...] = ()
    visual: str | None = None
    floor: str | None = None
    offset_hpa: float | None = None
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        def num(v: float | None) -> float | None:
            return None if v is None or not math.isfinite(v) else round(float(v), 4)

        return {"floor": self.floor, "status": self.status, "pressure_hpa": num(self.pressure_hpa),
                "barometer_floors": list(self.barometer), "visual_floor": self.visual,
                "offset_hpa": num(self.offset_hpa), "note": self.note}


def stored_pressure(survey: Survey, capture_id: int) -> tuple[float, float] | None:
    """A capture's barometer reading ``(time s, hPa)``: the median of its stored ``"pressure"``
    samples' window; ``None`` when it has none or none is plausible."""
    samples = survey.sensor_samples(capture_id=capture_id, sensor="pressure")
    if not samples:
        return None
    try:
        t, hpa, _ = window_pressure([s.t for s in samples], [s.x for s in samples])  # type: ignore[misc]
    except ValueError:
        return None
    return t, hpa


@dataclass
class FloorContext:
    """The survey's floors, which floor each reference is on, and the pressure table (if any)."""

    names: dict[int | None, str]
    ref_floor: dict[object, int | None]
    table: FloorTable | None
    problem: str = ""

    @classmethod
    def load(cls, survey: Survey, captures: Sequence[Capture]) -> FloorContext:
        """From the reference captures and their stored ``"pressure"`` samples."""
        names: dict[int | None, str] = {f["id"]: f["name"] for f in survey.floors()}
        names[None] = "(no floor)"
        ref_floor: dict[object, int | None] = {c.id: c.floor_id for c in captures}
        if len(set(ref_floor.values())) < 2:  # nothing to decide: no sample is read
            return cls(names, ref_floor, None, "one floor")
        observations = []
        for c in captures:
            reading = stored_pressure(survey, c.id)
            if reading is not None:
                observations.append(PressureObservation(c.floor_id, *reading))
        try:
            table = FloorTable.calibrate(observations)
        except ValueError:
            return cls(names, ref_floor, None, "the references have no pressure readings on two floors")
        return cls(names, ref_floor, table)

    @property
    def multi_floor(self) -> bool:
        return len(set(self.ref_floor.values())) > 1

    def floor_names(self, floors: Collection[int | None]) -> tuple[str, ...]:
        return tuple(self.names.get(f, str(f)) for f in floors)

    def exclusion(self, candidates: Collection[int | None]) -> set[object]:
        """References on floors the table has but that are no candidates (others never excluded)."""
        assert self.table is not None
        out = set(self.table.levels_hpa) - set(candidates)
        return {ref for ref, floor in self.ref_floor.items() if floor in out}

    def visual_floor(self, result: LocalizationResult) -> int | None:
        """The floor of the references the answer rests on (used ones, by inliers), or ``None``."""
        refs = [r for r in result.retrieved if r.used] or list(result.retrieved)
        votes: dict[int | None, float] = {}
        for r in refs:
            if r.id in self.ref_floor:
                floor = self.ref_floor[r.id]
                votes[floor] = votes.get(floor, 0.0) + max(float(r.inliers), 1.0)
        return max(votes, key=lambda f: votes[f]) if votes else None


def _excluded(base: Collection[object] | None, extra: set[object]) -> Collection[object] | None:
    if not extra:
        return base
    return extra | set(base or ())


def localize_on_floors(n_queries: int, readings: Sequence[tuple[float | None, float | None]],
                       localize: LocalizeBatch, context: FloorContext, method: str,
                       settings: BarometerSettings | None = None,
                       base_exclude: Callable[[int], Collection[object] | None] = lambda i: None,
                       ) -> list[Outcome]:
    """Localize ``n_queries`` queries with their ``(pressure hPa or None, time s or None)`` readings.

    ``localize(jobs)`` runs the solver for a batch of ``(query index, exclude)`` jobs (at most two
    batches: every query, then the ones the barometer sends to other floors); ``base_exclude(i)``
    are ids always left out (leave-one-out). Returns each query's results and its
    :class:`FloorDecision`.
    """
    settings = settings or BarometerSettings()
    table = context.table
    with_pressure = [i for i in range(n_queries) if readings[i][0] is not None]
    if table is None or not with_pressure:
        first = localize([(i, base_exclude(i)) for i in range(n_queries)])
        return [(results, _visual_only(context, results[method], readings[i][0]))
                for i, results in enumerate(first)]
    if settings.offset_hpa is not None:
        return _run_plans([_restricted(readings[i], context, method, settings, base_exclude(i))
                           for i in range(n_queries)], localize)
    first = localize([(i, base_exclude(i)) for i in range(n_queries)])
    offsets = _session_offsets(first, readings, context, method, settings, with_pressure)
    plans = []
    for i in range(n_queries):
        offset = offsets.get(i)
        pressure, when = readings[i]
        if pressure is None or offset is None or not offset[2]:
            decision = _visual_only(context, first[i][method], pressure)
            if pressure is not None:
                reason = offset[3] if offset is not None else "no offset"
                decision = FloorDecision("not calibrated", pressure, (), decision.visual, decision.floor,
                                         None, f"barometer not used: {reason}")
            plans.append(_Plan(None, _as_decided(decision), first[i]))
            continue
        estimate = table.classify(pressure, when, offset_hpa=offset[0], offset_sigma_hpa=offset[1],
                                  query_sigma_hpa=settings.query_sigma_hpa, z_max=settings.z_max,
                                  offset_tracks_weather=True)
        plans.append(_second_pass(first[i], estimate, offset[0], pressure, context, method, base_exclude(i)))
    return _run_plans(plans, localize)


@dataclass
class _Plan:
    """One query's next step: localize with ``exclude`` (unless ``results`` are final already), then
    ``finish`` the results into the outcome."""

    exclude: Collection[object] | None
    finish: Callable[[Results], Outcome]
    results: Results | None = None


def _as_decided(decision: FloorDecision) -> Callable[[Results], Outcome]:
    return lambda results: (results, decision)


def _run_plans(plans: Sequence[_Plan], localize: LocalizeBatch) -> list[Outcome]:
    """The plans' localizations in one batch, then each plan finished in order."""
    todo = [i for i, plan in enumerate(plans) if plan.results is None]
    found = dict(zip(todo, localize([(i, plans[i].exclude) for i in todo]), strict=True)) if todo else {}
    return [plan.finish(found[i] if plan.results is None else plan.results) for i, plan in enumerate(plans)]


def _session_offsets(first: Sequence[Results],
                     readings: Sequence[tuple[float | None, float | None]], context: FloorContext,
                     method: str, settings: BarometerSettings, with_pressure: Sequence[int],
                     ) -> dict[int, tuple[float, float, bool, str]]:
    """Per query with a reading: ``(offset, σ, usable, why not)`` from the session's vote."""
    table = context.table
    assert table is not None
    times, implied, weights = [], [], []
    for i in with_pressure:
        result, (pressure, when) = first[i][method], readings[i]
        assert pressure is not None
        if not (result.ok and math.isfinite(result.quality) and result.quality >= settings.min_quality):
            continue
        # One vote per query, shared among the floors of its retrieved references: on a floor of
        # its own every reference agrees; on look-alike floors the copies split the vote, the
        # query's true floor among them, so the wrong offsets scatter while the true one adds up.
        floors = [context.ref_floor.get(r.id) for r in result.retrieved]
        floors = [f for f in floors if f in table.levels_hpa]
        for floor in set(floors):
            times.append(when if when is not None else 0.0)
            implied.append(pressure - table.expected_hpa(floor, when))
            weights.append(floors.count(floor) / len(floors))
    at = [float(readings[i][1] or 0.0) for i in with_pressure]
    estimates = session_offsets(times, implied, weights, at, floor_spacing_hpa=table.min_spacing_hpa(),
                                tau_s=settings.tau_s, min_support=settings.min_support)
    return {i: (e.offset_hpa, e.sigma_hpa, e.ok, e.reason)
            for i, e in zip(with_pressure, estimates, strict=True)}


def _visual_only(context: FloorContext, result: LocalizationResult, pressure: float | None) -> FloorDecision:
    visual = context.visual_floor(result) if result.ok else None
    name = context.names.get(visual) if visual is not None else None
    if not context.multi_floor:
        return FloorDecision("single floor", pressure, (), name, name)
    if context.table is None:
        return FloorDecision("no table", pressure, (), name, name,
                             note=f"floor from the images only: {context.problem}")
    return FloorDecision("no barometer", pressure, (), name, name,
                         note="no pressure reading for this query: floor from the images only")


def _restricted(reading: tuple[float | None, float | None], context: FloorContext, method: str,
                settings: BarometerSettings, base: Collection[object] | None) -> _Plan:
    """A given offset: the query localized on the barometer's floors at once."""
    pressure, when = reading
    table = context.table
    assert table is not None and settings.offset_hpa is not None
    if pressure is None:
        return _Plan(base, lambda results: (results, _visual_only(context, results[method], None)))
    estimate = table.classify(pressure, when, offset_hpa=settings.offset_hpa,
                              query_sigma_hpa=settings.query_sigma_hpa, z_max=settings.z_max)
    if estimate.status == "outside":
        def outside(results: Results) -> Outcome:
            decision = _visual_only(context, results[method], pressure)
            return results, FloorDecision("outside", pressure, (), decision.visual, decision.floor,
                                          settings.offset_hpa, _outside_note(context, estimate))
        return _Plan(base, outside)
    names = context.floor_names(estimate.candidates)

    def restricted(results: Results) -> Outcome:
        visual = context.visual_floor(results[method]) if results[method].ok else None
        note = "" if results[method].ok else (
            f"no confident answer on the barometer's floor(s) {', '.join(names)}: check the pressure offset")
        visual_name = context.names.get(visual) if visual is not None else None
        return results, FloorDecision("restricted", pressure, names, visual_name,
                                      names[0] if len(names) == 1 else None, settings.offset_hpa, note)
    return _Plan(_excluded(base, context.exclusion(estimate.candidates)), restricted)


def _outside_note(context: FloorContext, estimate: FloorEstimate) -> str:
    best = context.names.get(estimate.best, str(estimate.best))  # type: ignore[call-overload]
    return (f"the pressure fits no surveyed floor (nearest {best}, "
            f"{estimate.residuals_hpa[estimate.best]:+.2f} hPa): not restricted")


def _second_pass(results: Results, estimate: FloorEstimate, offset: float,
                 pressure: float, context: FloorContext, method: str, base: Collection[object] | None,
                 ) -> _Plan:
    """Keep the images' answer when it rests on the barometer's floors, else localize again on them."""
    visual = context.visual_floor(results[method]) if results[method].ok else None
    visual_name = context.names.get(visual) if visual is not None else None
    if estimate.status == "outside":
        decision = FloorDecision("outside", pressure, (), visual_name, visual_name, offset,
                                 _outside_note(context, estimate))
        return _Plan(None, _as_decided(decision), results)
    names = context.floor_names(estimate.candidates)
    exclusion = context.exclusion(estimate.candidates)
    retrieved = {r.id for r in results[method].retrieved}
    agrees = results[method].ok and visual in estimate.candidates

    def finish(final_results: Results) -> Outcome:
        final = context.visual_floor(final_results[method]) if final_results[method].ok else None
        only = names[0] if len(names) == 1 else None
        final_name = context.names.get(final) if final is not None else only
        if agrees:
            return final_results, FloorDecision("agrees", pressure, names, visual_name, final_name, offset)
        note = (f"the barometer says {' or '.join(names)}, the images alone said {visual_name or 'nothing'}: "
                f"localized on {' or '.join(names)}")
        return final_results, FloorDecision("disagrees", pressure, names, visual_name, final_name, offset,
                                            note)
    again = bool(exclusion & retrieved) or not agrees
    return _Plan(_excluded(base, exclusion), finish, None if again else results)


def add_floor_survey(survey: Survey, building: MultiFloorBuilding,
                     captures: Sequence[VirtualCapture | VirtualQuery]) -> dict[int, int]:
    """Store a multi-floor virtual survey: one floor row per storey (by name; the survey's first
    floor is used for the first storey when it has that name), each floor's plan as grid points,
    every capture on its floor with its samples (pressure included). Returns floor index → id."""
    existing = {f["name"]: f["id"] for f in survey.floors()}
    ids: dict[int, int] = {}
    for index, spec in enumerate(building.floors):
        if spec.name in existing:
            ids[index] = int(existing[spec.name])
        else:
            ids[index] = survey.add_floor(spec.name, level=spec.level)
    for index, floor_id in ids.items():
        mine = [c for c in captures if c.floor == index]
        if mine:
            add_virtual_captures(survey, mine, points=building.plan(index), floor_id=floor_id)
    return ids
