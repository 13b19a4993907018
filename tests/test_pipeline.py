"""The Localizer on noise-free renders of the virtual hall, its JSON, and bad input."""

import dataclasses
import json

import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.features import extract_features
from surveyor.geometry.methods import METHODS
from surveyor.geometry.pipeline import Localizer, LocalizerParams, ReferenceView
from surveyor.geometry.retrieval import RetrievalIndex
from surveyor.sim.building import VirtualBuilding

CAM = paper_camera()
QUERY_C = np.array([34.2, 0.25, 1.55])
QUERY_R = look_rotation(0.1, 0.03)
REF_XY = [(33.9, 0.6), (35.1, 0.6), (34.5, 0.0), (33.9, -0.6)]


@pytest.fixture(scope="module")
def scene():
    building = VirtualBuilding(0)
    refs = []
    for i, (x, y) in enumerate(REF_XY):
        R, C = look_rotation(0.0), np.array([x, y, 1.5])
        img = building.render(R, C, CAM)
        feats = {d: extract_features(img, d, 1500) for d in ("orb", "sift")}
        refs.append(ReferenceView(i, f"r{i}.png", CAM, R, C, feats))
    return refs, building.render(QUERY_R, QUERY_C, CAM)


def test_noise_free_render_round_trip(scene):
    refs, query = scene
    # As many query keypoints as the references have: the round trip pins the geometry, not the
    # default keypoint budget (with fewer SIFT query keypoints rlm's lines drift ~0.1 m here).
    # The paper's RANSAC: with USAC (the default) one of these noise-free SIFT pairs tilts its
    # line by ~7° and rlm misses by 4 cm; fused stays under 1 cm with either (next test).
    loc = Localizer(refs, LocalizerParams(k=3, features="sift", max_features=1500, pose="ransac"))
    results = loc.localize_all(query, CAM, prior_R_wc=QUERY_R, name="q.png")
    assert set(results) == set(METHODS)
    # rlm's height hangs on the lines' small vertical tilts, i.e. on which minimal sample RANSAC
    # keeps: fitted on the matches verification kept (the default since 2026-12-17) it is 1.7 cm
    # off here (under 1 cm on all matches before); fused, which does not intersect lines, stays under 1 cm.
    for m, bound in (("rlm", 0.02), ("fused", 0.01)):
        r = results[m]
        assert r.error is None
        assert np.linalg.norm(r.position - QUERY_C) < bound, (m, r.position)
        assert np.degrees(np.arccos((np.trace(r.R_wc.T @ QUERY_R) - 1) / 2)) < 1.0
    assert results["fused"].method_used == "fused:pnp"  # metric structure + PnP, not just lines
    # One shared retrieval and pose set: fused uses every posed reference (pose_references),
    # the paper's methods the first k of the same list.
    posed = [x.name for x in results["fused"].retrieved]
    assert len(posed) == min(len(refs), loc.params.pose_references)
    for m, r in results.items():
        if m != "fused":
            assert [x.name for x in r.retrieved] == posed[:3]
    timings = results["fused"].timings_ms
    assert set(timings) == {"features", "retrieval", "pose", "solve", "total"}
    assert timings["total"] >= timings["pose"] > 0


def test_json_has_the_cli_fields(scene):
    refs, query = scene
    res = Localizer(refs, LocalizerParams(k=3, method="tds")).localize(query, CAM, name="q.png")
    obj = json.loads(json.dumps(res.to_json()))
    for key in (
        "query",
        "position",
        "rotation_wc",
        "method",
        "method_used",
        "retrieved",
        "residual_m",
        "timings_ms",
        "error",
    ):
        assert key in obj
    assert obj["query"] == "q.png" and obj["method"] == "tds" and obj["error"] is None
    assert len(obj["retrieved"]) == 3
    assert set(obj["retrieved"][0]) >= {"id", "name", "score", "position", "inliers", "used"}
    assert np.asarray(obj["rotation_wc"]).shape == (3, 3)


def test_bad_input(scene):
    refs, query = scene
    with pytest.raises(UserInputError, match="larger than"):
        Localizer(refs, LocalizerParams(k=5))
    with pytest.raises(UserInputError):
        Localizer([], LocalizerParams())
    with pytest.raises(UserInputError):
        Localizer(refs, LocalizerParams(method="magic"))
    bad = ReferenceView(9, "nan.png", CAM, np.eye(3), np.array([np.nan, 0, 0]), refs[0].features)
    with pytest.raises(UserInputError, match="non-finite"):
        Localizer([*refs, bad])
    nosift = ReferenceView(9, "orb-only.png", CAM, np.eye(3), np.zeros(3), {"orb": refs[0].features["orb"]})
    with pytest.raises(UserInputError, match="no sift"):
        Localizer([*refs, nosift], LocalizerParams(features="sift"))
    loc = Localizer(refs)
    for image, why in (
        (None, "bad query image"),
        (np.zeros((0, 0), np.uint8), "bad query image"),
        (np.full((300, 400), 90, np.uint8), "too few features"),
    ):
        r = loc.localize(image, CAM)
        assert r.position is None and why in r.error
        assert r.to_json()["position"] is None
    # A NaN phone attitude is ignored rather than poisoning the solve.
    r = loc.localize(query, CAM, prior_R_wc=np.full((3, 3), np.nan))
    assert r.position is not None and np.isfinite(r.position).all()


def test_identical_reference_positions_do_not_crash(scene):
    refs, query = scene
    same = [
        ReferenceView(r.id, r.name, r.camera, r.R_wc, np.array([34.5, 0.0, 1.5]), r.features) for r in refs
    ]
    results = Localizer(same, LocalizerParams(k=3)).localize_all(query, CAM)
    for r in results.values():
        assert r.position is None or np.isfinite(r.position).all()


def test_pnp_first_skips_the_pair_poses_and_gives_the_same_answer(scene, monkeypatch):
    refs, query = scene
    params = LocalizerParams(k=3, method="fused", features="sift", max_features=1500)
    posed = Localizer(refs, dataclasses.replace(params, pnp_first=False))
    full = posed.localize(query, CAM, prior_R_wc=QUERY_R)
    assert full.method_used == "fused:pnp" and len(full.lines) >= 3

    loc = Localizer(refs, params)
    loc.structures.update(posed.structures.known())
    monkeypatch.setattr(loc, "pair_pose", lambda *a, **k: pytest.fail("a pair was posed"))
    fast = loc.localize(query, CAM, prior_R_wc=QUERY_R)
    assert fast.method_used == "fused:pnp"
    np.testing.assert_array_equal(fast.position, full.position)
    np.testing.assert_array_equal(fast.R_wc, full.R_wc)
    assert (fast.quality, fast.uncertainty_m) == (full.quality, full.uncertainty_m)
    assert fast.lines == [] and np.isnan(fast.residual_m)
    # The references say what they were verified with, and why they have no pose.
    for r in fast.retrieved:
        assert r.inliers == r.score > 0 and r.pose_reason.startswith("not posed")
    assert [r.id for r in fast.retrieved] == [r.id for r in full.retrieved]
    # Several methods need the poses: the same localizer poses every pair for them.
    monkeypatch.undo()
    both = loc.localize_all(query, CAM, QUERY_R, methods=("fused", "tds"))
    np.testing.assert_array_equal(both["fused"].position, full.position)
    assert len(both["fused"].lines) == len(full.lines)


def test_retrieved_ids_lines_and_exclude(scene):
    refs, query = scene
    # Ids that are not list positions, as the project file's capture ids.
    views = [ReferenceView(100 + r.id, r.name, r.camera, r.R_wc, r.C_w, r.features) for r in refs]
    # Every pair posed (pnp_first would skip the poses here: test_pnp_first_...).
    loc = Localizer(views, LocalizerParams(k=3, method="fused", features="sift", max_features=1500,
                                           pnp_first=False))
    res = loc.localize(query, CAM, prior_R_wc=QUERY_R, name="q.png")
    assert np.linalg.norm(res.position - QUERY_C) < 0.01  # the default estimator (USAC)
    obj = json.loads(json.dumps(res.to_json()))
    ids = [r["id"] for r in obj["retrieved"]]
    # fused poses every reference here (4 < pose_references): each one once.
    assert set(ids) == {100, 101, 102, 103} and len(ids) == 4
    assert [views[r.index].id for r in res.retrieved] == ids
    # One line per pair with a pose, from the reference centre towards the query.
    assert len(res.lines) == len(obj["lines"]) == sum(r["inliers"] > 0 for r in obj["retrieved"]) >= 3
    for line in res.lines:
        origin = next(v.C_w for v in views if v.id == line.ref_id)
        np.testing.assert_allclose(line.origin, origin)
        assert abs(np.linalg.norm(line.direction) - 1) < 1e-9
        to_query = (QUERY_C - origin) / np.linalg.norm(QUERY_C - origin)
        assert line.direction @ to_query > np.cos(np.radians(10))
        assert line.weight > 0
    assert any(line.used for line in res.lines)
    # Leave-one-out: an excluded id is never retrieved (brute-force path here: with four
    # references every visual word is in every image, idf 0, and the index retrieves nothing).
    loc = Localizer(views, LocalizerParams(k=3))
    for skip in ids:
        got = loc.localize_all(query, CAM, methods=("centroid",), exclude={skip})["centroid"]
        assert skip not in {r.id for r in got.retrieved} and len(got.retrieved) == 3
    assert [views[h[0]].id for h in loc.retrieve(loc.query_features(query), exclude={100, 101, 102})] == [103]


def test_prebuilt_index_is_used(scene, monkeypatch):
    refs, query = scene
    built = Localizer(refs, LocalizerParams(k=3, index_min_references=1))
    assert built.index is not None
    with pytest.raises(AttributeError):
        built.index = None  # read-only
    index = RetrievalIndex.from_bytes(built.index.to_bytes())  # as loaded from the project file

    def no_training(*args, **kwargs):
        raise AssertionError("trained an index although one was given")

    monkeypatch.setattr(RetrievalIndex, "build", no_training)
    # Handed over: used whatever index_min_references says (4 < 40 would mean brute force).
    reused = Localizer(refs, LocalizerParams(k=3), index=index)
    assert reused.index is index and reused._index is index
    calls = []
    monkeypatch.setattr(index, "scores", lambda d, allowed=None: calls.append(len(d)) or np.zeros(len(index)))
    reused.localize(query, CAM)
    assert len(calls) == 1  # the given index ranked the references
    assert Localizer(refs, LocalizerParams(k=3)).index is None
    with pytest.raises(UserInputError, match="index holds"):
        Localizer(refs[:3], LocalizerParams(k=3), index=index)


def test_attitude_prior_keeps_references_looking_away_out(scene):
    refs, query = scene
    # Two of the references turned to look the other way (labels only: retrieval must not
    # consider them once the query's phone says where it looks).
    turned = [
        ReferenceView(
            r.id, r.name, r.camera, look_rotation(np.pi) if r.id in (1, 3) else r.R_wc, r.C_w, r.features
        )
        for r in refs
    ]
    loc = Localizer(turned, LocalizerParams(k=2, features="sift", max_features=1500))
    aided = loc.localize(query, CAM, prior_R_wc=QUERY_R, name="q.png")
    assert {r.index for r in aided.retrieved} == {0, 2}
    plain = loc.localize(query, CAM, name="q.png")
    assert {1, 3} & {r.index for r in plain.retrieved}  # image-only retrieval takes them
    away = loc.localize(query, CAM, prior_R_wc=look_rotation(np.pi) @ QUERY_R, name="q.png")
    assert away.position is None and away.error == "no similar reference image found"


def test_old_method_name_ours_is_read_as_fused():
    """Project files written before 2026-12-17 store ``"method": "ours"`` in their solver settings."""
    from surveyor.geometry.methods import canonical_method

    assert canonical_method("ours") == "fused"
    assert LocalizerParams(method="ours").validated().method == "fused"


def test_adaptive_verification_stops_the_shortlist_by_the_shortlist_rule(scene, monkeypatch):
    """By default (``adaptive_verification``) the shortlist's verification gets
    ``shortlist.verification_stop`` (posed count, twice a trusted pair's inliers); switched off,
    none: every candidate is verified."""
    import surveyor.geometry.pipeline as pipeline

    refs, query = scene
    seen, rules = [], []
    real_verify, real_rule = pipeline.verify_candidates, pipeline.verification_stop
    monkeypatch.setattr(pipeline, "verify_candidates",
                        lambda *a, **kw: seen.append(kw.get("enough")) or real_verify(*a, **kw))
    monkeypatch.setattr(pipeline, "verification_stop",
                        lambda *a: rules.append(a[2:]) or real_rule(*a))
    Localizer(refs, LocalizerParams(k=2, pose_references=3)).localize(query, CAM)
    Localizer(refs, LocalizerParams(k=2, adaptive_verification=False)).localize(query, CAM)
    assert callable(seen[0]) and seen[1] is None
    assert rules[0] == (3, 2 * LocalizerParams().solver.min_inliers)
