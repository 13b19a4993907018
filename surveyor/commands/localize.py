"""``surveyor localize``, ``surveyor evaluate`` and ``surveyor coverage`` over a survey file.

Thin: inputs are validated first (every query image decodes, CSVs parse) so bad input exits 2
before anything is written; the work is done by :mod:`db.localization`, the solver and
:mod:`surveyor.survey`; JSON follows ``protocols/cli-json.md``. Reference features are cached in the
survey file, so only the first run extracts them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from db import open_survey
from db.csvio import read_pose_csv
from db.intrinsics import load_intrinsics
from db.localization import (
    build_localizer,
    load_references,
    params_json,
    query_camera,
    survey_params,
    survey_references,
    to_result_rows,
)
from db.repository import damage_as_user_error
from surveyor.errors import UserInputError
from surveyor.fileio import read_image, write_text_atomic
from surveyor.geometry.features import DETECTORS
from surveyor.geometry.methods import METHODS
from surveyor.geometry.relpose import ESTIMATORS
from surveyor.progress import Progress
from surveyor.survey.coverage import CaptureSummary, CellState, compute_coverage
from surveyor.survey.evaluation import collect, format_table, plot_cdf
from surveyor.survey.localizability import LEAVE_OUT, run_localizability
from surveyor.survey.plan import GridPoint


def _solver_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", required=True, type=Path, metavar="FILE", help="survey file")
    parser.add_argument("--k", type=int, default=None, help="references per query (default 3)")
    parser.add_argument("--method", choices=METHODS, default=None,
                        help="position method (default: the survey's setting, else the solver's)")
    parser.add_argument("--threshold", type=float, default=None, metavar="M", help="tds switch distance (m)")
    parser.add_argument("--features", choices=DETECTORS, default=None, help="detector of the pose step")
    parser.add_argument("--pose", choices=ESTIMATORS, default=None, help="essential-matrix estimator")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--max-features", type=int, default=None, metavar="N", help="keypoints per image")
    parser.add_argument("--shortlist", type=int, default=None, metavar="N",
                        help="retrieval candidates verified geometrically (with the index)")
    parser.add_argument("--json", type=Path, metavar="OUT")


def register(subparsers: argparse._SubParsersAction) -> None:
    loc = subparsers.add_parser("localize", help="localize query images against a survey's references")
    loc.add_argument("queries", metavar="QUERY", type=Path, nargs="+")
    _solver_options(loc)
    loc.add_argument("--intrinsics", type=Path, metavar="FILE", help="query camera (default: survey camera)")
    loc.set_defaults(func=_localize)

    ev = subparsers.add_parser("evaluate", help="accuracy of every method on queries with ground truth")
    source = ev.add_mutually_exclusive_group(required=True)
    source.add_argument("--queries", type=Path, metavar="CSV", help="image,x,y,z [+ attitude] ground truth")
    source.add_argument("--leave-one-out", action="store_true",
                        help="localize every reference from the others")
    source.add_argument("--stored-queries", action="store_true",
                        help="the query captures stored in the file (their stored position is the truth)")
    _solver_options(ev)
    ev.add_argument("--images", type=Path, metavar="DIR", help="query image folder (default: the CSV's)")
    ev.add_argument("--intrinsics", type=Path, metavar="FILE")
    ev.add_argument("--leave-out", choices=LEAVE_OUT, default="point",
                    help="leave out the whole grid point (default) or only the capture")
    ev.add_argument("--plot", type=Path, metavar="OUT.png", help="CDF of the 3D errors")
    ev.set_defaults(func=_evaluate)

    cov = subparsers.add_parser("coverage", help="missing/poor captures per grid point and heading, "
                                "and the leave-one-out localizability")
    _solver_options(cov)
    cov.add_argument("--floor", metavar="NAME", help="floor (FLOOR or SITE/FLOOR; default: the first)")
    cov.add_argument("--no-localizability", action="store_true", help="skip the leave-one-out run")
    cov.add_argument("--leave-out", choices=LEAVE_OUT, default="point")
    cov.add_argument("--plot", type=Path, metavar="OUT.png", help="plan with one 8-sector rose per point")
    cov.set_defaults(func=_coverage)


def _terminal_progress() -> Progress:
    """Coarse progress on stderr when it is a terminal (quiet in scripts and tests)."""
    if not sys.stderr.isatty():
        return Progress()
    last = [-1]

    def show(fraction: float, message: str) -> None:
        step = int(fraction * 20)
        if step != last[0]:
            last[0] = step
            print(f"\r[{'#' * step}{'.' * (20 - step)}] {message[:60]:<60}", end="", file=sys.stderr)
            if fraction >= 1.0:
                print(file=sys.stderr)

    return Progress(show)


def _write_text(path: Path, text: str) -> None:
    """Write an output file atomically; a missing folder is the user's mistake."""
    if not path.parent.is_dir():
        raise UserInputError(f"{path.parent}: no such folder for {path.name}")
    write_text_atomic(path, text)


def _open(path: Path):
    """Open for writing (feature cache, runs) when possible; a read-only file is used as it is."""
    writable = os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)
    return open_survey(path, readonly=path.exists() and not writable)


def _params(survey, args):
    return survey_params(survey, k=args.k, method=args.method, threshold_m=args.threshold,
                         features=args.features, pose=args.pose, seed=args.seed,
                         max_features=args.max_features, shortlist=args.shortlist)


def _check_outputs(args) -> None:
    for option in ("json", "plot"):
        path = getattr(args, option, None)
        if path is not None and not path.parent.is_dir():
            raise UserInputError(f"--{option} {path}: no such folder {path.parent}")


def _references(survey, params):
    """The reference captures, refused before any write when there are too few for ``k``."""
    references = survey.captures("reference")
    if not references:
        raise UserInputError(f"{survey.path}: no reference captures to localize against")
    if params.k > len(references):
        raise UserInputError(f"k = {params.k} is larger than the {len(references)} references "
                             f"of {survey.path}")
    return references


def _localize(args: argparse.Namespace) -> int:
    _check_outputs(args)
    intrinsics = load_intrinsics(args.intrinsics) if args.intrinsics else None
    images = [(path.name, read_image(path)) for path in args.queries]  # all decode, before any write
    progress = _terminal_progress()
    with damage_as_user_error(args.db), _open(args.db) as survey:
        params = _params(survey, args)
        references = _references(survey, params)
        cameras = [query_camera(survey, im.shape[1], im.shape[0], intrinsics) for _, im in images]
        views, stats = load_references(survey, {params.features, params.retrieval_features},
                                       params=params, progress=progress.sub(0, 0.5), captures=references)
        localizer = build_localizer(survey, views, params)
        results = []
        for (name, image), camera in zip(images, cameras, strict=True):
            results.append(localizer.localize(image, camera, name=name))
        if not survey.readonly:
            survey.add_run("localize", params_json(params),
                           [row for r in results for row in to_result_rows(r.query, {r.method: r})])
    print(f"{len(views)} references (features: {stats.cached} cached, {stats.extracted} extracted), "
          f"method {params.method}, k {params.k}, features {params.features}, pose {params.pose}")
    for r in results:
        if r.ok:
            x, y, z = r.position
            print(f"{r.query}: ({x:.3f}, {y:.3f}, {z:.3f}) m via {r.method_used}, "
                  f"{r.timings_ms.get('total', math.nan):.0f} ms")
        else:
            print(f"{r.query}: not localized ({r.error})")
    if args.json:
        _write_text(args.json, json.dumps([_with_capture_ids(r.to_json(), views) for r in results],
                                          indent=1) + "\n")
    return 0


def _with_capture_ids(data: dict, views) -> dict:
    """``retrieved[].id`` as the survey's capture id (the solver numbers references by index)."""
    ids = {v.name: v.id for v in views}
    for entry in data["retrieved"]:
        entry["id"] = ids.get(entry["name"], entry["id"])
    return data


def _evaluate(args: argparse.Namespace) -> int:
    _check_outputs(args)
    methods = (args.method,) if args.method else METHODS
    progress = _terminal_progress()
    if args.queries:
        intrinsics = load_intrinsics(args.intrinsics) if args.intrinsics else None
        rows = read_pose_csv(args.queries, args.images, require_attitude=False)
        images = [read_image(row.path, row.name) for row in rows]
    with damage_as_user_error(args.db), _open(args.db) as survey:
        params = _params(survey, args)
        detectors = {params.features, params.retrieval_features}
        references = _references(survey, params)
        if args.stored_queries:
            stored = survey.captures("query")
            if not stored:
                raise UserInputError(f"{args.db}: no query captures stored (import some with --role query)")
        views, stats = load_references(survey, detectors, params=params, progress=progress.sub(0, 0.3),
                                       captures=references)
        if args.leave_one_out:
            loo = run_localizability(survey_references(survey, views, references), params,
                                     progress.sub(0.3, 1.0), leave_out=args.leave_out, methods=methods)
            evaluation = loo.evaluation
            data = loo.to_json()
            result_rows = [x for e in loo.entries for x in to_result_rows(e.name, e.results, e.truth, e.id)]
            title = f"surveyor evaluate --leave-one-out ({args.leave_out})"
            source = "leave-one-out"
        else:
            # (name, image loader, camera, truth, phone attitude prior or None, capture id)
            if args.queries:
                queries = [(row.name, lambda im=im: im,
                            query_camera(survey, im.shape[1], im.shape[0], intrinsics),
                            row.position, row.rotation_wc, None)
                           for row, im in zip(rows, images, strict=True)]
                title = f"surveyor evaluate: {len(rows)} queries from {args.queries.name}"
                source = str(args.queries)
            else:
                queries = [(c.name, lambda cid=c.id: survey.image(cid), survey.camera(c.camera_id),
                            c.position, c.rotation_wc, c.id) for c in stored]
                title, source = f"surveyor evaluate: {len(stored)} stored query captures", "stored queries"
            localizer = build_localizer(survey, views, params)
            per_query = []
            for i, (name, load, camera, _truth, prior, _cid) in enumerate(queries):
                progress.sub(0.3, 1.0)(i / len(queries), f"localizing {name}")
                per_query.append(localizer.localize_all(load(), camera, prior, name, methods))
            evaluation = collect([q[0] for q in queries], [q[3] for q in queries], per_query,
                                 default_method=params.method)
            data = evaluation.to_json()
            result_rows = [x for q, res in zip(queries, per_query, strict=True)
                           for x in to_result_rows(q[0], res, q[3], q[5])]
        summaries = evaluation.summaries()
        data["default_method"] = params.method
        run_params = {**params_json(params), "source": source}
        if not survey.readonly:
            survey.add_run("evaluate", run_params, result_rows,
                           summary={m: s.to_json() for m, s in summaries.items()})
    title += f", {len(views)} references, features {params.features}, k {params.k}, pose {params.pose}"
    print(format_table(summaries, title))
    print(f"reference features: {stats.cached} cached, {stats.extracted} extracted")
    if args.json:
        _write_text(args.json, json.dumps(data, indent=1) + "\n")
    if args.plot:
        plot_cdf({m: evaluation.errors(m)[0] for m in evaluation.estimates}, args.plot,
                 "3D positioning error CDF")
    return 0


_STATE_BGR = {CellState.GOOD: (80, 170, 60), CellState.POOR: (0, 160, 255), CellState.MISSING: (60, 60, 220)}


def draw_coverage(report, points: list[GridPoint], path: Path, arrows=None, size: int = 900) -> None:
    """A plan (world X right, Y up) with one 8-sector rose per grid point, sector h centred on
    heading h's yaw; optional leave-one-out error arrows ``{label: (dx, dy)}`` in metres."""
    xy = np.array([[p.x, p.y] for p in points], float)
    lo, hi = xy.min(0) - 1.0, xy.max(0) + 1.0
    scale = (size - 80) / max(float((hi - lo).max()), 1e-6)
    width, height = (int((hi - lo)[0] * scale) + 80, int((hi - lo)[1] * scale) + 80)
    canvas = np.full((height, width, 3), 255, np.uint8)

    def px(x, y):
        return int(40 + (x - lo[0]) * scale), int(height - 40 - (y - lo[1]) * scale)

    radius = max(6, int(min(0.25 * scale, 30)))
    for point in points:
        centre = px(point.x, point.y)
        for h, state in enumerate(report.rose(point.label), start=1):
            yaw = 45.0 * (h - 1)
            # Image y points down, so a counter-clockwise world yaw is a negative image angle.
            cv2.ellipse(canvas, centre, (radius, radius), 0, -yaw - 22.5, -yaw + 22.5, _STATE_BGR[state], -1)
        cv2.circle(canvas, centre, radius, (90, 90, 90), 1)
        cv2.putText(canvas, point.label, (centre[0] + radius + 2, centre[1] - radius),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (30, 30, 30), 1, cv2.LINE_AA)
        if arrows and point.label in arrows and np.isfinite(arrows[point.label]).all():
            dx, dy = arrows[point.label]
            cv2.arrowedLine(canvas, centre, px(point.x + dx, point.y + dy), (200, 0, 120), 2, cv2.LINE_AA)
    cv2.putText(canvas, f"{report.summary()}; grid {scale:.0f} px/m", (10, 20), cv2.FONT_HERSHEY_SIMPLEX,
                0.5, (0, 0, 0), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), canvas):
        raise UserInputError(f"{path}: cannot write the plot")


def _floor_id(survey, name: str | None) -> int:
    """The floor called ``name`` (``SITE/FLOOR`` or ``FLOOR``), default the first one."""
    floors = survey.floors()
    if name is None:
        return survey.default_floor_id()
    for floor in floors:
        if name in (floor["name"], f"{floor['site']}/{floor['name']}"):
            return floor["id"]
    known = ", ".join(f"{f['site']}/{f['name']}" for f in floors)
    raise UserInputError(f"no floor {name!r} in {survey.path} (floors: {known})")


def _coverage(args: argparse.Namespace) -> int:
    _check_outputs(args)
    progress = _terminal_progress()
    with damage_as_user_error(args.db), _open(args.db) as survey:
        floor_id = _floor_id(survey, args.floor)
        points = [GridPoint(p.label, *p.planned, kind=p.kind) for p in survey.grid_points(floor_id)]
        if not points:
            raise UserInputError(f"{args.db}: no grid points, so there is no coverage to compute")
        references = [c for c in survey.captures("reference") if c.floor_id in (floor_id, None)]
        summaries = [CaptureSummary.from_quality(c.point_label, c.heading, c.quality, c.id)
                     for c in references]
        report = compute_coverage(points, summaries)
        localizability = loo = None
        note = ""
        if not args.no_localizability:
            params = _params(survey, args)
            groups = {c.point_label if c.point_label is not None else ("c", c.id) for c in references}
            if len(references) <= params.k or len(groups) < 2:
                note = "localizability skipped: too few references"
            else:
                views, _stats = load_references(survey, {params.features, params.retrieval_features},
                                                params=params, captures=references,
                                                progress=progress.sub(0, 0.3))
                loo = run_localizability(survey_references(survey, views, references), params,
                                         progress.sub(0.3, 1.0), leave_out=args.leave_out)
                localizability = loo.coverage_summary()
        data = report.to_json(localizability)
        if note:
            data["note"] = note
        if not survey.readonly:
            survey.add_run("coverage", {"leave_out": args.leave_out}, summary=data)
    print(f"coverage: {report.summary()} over {len(points)} points × {len(report.headings)} headings")
    for cell in report.poor[:20]:
        print(f"  poor: {cell.target.label} heading {cell.target.heading}: {', '.join(cell.reasons) or '?'}")
    if report.missing:
        shown = ", ".join(f"{t.label}/{t.heading}" for t in report.missing[:20])
        print(f"  missing ({len(report.missing)}): {shown}{' …' if len(report.missing) > 20 else ''}")
    if localizability is not None:
        print(f"localizability (leave-one-{args.leave_out}-out, {loo.method}): "
              f"mean {localizability['mean_3d']:.3f} m, p90 {localizability['p90_3d']:.3f} m, "
              f"{int(localizability['failures'])} failures")
    elif note:
        print(note)
    if args.json:
        _write_text(args.json, json.dumps(data, indent=1) + "\n")
    if args.plot:
        arrows = None
        if loo is not None:
            per_point: dict[str, list[np.ndarray]] = {}
            for entry in loo.entries:
                vector = entry.error_vector(loo.method)[:2]
                if entry.point is not None and np.isfinite(vector).all():
                    per_point.setdefault(entry.point, []).append(vector)
            arrows = {k: np.mean(v, axis=0) for k, v in per_point.items()}
        draw_coverage(report, points, args.plot, arrows)
    return 0
