"""An evaluation's progress on a cluster never goes back, also over two floor passes.

``SurveyLocalizer.localize`` calls its job runner once per floor pass (:mod:`surveyor.workflows.
floors`) with that pass's part of the bar (``localize.pass_progress``); the cluster runner of
:mod:`surveyor.workflows.evaluate` must report within it, as the serial runner does, instead of
over the whole bar again. The engine here is a stand-in
for :class:`~surveyor.workflows.distributed.Cluster` that localizes in this process (no Dask), so
the test needs neither the ``cluster`` extra nor worker processes.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

from db import create_survey
from surveyor.geometry.camera import paper_camera
from surveyor.progress import Progress
from surveyor.sim.barometer import VirtualBarometer, Weather
from surveyor.sim.floors import FloorSpec, MultiFloorBuilding, make_queries, survey_floors
from surveyor.workflows import evaluate
from surveyor.workflows.distributed import ClusterOptions, QueryItem
from surveyor.workflows.floors import add_floor_survey
from surveyor.workflows.localize import LocalizationJob, Query, SurveyLocalizer, pass_progress
from surveyor.workflows.settings import solver_params


class InProcessEngine:
    """:meth:`Cluster.localize`'s contract, here: every item localized, progress 0 → 1 per call."""

    def __init__(self) -> None:
        self.calls: list[int] = []

    def localize(self, localizer: Any, items: Sequence[Callable[[], QueryItem]], methods: tuple[str, ...],
                 progress: Progress | None = None) -> list[dict[str, Any]]:
        self.calls.append(len(items))
        assert progress is not None
        progress(0.0, "sending references")
        out = []
        for i, build in enumerate(items):
            item = build()
            out.append(localizer.localize_all(item.image, item.camera, item.prior_R_wc, item.name, methods,
                                              exclude=item.exclude))
            progress((i + 1) / len(items), f"localizing ({i + 1}/{len(items)})")
        return out


def _never_back(fractions: list[float]) -> None:
    assert fractions, "nothing reported"
    assert all(b >= a for a, b in itertools.pairwise(fractions)), fractions


class ThreeReports:
    """An engine that reports 0, ½, 1 per call and localizes nothing."""

    localizer = None  # also the stand-in SurveyLocalizer: only its ``localizer`` is read

    def localize(self, localizer: Any, items: Sequence[Callable[[], QueryItem]], methods: tuple[str, ...],
                 progress: Progress | None = None) -> list[dict[str, Any]]:
        assert progress is not None
        for fraction in (0.0, 0.5, 1.0):
            progress(fraction)
        return [{} for _ in items]


def test_the_cluster_runner_gives_each_pass_its_part_of_the_bar():
    """Passes of 4 and 2 jobs for 4 queries: the second stays where the first ended (99 %)."""
    fractions: list[float] = []
    engine = ThreeReports()
    bar = Progress(lambda f, m: fractions.append(f))
    run = evaluate._on_cluster(engine, engine)  # type: ignore[arg-type]
    job = LocalizationJob(Query("q", np.zeros((2, 2, 3), np.uint8)), paper_camera(), None)
    assert len(run([job] * 4, ("fused",), pass_progress(bar, 0, 4, 4))) == 4
    assert len(run([job] * 2, ("fused",), pass_progress(bar, 4, 2, 4))) == 2
    _never_back(fractions)
    assert fractions == pytest.approx([0.0, 0.495, 0.99, 0.99, 0.99, 0.99])


@pytest.fixture(scope="module")
def two_floors(tmp_path_factory):
    """Two floors of their own textures, 4 points × 2 headings each, tiny images, and twelve queries
    with their barometer readings (six per floor): enough confident ones to estimate the session's
    offset, so the barometer sends some to a second pass."""
    building = MultiFloorBuilding([FloorSpec("L1", 1, 5), FloorSpec("L2", 2, 6)],
                                  wall_texel_m=0.04, floor_texel_m=0.08)
    camera = paper_camera().scaled(192, 144)
    rng = np.random.default_rng(3)
    barometer = VirtualBarometer.create(Weather(1), rng)
    refs = survey_floors(building, rng, barometer=barometer, camera=camera, headings=(1, 5),
                         labels=("C02", "C03", "C04", "C05"))
    t = float(refs[-1].pressure_t[0]) + 60.0  # type: ignore[index]
    queries = []
    for index in (1, 0):
        points = [(x, 0.2) for x in (9.0, 7.0, 11.0)]
        for vq in make_queries(building.building(index), points, rng, headings=(1, 5), camera=camera):
            z = vq.true_C_w[2] + building.elevation_m(index)
            _, values = barometer.read(z, t, rng)
            truth = vq.true_C_w + np.array([0.0, 0.0, building.elevation_m(index)])
            queries.append(Query(f"q{index}{len(queries)}", vq.image, truth, vq.phone_R_wc, None, camera,
                                 float(np.median(values)), t))
    with create_survey(tmp_path_factory.mktemp("progress") / "tower.survey", floor="L1") as survey:
        add_floor_survey(survey, building, refs)
        yield survey, SurveyLocalizer(survey, solver_params(survey, max_features=300)), queries


def test_a_two_pass_evaluation_on_a_cluster_never_goes_back(two_floors, monkeypatch):
    survey, localizer, queries = two_floors
    engine = InProcessEngine()

    @contextmanager
    def open_cluster(options: ClusterOptions | None, progress: Progress | None = None) -> Iterator[Any]:
        yield engine

    monkeypatch.setattr(evaluate, "open_cluster", open_cluster)
    fractions: list[float] = []
    run = evaluate.evaluate_queries(survey, queries, methods=("fused",), localizer=localizer,
                                    progress=Progress(lambda f, m: fractions.append(f)),
                                    cluster=ClusterOptions(2))
    assert len(engine.calls) == 2 and engine.calls[0] == len(queries)  # the floor passes happened
    assert len(run.queries) == len(queries)
    _never_back(fractions)
    assert fractions[-1] == 1.0
