"""``fused`` where the lines leave the position open: a query beyond the end of a walk.

On tum_fr3_teddy the tail of ``fused`` was queries past the last references of the walk: every
ray points along the walk, so the lines (however many) do not fix the distance along it, and the
weak centroid prior put the query back among the references (0.2-0.6 m off). A PnP pose from few
inliers (6-11) fixes it when independent evidence corroborates it; chance fits of few points
(at the anchor reference itself, off its ray) must not be taken.
"""

import cv2
import numpy as np
import pytest

from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.features import Features
from surveyor.geometry.fusion import metric_line_point
from surveyor.geometry.methods import PairEvidence, SolverParams, solve
from surveyor.geometry.relpose import RelativePose
from surveyor.geometry.structure import PairStructure, PnPPose, pnp_pose

#: A walk along +y at 1.5 m height (1 cm zigzag); the query 0.4 m past its last reference.
WALK = [np.array([x, y, 1.5]) for x, y in ((0.01, 0.0), (-0.01, 0.1), (0.01, 0.2))]
QUERY = np.array([0.0, 0.6, 1.5])
#: Each pair's direction error (degrees, about the vertical): within the lines' σ (2°).
TILTS = (1.5, -1.5, 1.5)


def _turn(deg):
    return cv2.Rodrigues(np.array([0.0, 0.0, np.radians(deg)]))[0]


def _pose(C_ref, R_ref, C_q, R_q, inliers, success=True, tilt_deg=0.0):
    """The relative pose towards ``C_q``, its direction turned by ``tilt_deg`` about the vertical."""
    C_q = C_ref + _turn(tilt_deg) @ (C_q - C_ref)
    R = R_q.T @ R_ref
    t = R_q.T @ (C_ref - C_q)
    m = np.zeros((inliers, 2), np.int32)
    return RelativePose(
        success,
        None if success else "near-planar",
        R,
        t / np.linalg.norm(t),
        m,
        np.ones(inliers, bool),
        inliers,
        inliers,
        "usac",
        "usac",
        direction_sigma_deg=0.3,
    )


def _walk_pairs():
    R_q = look_rotation(0.4, 0.0)
    pairs = []
    for i, (c, tilt) in enumerate(zip(WALK, TILTS, strict=True)):
        R_ref = look_rotation(0.4 + 0.02 * i, 0.0)
        pose = _pose(c, R_ref, QUERY, R_q, 30, tilt_deg=tilt)
        pairs.append(PairEvidence(i, f"r{i}", c, R_ref, pose, 10.0 - i))
    return pairs, R_q


def test_prior_share_says_what_the_lines_leave_open():
    sigmas = np.radians(np.full(3, 2.0))
    along = metric_line_point(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]), sigmas[:1], np.zeros(3), 0.2)
    assert along.unresolved and along.prior_share > 0.99  # one ray: its distance is the prior's
    # The walk's nearly parallel rays: resolved only weakly (the along-walk σ is still large).
    pairs, _ = _walk_pairs()
    o = np.array([p.C_w for p in pairs])
    d = np.array([p.line().direction for p in pairs])
    spread = float(np.max(np.linalg.norm(o - o.mean(0), axis=1)))
    walk = metric_line_point(o, d, sigmas, o.mean(0), 2.0 * spread)
    # Well-crossing lines leave nothing to the prior.
    crossing = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    d2 = QUERY - crossing
    d2 /= np.linalg.norm(d2, axis=1)[:, None]
    cross = metric_line_point(crossing, d2, sigmas, crossing.mean(0), 1.0)
    assert not cross.unresolved and cross.prior_share < 0.01 < walk.prior_share


def test_fused_takes_corroborated_weak_pnp_past_the_end_of_a_walk():
    pairs, R_q = _walk_pairs()
    params = SolverParams()
    lines_only = solve("fused", pairs, params=params)
    assert lines_only.method_used == "fused:lines"
    assert np.linalg.norm(lines_only.position - QUERY) > 0.2  # the tail: held by the prior
    # Two reference-pair structures (8 inliers each, below pnp_min_inliers) give the same pose.
    weak = [
        PnPPose(QUERY + np.array([0.004, 0.0, 0.0]), R_q, 8, 14, 0.8, 2, 0, 0.004),
        PnPPose(QUERY + np.array([-0.004, 0.003, 0.0]), R_q, 8, 15, 0.8, 2, 1, 0.004),
    ]
    res = solve("fused", pairs, params=params, pnp=weak)
    assert res.method_used == "fused:pnp"
    assert np.linalg.norm(res.position - QUERY) < 0.01
    assert 0.0 < res.quality < 0.8  # fewer inliers than pnp_min_inliers: lower quality
    # With a phone attitude the same.
    assert solve("fused", pairs, R_q, params=params, pnp=weak).method_used == "fused:pnp"


def test_fused_refuses_weak_pnp_chance_fits():
    pairs, R_q = _walk_pairs()
    params = SolverParams()
    # Two structures sharing the anchor collapse onto the anchor reference: they agree with each
    # other but the consistent lines (and the anchor's own ray) say the query moved away.
    at_anchor = [
        PnPPose(WALK[2] + np.array([0.005, 0.0, 0.002]), R_q, 8, 14, 0.8, 2, 0, 0.004),
        PnPPose(WALK[2] + np.array([0.004, 0.001, 0.002]), R_q, 8, 15, 0.8, 2, 1, 0.004),
    ]
    assert solve("fused", pairs, params=params, pnp=at_anchor).method_used == "fused:lines"
    # One weak estimate off the rays (35° off the walk) is not taken either.
    off = [PnPPose(WALK[2] + np.array([0.25, 0.35, 0.0]), R_q, 9, 14, 0.8, 2, 0, 0.004)]
    assert solve("fused", pairs, params=params, pnp=off).method_used == "fused:lines"


def test_weak_pnp_is_not_vetoed_by_an_unconfident_lone_ray():
    # A near-planar (not confident) anchor pair whose ray is 20° off, the only trusted line: two
    # structures agreeing on a PnP pose win over it.
    pairs, R_q = _walk_pairs()
    bad = pairs[2]
    bad.pose = _pose(bad.C_w, bad.R_wc, QUERY, R_q, 30, success=False, tilt_deg=20.0)
    for p in pairs[:2]:
        p.pose.R = p.pose.t = None  # too few inliers for a pose
    weak = [
        PnPPose(QUERY + np.array([0.002, 0.0, 0.0]), R_q, 8, 14, 0.8, 2, 0, 0.004),
        PnPPose(QUERY + np.array([-0.002, 0.001, 0.0]), R_q, 8, 15, 0.8, 2, 1, 0.004),
    ]
    assert solve("fused", pairs, params=SolverParams()).method_used == "fused:ray"
    res = solve("fused", pairs, params=SolverParams(), pnp=weak)
    assert res.method_used == "fused:pnp" and np.linalg.norm(res.position - QUERY) < 0.01


def _features(points_w, R_wc, C_w, cam):
    R_cw = R_wc.T
    rvec, _ = cv2.Rodrigues(R_cw)
    px, _ = cv2.projectPoints(points_w, rvec, -R_cw @ C_w, cam.K, cam.dist_array)
    px = px.reshape(-1, 2).astype(np.float32)
    z = np.zeros(len(px), np.float32)
    return Features(
        px, z, z, z, np.zeros(len(px), np.int32), np.zeros((len(px), 32), np.uint8), "orb", cam.size
    )


@pytest.mark.parametrize("n", [7, 9])
def test_pnp_pose_returns_poses_from_few_correspondences(n):
    # The weak estimates above exist only if pnp_pose hands back fits of fewer than 12 points.
    cam = paper_camera()
    rng = np.random.default_rng(n)
    pts = np.column_stack([rng.uniform(3, 8, n), rng.uniform(-2, 2, n), rng.uniform(0.3, 2.7, n)])
    R_a, C_a = look_rotation(0.0), np.array([0.0, 0.0, 1.5])
    R_q, C_q = look_rotation(0.1, 0.02), np.array([0.4, 0.3, 1.5])
    s = PairStructure(0, 1, np.arange(n), (pts - C_a) @ R_a, 0.2, 0.0)
    fq = _features(pts, R_q, C_q, cam)
    est = pnp_pose(fq, cam, np.column_stack([np.arange(n), np.arange(n)]), s, C_a, R_a)
    assert est is not None and est.inliers == n
    assert np.linalg.norm(est.C_w - C_q) < 0.01
