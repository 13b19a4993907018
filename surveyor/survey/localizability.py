"""The localizability check: leave-one-out localization of every reference with the real solver.

Before leaving the building the team wants proof that the database localizes well. Each
reference image is treated as a query and localized against the *other* references with the
same :class:`~surveyor.geometry.pipeline.Localizer` users get; its labelled position is the
truth. The per-capture error vectors go on the plan as arrows, the summary
(:mod:`surveyor.survey.evaluation`) into the coverage report.

By default a whole grid point is left out (``leave_out="point"``): the other headings at the same
point share the query's camera centre, so against them the relative pose is a pure rotation with
no usable baseline, and a real user is never exactly at a reference point either. With
``leave_out="capture"`` only the image itself is left out.

:func:`run_localizability` is a long task: it reports to a
:class:`~surveyor.progress.Progress` and stops (raising
:class:`~surveyor.progress.Cancelled`) at the next query once cancelled.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.pipeline import LocalizationResult, Localizer, LocalizerParams, ReferenceView
from surveyor.progress import Progress, report
from surveyor.survey.evaluation import Evaluation, MethodSummary, collect

LEAVE_OUT = ("point", "capture")


@dataclass
class SurveyReference:
    """A reference of the survey as the check needs it.

    Attributes
    ----------
    view:
        The reference (features, camera, labelled ``R_wc`` and ``C_w``); its ``C_w`` is the truth.
    image:
        The image (H×W×3 uint8) or a function returning it (loaded only when its turn comes).
    point:
        Grid point label, used to leave the whole point out (``None``: on its own).
    heading:
        1…8 or ``None``.
    """

    view: ReferenceView
    image: np.ndarray | Callable[[], np.ndarray]
    point: str | None = None
    heading: int | None = None

    def load_image(self) -> np.ndarray:
        return self.image() if callable(self.image) else self.image


@dataclass(frozen=True)
class LooEntry:
    """The leave-one-out localization of one reference.

    Attributes
    ----------
    id, name, point, heading:
        Which reference.
    truth:
        ``(3,)`` labelled position, metres.
    results:
        Method → :class:`~surveyor.geometry.pipeline.LocalizationResult`.
    """

    id: object
    name: str
    point: str | None
    heading: int | None
    truth: np.ndarray
    results: dict[str, LocalizationResult]

    def error_vector(self, method: str) -> np.ndarray:
        """Estimate minus truth, ``(3,)`` metres; NaN when not localized."""
        result = self.results.get(method)
        if result is None or result.position is None:
            return np.full(3, np.nan)
        return np.asarray(result.position, dtype=np.float64) - self.truth


@dataclass(frozen=True)
class LocalizabilityReport:
    """The outcome of :func:`run_localizability`.

    Attributes
    ----------
    entries:
        One per reference, in input order.
    method:
        The method whose numbers the summary shows (the localizer's default).
    evaluation:
        Per-method errors and summaries (``surveyor evaluate`` numbers).
    leave_out:
        ``"point"`` or ``"capture"``.
    """

    entries: tuple[LooEntry, ...]
    method: str
    evaluation: Evaluation
    leave_out: str

    @property
    def methods(self) -> list[str]:
        return list(self.evaluation.estimates)

    def summary(self, method: str | None = None) -> MethodSummary:
        """Error statistics (metres) of ``method`` (default: the report's method)."""
        return self.evaluation.summaries()[method or self.method]

    def error_vectors(self, method: str | None = None) -> np.ndarray:
        """``(N, 3)`` estimate − truth per reference, metres (NaN rows for failures)."""
        method = method or self.method
        return np.array([e.error_vector(method) for e in self.entries]).reshape(-1, 3)

    def errors_3d(self, method: str | None = None) -> np.ndarray:
        """``(N,)`` 3D error per reference, metres (NaN for failures), for the CDF."""
        return np.linalg.norm(self.error_vectors(method), axis=1)

    def per_point(self, method: str | None = None) -> dict[str, tuple[float, int]]:
        """Grid point label → (mean 3D error of its localized captures in m, failures), for the plan.

        The mean is NaN when none of the point's captures was localized.
        """
        errors = self.errors_3d(method)
        grouped: dict[str, list[float]] = {}
        for entry, err in zip(self.entries, errors, strict=True):
            if entry.point is not None:
                grouped.setdefault(entry.point, []).append(float(err))
        out = {}
        for label, values in grouped.items():
            ok = [v for v in values if math.isfinite(v)]
            out[label] = (float(np.mean(ok)) if ok else math.nan, len(values) - len(ok))
        return out

    def failures(self, method: str | None = None) -> list[tuple[LooEntry, str]]:
        """References that could not be localized, with the reason."""
        method = method or self.method
        return [(e, e.results[method].error or "not localized") for e in self.entries
                if e.results[method].position is None]

    def worst(self, count: int = 10, method: str | None = None) -> list[tuple[LooEntry, float]]:
        """The ``count`` largest errors (failures first, as infinite), for the report's table."""
        errors = self.errors_3d(method)
        ranked = sorted(zip(self.entries, errors, strict=True),
                        key=lambda pair: -math.inf if not math.isfinite(pair[1]) else -pair[1])
        return [(e, float(err)) for e, err in ranked[:count]]

    def coverage_summary(self) -> dict[str, float | int | str]:
        """The coverage JSON's ``localizability``: ``mean_3d``, ``p90_3d`` (m) plus details."""
        s = self.summary()
        return {"mean_3d": s.mean_3d, "p90_3d": s.p90_3d, "median_3d": s.median_3d,
                "failures": s.failures, "n": s.n, "method": self.method, "leave_out": self.leave_out}

    def to_json(self) -> dict[str, object]:
        """The ``surveyor evaluate --leave-one-out --json`` object plus per-capture details."""
        data = self.evaluation.to_json()
        data["leave_out"] = self.leave_out
        for row, entry in zip(data["per_query"], self.entries, strict=True):
            row.update(id=entry.id if isinstance(entry.id, int | str) else str(entry.id),
                       point=entry.point, heading=entry.heading,
                       errors={m: r.error for m, r in entry.results.items() if r.error})
        return data


@dataclass(frozen=True)
class LooJob:
    """One reference to localize from the others.

    Attributes
    ----------
    index:
        Position in the check's references.
    exclude:
        :attr:`ReferenceView.id` values left out with it (its group).
    reason:
        Why it cannot be localized (too few other references for ``k``), ``""`` when it can.
    """

    index: int
    exclude: frozenset
    reason: str = ""


#: ``executor(localizer, references, jobs, methods, use_phone_attitude, progress)`` → one
#: method → result dict per job, in the order of ``jobs``.
LooExecutor = Callable[[Localizer, Sequence[SurveyReference], Sequence[LooJob], tuple[str, ...], bool,
                        Progress | None], list[dict[str, LocalizationResult]]]


def loo_jobs(references: Sequence[SurveyReference], groups: Sequence[Sequence[int]], k: int) -> list[LooJob]:
    """One job per reference, group by group (the order the serial run localizes them in)."""
    jobs: list[LooJob] = []
    for group in groups:
        n_others = len(references) - len(group)
        reason = f"only {n_others} other references for k = {k}" if n_others < k else ""
        exclude = frozenset(references[i].view.id for i in group)
        jobs.extend(LooJob(i, exclude, reason) for i in group)
    return jobs


def localize_serially(localizer: Localizer, references: Sequence[SurveyReference], jobs: Sequence[LooJob],
                      methods: tuple[str, ...], use_phone_attitude: bool,
                      progress: Progress | None) -> list[dict[str, LocalizationResult]]:
    """The default :data:`LooExecutor`: every job in this process, in order; each image is loaded
    only when its turn comes; cancelling stops before the next one."""
    out = []
    for n, job in enumerate(jobs):
        ref = references[job.index]
        report(progress, n / len(jobs), f"localizing {ref.view.name} ({n + 1}/{len(jobs)})")
        prior = ref.view.R_wc if use_phone_attitude else None
        out.append(localizer.localize_all(ref.load_image(), ref.view.camera, prior_R_wc=prior,
                                          name=ref.view.name, methods=methods, exclude=job.exclude))
    return out


def _groups(references: Sequence[SurveyReference], leave_out: str) -> list[list[int]]:
    """Indices of the references left out together, in input order of first appearance."""
    groups: dict[object, list[int]] = {}
    for i, ref in enumerate(references):
        key = ("point", ref.point) if leave_out == "point" and ref.point is not None else ("capture", i)
        groups.setdefault(key, []).append(i)
    return list(groups.values())


def run_localizability(references: Sequence[SurveyReference], params: LocalizerParams | None = None,
                       progress: Progress | None = None, *, leave_out: str = "point",
                       methods: Sequence[str] | None = None, use_phone_attitude: bool = True,
                       localizer: Localizer | None = None,
                       executor: LooExecutor | None = None) -> LocalizabilityReport:
    """Localize every reference from the others and measure the errors.

    Parameters
    ----------
    references:
        The survey's references (at least two groups).
    params:
        Localizer parameters (k, method, features, pose estimator, …).
    progress:
        Reports once per reference; cancelling stops before the next one (raises ``Cancelled``).
    leave_out:
        ``"point"`` (all captures of the query's grid point) or ``"capture"``.
    methods:
        Methods to evaluate (one set of pair poses serves all); default the params' method.
    use_phone_attitude:
        Pass the reference's labelled attitude (its phone's e-compass) as the query's prior,
        as a user's phone would give it.
    localizer:
        A localizer over exactly these references' views (e.g. one whose retrieval index came
        from the project file's cache); default: built here.
    executor:
        Runs the localizations (:data:`LooExecutor`); default :func:`localize_serially`, one
        after the other in this process. :mod:`surveyor.workflows.distributed` runs them on a Dask
        cluster instead, with the same results: each job is a pure function of the localizer's
        references and parameters, the query image and the left-out ids.

    One localizer over all references serves every query; its retrieval skips the left-out
    group (the solver's ``exclude=``, by :attr:`ReferenceView.id`). The retrieval index (about
    15 s to train for 200 references) and the reference-pair structures are so built once
    instead of once per grid point; the vocabulary has seen the left-out images' descriptors,
    but those images are never retrieved, so the bias is limited to slightly better-fitting
    visual words.

    Raises
    ------
    UserInputError
        Fewer than two groups, or an unknown ``leave_out``.
    """
    if leave_out not in LEAVE_OUT:
        raise UserInputError(f"leave_out must be one of {', '.join(LEAVE_OUT)}, got {leave_out!r}")
    params = (params or LocalizerParams()).validated()
    methods = tuple(methods or (params.method,))
    groups = _groups(references, leave_out)
    if len(groups) < 2:
        raise UserInputError("the localizability check needs references at two or more grid points")
    total = len(references)
    shared, span = _shared_localizer(references, params, localizer, progress)
    results: list[dict[str, LocalizationResult] | None] = [None] * total
    report(progress, span, f"leave-one-{leave_out}-out over {total} references")
    jobs = loo_jobs(references, groups, params.k)
    todo = [job for job in jobs if shared is not None and not job.reason]
    for job in jobs:
        if shared is None or job.reason:
            results[job.index] = {m: _failed(references[job.index].view.name, m, job.reason) for m in methods}
    run = executor or localize_serially
    sub = progress.sub(span, 1.0) if progress is not None else None
    if shared is not None and todo:
        done = run(shared, references, todo, methods, use_phone_attitude, sub)
        if len(done) != len(todo):
            raise RuntimeError(f"the executor returned {len(done)} results for {len(todo)} references")
        for job, result in zip(todo, done, strict=True):
            results[job.index] = result
    report(progress, 1.0, f"localized {total} references")
    per_ref = [r for r in results if r is not None]
    truths = [np.asarray(r.view.C_w, dtype=np.float64).reshape(3) for r in references]
    evaluation = collect([r.view.name for r in references], truths, per_ref, default_method=methods[0])
    entries = tuple(LooEntry(r.view.id, r.view.name, r.point, r.heading, truth, res)
                    for r, truth, res in zip(references, truths, per_ref, strict=True))
    return LocalizabilityReport(entries, methods[0], evaluation, leave_out)


def _shared_localizer(references: Sequence[SurveyReference], params: LocalizerParams,
                      localizer: Localizer | None,
                      progress: Progress | None) -> tuple[Localizer | None, float]:
    """The one localizer over every reference (``None`` when there are too few for ``k``) and
    the share of the progress bar building it took."""
    if localizer is not None:
        if len(localizer.references) != len(references):
            raise UserInputError(f"the localizer has {len(localizer.references)} references, "
                                 f"the check {len(references)}")
        return localizer, 0.0
    if len(references) <= params.k:
        return None, 0.0
    span = 0.1  # building the shared retrieval index
    return Localizer([r.view for r in references], params,
                     progress.sub(0.0, span) if progress is not None else None), span


def _failed(name: str, method: str, reason: str) -> LocalizationResult:
    return LocalizationResult(name, None, None, method, None, [], math.nan, 0.0, math.nan,
                              {"total": 0.0}, error=reason)
