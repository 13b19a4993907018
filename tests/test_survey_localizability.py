"""The leave-one-out localizability run: grouping, errors, cancellation, and the real solver."""

from typing import ClassVar

import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.pipeline import LocalizationResult, LocalizerParams, ReferenceView
from surveyor.progress import Cancelled, Progress
from surveyor.survey.localizability import SurveyReference, run_localizability

CAMERA = paper_camera()
BIAS = np.array([0.1, 0.0, 0.0])


class FakeLocalizer:
    """Puts every query 10 cm east of its true position (hidden in its image); top1 fails at x = 3.

    Records what it was built from, to check what was left out.
    """

    built: ClassVar[list[list[object]]] = []

    def __init__(self, references, params):
        self.references = list(references)
        self.params = params
        FakeLocalizer.built.append([r.id for r in self.references])

    def localize_all(self, image, camera, prior_R_wc=None, name="query", methods=("ours",)):
        truth = image.reshape(-1)[:3]  # the test hides the query's true position in its image
        out = {}
        for m in methods:
            if m == "top1" and truth[0] >= 3.0:
                out[m] = LocalizationResult(name, None, None, m, None, [], np.nan, 0.0, np.nan,
                                            {"total": 5.0}, error="no similar reference image found")
            else:
                out[m] = LocalizationResult(name, truth + BIAS, np.eye(3), m, m, [], 0.0, 1.0, 0.01,
                                            {"total": 5.0})
        return out


def survey(n_points=4, headings=(1, 5)):
    refs = []
    for p in range(n_points):
        for h in headings:
            C = np.array([p * 1.0, 0.0, 1.5])
            view = ReferenceView(len(refs), f"P{p}_h{h}", CAMERA, np.eye(3), C, {})
            image = np.zeros((8, 8, 3), np.float64)
            image.reshape(-1)[:3] = C
            refs.append(SurveyReference(view, image, f"P{p}", h))
    return refs


def test_leave_one_point_out_excludes_the_whole_point():
    FakeLocalizer.built = []
    refs = survey()
    report = run_localizability(refs, LocalizerParams(k=3), localizer_factory=FakeLocalizer,
                                methods=("ours", "top1"))
    assert len(FakeLocalizer.built) == 4  # one localizer per point, not per capture
    assert FakeLocalizer.built[0] == [2, 3, 4, 5, 6, 7]
    np.testing.assert_allclose(report.error_vectors("ours"), np.tile(BIAS, (8, 1)))
    s = report.summary("ours")
    assert s.n == 8 and s.failures == 0 and s.mean_3d == pytest.approx(0.1)
    assert report.coverage_summary()["p90_3d"] == pytest.approx(0.1)
    # The fake's top1 fails at x = 3: failures are counted, not averaged.
    assert report.summary("top1").failures == 2
    failed = report.failures("top1")
    assert [e.point for e, _ in failed] == ["P3", "P3"] and "no similar" in failed[0][1]
    assert np.isnan(report.errors_3d("top1")[-1])
    assert report.worst(1, "top1")[0][0].point == "P3"
    per_point = report.per_point("top1")
    assert per_point["P0"] == (pytest.approx(0.1), 0)
    assert np.isnan(per_point["P3"][0]) and per_point["P3"][1] == 2
    data = report.to_json()
    assert data["leave_out"] == "point" and data["per_query"][0]["point"] == "P0"
    assert set(data["methods"]) == {"ours", "top1"}


def test_leave_one_capture_out_and_lazy_images():
    FakeLocalizer.built = []
    loads = []
    refs = survey(3)
    for r in refs:
        image = r.image
        r.image = lambda image=image, name=r.view.name: loads.append(name) or image
    report = run_localizability(refs, LocalizerParams(k=3), leave_out="capture",
                                localizer_factory=FakeLocalizer)
    assert len(FakeLocalizer.built) == 6 and FakeLocalizer.built[0] == [1, 2, 3, 4, 5]
    assert loads == [r.view.name for r in refs]
    assert report.summary().n == 6


def test_too_few_other_references_is_a_failure_value():
    refs = survey(2, headings=(1,))  # one other reference, k = 3
    report = run_localizability(refs, LocalizerParams(k=3), localizer_factory=FakeLocalizer)
    assert report.summary().failures == 2
    assert "only 1 other references" in report.failures()[0][1]


def test_cancel_stops_promptly():
    calls = []

    class Counting(FakeLocalizer):
        def localize_all(self, *args, **kwargs):
            calls.append(1)
            if len(calls) == 3:
                progress.cancel()
            return super().localize_all(*args, **kwargs)

    messages = []
    progress = Progress(lambda f, m: messages.append((f, m)))
    with pytest.raises(Cancelled):
        run_localizability(survey(), LocalizerParams(k=3), progress, localizer_factory=Counting)
    assert len(calls) == 3
    fractions = [f for f, _ in messages]
    assert fractions == sorted(fractions) and fractions[0] == 0.0


def test_bad_input():
    with pytest.raises(UserInputError, match="two or more"):
        run_localizability(survey(1), localizer_factory=FakeLocalizer)
    with pytest.raises(UserInputError):
        run_localizability(survey(), leave_out="floor", localizer_factory=FakeLocalizer)
    with pytest.raises(UserInputError):
        run_localizability(survey(), LocalizerParams(method="magic"), localizer_factory=FakeLocalizer)


@pytest.mark.slow
def test_real_solver_on_the_virtual_building():
    """Six references in the dense block, heading 1: the real pipeline localizes each from the rest."""
    from surveyor.geometry.features import extract_features
    from surveyor.sim.building import VirtualBuilding
    from surveyor.sim.world import capture_references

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
    params = LocalizerParams(k=3, index_min_references=4, shortlist=5)
    report = run_localizability(refs, params, methods=("ours", "centroid"))
    ours, centroid = report.summary("ours"), report.summary("centroid")
    assert ours.n == 6 and ours.failures <= 1
    assert ours.median_3d < 0.3  # references ≥ 0.6 m away: the lines beat picking a neighbour
    assert ours.median_3d < centroid.median_3d
    for entry in report.entries:
        retrieved = {r.id for r in entry.results["ours"].retrieved}
        partners = {r.view.id for r in refs if r.point == entry.point}
        assert len(retrieved) == 3 and not partners & retrieved
