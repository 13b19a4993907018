"""Evaluation: errors, summaries, the evaluate JSON, the table and the CDF plot."""

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.survey.evaluation import collect, format_table, plot_cdf, position_errors, summarize


def test_errors_and_summary():
    est = np.array([[1.0, 0, 0], [0, 0, 2.0], [np.nan] * 3])
    e3, e2 = position_errors(est, np.zeros((3, 3)))
    assert np.allclose(e3[:2], [1, 2]) and np.allclose(e2[:2], [1, 0]) and np.isnan(e3[2])
    s = summarize(e3, e2, [10.0, 20.0, 30.0])
    assert s.n == 3 and s.failures == 1
    assert s.mean_3d == pytest.approx(1.5) and s.median_3d == pytest.approx(1.5)
    assert s.p90_3d == pytest.approx(1.9) and s.mean_2d == pytest.approx(0.5) and s.mean_ms == 20.0
    with pytest.raises(UserInputError):
        position_errors(np.zeros((2, 3)), np.zeros((3, 3)))
    empty = summarize([np.nan], [np.nan])
    assert empty.failures == 1 and empty.to_json()["mean_3d"] is None


def _res(pos, ms=5.0):
    return SimpleNamespace(position=None if pos is None else np.asarray(pos, float), timings_ms={"total": ms})


def test_collect_to_json_matches_cli_protocol():
    results = [
        {"tds": _res([0, 0, 1]), "fused": _res([0, 0, 0.1])},
        {"tds": _res(None), "fused": _res([1, 0, 0])},
    ]
    ev = collect(["q1", "q2"], [[0, 0, 0], [1, 0, 0]], results, default_method="fused")
    obj = json.loads(json.dumps(ev.to_json()))
    assert obj["n"] == 2 and obj["default_method"] == "fused"
    assert set(obj["methods"]["tds"]) >= {
        "mean_3d",
        "median_3d",
        "p90_3d",
        "mean_2d",
        "p90_2d",
        "failures",
        "mean_ms",
    }
    assert obj["methods"]["tds"]["failures"] == 1
    assert obj["methods"]["fused"]["mean_3d"] == pytest.approx(0.05)
    assert obj["per_query"][1] == {
        "query": "q2",
        "truth": [1.0, 0.0, 0.0],
        "estimates": {"tds": None, "fused": [1.0, 0.0, 0.0]},
    }
    table = format_table(ev.summaries(), "title", paper={"tds": 0.315})
    assert table.splitlines()[0] == "title" and "0.315" in table and "fused" in table


def test_cdf_png(tmp_path):
    rng = np.random.default_rng(0)
    path = plot_cdf(
        {"a": rng.random(30), "b": np.r_[rng.random(20), [np.nan] * 5]}, tmp_path / "sub" / "cdf.png"
    )
    img = cv2.imread(str(path))
    assert img.shape == (600, 900, 3)
    # Curves were drawn in colour (not only black axes on white).
    colourful = (img.max(axis=2).astype(int) - img.min(axis=2)) > 60
    assert colourful.sum() > 500


def test_tds_keeping_its_rlm_point_is_not_a_fallback():
    """The demo's table counted every tds answer as a fallback (12 of 12) because tds reports the
    rlm point it keeps as method_used 'rlm'; only its switch to the centroid is one."""
    from surveyor.survey.evaluation import is_fallback

    assert not is_fallback("tds", "rlm")
    assert is_fallback("tds", "centroid")
    assert not is_fallback("fused", "fused:pnp")
    assert is_fallback("fused", "centroid")
    assert not is_fallback("rlm", None)
