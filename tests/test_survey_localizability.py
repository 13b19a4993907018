"""The leave-one-out localizability run: grouping, errors, cancellation, and the real solver."""

from dataclasses import replace

import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.features import extract_features
from surveyor.geometry.pipeline import LocalizationResult, LocalizerParams, ReferenceView
from surveyor.progress import Cancelled, Progress
from surveyor.sim.building import VirtualBuilding
from surveyor.sim.world import capture_references
from surveyor.survey.evaluation import collect
from surveyor.survey.localizability import (
    LocalizabilityReport,
    LooEntry,
    SurveyReference,
    run_localizability,
)

SMALL = paper_camera().scaled(304, 228)
# The references below carry ORB features only (fast to extract at this size).
ORB_K3 = LocalizerParams(k=3, features="orb", retrieval_features="orb")


@pytest.fixture(scope="module")
def captures():
    """Four neighbouring points of the dense block × headings 1 and 5, rendered small."""
    building = VirtualBuilding(0, wall_texel_m=0.02, floor_texel_m=0.04)
    points = [p for p in VirtualBuilding.dense_block() if p.label in "dghk"]
    return capture_references(building, points, rng=np.random.default_rng(0), headings=(1, 5), camera=SMALL)


def references(captures, loads=None):
    """The check's inputs with ids like capture ids (not list positions) and lazily loaded images."""
    def image(c):
        return lambda: (loads.append(f"{c.label}_h{c.heading}") if loads is not None else None) or c.image

    return [SurveyReference(ReferenceView(100 + i, f"{c.label}_h{c.heading}", c.camera, c.label_R_wc,
                                          c.label_C_w, {"orb": extract_features(c.image, "orb", 500)}),
                            image(c), c.label, c.heading)
            for i, c in enumerate(captures)]


def test_leave_one_point_out_never_retrieves_the_query_point(captures):
    refs = references(captures)
    report = run_localizability(refs, ORB_K3, methods=("fused", "centroid"))
    assert report.leave_out == "point" and report.methods == ["fused", "centroid"]
    for entry in report.entries:
        same_point = {r.view.id for r in refs if r.point == entry.point}
        retrieved = {r.id for r in entry.results["fused"].retrieved}
        assert retrieved and not retrieved & same_point
        assert np.array_equal(entry.truth, next(r.view.C_w for r in refs if r.view.id == entry.id))
    s = report.summary("fused")
    assert s.n == 8 and report.summary("centroid").n == 8
    # Errors are measured against the labels: finite for every localized reference, < 2 m here.
    errors = report.errors_3d("fused")
    assert np.isfinite(errors).sum() == 8 - s.failures and np.nanmax(errors) < 2.0
    per_point = report.per_point("fused")
    assert set(per_point) == set("dghk")
    data = report.to_json()
    assert data["leave_out"] == "point" and {row["point"] for row in data["per_query"]} == set("dghk")
    assert [row["id"] for row in data["per_query"]] == [r.view.id for r in refs]


def test_leave_one_capture_out_loads_each_image_once_in_order(captures):
    loads: list[str] = []
    refs = references(captures, loads)
    report = run_localizability(refs, ORB_K3, leave_out="capture")
    assert loads == [r.view.name for r in refs]
    for entry in report.entries:
        assert entry.id not in {r.id for r in entry.results[report.method].retrieved}
    assert report.summary().n == 8


def test_too_few_other_references_is_a_failure_value(captures):
    every = references(captures)
    refs = [every[0], every[2]]  # points d and g, heading 1: one other reference each
    report = run_localizability(refs, ORB_K3)
    assert report.summary().failures == 2
    assert "only 1 other references" in report.failures()[0][1]


def test_cancel_stops_promptly(captures):
    refs = references(captures)
    messages = []

    def record(fraction, message):
        messages.append((fraction, message))
        if message.startswith("localizing") and sum(m.startswith("localizing") for _, m in messages) == 3:
            progress.cancel()

    progress = Progress(record)
    with pytest.raises(Cancelled):
        run_localizability(refs, ORB_K3, progress)
    localizing = [m for _, m in messages if m.startswith("localizing")]
    assert len(localizing) == 3  # stopped at the next reference, not at the end
    fractions = [f for f, _ in messages]
    assert fractions == sorted(fractions) and 0.0 <= fractions[0] < fractions[-1] < 1.0


def test_bad_input(captures):
    refs = references(captures)
    with pytest.raises(UserInputError, match="two or more"):
        run_localizability([r for r in refs if r.point == "d"])
    with pytest.raises(UserInputError, match="leave_out"):
        run_localizability(refs, leave_out="floor")
    with pytest.raises(UserInputError):
        run_localizability(refs, LocalizerParams(features="orb", retrieval_features="orb", method="magic"))


def _result(name, position, method="top1", error=None):
    return LocalizationResult(name, position, None, method, method if position is not None else None, [],
                              np.nan, 1.0, np.nan, {"total": 5.0}, error=error)


def test_report_statistics_count_failures_instead_of_averaging_them():
    """The report's per-point, worst and failure views over known results (plain data)."""
    truths = [np.array([x, 0.0, 1.5]) for x in (0.0, 0.0, 3.0, 3.0)]
    points = ["P0", "P0", "P3", "P3"]
    results = [{"top1": _result(f"r{i}", t + np.array([0.1, 0, 0])) if p == "P0" else
                _result(f"r{i}", None, error="no similar reference image found")}
               for i, (t, p) in enumerate(zip(truths, points, strict=True))]
    evaluation = collect([f"r{i}" for i in range(4)], truths, results, default_method="top1")
    entries = tuple(LooEntry(i, f"r{i}", p, 1, t, r)
                    for i, (p, t, r) in enumerate(zip(points, truths, results, strict=True)))
    report = LocalizabilityReport(entries, "top1", evaluation, "point")
    assert report.summary().failures == 2 and report.summary().mean_3d == pytest.approx(0.1)
    assert [e.point for e, _ in report.failures()] == ["P3", "P3"]
    assert "no similar" in report.failures()[0][1]
    assert report.worst(1)[0][0].point == "P3"
    assert report.per_point()["P0"] == (pytest.approx(0.1), 0)
    assert np.isnan(report.per_point()["P3"][0]) and report.per_point()["P3"][1] == 2
    assert report.coverage_summary()["p90_3d"] == pytest.approx(0.1)


@pytest.mark.slow
def test_real_solver_on_the_virtual_building():
    """Six references in the dense block, heading 1: the real pipeline localizes each from the rest."""
    building = VirtualBuilding(seed=0)
    points = [p for p in building.dense_block() if p.label in "dehkln"]
    camera = paper_camera().scaled(456, 342)
    captures = capture_references(building, points, rng=np.random.default_rng(0), headings=(1,),
                                  camera=camera)
    # Pairs of neighbouring points count as one "point", so each query's partner is left out too.
    # Ids like capture ids (not list positions): the exclusion goes by ReferenceView.id.
    refs = [SurveyReference(ReferenceView(100 + i, f"{c.label}_h{c.heading}", c.camera, c.label_R_wc,
                                          c.label_C_w, {"orb": extract_features(c.image, "orb", 1000)}),
                            c.image, f"pair{i // 2}", c.heading)
            for i, c in enumerate(captures)]
    # A retrieval index even for six references, to run the shared index with exclusions.
    params = replace(ORB_K3, index_min_references=4, shortlist=5)
    report = run_localizability(refs, params, methods=("fused", "centroid"))
    fused, centroid = report.summary("fused"), report.summary("centroid")
    assert fused.n == 6 and fused.failures <= 1
    assert fused.median_3d < 0.3  # references ≥ 0.6 m away: the lines beat picking a neighbour
    assert fused.median_3d < centroid.median_3d
    for entry in report.entries:
        retrieved = {r.id for r in entry.results["fused"].retrieved}
        partners = {r.view.id for r in refs if r.point == entry.point}
        assert len(retrieved) >= 3 and not partners & retrieved
