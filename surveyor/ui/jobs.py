"""The long jobs the GUI runs on its workers: plain functions ``fn(..., progress)`` (no Qt).

Orange3's pattern: each is a module-level function taking its inputs and a
:class:`~surveyor.progress.Progress`; the tab submits it to its
:class:`~surveyor.ui.worker.TaskRunner`. A job that reads the project opens its own connection
to the file (SQLite connections are not shared across threads).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from db import localization, open_survey
from surveyor.errors import UserInputError
from surveyor.fileio import read_image
from surveyor.progress import Progress, report

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class Query:
    """A query image with its optional ground truth (metres) and phone attitude prior."""

    name: str
    image: np.ndarray
    truth: np.ndarray | None = None
    prior_R_wc: np.ndarray | None = None


def localizability(
    path: Path, params, methods: Sequence[str] | None = None, progress: Progress | None = None
):
    """The leave-one-point-out check of the project's references (a
    :class:`~surveyor.survey.localizability.LocalizabilityReport`); reference features come from
    the project's cache (:func:`db.localization.load_references`)."""
    from surveyor.survey.localizability import run_localizability

    with open_survey(path) as store:
        captures = store.captures("reference")
        views, _ = localization.load_references(
            store, _detectors(params), max_features=params.max_features, captures=captures,
            progress=progress.sub(0.0, 0.2) if progress else None,
        )
        return run_localizability(
            localization.survey_references(store, views, captures), params,
            progress.sub(0.2, 1.0) if progress else None, methods=methods,
        )


def build_localizer(path: Path, params, progress: Progress | None = None):
    """A :class:`~surveyor.geometry.pipeline.Localizer` over the project's references, with the
    reference features and the retrieval index cached in the project file
    (:func:`db.localization.build_localizer`)."""
    with open_survey(path) as store:
        views, _ = localization.load_references(
            store, _detectors(params), max_features=params.max_features,
            progress=progress.sub(0.0, 0.8) if progress else None,
        )
        return localization.build_localizer(
            store, views, params, progress.sub(0.8, 1.0) if progress else None
        )


def _detectors(params) -> tuple[str, ...]:
    return tuple(dict.fromkeys((params.retrieval_features, params.features)))


def localize_queries(
    localizer, cameras, queries: Sequence[Query], methods: Sequence[str], progress: Progress | None = None
) -> list[dict]:
    """``[{method: LocalizationResult}]`` for each query (one retrieval and pose set per query);
    ``cameras[i]`` are the intrinsics of ``queries[i]``."""
    results = []
    for i, (query, camera) in enumerate(zip(queries, cameras, strict=True)):
        report(progress, i / max(len(queries), 1), f"localizing {query.name}")
        results.append(localizer.localize_all(query.image, camera, query.prior_R_wc, query.name, methods))
    report(progress, 1.0, f"{len(queries)} queries")
    return results


def queries_from_files(paths: Sequence[Path]) -> list[Query]:
    return [Query(Path(p).name, read_image(Path(p))) for p in paths]


def queries_from_folder(folder: Path) -> list[Query]:
    paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise UserInputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return queries_from_files(paths)


def queries_from_csv(path: Path) -> list[Query]:
    """A query CSV ``image,x,y,z`` (paths relative to the CSV's folder) with ground truth in metres."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as error:
        raise UserInputError(f"cannot read {path}: {error}") from None
    reader = csv.DictReader(text.splitlines())
    missing = {"image", "x", "y", "z"} - set(reader.fieldnames or [])
    if missing:
        raise UserInputError(f"{path}: missing column(s) {', '.join(sorted(missing))} (need image,x,y,z)")
    queries = []
    for line, row in enumerate(reader, start=2):
        try:
            truth = np.array([float(row["x"]), float(row["y"]), float(row["z"])])
        except (TypeError, ValueError):
            raise UserInputError(f"{path} line {line}: x, y, z must be numbers") from None
        queries.append(Query(Path(row["image"]).name, read_image(path.parent / row["image"]), truth))
    if not queries:
        raise UserInputError(f"{path}: no rows")
    return queries


def virtual_queries(
    building, labels: Sequence[str], seed: int, camera, headings: Sequence[int] = (1,),
    progress: Progress | None = None,
) -> list[Query]:
    """Demo queries at grid points ``labels`` of the surveyed virtual ``building``.

    ``seed`` draws the benchmark query noise only: the building must be the one the references
    were captured in (another building's textures match nothing).
    """
    from surveyor.sim.building import VirtualBuilding
    from surveyor.sim.world import make_queries

    block = {p.label: p for p in VirtualBuilding.dense_block()}
    points = [block[label] for label in labels]
    made = make_queries(
        building, points, np.random.default_rng(seed + 1), headings=headings, camera=camera, progress=progress
    )
    return [Query(f"query_{q.label}_h{q.heading}.png", q.image, q.true_C_w, q.phone_R_wc) for q in made]


# -- capture --------------------------------------------------------------------------------------
@dataclass
class Measured:
    """Rangefinder readings (:class:`~surveyor.survey.position.RangeReading`) taken at point ``label``."""

    label: str
    readings: list


def measure_readings(
    rangefinder, suggestions, aim=None, label: str = "", progress: Progress | None = None
) -> Measured:
    """One rangefinder reading per suggested ``(plane, direction, expected_m)`` at point ``label``.

    ``aim(direction)`` points the (virtual) rangefinder along a world direction before each
    reading; with a real device the operator aims it by hand. The device's own mount offset
    (``serial:…?offset_m=``) is already in its distances; the session adds none.
    """
    from surveyor.survey.position import RangeReading

    readings = []
    for i, (plane, direction, _expected) in enumerate(suggestions):
        report(progress, i / max(len(suggestions), 1), f"measuring {direction} to {plane.name}")
        if aim is not None:
            aim(direction)
        reading = rangefinder.measure_distance_m()
        readings.append(RangeReading(plane.name, direction, reading.distance_m, reading.timestamp))
    if aim is not None:
        aim(None)
    report(progress, 1.0, f"{len(readings)} readings")
    return Measured(label, readings)


@dataclass
class Still:
    """A still taken at the shutter with the phone's raw samples of the hold window before it.

    Attributes
    ----------
    image:
        BGR uint8.
    timestamp:
        Shutter time on the devices' clock (s).
    samples:
        ``db.SensorSample`` list of the hold window (stored with the capture).
    """

    image: np.ndarray
    timestamp: float
    samples: list


def take_still(
    camera, phone, hold_window_s: float, *, phone_url: str = "", progress: Progress | None = None
) -> Still:
    """Take a still and collect the phone's samples of the ``hold_window_s`` seconds before it.

    The checks and the record are the :class:`~surveyor.survey.session.CaptureSession`'s; this
    only does the device I/O, off the GUI thread. ``phone`` may be ``None``.
    """
    from db import SensorSample

    report(progress, 0.0, "still")
    frame = camera.capture_still()
    t = frame.timestamp
    samples = []
    if phone is not None:
        samples = [
            SensorSample(
                {"acc": "accelerometer", "mag": "magnetometer"}.get(s.sensor, s.sensor),
                s.t,
                *s.xyz,
                source=phone_url,
            )
            for s in phone.samples(t - hold_window_s)
            if s.t <= t
        ]
    report(progress, 1.0, "still taken")
    return Still(frame.image, t, samples)
