"""The survey's own calibration of ``uncertainty_m``, cached in the project file.

A seeded sample of the survey's references is localized leave-one-out with every method (a
reference with a grid point without its whole point, one without a point without its nearest
neighbours too: :func:`left_out`), every other one with the reference's labelled attitude as the
query phone's prior (:func:`localization_plan`), and
:func:`surveyor.geometry.confidence.calibrate` turns the errors, freed of the labels' own noise
(:func:`with_label_noise`), against the raw radii into conformal scales per evidence family. The
scales are stored in the ``caches`` table under a key of the reference set, every solver parameter
except the scales themselves, the calibration procedure and the solver's source
(:func:`calibration_key`), so they are recomputed only when those change, and they reach the
solver through :class:`~surveyor.geometry.evidence.SolverParams` (``uncertainty_scales``) in
:meth:`surveyor.workflows.references.ReferenceSet.localizer`, where every workflow (CLI, GUI,
demo, benchmarks) builds its localizer.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from db import Capture, Survey
from surveyor import __version__, geometry
from surveyor.errors import UserInputError
from surveyor.geometry.confidence import Sample, UncertaintyCalibration, calibrate, label_noise_m2
from surveyor.geometry.methods import DEFAULT_METHOD, METHODS
from surveyor.geometry.pipeline import Localizer, LocalizerParams, ReferenceView
from surveyor.progress import Progress, report

#: Leave-one-out localizations of a calibration: distinct references first (every other one with
#: its labelled attitude as the phone prior), then, in a smaller survey, references again under
#: the other condition (:func:`localization_plan`). Distinct references are worth more to the
#: quantile than repeats (localizing one both ways mostly gave the same score on the real sets).
SAMPLE_SIZE = 48
#: Fewer references than this: no calibration, the raw radii (the conformal quantile needs
#: :data:`~surveyor.geometry.confidence.MIN_SAMPLES` scores of a method).
MIN_REFERENCES = 8
#: References drawn per group (grid point) into the sample: two headings of a point give the
#: label-noise estimate (:func:`~surveyor.geometry.confidence.label_noise_m2`) its pairs.
PER_GROUP = 2
#: A reference without a grid point (an imported walk or photo collection) is localized without
#: its nearest this share of the other references too: such a set is often far denser than the
#: places queries come from (a video walk's consecutive frames: docs/uncertainty.md), and a
#: leave-one-out against a neighbour that close is easier than any query and ends in other evidence
#: (PnP where queries end in lines). A grid point is left out whole instead; its neighbours are a
#: spacing away.
NEIGHBOUR_SHARE = 0.1
CACHE_PREFIX = "uncertainty-calibration"
#: Bump when the calibration procedure changes (its stored scales then no longer apply).
PROCEDURE = 2
_MEMO: dict[str, UncertaintyCalibration] = {}  # read-only surveys: calibrated once per process


def uncalibrated(params: LocalizerParams) -> LocalizerParams:
    """``params`` with the raw radii (no calibration scales)."""
    return dataclasses.replace(params, solver=dataclasses.replace(params.solver, uncertainty_scales=()))


def with_calibration(params: LocalizerParams, calibration: UncertaintyCalibration | None) -> LocalizerParams:
    """``params`` whose solver scales ``uncertainty_m`` by ``calibration`` (``None``: raw radii)."""
    scales = calibration.scales if calibration is not None else ()
    return dataclasses.replace(params, solver=dataclasses.replace(params.solver, uncertainty_scales=scales))


@functools.cache
def solver_code_digest() -> str:
    """SHA-256 of the solver's source (every module of :mod:`surveyor.geometry`): a changed solver
    changes its errors and raw radii, so a calibration made by another one must not be reused even
    when the version string is the same (read once per process)."""
    digest = hashlib.sha256()
    for path in sorted(Path(geometry.__file__).resolve().parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def calibration_key(views: Sequence[ReferenceView], captures: Sequence[Capture],
                    params: LocalizerParams) -> str:
    """Cache key: version, calibration procedure, solver source, every solver parameter but the
    scales, and the exact reference set (ids, point labels, feature counts, labels, stated σ)."""
    settings = dataclasses.asdict(uncalibrated(params))
    digest = hashlib.sha256(f"{__version__}:{PROCEDURE}:{solver_code_digest()}:"
                            f"{json.dumps(settings, sort_keys=True, default=str)}".encode())
    for view, capture in zip(views, captures, strict=True):
        counts = ",".join(f"{d}={len(f)}" for d, f in sorted(view.features.items()))
        digest.update(f"|{view.id}:{capture.point_label}:{counts}:{stated_noise_m2(capture)!r}".encode())
        digest.update(np.asarray(view.C_w, float).tobytes() + np.asarray(view.R_wc, float).tobytes())
    return f"{CACHE_PREFIX}:{digest.hexdigest()}"


def stated_noise_m2(capture: Capture) -> float:
    """The stated noise energy of a capture's position label (m², sum of the per-axis variances):
    the rangefinder fix's ``sigma_m`` stored with it by the capture session, else 0 (an imported
    pose is taken as exact)."""
    sigma = (getattr(capture, "rangefinder", None) or {}).get("sigma_m")
    try:
        values = [float(x) for x in sigma] if sigma is not None else []
    except (TypeError, ValueError):
        return 0.0
    return float(sum(v * v for v in values if math.isfinite(v)))


def sample_indices(n: int, size: int, seed: int, groups: Sequence[object | None] | None = None) -> list[int]:
    """A seeded sample of ``size`` of ``n`` reference indices (all when ``n <= size``), sorted:
    whole groups in a seeded order, at most :data:`PER_GROUP` references of each while others
    remain (``None`` or no groups: every reference its own)."""
    if n <= size:
        return list(range(n))
    rng = np.random.default_rng(seed)
    keys = [f"#{i}" if groups is None or groups[i] is None else str(groups[i]) for i in range(n)]
    members: dict[str, list[int]] = {}
    for i in rng.permutation(n):
        members.setdefault(keys[int(i)], []).append(int(i))
    order = list(members)
    chosen: list[int] = []
    for take in (slice(0, PER_GROUP), slice(PER_GROUP, None)):
        for key in order:
            chosen += members[key][take][: size - len(chosen)]
    return sorted(chosen)


def view_samples(localizer: Localizer, views: Sequence[ReferenceView], image_of: Callable[[int], np.ndarray],
                 groups: Sequence[object | None], noise_m2: Sequence[float] | None = None,
                 progress: Progress | None = None) -> tuple[list[Sample], int]:
    """Localize a seeded sample of ``views`` leave-one-group-out with every method, as
    :func:`localization_plan` says (with or without the reference's labelled attitude as the
    prior): the samples and how many references were localized. ``image_of(i)``: the image of
    view ``i``; ``groups[i]``: its grid point (its group is left out with it; ``None``: itself
    and its nearest neighbours, :func:`left_out`); ``noise_m2[i]``: its label's stated noise
    energy (default 0). The label noise shared within groups is estimated from the
    samples (:func:`label_noise_m2`) and the larger of the two is taken out of the scores."""
    chosen = sample_indices(len(views), SAMPLE_SIZE, localizer.params.seed, groups)
    samples: list[Sample] = []
    plan = localization_plan(chosen, localizer.params.seed)
    for j, (i, with_prior) in enumerate(plan):
        report(progress, j / len(plan), f"calibrating the uncertainty ({j + 1}/{len(plan)})")
        view = views[i]
        try:
            image = image_of(i)  # read again for a repeat: holding 48 images costs more
        except (UserInputError, KeyError):
            continue  # an unreadable reference image (damaged file) is left out of the sample
        stated = float(noise_m2[i]) if noise_m2 is not None else 0.0
        prior = view.R_wc if with_prior else None
        results = localizer.localize_all(image, view.camera, prior, view.name, METHODS,
                                         exclude=left_out(views, groups, i))
        for method, r in results.items():
            if r.position is None or r.method_used is None or not math.isfinite(r.uncertainty_m):
                continue
            offset = np.asarray(r.position, float) - np.asarray(view.C_w, float)
            samples.append(Sample(method, r.method_used, float(np.linalg.norm(offset)),
                                  float(r.uncertainty_m), stated, i,
                                  (float(offset[0]), float(offset[1]), float(offset[2]))))
    report(progress, 1.0, f"uncertainty calibrated on {len(chosen)} references")
    return with_label_noise(samples, groups), len(chosen)


def localization_plan(chosen: Sequence[int], seed: int) -> list[tuple[int, bool]]:
    """``(reference index, with prior)`` of every calibration localization: each chosen reference
    once, every other one with its prior; a survey smaller than :data:`SAMPLE_SIZE` spends the
    rest of that budget on a seeded choice of its references again under the other condition, so
    its sample holds both conditions of as many references as the budget allows."""
    plan = [(i, bool(j % 2)) for j, i in enumerate(chosen)]
    spare = SAMPLE_SIZE - len(chosen)
    if spare > 0 and chosen:
        again = sorted(int(j) for j in np.random.default_rng(seed + 1).permutation(len(chosen))[:spare])
        plan += [(chosen[j], not j % 2) for j in again]
    return plan


def left_out(views: Sequence[ReferenceView], groups: Sequence[object | None], i: int) -> set[object]:
    """Ids of the references left out when view ``i`` is localized: its grid point's, or, without
    one, itself and its nearest :data:`NEIGHBOUR_SHARE` of the others (by labelled position)."""
    point = groups[i]
    if point is not None:
        return {v.id for v, g in zip(views, groups, strict=True) if g == point} | {views[i].id}
    others = [k for k in range(len(views)) if k != i]
    drop = int(NEIGHBOUR_SHARE * len(others))
    C = np.asarray(views[i].C_w, float)
    near = sorted(others, key=lambda k: float(np.linalg.norm(np.asarray(views[k].C_w, float) - C)))[:drop]
    return {views[i].id} | {views[k].id for k in near}


def with_label_noise(samples: Sequence[Sample], groups: Sequence[object | None]) -> list[Sample]:
    """``samples`` whose ``noise_m2`` is at least the label noise estimated from their default
    method's offsets (the first of each reference: a repeat is not an independent error), grouped
    by grid point (:func:`label_noise_m2`)."""
    first: dict[int, tuple[float, float, float]] = {}  # reference → its first default-method offset
    for s in samples:
        if (s.method == DEFAULT_METHOD and s.offset is not None and s.ref is not None
                and groups[s.ref] is not None):
            first.setdefault(s.ref, s.offset)
    estimate = label_noise_m2(list(first.values()), [groups[i] for i in first])
    grouped = {i for i, g in enumerate(groups) if g is not None}
    return [dataclasses.replace(s, noise_m2=max(s.noise_m2, estimate)) if s.ref in grouped else s
            for s in samples]


def calibrate_views(localizer: Localizer, views: Sequence[ReferenceView],
                    image_of: Callable[[int], np.ndarray], groups: Sequence[object | None],
                    progress: Progress | None = None,
                    noise_m2: Sequence[float] | None = None) -> UncertaintyCalibration:
    """The calibration of ``localizer`` over ``views`` (run with the raw radii whatever its params
    carry; they are restored after)."""
    return _raw_calibration(
        localizer, lambda: view_samples(localizer, views, image_of, groups, noise_m2, progress))


def _raw_calibration(localizer: Localizer,
                     collect: Callable[[], tuple[list[Sample], int]]) -> UncertaintyCalibration:
    """:func:`calibrate` of the samples ``collect()`` localizes with ``localizer`` at the raw radii
    (its params are restored after)."""
    kept = localizer.params
    localizer.params = uncalibrated(kept)
    try:
        samples, n = collect()
    finally:
        localizer.params = kept
    return calibrate(samples, references=n)


def leave_one_out_samples(survey: Survey, localizer: Localizer, views: Sequence[ReferenceView],
                          captures: Sequence[Capture],
                          progress: Progress | None = None) -> tuple[list[Sample], int]:
    """:func:`view_samples` of the survey's references (images read from the file when their turn comes)."""
    by_view = {v.id: c for v, c in zip(views, captures, strict=True)}
    return view_samples(localizer, views, lambda i: survey.image(by_view[views[i].id].id),
                        [c.point_label for c in captures], [stated_noise_m2(c) for c in captures], progress)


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
        calibration = _raw_calibration(
            localizer, lambda: leave_one_out_samples(survey, localizer, views, captures, progress))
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
