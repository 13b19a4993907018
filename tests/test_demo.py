"""surveyor demo end to end (small camera, quick plan) and the virtual survey's labels."""

import json

import numpy as np

from db import create_survey
from surveyor.cli import main
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.methods import METHODS
from surveyor.sim.building import VirtualBuilding
from surveyor.sim.world import BENCHMARK_NOISE, capture_references
from surveyor.workflows.demo import label_errors, run
from surveyor.workflows.virtual import add_virtual_captures

SMALL = paper_camera().scaled(304, 228)


def test_virtual_survey_is_stored_with_device_labels_not_truth(tmp_path):
    building = VirtualBuilding(0, wall_texel_m=0.02, floor_texel_m=0.04)
    points = VirtualBuilding.dense_block()[:2]
    caps = capture_references(building, points, BENCHMARK_NOISE, np.random.default_rng(1), (1, 5), SMALL)
    with create_survey(tmp_path / "v.survey") as survey:
        ids = add_virtual_captures(survey, caps, points=points)
        stored = [survey.capture(i) for i in ids]
        plan = survey.grid_points()
    assert [c.name for c in stored] == ["a_h1.jpg", "a_h5.jpg", "b_h1.jpg", "b_h5.jpg"]
    for s, c in zip(stored, caps, strict=True):
        np.testing.assert_allclose(s.position, c.label_C_w)
        np.testing.assert_allclose(s.rotation_wc, c.label_R_wc, atol=1e-12)
        assert not np.allclose(s.position, c.true_C_w)  # the labels carry the devices' errors
    # The plan's points with the plan's kinds and planned positions (not the tripod's).
    assert [(p.label, p.kind) for p in plan] == [(p.label, p.kind) for p in points]
    np.testing.assert_allclose([p.planned for p in plan], [p.position for p in points])
    err = label_errors(caps)
    assert 0.001 < err["position_rms_m"] < 0.06 and 0.05 < err["heading_rms_deg"] < 8.0


def test_demo_runs_and_writes_outputs(tmp_path):
    coarse = VirtualBuilding(3, wall_texel_m=0.02, floor_texel_m=0.04)
    result = run(tmp_path, seed=3, quick=True, camera=SMALL, building=coarse)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["default_method"] == "fused" and set(summary["methods"]) == set(METHODS)
    assert summary["n"] == 6 and len(summary["per_query"]) == 6
    for name in ("cdf_3d.png", "cdf_2d.png"):
        assert (tmp_path / name).stat().st_size > 5000
    s = result.evaluation.summaries()
    assert s["fused"].failures == 0 and s["fused"].mean_3d < s["centroid"].mean_3d
    assert "fused" in result.table and "mean3D" in result.table
    # The project file holds the survey, and `surveyor evaluate` on it reproduces the demo's table.
    survey_file = tmp_path / "demo.survey"
    out = tmp_path / "evaluate.json"
    assert main(["evaluate", "--db", str(survey_file), "--stored-queries", "--json", str(out)]) == 0
    evaluated = json.loads(out.read_text())
    for method in METHODS:
        for key in ("mean_3d", "p90_3d", "failures"):
            assert evaluated["methods"][method][key] == summary["methods"][method][key], (method, key)


def test_demo_command_registered(capsys):
    assert main(["demo", "--help"]) == 0
    assert "--seed" in capsys.readouterr().out


def test_bad_demo_options_are_one_line_and_exit_2(capsys, tmp_path):
    for argv, message in ((["--seed", "-1"], "--seed must be a whole number from 0 to 4294967295, got -1"),
                          (["--seed", str(2**70)], f"got {2**70}"),
                          (["--out", str(tmp_path / "f.txt")], "is a file, not a folder")):
        (tmp_path / "f.txt").write_text("x")
        code = main(["demo", *argv])
        err = capsys.readouterr().err
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert not list(tmp_path.glob("*.survey"))
