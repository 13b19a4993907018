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

import cv2
import numpy as np

from surveyor.errors import UserInputError
from surveyor.progress import Progress, report

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class Query:
    """A query image with its optional ground truth (metres) and phone attitude prior."""

    name: str
    image: np.ndarray
    truth: np.ndarray | None = None
    prior_R_wc: np.ndarray | None = None


def load_references(
    path: Path, detectors: Sequence[str], max_features: int = 2000, progress: Progress | None = None
) -> list:
    """The project's reference captures as :class:`~surveyor.geometry.pipeline.ReferenceView`."""
    from db import open_survey

    store = open_survey(path)
    try:
        return [view for _, view in _reference_views(store, detectors, max_features, progress)]
    finally:
        store.close()


def _reference_views(
    store, detectors: Sequence[str], max_features: int, progress: Progress | None
) -> list[tuple]:
    """``[(capture, ReferenceView)]`` of the reference captures of an open survey.

    Features come from the project's cache; missing ones are extracted and cached.
    """
    from surveyor.geometry.features import Features, extract_features
    from surveyor.geometry.pipeline import ReferenceView

    captures = store.captures("reference")
    if not captures:
        raise UserInputError("the project has no reference captures yet: survey some points first")
    cached = {det: store.features_for(det) for det in detectors}
    cameras: dict = {}
    out = []
    for i, capture in enumerate(captures):
        report(progress, i / len(captures), f"features of {capture.name}")
        if capture.camera_id not in cameras:
            cameras[capture.camera_id] = store.camera(capture.camera_id)
        features = {}
        image = None
        for det in detectors:
            blob = cached[det].get(capture.id)
            if blob is not None:
                stored = Features.from_bytes(blob)
                if len(stored) <= max_features:  # a cache of more keypoints than asked for is not used
                    features[det] = stored
                    continue
            if image is None:
                image = store.image(capture.id)
            features[det] = extract_features(image, det, max_features)
            store.put_features(capture.id, det, features[det].to_bytes(), len(features[det]))
        out.append(
            (
                capture,
                ReferenceView(
                    capture.id,
                    capture.name,
                    cameras[capture.camera_id],
                    capture.rotation_wc,
                    capture.position,
                    features,
                ),
            )
        )
    report(progress, 1.0, f"{len(out)} references")
    return out


def localizability(
    path: Path, params, methods: Sequence[str] | None = None, progress: Progress | None = None
):
    """The leave-one-point-out check of the project's references (a
    :class:`~surveyor.survey.localizability.LocalizabilityReport`)."""
    from db import open_survey
    from surveyor.survey.localizability import SurveyReference, run_localizability

    store = open_survey(path)
    try:
        detectors = tuple(dict.fromkeys((params.retrieval_features, params.features)))
        views = _reference_views(
            store, detectors, params.max_features, progress.sub(0.0, 0.2) if progress else None
        )
        references = [
            SurveyReference(
                view, lambda cid=capture.id: store.image(cid), capture.point_label, capture.heading
            )
            for capture, view in views
        ]
        return run_localizability(
            references, params, progress.sub(0.2, 1.0) if progress else None, methods=methods
        )
    finally:
        store.close()


def build_localizer(path: Path, params, progress: Progress | None = None):
    """A :class:`~surveyor.geometry.pipeline.Localizer` over the project's references."""
    from surveyor.geometry.pipeline import Localizer

    detectors = tuple(dict.fromkeys((params.retrieval_features, params.features)))
    references = load_references(
        path, detectors, params.max_features, progress.sub(0.0, 0.8) if progress else None
    )
    return Localizer(references, params, progress.sub(0.8, 1.0) if progress else None)


def localize_queries(
    localizer, camera, queries: Sequence[Query], methods: Sequence[str], progress: Progress | None = None
) -> list[dict]:
    """``[{method: LocalizationResult}]`` for each query (one retrieval and pose set per query)."""
    results = []
    for i, query in enumerate(queries):
        report(progress, i / max(len(queries), 1), f"localizing {query.name}")
        results.append(localizer.localize_all(query.image, camera, query.prior_R_wc, query.name, methods))
    report(progress, 1.0, f"{len(queries)} queries")
    return results


def read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise UserInputError(f"{path}: not an image OpenCV can read")
    return image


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
        image_path = path.parent / row["image"]
        queries.append(Query(Path(row["image"]).name, read_image(image_path), truth))
    if not queries:
        raise UserInputError(f"{path}: no rows")
    return queries


def virtual_queries(
    labels: Sequence[str], seed: int, camera, headings: Sequence[int] = (1,), progress: Progress | None = None
) -> list[Query]:
    """Demo queries in the virtual building at grid points ``labels`` (benchmark query noise)."""
    from surveyor.sim.building import VirtualBuilding
    from surveyor.sim.world import make_queries
    from surveyor.ui.demo_world import virtual_building

    building = virtual_building(seed)
    block = {p.label: p for p in VirtualBuilding.dense_block()}
    points = [block[label] for label in labels]
    made = make_queries(
        building, points, np.random.default_rng(seed + 1), headings=headings, camera=camera, progress=progress
    )
    return [Query(f"query_{q.label}_h{q.heading}.png", q.image, q.true_C_w, q.phone_R_wc) for q in made]


# -- capture --------------------------------------------------------------------------------------
@dataclass
class Shot:
    """One shot at the shutter, assessed and ready to commit.

    Attributes
    ----------
    image:
        The still (BGR uint8); ``encoded`` its JPEG bytes as stored.
    timestamp:
        Shutter time on the devices' clock (s).
    attitude:
        The phone's :class:`~surveyor.devices.base.AttitudeEstimate` over the hold window, or ``None``.
    fix:
        The :class:`~surveyor.survey.position.PositionFix` from the rangefinder readings.
    quality:
        The :class:`~surveyor.survey.quality.QualityReport` of the shot.
    samples:
        Raw phone samples of the hold window (``db.SensorSample``).
    """

    image: np.ndarray
    encoded: bytes
    timestamp: float
    attitude: object | None
    fix: object
    quality: object
    samples: list


def measure_readings(rangefinder, suggestions, aim=None, progress: Progress | None = None) -> list:
    """One rangefinder reading per suggested ``(plane, direction, expected_m)``.

    ``aim(direction)`` points the (virtual) rangefinder along a world direction before each
    reading; with a real device the operator aims it by hand. Returns the
    :class:`~surveyor.survey.position.RangeReading` list.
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
    return readings


def take_shot(
    camera,
    phone,
    target,
    planned,
    readings,
    references,
    quality_settings,
    *,
    hold_window_s: float,
    phone_url: str = "",
    progress: Progress | None = None,
) -> Shot:
    """Take a still, read the attitude over the hold window before it, and assess the shot.

    Parameters
    ----------
    camera, phone:
        Devices (``phone`` may be ``None``: the heading checks then fail).
    target:
        The :class:`~surveyor.survey.walk.Target` shot.
    planned:
        ``(3,)`` planned camera centre, metres.
    readings, references:
        Rangefinder readings of this point and the floor's reference planes (``None``: plan only).
    quality_settings:
        :class:`~surveyor.survey.quality.QualitySettings`.
    hold_window_s:
        Length of the hold-still window ending at the shutter, seconds.
    """
    from db import SensorSample
    from surveyor.devices.base import DeviceError
    from surveyor.geometry.attitude import yaw_pitch_roll
    from surveyor.survey.position import FloorReferences, position_from_readings
    from surveyor.survey.quality import assess_capture

    report(progress, 0.0, "still")
    frame = camera.capture_still()
    t = frame.timestamp
    report(progress, 0.4, "attitude")
    attitude, samples, phone_age = None, [], None
    if phone is not None:
        try:
            attitude = phone.attitude_at(t - hold_window_s / 2, hold_window_s)
            phone_age = max(0.0, t - phone.newest_t())
        except DeviceError:
            attitude = None  # reported by the heading and age checks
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
    fix = position_from_readings(
        readings if references is not None else [],
        references if references is not None else FloorReferences(),
        planned=planned,
    )
    ages = {"phone": phone_age}
    if readings:
        ages["rangefinder"] = max(0.0, t - max(r.timestamp for r in readings if r.timestamp is not None))
    kwargs = {}
    if attitude is not None:
        yaw, pitch, roll = yaw_pitch_roll(attitude.R_wc)
        kwargs = {
            "yaw_rad": yaw,
            "pitch_rad": pitch,
            "roll_rad": roll,
            "target_heading": target.heading,
            "spread_deg": float(np.degrees(attitude.spread_rad)),
        }
    report(progress, 0.6, "quality")
    quality = assess_capture(
        quality_settings,
        image=frame.image,
        reading_ages_s=ages,
        deviation_m=fix.deviation_m,
        extra=[fix.check()],
        **kwargs,
    )
    ok, encoded = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    if not ok:
        raise UserInputError("could not encode the still as JPEG")
    report(progress, 1.0, str(quality.verdict))
    return Shot(frame.image, encoded.tobytes(), t, attitude, fix, quality, samples)
