"""The localizability check: leave-one-out localization of a survey's references.

The Coverage tab, ``surveyor coverage``, ``surveyor evaluate --leave-one-out`` and the report
all call :func:`check_localizability`, with the survey's stored solver settings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from db import Survey
from surveyor.geometry.pipeline import LocalizerParams
from surveyor.progress import Progress
from surveyor.survey.localizability import LocalizabilityReport, run_localizability
from surveyor.workflows.distributed import ClusterOptions, extracting_on, open_cluster
from surveyor.workflows.references import ReferenceSet
from surveyor.workflows.settings import solver_params


@dataclass(frozen=True)
class LocalizabilityRun:
    """A check's report with what it ran on (parameters, reference count, feature cache use)."""

    report: LocalizabilityReport
    params: LocalizerParams
    n_references: int
    cached: int
    extracted: int


def enough_references(survey: Survey, params: LocalizerParams, floor_id: int | None = None) -> bool:
    """Whether the check can run: more references than ``k`` at two or more grid points."""
    captures = [c for c in survey.captures("reference") if floor_id is None or c.floor_id in (floor_id, None)]
    groups = {c.point_label if c.point_label is not None else ("capture", c.id) for c in captures}
    return len(captures) > params.k and len(groups) >= 2


def check_localizability(survey: Survey, *, params: LocalizerParams | None = None,
                         floor_id: int | None = None, leave_out: str = "point",
                         methods: Sequence[str] | None = None, progress: Progress | None = None,
                         cluster: ClusterOptions | None = None, **overrides: Any) -> LocalizabilityRun:
    """Localize every reference (of ``floor_id``, default all) from the others.

    ``params`` default: the survey's stored settings plus ``overrides`` (``method=``,
    ``max_features=``, …). Reports to ``progress`` and stops at the next reference once it is
    cancelled (:class:`~surveyor.progress.Cancelled`). ``cluster``: extract the missing reference
    features and run the localizations on Dask (:mod:`surveyor.workflows.distributed`; the same
    results); ``None`` runs here.
    """
    params = params if params is not None else solver_params(survey, **overrides)
    progress = progress or Progress()
    with open_cluster(cluster, progress.sub(0.0, 0.02)) as engine:
        with extracting_on(engine, survey, progress.sub(0.02, 0.18)):
            references = ReferenceSet.load(survey, params, floor_id=floor_id,
                                           progress=progress.sub(0.18, 0.2))
        localizer = references.localizer(survey, progress.sub(0.2, 0.3))
        executor = engine.loo_executor(survey) if engine is not None else None
        report = run_localizability(references.for_leave_one_out(survey), params, progress.sub(0.3, 1.0),
                                    leave_out=leave_out, methods=methods, localizer=localizer,
                                    executor=executor)
    return LocalizabilityRun(report, params, len(references.views), references.stats.cached,
                             references.stats.extracted)
