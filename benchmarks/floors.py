"""Floor from the barometer on a tower whose floors repeat: wrong-floor rate with and without it.

``python -m benchmarks.floors`` builds the virtual tower of :func:`surveyor.sim.floors.repeated_tower`
(4 storeys, 3.8 m apart: ``L0`` a lobby with its own textures, ``L1``–``L3`` the *same* floor three
times — same walls, posters, doors), surveys every floor with one phone (17 grid points × 8
headings per floor, a capture every 30 s, 5 min on the stairs between floors; the survey phone's
barometer stored with each capture as ``"pressure"`` samples), stores it in a survey file through
the workflows (:func:`surveyor.workflows.floors.add_floor_survey`), then takes queries on every
floor with *another* phone (its own compass, its own barometer offset) starting 20 min after the
survey, and localizes them with the shipped solver defaults
(:class:`~surveyor.workflows.localize.SurveyLocalizer`):

* **images only** — no pressure given;
* **barometer, session offset** — the query phone's offset estimated from the session's own
  visually localized queries (the default: nothing to calibrate by hand);
* **survey phone, leave-one-out** — a subset of the references localized from the others
  (their whole grid point left out) with their own pressure and the known offset 0.

Wrong floor = the estimated position lies on another floor's height band (or, for "floor
decisions", the workflow's reported floor differs). Position errors are 3D. The barometer noise is
the virtual phone's (:class:`surveyor.sim.barometer.BarometerSpec`: σ 0.03 hPa per sample, 10 Hz,
1 s window, 0.01 hPa resolution, phone offset σ 0.5 hPa; weather: 12 h tide ±0.4 hPa + a smooth
random trend). A barometer-only table (no images) gives the floor-classification error against
sensor noise.

Affordable (about 5 min of CPU): images at **half size (456×342)** (544 references), 12 query
places × 2 random headings per floor (96 queries), every 8th reference for the leave-one-out row.
Renders are cached in the temp folder by configuration (``--no-cache`` renders again).
``--quick``: 3 floors, headings 1, 3, 5, 7, 4 places per floor.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pickle
import platform
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from db import create_survey
from surveyor.geometry.camera import paper_camera
from surveyor.sim.barometer import BarometerSpec, VirtualBarometer, Weather
from surveyor.sim.floors import MultiFloorBuilding, floor_queries, repeated_tower, survey_floors
from surveyor.sim.world import BENCHMARK_NOISE
from surveyor.survey.barometer import FloorTable, window_pressure
from surveyor.workflows.floors import BarometerSettings, add_floor_survey
from surveyor.workflows.localize import Query, QueryResult, SurveyLocalizer

RESULTS = Path(__file__).resolve().parent / "results"
CACHE_VERSION = 1


def _query(q, with_pressure: bool) -> Query:
    t, p, _ = window_pressure(q.pressure_t, q.pressure_hpa)
    return Query(
        q.label + f"_h{q.heading}",
        q.image,
        q.true_C_w,
        q.phone_R_wc,
        None,
        q.camera,
        p if with_pressure else None,
        t if with_pressure else None,
    )


def _summary(
    results: list[QueryResult],
    floors: list[int],
    building: MultiFloorBuilding,
    cpu_s: float,
    repeated: set[int],
) -> dict:
    errors, wrong, decided_wrong, failed, rows = [], 0, 0, 0, []
    by_kind = {"distinct": [0, 0], "repeated": [0, 0]}
    statuses: dict[str, int] = {}
    for r, floor in zip(results, floors, strict=True):
        kind = "repeated" if floor in repeated else "distinct"
        by_kind[kind][1] += 1
        decision = r.floor
        if decision is not None:
            statuses[decision.status] = statuses.get(decision.status, 0) + 1
            if decision.floor is not None and decision.floor != building.floors[floor].name:
                decided_wrong += 1
        position = r.result.position if r.result.ok else None
        if position is None:
            failed += 1
            by_kind[kind][0] += 1
            continue
        truth = r.query.truth
        assert truth is not None
        errors.append(float(np.linalg.norm(position - truth)))
        if building.floor_of_z(float(position[2])) != floor:
            wrong += 1
            by_kind[kind][0] += 1
        rows.append(
            {
                "query": r.query.name,
                "floor": building.floors[floor].name,
                "error_m": errors[-1],
                "floor_of_estimate": building.floors[building.floor_of_z(float(position[2]))].name,
                "decision": None if decision is None else decision.to_json(),
            }
        )
    e = np.array(errors) if errors else np.array([math.nan])
    n = len(results)
    return {
        "n": n,
        "localized": n - failed,
        "failed": failed,
        "wrong_floor": wrong,
        "wrong_floor_rate": wrong / n,
        "wrong_or_failed_rate": (wrong + failed) / n,
        "wrong_floor_distinct": by_kind["distinct"],
        "wrong_or_failed_repeated": by_kind["repeated"],
        "decision_wrong": decided_wrong,
        "statuses": statuses,
        "median_m": float(np.median(e)),
        "mean_m": float(np.mean(e)),
        "p90_m": float(np.percentile(e, 90)),
        "cpu_s_per_query": cpu_s / max(n, 1),
        "rows": rows,
    }


def _run(localizer: SurveyLocalizer, queries: list[Query], **kwargs) -> tuple[list[QueryResult], float]:
    localizer.localize(queries[:1])  # warm-up: one-time caches are not per-query cost
    start = time.process_time()
    results = localizer.localize(queries, **kwargs)
    return results, time.process_time() - start


def _leave_one_out(
    localizer: SurveyLocalizer, refs: list, ids: list[int], step: int
) -> tuple[list[QueryResult], list[int], float]:
    """Every ``step``-th reference as a query with its own pressure; its grid point left out."""
    by_point: dict[str, set[object]] = {}
    for capture, cid in zip(refs, ids, strict=True):
        by_point.setdefault(capture.label, set()).add(cid)
    chosen = list(range(0, len(refs), step))
    queries = []
    for i in chosen:
        c = refs[i]
        t, p, _ = window_pressure(c.pressure_t, c.pressure_hpa)
        queries.append(
            Query(f"{c.label}_h{c.heading}", c.image, c.true_C_w, c.label_R_wc, None, c.camera, p, t)
        )
    exclude = {k: by_point[refs[i].label] for k, i in enumerate(chosen)}
    start = time.process_time()
    results = localizer.localize(queries, exclude=exclude, barometer=BarometerSettings(offset_hpa=0.0))
    return results, [refs[i].floor for i in chosen], time.process_time() - start


def _barometer_only(
    table: FloorTable,
    building: MultiFloorBuilding,
    floor_ids: dict[int, int],
    weather: Weather,
    start_s: float,
    survey_offset: float,
    seed: int,
) -> list[dict]:
    """Floor classification from pressure alone (true session offset known) against sensor noise."""
    rows = []
    for sigma in (0.03, 0.05, 0.1, 0.2):
        rng = np.random.default_rng(seed + 77)
        spec = BarometerSpec(noise_sigma_hpa=sigma)
        wrong = ambiguous = 0
        n = 2000
        phone = VirtualBarometer.create(weather, rng, spec)
        for k in range(n):
            floor = int(rng.integers(len(building)))
            t = start_s + 20.0 * k / 10
            z = building.elevation_m(floor) + 1.5 + rng.uniform(-0.3, 0.3)
            times, values = phone.read(z, t, rng)
            _, p, _ = window_pressure(times, values)
            # The session offset the vote converges to: phone offsets and the weather since the survey.
            t0 = float(table.knots_t[0])
            offset = (
                phone.offset_hpa
                - survey_offset
                + float(weather.drift_hpa(t) - weather.drift_hpa(t0))
                - table.drift_hpa(t)
            )
            est = table.classify(p, t, offset_hpa=offset, offset_sigma_hpa=0.02, offset_tracks_weather=True)
            if floor_ids[floor] not in est.candidates:
                wrong += 1
            elif len(est.candidates) > 1:
                ambiguous += 1
        rows.append(
            {"noise_sigma_hpa": sigma, "n": n, "wrong_rate": wrong / n, "ambiguous_rate": ambiguous / n}
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--no-cache", action="store_true", help="render again (renders are cached in the temp folder)"
    )
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    n_floors, headings, per_floor = (3, (1, 3, 5, 7), 4) if args.quick else (4, tuple(range(1, 9)), 12)
    wall = time.time()
    camera = paper_camera().scaled(456, 342)
    building = repeated_tower(n_floors, distinct=(0,), seed=args.seed)
    repeated = {i for group in building.repeated_groups() if len(group) > 1 for i in group}
    weather = Weather(args.seed)
    t0 = time.time()
    key = f"v{CACHE_VERSION}-{args.seed}-{n_floors}x{len(headings)}x{per_floor}"
    cache = Path(tempfile.gettempdir()) / f"surveyor-floors-{key}.pkl"
    if cache.exists() and not args.no_cache:
        refs, virtual_queries, survey_baro, query_baro, start_q = pickle.loads(cache.read_bytes())
    else:
        rng = np.random.default_rng(args.seed)
        survey_baro = VirtualBarometer.create(weather, rng)
        refs = survey_floors(building, rng, barometer=survey_baro, camera=camera, headings=headings)
        query_baro = VirtualBarometer.create(weather, rng)
        start_q = float(refs[-1].pressure_t[-1]) + 1200.0  # type: ignore[index]
        virtual_queries = floor_queries(
            building, per_floor, rng, barometer=query_baro, start_s=start_q, camera=camera
        )
        cache.write_bytes(pickle.dumps((refs, virtual_queries, survey_baro, query_baro, start_q)))
    render_s = time.time() - t0
    with tempfile.TemporaryDirectory() as folder:
        survey = create_survey(Path(folder) / "tower.survey", floor=building.floors[0].name)
        floor_ids = add_floor_survey(survey, building, refs)
        ids = [c.id for c in sorted(survey.captures("reference"), key=lambda c: c.id)]
        t0 = time.process_time()
        localizer = SurveyLocalizer(survey)
        build_cpu = time.process_time() - t0
        table = localizer.floors.table
        assert table is not None, localizer.floors.problem
        floors = [q.floor for q in virtual_queries]
        none_res, none_cpu = _run(localizer, [_query(q, False) for q in virtual_queries])
        baro_res, baro_cpu = _run(localizer, [_query(q, True) for q in virtual_queries])
        loo_res, loo_floors, loo_cpu = _leave_one_out(localizer, refs, ids, 8 if not args.quick else 4)
        params = localizer.params
        survey.close()
    runs = {
        "images only": _summary(none_res, floors, building, none_cpu, repeated),
        "barometer, session offset": _summary(baro_res, floors, building, baro_cpu, repeated),
        "survey phone, leave-one-out, offset 0": _summary(loo_res, loo_floors, building, loo_cpu, repeated),
    }
    true_offset = (
        query_baro.offset_hpa
        - survey_baro.offset_hpa
        + float(weather.drift_hpa(start_q) - weather.drift_hpa(float(table.knots_t[0])))
        - table.drift_hpa(start_q)
    )
    session_offsets = [
        r.floor.offset_hpa for r in baro_res if r.floor is not None and r.floor.offset_hpa is not None
    ]
    result = {
        "command": "python -m benchmarks.floors" + (" --quick" if args.quick else ""),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "load_average": os.getloadavg(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "building": {
            "floors": [dataclasses.asdict(f) for f in building.floors],
            "floor_height_m": building.floor_height_m,
            "repeated": sorted(repeated),
        },
        "image_size": [camera.width, camera.height],
        "references": len(refs),
        "queries": len(virtual_queries),
        "solver": {
            "method": params.method,
            "k": params.k,
            "features": params.features,
            "retrieval_features": params.retrieval_features,
        },
        "render_wall_s": render_s,
        "reference_features_cpu_s": build_cpu,
        "table": {
            "levels_hpa": {str(k): v for k, v in table.levels_hpa.items()},
            "sigma_level_hpa": {str(k): v for k, v in table.sigma_level_hpa.items()},
            "residual_sigma_hpa": table.residual_sigma_hpa,
            "min_spacing_hpa": table.min_spacing_hpa(),
            "fitted_drift_range_hpa": float(np.ptp(table.drift_knots_hpa)),
        },
        "phones": {
            "survey_offset_hpa": survey_baro.offset_hpa,
            "query_offset_hpa": query_baro.offset_hpa,
            "true_session_offset_hpa": true_offset,
            "estimated_session_offset_hpa": (float(np.median(session_offsets)) if session_offsets else None),
        },
        "runs": runs,
        "barometer_only": _barometer_only(
            table, building, floor_ids, weather, start_q, survey_baro.offset_hpa, args.seed
        ),
        "wall_s": time.time() - wall,
        "noise": BENCHMARK_NOISE.as_dict(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "floors_quick" if args.quick else "floors"
    (args.out / f"{stem}.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    (args.out / f"{stem}.md").write_text(_markdown(result))
    print(_markdown(result))
    return 0


def _markdown(r: dict) -> str:
    lines = [
        "# Floor from the barometer: repeated floors",
        "",
        f"`{r['command']}` — {r['date_utc']} UTC, load average "
        f"{', '.join(f'{v:.2f}' for v in r['load_average'])}, "
        f"wall {r['wall_s']:.0f} s (renders {r['render_wall_s']:.0f} s, a few s when cached; reference "
        "features "
        f"{r['reference_features_cpu_s']:.0f} s CPU).",
        "",
        f"Tower: {len(r['building']['floors'])} floors {r['building']['floor_height_m']} m apart; "
        f"floors {', '.join('L' + str(i) for i in r['building']['repeated'])} identical (same textures), "
        "L0 its own. "
        f"{r['references']} references ({r['image_size'][0]}×{r['image_size'][1]}, half the benchmark "
        f"world's size; {r['references'] // (17 * len(r['building']['floors']))} headings at each of 17 "
        f"grid points per floor), {r['queries']} queries by another phone from 20 min after the survey "
        f"({r['queries'] // (2 * len(r['building']['floors']))} places × 2 headings per floor). Solver "
        f"defaults: method {r['solver']['method']}, k {r['solver']['k']}, pose features "
        f"{r['solver']['features']}, retrieval {r['solver']['retrieval_features']}.",
        "",
        "| run | queries | wrong floor | not localized | wrong floor, repeated floors (wrong or failed / n) "
        "| median 3D | mean 3D | p90 3D | CPU per query |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in r["runs"].items():
        rep = s["wrong_or_failed_repeated"]
        lines.append(
            f"| {name} | {s['n']} | {s['wrong_floor']} ({100 * s['wrong_floor_rate']:.1f} %) | "
            f"{s['failed']} | {rep[0]} / {rep[1]} | {s['median_m']:.3f} m | {s['mean_m']:.3f} m | "
            f"{s['p90_m']:.3f} m | {s['cpu_s_per_query']:.2f} s |"
        )
    lines += ["", "Floor decisions (workflow status counts):", ""]
    for name, s in r["runs"].items():
        counts = ", ".join(f"{k} {v}" for k, v in sorted(s["statuses"].items()))
        lines.append(f"- {name}: {counts}; reported floor wrong: {s['decision_wrong']}")
    t, ph = r["table"], r["phones"]
    lines += [
        "",
        "Pressure table (survey phone, drift-corrected): levels "
        + ", ".join(f"{v:.3f}" for v in t["levels_hpa"].values())
        + f" hPa (σ {', '.join(f'{v:.3f}' for v in t['sigma_level_hpa'].values())}); smallest step "
        f"{t['min_spacing_hpa']:.3f} hPa (0.12 hPa/m × {r['building']['floor_height_m']} m = "
        f"{0.12 * r['building']['floor_height_m']:.3f}); residual σ {t['residual_sigma_hpa']:.4f} hPa; "
        "fitted "
        f"drift range over the survey {t['fitted_drift_range_hpa']:.2f} hPa.",
        "",
        f"Phones: survey offset {ph['survey_offset_hpa']:+.3f} hPa, query phone "
        f"{ph['query_offset_hpa']:+.3f} hPa; "
        f"session offset against the table: true {ph['true_session_offset_hpa']:+.3f}, estimated (median) "
        + (
            f"{ph['estimated_session_offset_hpa']:+.3f}"
            if ph["estimated_session_offset_hpa"] is not None
            else "none"
        )
        + " hPa.",
        "",
        "Barometer alone (no images; the session offset known to ±0.02 hPa; hand-held height ±0.3 m):",
        "",
        "| sensor noise σ per sample | readings | wrong floor | ambiguous (2 candidates) |",
        "|---|---|---|---|",
    ]
    for row in r["barometer_only"]:
        lines.append(
            f"| {row['noise_sigma_hpa']} hPa | {row['n']} | {100 * row['wrong_rate']:.2f} % | "
            f"{100 * row['ambiguous_rate']:.2f} % |"
        )
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
