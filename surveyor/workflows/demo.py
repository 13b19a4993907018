"""Headless end-to-end run on the virtual building: survey, localize, evaluate (``surveyor demo``).

The virtual survey itself (labels from the virtual rangefinder and phone, the benchmark world's
noise) is :mod:`surveyor.sim.world`; this workflow stores it in a project file through the
sim-to-survey adapter (:mod:`surveyor.workflows.virtual`) and evaluates it from that file with
:func:`surveyor.workflows.evaluate.evaluate_stored`, exactly what ``surveyor evaluate --db
OUT/demo.survey --stored-queries`` and the GUI do with the file.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from db import create_survey
from surveyor.errors import UserInputError
from surveyor.fileio import write_text_atomic
from surveyor.geometry.camera import CameraModel
from surveyor.geometry.features import DETECTORS
from surveyor.geometry.methods import METHODS
from surveyor.progress import Progress, report
from surveyor.sim.building import VirtualBuilding
from surveyor.sim.world import (
    BENCHMARK_NOISE,
    VirtualCapture,
    VirtualQuery,
    attitude_errors_deg,
    capture_references,
    make_phone,
    make_queries,
)
from surveyor.survey.evaluation import Evaluation, plot_cdf
from surveyor.survey.plan import GridPoint
from surveyor.workflows.evaluate import evaluate_stored
from surveyor.workflows.virtual import add_virtual_captures

#: Seeds the demo accepts: what every random generator it feeds takes (numpy's legacy seeding
#: and OpenCV's RNG stop at 32 bits).
MAX_SEED = 2**32 - 1


def check_seed(seed: int) -> int:
    """``seed`` if it is a whole number within 0…2³²−1, else one clear :class:`UserInputError`."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) <= MAX_SEED:
        raise UserInputError(f"--seed must be a whole number from 0 to {MAX_SEED}, got {seed}")
    return int(seed)


def capture_name(c: VirtualCapture | VirtualQuery) -> str:
    """``<point>_h<heading>``, the image name used in tables and the project file."""
    return f"{c.label}_h{c.heading}"


def label_errors(captures: list[VirtualCapture]) -> dict[str, float]:
    """What the labels actually err by: RMS position (m), RMS heading and tilt (deg)."""
    pos = np.array([c.label_C_w - c.true_C_w for c in captures])
    att = np.array([attitude_errors_deg(c.true_R_wc, c.label_R_wc) for c in captures])
    return {
        "position_rms_m": float(np.sqrt(np.mean(np.sum(pos**2, 1)))),
        "heading_rms_deg": float(np.sqrt(np.mean(att[:, 0] ** 2))),
        "heading_max_deg": float(np.max(np.abs(att[:, 0]))),
        "tilt_rms_deg": float(np.sqrt(np.mean(att[:, 1] ** 2))),
    }


@dataclass
class DemoResult:
    """What :func:`run` produced.

    Attributes
    ----------
    evaluation:
        Every method on every query.
    table:
        The printed summary table.
    references, queries:
        The captures (references labelled from the virtual devices), ready to be stored.
    files:
        Written files: ``summary``, ``cdf_3d``, ``cdf_2d``.
    seconds:
        Wall time of the run.
    """

    evaluation: Evaluation
    table: str
    references: list[VirtualCapture]
    queries: list[VirtualQuery]
    files: dict[str, Path]
    seconds: float


def run(
    out_dir: str | Path = "demo-out",
    seed: int = 0,
    progress: Progress | None = None,
    quick: bool = False,
    features: str = "sift",
    camera: CameraModel | None = None,
    building: VirtualBuilding | None = None,
) -> DemoResult:
    """The demo: survey the dense block, localize off-grid queries with every method, evaluate.

    Parameters
    ----------
    out_dir:
        Output folder (created): ``demo.survey`` (the project file: references with their device
        labels, the queries with their truth, cached features; every ``surveyor`` command works on
        it), ``summary.json`` (the ``surveyor evaluate`` JSON plus the table, the noise and the label
        errors), ``cdf_3d.png`` and ``cdf_2d.png``.
    seed:
        Seeds the building, the survey noise and the queries.
    progress:
        Progress sink (fraction, message); cancellable.
    quick:
        The middle 12 points and 6 queries instead of all 24 points and 12 queries (4 headings).
    features:
        Pose features (SIFT by default: clearly better poses for the same retrieval).
    camera:
        Camera of references and queries (default: the paper's, 912×684); a smaller one is faster.
    building:
        The virtual building (default ``VirtualBuilding(seed)``; tests pass a coarser one).
    """
    seed = check_seed(seed)
    if features not in DETECTORS:
        raise UserInputError(f"features must be one of {', '.join(DETECTORS)}, got {features!r}")
    out_dir = _output_folder(Path(out_dir))
    progress = progress or Progress()
    t0 = time.perf_counter()
    report(progress, 0.0, "building the virtual hall")
    building = building or VirtualBuilding(seed)
    rng = np.random.default_rng(seed)
    points = VirtualBuilding.dense_block()
    if quick:  # the middle half of the block
        points = points[6:18]
    # Four of the eight headings: the demo must finish in under two minutes on two cores, and
    # rendering the references is most of its time (the benchmark uses all eight).
    headings = (1, 3, 5, 7)
    refs = capture_references(
        building, points, BENCHMARK_NOISE, rng, headings, camera, progress=progress.sub(0.02, 0.45)
    )
    queries = _off_grid_queries(building, points, headings, 6 if quick else 12, rng, camera,
                                progress.sub(0.45, 0.5))
    # The survey goes through the project file exactly as a real one would, and is evaluated
    # from it by the same workflow as `surveyor evaluate --db OUT/demo.survey --stored-queries`.
    survey_path = out_dir / "demo.survey"
    report(progress, 0.5, f"writing {survey_path.name}")
    with create_survey(survey_path, site="virtual building", floor="scene II", overwrite=True) as survey:
        survey.set_setting("localizer", {"features": features, "seed": seed})
        add_virtual_captures(survey, [*refs, *queries], points=points)
        run_ = evaluate_stored(survey, methods=METHODS, progress=progress.sub(0.5, 0.98))
        run_.record(survey)
    table = run_.table(f"surveyor demo: {len(queries)} off-grid queries, {run_.n_references} references, "
                       f"features {features}, seed {seed}")
    files = _write_outputs(out_dir, run_.evaluation, table, refs, time.perf_counter() - t0)
    files["survey"] = survey_path
    report(progress, 1.0, "done")
    return DemoResult(run_.evaluation, table, refs, queries, files, time.perf_counter() - t0)


def _output_folder(out_dir: Path) -> Path:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserInputError(f"cannot create the output folder {out_dir}: {error.strerror}") from error
    return out_dir


def _write_outputs(out_dir: Path, evaluation: Evaluation, table: str, refs: list[VirtualCapture],
                   seconds: float) -> dict[str, Path]:
    """The CDF plots and ``summary.json`` (the evaluate JSON plus table, noise, label errors)."""
    files = {
        "cdf_3d": plot_cdf({m: evaluation.errors(m)[0] for m in METHODS}, out_dir / "cdf_3d.png",
                           "3D positioning error CDF"),
        "cdf_2d": plot_cdf({m: evaluation.errors(m)[1] for m in METHODS}, out_dir / "cdf_2d.png",
                           "2D positioning error CDF"),
        "summary": out_dir / "summary.json",
    }
    summary = evaluation.to_json()
    summary.update(table=table.splitlines(), noise=BENCHMARK_NOISE.as_dict(), labels=label_errors(refs),
                   seconds=seconds)
    write_text_atomic(files["summary"], json.dumps(summary, indent=2))
    return files


def _off_grid_queries(building: VirtualBuilding, points: list[GridPoint], headings: tuple[int, ...],
                      count: int, rng: np.random.Generator, camera: CameraModel | None,
                      progress: Progress) -> list[VirtualQuery]:
    """Queries between the grid points of the surveyed block, one surveyed heading each, taken
    with the user's phone (not the survey's)."""
    xs, ys = [p.x for p in points], [p.y for p in points]
    phone = make_phone(building, rng)
    queries: list[VirtualQuery] = []
    for i in range(count):
        place = GridPoint(f"Q{i + 1:02d}", float(rng.uniform(min(xs) + 0.15, max(xs) - 0.15)),
                          float(rng.uniform(min(ys), max(ys))), 1.5, "manual")
        heading = int(rng.choice(headings))
        queries += make_queries(building, [place], rng, headings=(heading,), camera=camera, phone=phone)
        report(progress, (i + 1) / count, f"query {place.label}")
    return queries


__all__ = ["DemoResult", "capture_name", "check_seed", "label_errors", "run"]
