"""Geometric verification of a retrieval shortlist (``retrieval.verify_candidates``) on renders."""

import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.features import extract_features
from surveyor.geometry.retrieval import verify_candidates
from surveyor.sim.building import VirtualBuilding

CAM = paper_camera().scaled(456, 342)


@pytest.fixture(scope="module")
def scene():
    """A query render and four references: 0 and 1 see its scene, 2 and 3 look elsewhere."""
    building = VirtualBuilding(0)
    image = building.render(look_rotation(0.1, 0.03), np.array([34.2, 0.25, 1.55]), CAM)
    query = extract_features(image, "sift")
    refs = [
        extract_features(building.render(look_rotation(yaw), np.array([x, y, 1.5]), CAM), "sift")
        for x, y, yaw in ((33.9, 0.6, 0.0), (34.5, 0.0, 0.0), (34.5, 0.0, np.pi), (30.0, 0.0, np.pi / 2))
    ]
    return query, refs


def test_usac_and_ransac_verification_rank_alike_and_bad_names_are_refused(scene):
    query, refs = scene
    usac = verify_candidates(query, refs, [3, 2, 1, 0], 4)
    ransac = verify_candidates(query, refs, [3, 2, 1, 0], 4, estimator="ransac")
    # The two references that see the query's scene come first with either, nearly all inliers.
    assert {v.reference_index for v in usac[:2]} == {v.reference_index for v in ransac[:2]} == {0, 1}
    assert all(v.inliers >= 0.8 * v.matches > 40 for v in usac[:2])
    assert all(v.inliers < 0.5 * usac[1].inliers for v in usac[2:])
    # Deterministic.
    again = verify_candidates(query, refs, [3, 2, 1, 0], 4)
    assert [(v.reference_index, v.inliers) for v in again] == [(v.reference_index, v.inliers) for v in usac]
    with pytest.raises(UserInputError, match="verification estimator"):
        verify_candidates(query, refs, [0], 1, estimator="lmeds")


def test_a_usac_failure_on_a_degenerate_match_set_falls_back_to_ransac(monkeypatch):
    """OpenCV 5's USAC raised ``!model.empty()`` inside verification on the demo's 304×228 renders
    (tests/test_workflows_demo_project.py failed with it): such a fit is redone by FM_RANSAC."""
    import cv2

    building = VirtualBuilding(0)
    image = building.render(look_rotation(0.1, 0.03), np.array([34.2, 0.25, 1.55]), CAM)
    query = extract_features(image, "sift")
    refs = [extract_features(building.render(look_rotation(0.0), np.array([33.9, 0.6, 1.5]), CAM), "sift")]
    real = cv2.findFundamentalMat

    def usac_fails(p, q, method, *args):
        if method == cv2.USAC_FM_8PTS:
            raise cv2.error("OpenCV(5.1.0) estimator.cpp:418: error: (-215:Assertion failed) !model.empty()")
        return real(p, q, method, *args)

    monkeypatch.setattr(cv2, "findFundamentalMat", usac_fails)
    (fallback,) = verify_candidates(query, refs, [0], 1)
    monkeypatch.setattr(cv2, "findFundamentalMat", real)
    (ransac,) = verify_candidates(query, refs, [0], 1, estimator="ransac")
    assert fallback.inliers == ransac.inliers > 40


def test_verification_stops_once_enough_candidates_are_strong(scene):
    """``enough`` is asked before each candidate (shortlist order) with those verified so far;
    ``True`` stops (references 0 and 1 see the query's scene, 2 and 3 do not)."""
    query, refs = scene
    full = verify_candidates(query, refs, [3, 2, 0, 1], 4)
    strong = min(v.inliers for v in full[:2])
    assert strong > 40 > max(v.inliers for v in full[2:])

    def strong_ones(n):
        return lambda done: sum(v.inliers >= strong for v in done) >= n

    # 3 and 2 are weak, 0 is strong: stop before 1.
    got = verify_candidates(query, refs, [3, 2, 0, 1], 4, enough=strong_ones(1))
    assert sorted(v.reference_index for v in got) == [0, 2, 3]
    got = verify_candidates(query, refs, [0, 1, 2, 3], 4, enough=strong_ones(2))
    assert [v.reference_index for v in got] == [v.reference_index for v in full[:2]]
    # Never reached: the whole shortlist, as without it.
    again = verify_candidates(query, refs, [3, 2, 0, 1], 4, enough=strong_ones(3))
    assert [(v.reference_index, v.inliers) for v in again] == [(v.reference_index, v.inliers) for v in full]
