"""Coverage: missing / poor / good per point × heading, retakes, JSON in the cli-json format."""

import json

import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.survey.coverage import CaptureSummary, CellState, compute_coverage
from surveyor.survey.plan import GridPlan, GridPoint, paper_dense_block
from surveyor.survey.quality import Verdict
from surveyor.survey.walk import Target, WalkOrder

PLAN = GridPlan([GridPoint("P01", 0, 0), GridPoint("P02", 3.6, 0)])


def good(point, heading, capture_id=None):
    return CaptureSummary(point, heading, Verdict.PASS, (), capture_id)


def test_empty_survey_is_all_missing():
    report = compute_coverage(PLAN, [])
    assert len(report.cells) == 16 and report.complete == 0.0
    assert report.missing[0] == Target("P01", 1) and len(report.missing) == 16
    assert report.rose("P02") == (CellState.MISSING,) * 8
    assert report.summary() == "0/16 good (0 %), 0 poor, 16 missing"


def test_good_poor_missing_and_reasons():
    captures = [good("P01", h, h) for h in range(1, 9)]
    captures.append(CaptureSummary("P02", 3, Verdict.FAIL, ("blurred", "heading off"), 20))
    captures.append(CaptureSummary("P02", 4, Verdict.WARN, ("stale phone",), 21))
    report = compute_coverage(PLAN, captures)
    assert report.point_state("P01") == CellState.GOOD
    assert report.point_state("P02") == CellState.MISSING
    assert report.cell("P02", 3).state == CellState.POOR
    assert report.cell("P02", 4).state == CellState.GOOD  # warnings are advice by default
    assert report.complete == pytest.approx(9 / 16)
    assert report.captured == pytest.approx(10 / 16)
    assert [c.reasons for c in report.poor] == [("blurred", "heading off")]
    strict = compute_coverage(PLAN, captures, poor_verdicts=(Verdict.WARN, Verdict.FAIL))
    assert strict.cell("P02", 4).state == CellState.POOR


def test_retake_replaces_and_counts_attempts():
    captures = [CaptureSummary("P01", 1, Verdict.FAIL, ("blurred",), 1), good("P01", 1, 2)]
    report = compute_coverage(PLAN, captures)
    cell = report.cell("P01", 1)
    assert cell.state == CellState.GOOD and cell.capture.capture_id == 2 and cell.attempts == 2
    # A later poor retake also replaces the good one (it is what the surveyor chose to keep).
    report = compute_coverage(PLAN, [*captures, CaptureSummary("P01", 1, Verdict.FAIL, ("dark",), 3)])
    assert report.cell("P01", 1).state == CellState.POOR


def test_unplanned_captures_are_listed_not_counted():
    report = compute_coverage(PLAN, [good("nowhere", 1, 5), good(None, None, 6), good("P01", 1, 7)])
    assert [u.capture_id for u in report.unplanned] == [5, 6]
    assert report.count(CellState.GOOD) == 1


def test_full_survey_reaches_100_percent_and_feeds_the_walk():
    plan = GridPlan(paper_dense_block())
    walk = WalkOrder(plan)
    captures = [good(t.label, t.heading, i) for i, t in enumerate(walk.targets[:-1])]
    report = compute_coverage(plan, captures)
    assert walk.next_target(report.done) == walk.targets[-1]
    report = compute_coverage(plan, [*captures, good(walk.targets[-1].label, walk.targets[-1].heading)])
    assert report.complete == 1.0 and not report.missing and not report.poor
    assert walk.next_target(report.done) is None


def test_json_matches_cli_format():
    captures = [CaptureSummary("P01", 2, Verdict.FAIL, ("blurred",), 12)]
    loo = {"mean_3d": np.float64(0.2), "p90_3d": float("nan"), "n": np.int64(4), "method": "fused"}
    data = compute_coverage(PLAN, captures).to_json(loo)
    json.dumps(data, allow_nan=False)
    assert data["points"] == 2 and data["headings"] == 8
    assert data["complete"] == 0.0
    assert {"point": "P01", "heading": 1} in data["missing"] and len(data["missing"]) == 15
    assert data["poor"][0]["capture"] == 12 and data["poor"][0]["reasons"] == ["blurred"]
    assert data["localizability"] == {"mean_3d": 0.2, "p90_3d": None, "n": 4, "method": "fused"}
    assert compute_coverage(PLAN, []).to_json()["localizability"] is None


def test_empty_plan_and_bad_input():
    report = compute_coverage(GridPlan(), [good("x", 1)])
    assert report.complete == 1.0 and report.points == [] and len(report.unplanned) == 1
    with pytest.raises(UserInputError):
        compute_coverage(PLAN, [CaptureSummary("P01", 9)])
    with pytest.raises(UserInputError):
        compute_coverage(PLAN, [CaptureSummary("P01", 1, "great")])
    with pytest.raises(UserInputError):
        compute_coverage([GridPoint("a", 0, 0), GridPoint("a", 1, 1)], [])
    with pytest.raises(UserInputError):
        compute_coverage(PLAN, []).cell("P09", 1)


def test_summary_from_stored_quality_dicts():
    s = CaptureSummary.from_quality("P01", 1, {"verdict": "fail", "reasons": ["blurred"]}, 4)
    assert s.verdict == Verdict.FAIL and s.reasons == ("blurred",)
    assert CaptureSummary.from_quality("P01", 1, None).verdict == Verdict.PASS
    with pytest.raises(UserInputError):
        CaptureSummary.from_quality("P01", 1, {"verdict": "meh"})
