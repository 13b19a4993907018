"""Undo and redo of a retake in the project file (issue 10): the replaced reference becomes
current again, the retake is kept as its history, one current reference per point and heading."""

from __future__ import annotations

import pytest
from helpers import shot

from db import create_survey, open_survey
from db.check import check_survey
from surveyor.errors import UserInputError
from surveyor.geometry.camera import paper_camera


@pytest.fixture
def retaken(tmp_path):
    """P1 h1 shot three times (first → second → third), P1 h2 once; and one query."""
    path = tmp_path / "r.survey"
    with create_survey(path, site="HQ", floor="F1") as survey:
        cam = survey.add_camera(paper_camera(), name="cam")
        survey.add_grid_point("P1", 1.0, 2.0, 1.5)
        ids = [survey.add_capture(shot(f"P1_h1_{i}.jpg", cam, i)) for i in range(3)]
        other = survey.add_capture(shot("P1_h2.jpg", cam, 5, heading=2))
        query = survey.add_capture(shot("q.jpg", cam, 6, heading=None, point=None, role="query"))
    return path, ids, other, query


def current_h1(survey) -> list[str]:
    return [c.name for c in survey.captures("reference") if c.heading == 1]


def test_undo_and_redo_of_a_retake_swap_the_current_reference(retaken):
    path, (first, second, third), other, _ = retaken
    with open_survey(path) as survey:
        assert current_h1(survey) == ["P1_h1_2.jpg"]
        assert survey.make_current_reference(second) == third  # undo the last retake
        assert current_h1(survey) == ["P1_h1_1.jpg"]
        assert [c.name for c in survey.retaken(second)] == ["P1_h1_0.jpg", "P1_h1_2.jpg"]
        assert len(survey.captures(history=True)) == 5  # nothing deleted
        assert survey.make_current_reference(third) == second  # redo
        assert current_h1(survey) == ["P1_h1_2.jpg"]
        assert survey.make_current_reference(first) == third  # back to the very first shot
        assert current_h1(survey) == ["P1_h1_0.jpg"]
        assert survey.make_current_reference(first) is None  # current already: nothing changes
        assert [c.name for c in survey.captures("reference") if c.heading == 2] == ["P1_h2.jpg"]
        assert survey.capture(other).replaced_by is None
        assert survey.counts()["references"] == 2 and survey.counts()["retaken"] == 2
        assert check_survey(survey).ok
    with open_survey(path, readonly=True) as survey:  # stored, not only in the connection
        assert current_h1(survey) == ["P1_h1_0.jpg"]


def test_only_references_at_a_point_can_be_made_current(retaken):
    path, _, _, query = retaken
    with open_survey(path) as survey:
        with pytest.raises(UserInputError, match="not a reference"):
            survey.make_current_reference(query)
        with pytest.raises(KeyError):
            survey.make_current_reference(query + 100)
