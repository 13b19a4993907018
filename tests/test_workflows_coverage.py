"""Coverage per floor through the one workflow the CLI and the GUI call.

Issue 9's drift: the CLI counted the captures of the chosen floor, the Coverage tab those of every
floor, so a two-floor survey showed different completeness in each.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import jpeg, run

from db import NewCapture, create_survey, open_survey
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.survey.coverage import CellState
from surveyor.workflows.coverage import coverage_check, floor_coverage, floor_id_named


@pytest.fixture
def two_floors(tmp_path):
    """Ground: points a, b, all 8 headings of a shot. Upper: point a only, headings 1 and 2."""
    path = tmp_path / "two.survey"
    with create_survey(path, site="hall", floor="ground") as survey:
        ground = survey.default_floor_id()
        upper = survey.add_floor("upper", level=1)
        camera = survey.add_camera(paper_camera().scaled(64, 48), name="cam")
        for floor in (ground, upper):
            survey.add_grid_point("a", 0.0, 0.0, floor_id=floor)
        survey.add_grid_point("b", 1.0, 0.0, floor_id=ground)
        shots = [(ground, "a", h) for h in range(1, 9)] + [(upper, "a", 1), (upper, "a", 2)]
        for i, (floor, label, heading) in enumerate(shots):
            survey.add_capture(NewCapture(
                name=f"{floor}_{label}_h{heading}.jpg", image=jpeg(i), camera_id=camera,
                position=[0.0, 0.0, 1.5], rotation_wc=look_rotation(np.radians(45 * (heading - 1))),
                floor_id=floor, point_label=label, heading=heading))
    return path, ground, upper


def test_each_floor_counts_only_its_own_captures(two_floors):
    path, ground, upper = two_floors
    with open_survey(path) as survey:
        down = floor_coverage(survey, "ground").report
        up = floor_coverage(survey, "hall/upper").report
        assert floor_id_named(survey, None) == ground and floor_id_named(survey, upper) == upper
    assert down.points == ["a", "b"] and down.count(CellState.GOOD) == 8 and len(down.missing) == 8
    assert up.points == ["a"] and up.count(CellState.GOOD) == 2 and len(up.missing) == 6
    # The ground floor's eight shots of point a do not fill the upper floor's point a.
    assert up.rose("a")[2:] == (CellState.MISSING,) * 6


def test_cli_coverage_is_the_workflow_s_coverage(two_floors, capsys, tmp_path):
    path, _ground, upper = two_floors
    out = tmp_path / "upper.json"
    code, stdout, err = run(capsys, "coverage", "--db", path, "--floor", "upper", "--no-localizability",
                            "--json", out)
    assert code == 0, err
    with open_survey(path) as survey:
        expected = coverage_check(survey, "upper", localizability=False).to_json()
        assert survey.runs("coverage")[-1]["params"]["floor_id"] == upper
    assert json.loads(out.read_text()) == json.loads(json.dumps(expected))
    assert "2/8 good" in stdout


def test_unknown_floor_is_one_clear_error(two_floors):
    path, _, _ = two_floors
    with open_survey(path) as survey, pytest.raises(UserInputError, match=r"no floor 'roof'.*hall/upper"):
        floor_coverage(survey, "roof")



def test_labels_with_terminal_escapes_are_printed_inert(tmp_path, capsys):
    """Issue 13: a label holding ESC[2J (clear screen) or an OSC title is shown as visible text."""
    path = tmp_path / "esc.survey"
    with create_survey(path) as survey:
        survey.add_grid_point("a\x1b[2J", 0.0, 0.0)
        survey.add_grid_point("b\x1b]0;pwned\x07", 1.0, 0.0)
    code, out, err = run(capsys, "coverage", "--db", path, "--no-localizability")
    assert code == 0, err
    assert "\x1b" not in out and "\x07" not in out
    assert "a\\x1b[2J/1" in out and "b\\x1b]0;pwned\\x07/1" in out
