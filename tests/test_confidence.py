"""Calibration of ``uncertainty_m``: the conformal scale, its way into results, its cache."""

import dataclasses
import math

import numpy as np
import pytest

from db import create_survey, open_survey
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.confidence import (
    COVERAGE,
    PRIOR_SCALE,
    Sample,
    UncertaintyCalibration,
    calibrate,
    conformal_quantile,
    coverage_of,
    scale_for,
)
from surveyor.geometry.methods import METHODS, PairEvidence, SolverParams, solve
from surveyor.geometry.pipeline import LocalizerParams, ReferenceView
from surveyor.geometry.relpose import RelativePose
from surveyor.workflows import confidence as wconf


def test_conformal_quantile_rank_and_small_samples():
    scores = np.arange(1.0, 20.0)  # n = 19: rank ⌈20 · 0.85⌉ = 17
    assert conformal_quantile(scores, 0.85) == 17.0
    assert conformal_quantile(scores[:5], 0.85) is None  # rank 6 > 5
    assert conformal_quantile([], 0.85) is None
    assert conformal_quantile([1.0, math.nan, 2.0, 3.0, 4.0, 5.0, 6.0], 0.85) == 6.0  # NaN ignored
    with pytest.raises(ValueError):
        conformal_quantile(scores, 1.0)


@pytest.mark.parametrize("n", [10, 30, 200])
def test_calibrated_scale_covers_fresh_heavy_tailed_errors(n):
    """Scores from a heavy-tailed law (raw radii 5× too small): the conformal scale covers
    0.80–0.95 of fresh errors, averaged over calibrations (what split conformal promises)."""
    rng = np.random.default_rng(1)
    shares = []
    for _ in range(60):
        raw = rng.uniform(0.01, 0.5, n)
        err = raw * 5.0 * np.abs(rng.standard_t(3, n))
        cal = calibrate([Sample("fused", "fused:pnp", e, r) for e, r in zip(err, raw, strict=True)])
        scale, source = scale_for(cal.scales, "fused", "fused:pnp")
        assert source == "fused/fused:pnp"
        raw_t = rng.uniform(0.01, 0.5, 400)
        err_t = raw_t * 5.0 * np.abs(rng.standard_t(3, 400))
        shares.append(np.mean(err_t <= scale * raw_t))
    assert np.mean(shares) + 0.01 >= COVERAGE
    assert 0.80 <= np.mean(shares) <= 0.95


def test_small_families_pool_per_method_then_fall_back_to_the_prior():
    samples = [Sample("fused", "fused:pnp", 2.0 * i, 1.0) for i in range(1, 12)]
    samples += [Sample("fused", "fused:ray", 50.0, 1.0)] * 3  # too few for its own scale
    samples += [Sample("rlm", "rlm", 1.0, 1.0)] * 3  # too few even pooled
    cal = calibrate(samples, references=11)
    assert scale_for(cal.scales, "fused", "fused:pnp")[1] == "fused/fused:pnp"
    scale, source = scale_for(cal.scales, "fused", "fused:ray")
    assert source == "fused" and scale == conformal_quantile([s.score for s in samples[:14]], COVERAGE)
    assert scale_for(cal.scales, "rlm", "rlm") == (PRIOR_SCALE, "uncalibrated")
    back = UncertaintyCalibration.from_bytes(cal.to_bytes())
    assert back == cal
    assert UncertaintyCalibration.from_bytes(b"not json") is None
    assert coverage_of([1.0, 2.0, None], [1.5, 1.0, 9.0]) == 0.5
    assert coverage_of([1.0, 2.0], [None, 3.0]) == 0.5  # a missing radius does not cover


def _pose(C_ref, R_ref, C_q, R_q, inliers=100):
    R = R_q.T @ R_ref
    t = R_q.T @ (C_ref - C_q)
    return RelativePose(True, None, R, t / np.linalg.norm(t), np.zeros((inliers, 2), np.int32),
                        np.ones(inliers, bool), inliers, inliers, "ransac", "ransac", direction_sigma_deg=0.2)


def _pairs():
    C_q, R_q = np.array([1.2, 0.6, 1.55]), look_rotation(0.3, 0.05)
    out = []
    for i, c in enumerate([(0.6, 0.0, 1.5), (1.8, 0.0, 1.5), (0.6, 1.2, 1.5)]):
        R_ref = look_rotation(0.2 * i, 0.0)
        c = np.asarray(c, float)
        out.append(PairEvidence(i, f"r{i}", c, R_ref, _pose(c, R_ref, C_q, R_q), 10.0 - i))
    return out


@pytest.mark.parametrize("method", METHODS)
def test_every_method_reports_a_radius_scaled_by_solver_params(method):
    pairs = _pairs()
    raw = solve(method, pairs, params=SolverParams())
    assert raw.position is not None and math.isfinite(raw.uncertainty_m) and raw.uncertainty_m > 0
    key = f"{method}/{raw.method_used}"
    scaled = solve(method, pairs, params=SolverParams(uncertainty_scales=((key, 3.0),)))
    assert scaled.uncertainty_m == pytest.approx(3.0 * raw.uncertainty_m)
    pooled = solve(method, pairs, params=SolverParams(uncertainty_scales=((method, 0.5),)))
    assert pooled.uncertainty_m == pytest.approx(0.5 * raw.uncertainty_m)
    floored = solve(method, pairs, params=SolverParams(uncertainty_floor_m=1e3))
    assert floored.uncertainty_m == 1e3
    assert "uncalibrated" not in scaled.note and "uncalibrated" not in raw.note
    unseen = solve(method, pairs, params=SolverParams(uncertainty_scales=(("other/other", 2.0),)))
    assert unseen.uncertainty_m == pytest.approx(raw.uncertainty_m) and "uncalibrated" in unseen.note


class _FakeLocalizer:
    def __init__(self, params):
        self.params = params


def _reference_set(n=10):
    views, captures = [], []
    for i in range(n):
        views.append(ReferenceView(i + 1, f"r{i}", None, np.eye(3), np.array([float(i), 0.0, 1.5]), {}))
        captures.append(dataclasses.make_dataclass("C", ["id", "point_label"])(i + 1, None))
    return views, captures


def test_calibration_is_cached_in_the_file_and_invalidated_by_references_and_params(tmp_path, monkeypatch):
    calls = []

    def fake_samples(survey, localizer, views, captures, progress=None):
        # The sample is localized with the raw radii, whatever the params carried before.
        assert localizer.params.solver.uncertainty_scales == ()
        calls.append(len(views))
        return [Sample("fused", "fused:pnp", 0.1 * (i + 1), 0.1) for i in range(len(views))], len(views)

    monkeypatch.setattr(wconf, "leave_one_out_samples", fake_samples)
    monkeypatch.setattr(wconf, "_MEMO", {})
    path = tmp_path / "s.survey"
    create_survey(path).close()
    views, captures = _reference_set()
    params = LocalizerParams()
    with open_survey(path) as survey:
        stale = SolverParams(uncertainty_scales=(("x", 9.0),))
        loc = _FakeLocalizer(dataclasses.replace(params, solver=stale))
        cal = wconf.calibrate_localizer(survey, loc, views, captures)
        assert calls == [10] and cal is not None
        # The scale reaches the solver through the localizer's SolverParams.
        assert dict(loc.params.solver.uncertainty_scales)["fused/fused:pnp"] == pytest.approx(10.0)
    wconf._MEMO.clear()
    with open_survey(path) as survey:  # served from the file's caches table
        assert wconf.survey_calibration(survey, _FakeLocalizer(params), views, captures) == cal
        assert calls == [10]
        moved = [dataclasses.replace(v, C_w=v.C_w + 0.01) if v.id == 3 else v for v in views]
        wconf.survey_calibration(survey, _FakeLocalizer(params), moved, captures)  # a label changed
        assert calls == [10, 10]
        other = dataclasses.replace(params, max_features=params.max_features + 1)
        wconf.survey_calibration(survey, _FakeLocalizer(other), views, captures)  # a setting changed
        assert calls == [10, 10, 10]
        assert wconf.survey_calibration(survey, _FakeLocalizer(params), views[:5], captures[:5]) is None


def test_every_workflow_localizer_carries_the_survey_calibration(monkeypatch):
    """ReferenceSet.localizer (behind SurveyLocalizer and the localizability check) applies it."""
    from db.localization import FeatureStats
    from surveyor.workflows import references

    cal = UncertaintyCalibration((("fused/fused:pnp", 2.5),), (("fused/fused:pnp", 10),), samples=10)
    monkeypatch.setattr(references, "build_localizer", lambda _s, _v, params, _p: _FakeLocalizer(params))
    monkeypatch.setattr(wconf, "survey_calibration", lambda *args, **kwargs: cal)
    refs = references.ReferenceSet(LocalizerParams(), [], [], FeatureStats())
    loc = refs.localizer(None)
    assert loc.params.solver.uncertainty_scales == cal.scales == refs.params.solver.uncertainty_scales
    assert loc.params.solver_params().uncertainty_scales == cal.scales  # what _solve_all hands to solve()
