"""The survey's own calibration of ``uncertainty_m``, cached in the project file.

A seeded sample of the survey's references is localized leave-one-out (each from the others, its
grid point left out) with every method, half of them with the reference's labelled attitude as the
query phone's prior, and :func:`surveyor.geometry.confidence.calibrate` turns the errors against
the raw radii into conformal scales per evidence family. The scales are stored in the ``caches``
table under a key of the reference set (ids, labels, features) and every solver parameter except
the scales themselves, so they are recomputed only when those change, and they reach the solver
through :class:`~surveyor.geometry.evidence.SolverParams` (``uncertainty_scales``) in
:meth:`surveyor.workflows.references.ReferenceSet.localizer`, where every workflow (CLI, GUI,
demo, benchmarks) builds its localizer.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Callable, Sequence

import numpy as np

from db import Capture, Survey
from surveyor import __version__
from surveyor.errors import UserInputError
from surveyor.geometry.confidence import Sample, UncertaintyCalibration, calibrate
from surveyor.geometry.methods import METHODS
from surveyor.geometry.pipeline import Localizer, LocalizerParams, ReferenceView
from surveyor.progress import Progress, report

#: References localized for a calibration (all of them when the survey has fewer).
SAMPLE_SIZE = 24
#: Fewer references than this: no calibration, the raw radii (the conformal quantile needs
#: :data:`~surveyor.geometry.confidence.MIN_SAMPLES` scores of a method).
MIN_REFERENCES = 8
CACHE_PREFIX = "uncertainty-calibration"
_MEMO: dict[str, UncertaintyCalibration] = {}  # read-only surveys: calibrated once per process


def uncalibrated(params: LocalizerParams) -> LocalizerParams:
    """``params`` with the raw radii (no calibration scales)."""
    return dataclasses.replace(params, solver=dataclasses.replace(params.solver, uncertainty_scales=()))


def with_calibration(params: LocalizerParams, calibration: UncertaintyCalibration | None) -> LocalizerParams:
    """``params`` whose solver scales ``uncertainty_m`` by ``calibration`` (``None``: raw radii)."""
    scales = calibration.scales if calibration is not None else ()
    return dataclasses.replace(params, solver=dataclasses.replace(params.solver, uncertainty_scales=scales))


def calibration_key(views: Sequence[ReferenceView], captures: Sequence[Capture],
                    params: LocalizerParams) -> str:
    """Cache key: version, every solver parameter but the scales, and the exact reference set."""
    settings = dataclasses.asdict(uncalibrated(params))
    digest = hashlib.sha256(f"{__version__}:{json.dumps(settings, sort_keys=True, default=str)}".encode())
    for view, capture in zip(views, captures, strict=True):
        counts = ",".join(f"{d}={len(f)}" for d, f in sorted(view.features.items()))
        digest.update(f"|{view.id}:{capture.point_label}:{counts}".encode())
        digest.update(np.asarray(view.C_w, float).tobytes() + np.asarray(view.R_wc, float).tobytes())
    return f"{CACHE_PREFIX}:{digest.hexdigest()}"


def sample_indices(n: int, size: int, seed: int) -> list[int]:
    """A seeded sample of ``size`` of ``n`` reference indices (all when ``n <= size``), sorted."""
    if n <= size:
        return list(range(n))
    return sorted(int(i) for i in np.random.default_rng(seed).choice(n, size, replace=False))


def view_samples(localizer: Localizer, views: Sequence[ReferenceView], image_of: Callable[[int], np.ndarray],
                 groups: Sequence[object | None],
                 progress: Progress | None = None) -> tuple[list[Sample], int]:
    """Localize a seeded sample of ``views`` leave-one-group-out with every method: the samples
    and how many references were localized. ``image_of(i)``: the image of view ``i``;
    ``groups[i]``: its grid point (its group is left out with it; ``None``: only itself)."""
    chosen = sample_indices(len(views), SAMPLE_SIZE, localizer.params.seed)
    samples: list[Sample] = []
    for j, i in enumerate(chosen):
        report(progress, j / len(chosen), f"calibrating the uncertainty ({j + 1}/{len(chosen)})")
        view, point = views[i], groups[i]
        group = {v.id for v, g in zip(views, groups, strict=True) if point is not None and g == point}
        prior = view.R_wc if j % 2 else None  # half with the phone attitude the reference was labelled with
        try:
            image = image_of(i)
        except (UserInputError, KeyError):
            continue  # an unreadable reference image (damaged file) is left out of the sample
        results = localizer.localize_all(image, view.camera, prior, view.name, METHODS,
                                         exclude=group | {view.id})
        for method, r in results.items():
            if r.position is None or r.method_used is None or not math.isfinite(r.uncertainty_m):
                continue
            error = float(np.linalg.norm(np.asarray(r.position) - np.asarray(view.C_w)))
            samples.append(Sample(method, r.method_used, error, float(r.uncertainty_m)))
    report(progress, 1.0, f"uncertainty calibrated on {len(chosen)} references")
    return samples, len(chosen)


def calibrate_views(localizer: Localizer, views: Sequence[ReferenceView],
                    image_of: Callable[[int], np.ndarray], groups: Sequence[object | None],
                    progress: Progress | None = None) -> UncertaintyCalibration:
    """The calibration of ``localizer`` over ``views`` (run with the raw radii whatever its params
    carry; they are restored after)."""
    kept = localizer.params
    localizer.params = uncalibrated(kept)
    try:
        samples, n = view_samples(localizer, views, image_of, groups, progress)
    finally:
        localizer.params = kept
    return calibrate(samples, references=n)


def leave_one_out_samples(survey: Survey, localizer: Localizer, views: Sequence[ReferenceView],
                          captures: Sequence[Capture],
                          progress: Progress | None = None) -> tuple[list[Sample], int]:
    """:func:`view_samples` of the survey's references (images read from the file when their turn comes)."""
    by_view = {v.id: c for v, c in zip(views, captures, strict=True)}
    return view_samples(localizer, views, lambda i: survey.image(by_view[views[i].id].id),
                        [c.point_label for c in captures], progress)


def survey_calibration(survey: Survey, localizer: Localizer, views: Sequence[ReferenceView],
                       captures: Sequence[Capture],
                       progress: Progress | None = None) -> UncertaintyCalibration | None:
    """The calibration of this reference set and these parameters: from the file's cache, else
    computed now (and cached unless the file is read-only); ``None`` with too few references."""
    if len(views) < MIN_REFERENCES:
        return None
    key = calibration_key(views, captures, localizer.params)
    if key in _MEMO:
        return _MEMO[key]
    blob = survey.cache(key)
    calibration = UncertaintyCalibration.from_bytes(blob) if blob is not None else None
    if calibration is None:
        kept = localizer.params
        localizer.params = uncalibrated(kept)
        try:
            samples, n = leave_one_out_samples(survey, localizer, views, captures, progress)
        finally:
            localizer.params = kept
        calibration = calibrate(samples, references=n)
        if not survey.readonly:
            survey.put_cache(key, calibration.to_bytes())
    _MEMO[key] = calibration
    return calibration


def calibrate_localizer(survey: Survey, localizer: Localizer, views: Sequence[ReferenceView],
                        captures: Sequence[Capture],
                       progress: Progress | None = None) -> UncertaintyCalibration | None:
    """Apply the survey's calibration to ``localizer`` (its ``params.solver.uncertainty_scales``)."""
    calibration = survey_calibration(survey, localizer, views, captures, progress)
    localizer.params = with_calibration(localizer.params, calibration)
    return calibration
