"""Line solver and position methods on synthetic lines (noise-free and degenerate)."""

import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.lines import (
    WorldLine,
    floor_intersection,
    least_squares_point,
    line_parameters,
    point_line_distances,
)
from surveyor.geometry.methods import METHODS, PairEvidence, SolverParams, solve, solve_all
from surveyor.geometry.relpose import RelativePose

QUERY = np.array([1.2, 0.6, 1.55])


def _pose_towards(C_ref, R_wc_ref, C_q, R_wc_q, inliers=100):
    """The exact relative pose (x_q = R x_ref + t) between a reference and a query camera."""
    R = R_wc_q.T @ R_wc_ref
    t = R_wc_q.T @ (C_ref - C_q)
    t = t / np.linalg.norm(t)
    m = np.zeros((inliers, 2), np.int32)
    return RelativePose(
        True,
        None,
        R,
        t,
        m,
        np.ones(inliers, bool),
        inliers,
        inliers,
        "ransac",
        "ransac",
        direction_sigma_deg=0.2,
    )


def _pairs(centres, C_q=QUERY, yaw_q=0.3):
    R_q = look_rotation(yaw_q, 0.05)
    out = []
    for i, c in enumerate(centres):
        R_ref = look_rotation(0.2 * i, 0.0)
        c = np.asarray(c, float)
        out.append(PairEvidence(i, f"r{i}", c, R_ref, _pose_towards(c, R_ref, C_q, R_q), 10.0 - i))
    return out, R_q


REFS = [(0.6, 0.0, 1.5), (1.8, 0.0, 1.5), (0.6, 1.2, 1.5)]


def test_line_from_pose_puts_query_in_front():
    pairs, _ = _pairs(REFS)
    for p in pairs:
        line = p.line()
        s = line_parameters(QUERY, [line])[0]
        assert s > 0
        assert point_line_distances(QUERY, [line])[0] < 1e-9


@pytest.mark.parametrize("method", ["rlm", "fused"])
def test_noise_free_lines_round_trip(method):
    pairs, R_q = _pairs(REFS)
    res = solve(method, pairs)
    assert np.linalg.norm(res.position - QUERY) < 0.01
    assert np.allclose(res.R_wc, R_q, atol=1e-6)
    # fused adds a weak prior at the references' centroid (σ = twice their spread), which pulls a
    # noise-free solution by (line σ / prior σ)² of the distance: tens of micrometres here.
    assert np.nanmax(res.residuals_m) < (1e-6 if method == "rlm" else 1e-4)


def test_all_methods_run_and_tds_switches():
    pairs, _ = _pairs(REFS)
    results = solve_all(pairs)
    assert set(results) == set(METHODS)
    assert np.allclose(results["top1"].position, REFS[0])
    assert np.allclose(results["centroid"].position, np.mean(REFS, axis=0))
    for m in ("dis", "ndis"):
        assert np.linalg.norm(results[m].position[:2] - QUERY[:2]) < 1e-6
    # rlm (the query) is 0.29 m from the centroid: within the paper's 0.3 m, beyond 0.2 m.
    assert results["tds"].method_used == "rlm"
    tight = solve("tds", pairs, params=SolverParams(threshold_m=0.2))
    assert tight.method_used == "centroid"


def test_rank_deficient_cases():
    # One line: its origin.
    one = least_squares_point([WorldLine(np.zeros(3), np.array([1.0, 0, 0]))])
    assert not one.unique and np.allclose(one.point, 0) and "one line" in one.note
    # Parallel lines: a point between them, not garbage at the world origin.
    d = np.array([0.0, 1.0, 0.0])
    par = least_squares_point([WorldLine(np.array([10.0, 0, 1]), d), WorldLine(np.array([12.0, 0, 1]), d)])
    assert not par.unique
    assert np.allclose(par.point, [11.0, 0, 1])
    # Two crossing lines: their intersection, unique.
    two = least_squares_point(
        [
            WorldLine(np.zeros(3), np.array([1.0, 0, 0])),
            WorldLine(np.array([1.0, -1, 0]), np.array([0, 1.0, 0])),
        ]
    )
    assert two.unique and np.allclose(two.point, [1, 0, 0])
    assert floor_intersection(WorldLine(np.zeros(3), d), WorldLine(np.ones(3), d)) is None


def test_ours_with_nearly_collinear_opposite_rays():
    # The query between two references on a line (sequential database): the rays are opposite
    # and collinear; fused must stay bounded (centroid along the weak direction), never blow up.
    refs = [(0.0, 0.0, 1.5), (2.0, 0.0, 1.5)]
    q = np.array([1.0, 0.0, 1.5])
    pairs, _ = _pairs(refs, C_q=q)
    res = solve("fused", pairs)
    assert np.linalg.norm(res.position - q) < 0.05


def test_ours_drops_line_behind_reference_and_bad_rotation():
    pairs, R_q = _pairs([*REFS, (2.4, 1.2, 1.5)])
    # Flip one line: the query now lies behind that reference (s < 0).
    bad = pairs[3].pose
    bad.t = -bad.t
    res = solve("fused", pairs, prior_R_wc=R_q)
    assert not res.used[3]
    assert np.linalg.norm(res.position - QUERY) < 0.01
    # A pair whose rotation disagrees with the phone prior by 30 degrees is not trusted.
    pairs2, R_q = _pairs([*REFS, (2.4, 1.2, 1.5)])
    pairs2[3].pose.R = pairs2[3].pose.R @ look_rotation(0.5, 0).T @ look_rotation(0.0, 0)
    res2 = solve("fused", pairs2, prior_R_wc=R_q)
    assert not res2.used[3]
    assert "phone attitude" in res2.note


def test_no_usable_pose_falls_back_to_centroid():
    pairs, _ = _pairs(REFS)
    for p in pairs:
        p.pose.R = p.pose.t = None
        p.pose.reason = "too few matches"
    for m in ("rlm", "tds", "dis", "fused"):
        res = solve(m, pairs)
        assert res.method_used.endswith("centroid") and np.allclose(res.position, np.mean(REFS, axis=0))


def test_bad_input():
    pairs, _ = _pairs(REFS)
    with pytest.raises(UserInputError):
        solve("nope", pairs)
    with pytest.raises(UserInputError):
        solve("rlm", [])
    pairs[0].C_w = np.array([np.nan, 0, 0])
    with pytest.raises(UserInputError, match="non-finite"):
        solve("rlm", pairs)
    # A NaN prior is ignored, not propagated.
    pairs, _ = _pairs(REFS)
    res = solve("fused", pairs, prior_R_wc=np.full((3, 3), np.nan))
    assert np.isfinite(res.position).all()


def test_identical_reference_positions():
    pairs, _ = _pairs([(0.6, 0.0, 1.5)] * 3)
    for m in METHODS:
        res = solve(m, pairs)
        assert np.isfinite(res.position).all()


def test_fused_single_ray_uses_corroborated_weak_pnp_and_soft_lines():
    # One trusted line (the other pairs have too few inliers): along it only the weak centroid
    # prior fixed the position. Two reference-pair structures whose PnP poses (below
    # pnp_min_inliers) agree, or a posed pair below min_inliers, must pin it instead.
    from surveyor.geometry.structure import PnPPose

    q = np.array([1.2, 2.5, 1.5])
    pairs, R_q = _pairs(REFS, C_q=q)
    for p in pairs[1:]:
        p.pose.inliers = 13  # posed, but below min_inliers (15)
    params = SolverParams()
    soft = solve("fused", pairs, params=params)
    assert soft.method_used == "fused:lines"
    assert np.linalg.norm(soft.position - q) < 0.1
    weak = [
        PnPPose(q + d, R_q, 13, 40, 1.0, a, b, 0.01)
        for d, (a, b) in zip((np.array([0.01, 0, 0]), np.array([-0.01, 0, 0])), ((0, 1), (1, 2)), strict=True)
    ]
    for p in pairs[1:]:
        p.pose.R = None  # no pose: only the weak PnP can help
    res = solve("fused", pairs, params=params, pnp=weak)
    assert res.method_used == "fused:pnp"
    assert np.linalg.norm(res.position - q) < 0.02
    # One weak estimate that the trusted line does not pass is not taken.
    lone = [PnPPose(q + np.array([0.0, 0.0, 0.8]), R_q, 13, 40, 1.0, 0, 1, 0.01)]
    assert solve("fused", pairs, params=params, pnp=lone).method_used == "fused:ray"
