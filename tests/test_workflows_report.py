"""The HTML survey report: one row per grid point (not per gap) and pass/fail against the
acceptance targets, from ``write_html_report`` and from ``surveyor report``.

Issue 10: the report listed 171 gaps as rows and had no target.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from helpers import jpeg, run

from db import NewCapture, create_survey
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.survey.coverage import CaptureSummary, compute_coverage
from surveyor.survey.plan import HEADINGS, GridPlan, GridPoint
from surveyor.workflows.acceptance import Targets, p90_with_failures, point_gaps
from surveyor.workflows.report import write_html_report


@pytest.fixture
def half_done():
    """Point ``a`` complete; point ``<b>`` with h1, h3 missing and h2 poor (a reason with markup)."""
    plan = GridPlan([GridPoint("a", 0.0, 0.0, 1.5), GridPoint("<b>", 1.0, 0.0, 1.5)])
    captures = [CaptureSummary("a", h, "pass", (), h) for h in HEADINGS]
    captures += [CaptureSummary("<b>", h, "pass", (), 10 + h) for h in HEADINGS if h not in (1, 2, 3)]
    captures.append(CaptureSummary("<b>", 2, "fail", ("blur <script>",), 20))
    return compute_coverage(plan, captures)


def table(text: str, table_id: str) -> str:
    match = re.search(rf"<table id='{table_id}'>(.*?)</table>", text, re.S)
    assert match, f"no table {table_id}"
    return match.group(1)


def test_point_gaps_one_entry_per_point(half_done):
    gaps = point_gaps(half_done)
    assert [g.label for g in gaps] == ["a", "<b>"]
    assert gaps[0].done and gaps[0].good == 8 and gaps[0].text() == "complete"
    assert gaps[1].missing == (1, 3) and gaps[1].poor == ((2, ("blur <script>",)),) and gaps[1].good == 5
    assert gaps[1].text() == "missing h1, h3 · poor h2 (blur <script>)"


def test_report_has_one_row_per_point_and_escapes_survey_text(tmp_path, half_done):
    text = write_html_report(tmp_path / "r.html", project="p<1>", coverage=half_done).read_text()
    rows = table(text, "points").split("<tr")[2:]  # after the header row
    assert len(rows) == 2, rows  # three gaps, two points
    assert "<td>a</td><td>8/8</td><td>complete</td>" in rows[0]
    assert "<td>&lt;b&gt;</td><td>5/8</td><td>missing h1, h3 · poor h2 (blur &lt;script&gt;)</td>" in rows[1]
    assert "<script>" not in text and "p&lt;1&gt;" in text
    assert "1 of 2 complete" in text


def test_report_judges_the_targets(tmp_path, half_done):
    # 13 of 16 targets good = 81 %.
    text = write_html_report(tmp_path / "r.html", project="p", coverage=half_done,
                             targets=Targets(0.8, 0.3), p90_m=0.25).read_text()
    acceptance = table(text, "acceptance")
    assert "81.2 %" in acceptance and "≥ 80 %" in acceptance and "≤ 0.3 m" in acceptance
    assert acceptance.count("PASS") == 2 and "FAIL" not in acceptance
    text = write_html_report(tmp_path / "r.html", project="p", coverage=half_done,
                             targets=Targets(0.95, 0.2), p90_m=0.25).read_text()
    assert table(text, "acceptance").count("FAIL") == 2
    # No leave-one-out check: the survey is not accepted on coverage alone.
    text = write_html_report(tmp_path / "r.html", project="p", coverage=half_done,
                             targets=Targets(0.5, 0.3)).read_text()
    acceptance = table(text, "acceptance")
    assert "not run" in acceptance and acceptance.count("PASS") == 1 and acceptance.count("FAIL") == 1


def test_p90_counts_failures_as_infinitely_wrong():
    assert p90_with_failures(np.array([0.1] * 9 + [np.nan])) == math.inf
    assert p90_with_failures(np.array([0.1] * 19 + [np.nan])) == pytest.approx(0.1)
    assert math.isnan(p90_with_failures(np.zeros(0)))
    assert not Targets().p90_passes(math.inf) and not Targets().p90_passes(math.nan)


@pytest.mark.parametrize("good, p90", [(0.0, 0.3), (1.5, 0.3), (math.nan, 0.3), (0.9, 0.0), (0.9, math.inf)])
def test_targets_out_of_range_are_refused(good, p90):
    with pytest.raises(UserInputError, match="target"):
        Targets(good, p90)


@pytest.fixture
def small_survey(tmp_path):
    """Two points; ``a`` has headings 1–4, ``b`` nothing: 4 of 16 targets good (25 %)."""
    path = tmp_path / "s.survey"
    with create_survey(path, site="hall", floor="ground") as survey:
        camera = survey.add_camera(paper_camera().scaled(64, 48), name="cam")
        survey.add_grid_point("a", 0.0, 0.0)
        survey.add_grid_point("b", 1.0, 0.0)
        for heading in range(1, 5):
            survey.add_capture(NewCapture(
                name=f"a_h{heading}.jpg", image=jpeg(heading), camera_id=camera, position=[0.0, 0.0, 1.5],
                rotation_wc=look_rotation(np.radians(45 * (heading - 1))), point_label="a", heading=heading))
    return path


def test_report_command_targets(capsys, small_survey, tmp_path):
    out = tmp_path / "r.html"
    code, _, err = run(capsys, "report", "--db", small_survey, out, "--no-localizability")
    assert code == 0, err
    acceptance = table(out.read_text(), "acceptance")
    assert "25.0 %" in acceptance and "≥ 95 %" in acceptance and "≤ 0.3 m" in acceptance  # the GUI's defaults
    assert "FAIL" in acceptance.split("</tr>")[1]
    assert len(table(out.read_text(), "points").split("<tr")[2:]) == 2
    code, _, err = run(capsys, "report", "--db", small_survey, out, "--no-localizability",
                       "--target-coverage", "20", "--target-p90", "0.5")
    assert code == 0, err
    acceptance = table(out.read_text(), "acceptance")
    assert "≥ 20 %" in acceptance and "≤ 0.5 m" in acceptance and "PASS" in acceptance.split("</tr>")[1]


@pytest.mark.parametrize("option, value", [("--target-coverage", "0"), ("--target-coverage", "120"),
                                           ("--target-p90", "-1"), ("--target-p90", "nan")])
def test_report_command_refuses_bad_targets(capsys, small_survey, tmp_path, option, value):
    code, _, err = run(capsys, "report", "--db", small_survey, tmp_path / "r.html", option, value)
    assert code == 2 and "target" in err and "Traceback" not in err
    assert not (tmp_path / "r.html").exists()
