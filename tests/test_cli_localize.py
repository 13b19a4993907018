"""``surveyor localize``, ``evaluate`` and ``coverage`` on a small virtual survey file."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest
from helpers import digest, run

import db.localization
from db import create_survey, open_survey
from surveyor import cli
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.features import extract_features
from surveyor.geometry.methods import METHODS
from surveyor.geometry.pipeline import Localizer, LocalizerParams, ReferenceView
from surveyor.geometry.retrieval import RetrievalIndex
from surveyor.sim.building import VirtualBuilding
from surveyor.sim.world import capture_references, make_queries
from surveyor.survey.plan import GridPoint
from surveyor.workflows.virtual import add_virtual_captures

HEADINGS = (1, 3, 5, 7)


@pytest.fixture(scope="module")
def virtual_survey(tmp_path_factory):
    """3 grid points × 4 headings of the virtual hall at half resolution, plus 2 off-grid queries."""
    import cv2

    root = tmp_path_factory.mktemp("virtual")
    building = VirtualBuilding(0)
    camera = paper_camera().scaled(456, 342)
    rng = np.random.default_rng(0)
    points = tuple(VirtualBuilding.dense_block()[:3])
    refs = capture_references(building, points, rng=rng, headings=HEADINGS, camera=camera)
    off_grid = [GridPoint("q0", points[0].x + 0.3, points[0].y + 0.3),
                GridPoint("q1", points[1].x + 0.3, points[1].y)]
    queries = [make_queries(building, [p], rng, headings=(h,), camera=camera)[0]
               for p, h in zip(off_grid, (1, 3), strict=True)]
    path = root / "v.survey"
    with create_survey(path, site="virtual hall", floor="ground") as survey:
        add_virtual_captures(survey, refs)
    qdir = root / "queries"
    qdir.mkdir()
    rows = []
    for q in queries:
        cv2.imwrite(str(qdir / f"{q.label}.png"), q.image)
        rows.append([f"{q.label}.png", *q.true_C_w])
    with open(qdir / "truth.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["image", "x", "y", "z"])
        writer.writerows(rows)
    return path, qdir, refs, queries


@pytest.fixture
def survey_copy(virtual_survey, tmp_path):
    path, qdir, refs, queries = virtual_survey
    copy = tmp_path / "v.survey"
    shutil.copy(path, copy)
    return copy, qdir, refs, queries




@pytest.fixture
def extraction_counter(monkeypatch):
    calls = []

    def counting(image, detector, max_features, **kwargs):
        calls.append(detector)
        return extract_features(image, detector, max_features, **kwargs)

    monkeypatch.setattr(db.localization, "extract_features", counting)
    return calls


def test_localize_caches_reference_features_and_writes_cli_json(capsys, survey_copy, tmp_path,
                                                                 extraction_counter):
    path, qdir, refs, queries = survey_copy
    images = [qdir / f"{q.label}.png" for q in queries]
    code, out, err = run(capsys, "localize", "--db", path, *images, "--json", tmp_path / "loc.json")
    assert code == 0, err
    assert len(extraction_counter) == len(refs)  # first run: every reference, ORB only
    assert f"features: 0 cached, {len(refs)} extracted" in out
    extraction_counter.clear()
    code, out, err = run(capsys, "localize", "--db", path, *images, "--json", tmp_path / "loc2.json")
    assert code == 0, err
    assert extraction_counter == []  # second run: no reference feature extraction at all
    assert f"features: {len(refs)} cached, 0 extracted" in out

    data = json.loads((tmp_path / "loc.json").read_text())
    assert [d["query"] for d in data] == [image.name for image in images]
    with open_survey(path, readonly=True) as survey:
        capture_ids = {c.name: c.id for c in survey.captures()}
        assert len(survey.runs("localize")) == 2
        assert len(survey.results(survey.runs("localize")[0]["id"])) == len(images)
    for entry, query in zip(data, queries, strict=True):
        for key in ("position", "rotation_wc", "method", "method_used", "retrieved", "residual_m",
                    "timings_ms", "error"):
            assert key in entry
        assert entry["error"] is None
        assert set(entry["timings_ms"]) >= {"features", "retrieval", "pose", "solve", "total"}
        assert np.linalg.norm(np.subtract(entry["position"], query.true_C_w)) < 0.5
        assert all(r["id"] == capture_ids[r["name"]] for r in entry["retrieved"])
    # Same numbers on the second (cached) run.
    again = json.loads((tmp_path / "loc2.json").read_text())
    assert [d["position"] for d in again] == [d["position"] for d in data]


def test_retrieval_index_is_cached_in_the_file(capsys, survey_copy, tmp_path, monkeypatch):
    path, qdir, _refs, queries = survey_copy
    with open_survey(path) as survey:
        survey.set_setting("localizer", {"index_min_references": 4})  # use the index on 12 refs
    builds = []
    original = RetrievalIndex.build.__func__

    def counting(cls, *args, **kwargs):
        builds.append(1)
        return original(cls, *args, **kwargs)

    monkeypatch.setattr(RetrievalIndex, "build", classmethod(counting))
    image = qdir / f"{queries[0].label}.png"
    outputs = []
    for i in range(2):
        code, _, err = run(capsys, "localize", "--db", path, image, "--json", tmp_path / f"{i}.json")
        assert code == 0, err
        outputs.append(json.loads((tmp_path / f"{i}.json").read_text())[0]["position"])
    assert builds == [1]  # trained once, then read back from the file
    assert outputs[0] == outputs[1]


def test_localize_matches_the_solver_run_directly(capsys, survey_copy, tmp_path):
    path, qdir, _refs, queries = survey_copy
    code, _, err = run(capsys, "localize", "--db", path, qdir / f"{queries[0].label}.png", "--method", "tds",
                       "--json", tmp_path / "loc.json")
    assert code == 0, err
    params = LocalizerParams(method="tds")  # the solver's defaults: the file stores no setting
    detectors = {params.features, params.retrieval_features}
    with open_survey(path, readonly=True) as survey:
        views = [ReferenceView(c.id, c.name, survey.camera(c.camera_id), c.rotation_wc, c.position,
                               {d: extract_features(survey.image(c.id), d, params.max_features,
                                                    spread=params.spread) for d in detectors})
                 for c in survey.captures("reference")]
        camera = survey.camera(survey.captures()[0].camera_id)
    import cv2

    image = cv2.imread(str(qdir / f"{queries[0].label}.png"))
    direct = Localizer(views, params).localize(image, camera, name="q")
    (ours,) = json.loads((tmp_path / "loc.json").read_text())
    np.testing.assert_allclose(ours["position"], direct.position, atol=1e-12)
    assert ours["method_used"] == direct.method_used


def test_evaluate_with_a_query_csv_and_leave_one_out(capsys, survey_copy, tmp_path):
    path, qdir, refs, queries = survey_copy
    code, out, err = run(capsys, "evaluate", "--db", path, "--queries", qdir / "truth.csv",
                         "--json", tmp_path / "ev.json", "--plot", tmp_path / "cdf.png")
    assert code == 0, err
    data = json.loads((tmp_path / "ev.json").read_text())
    assert data["n"] == len(queries)
    assert set(data["methods"]) == set(METHODS)
    assert data["default_method"] == LocalizerParams().method
    for summary in data["methods"].values():
        assert {"mean_3d", "median_3d", "p90_3d", "mean_2d", "p90_2d", "failures", "mean_ms"} <= set(summary)
    assert data["methods"][data["default_method"]]["mean_3d"] < 0.5
    assert [q["query"] for q in data["per_query"]] == [f"{q.label}.png" for q in queries]
    assert (tmp_path / "cdf.png").stat().st_size > 1000
    assert "mean3D" in out  # the benchmark's table

    code, out, err = run(capsys, "evaluate", "--db", path, "--leave-one-out", "--method", "tds", "--k", "2",
                         "--json", tmp_path / "loo.json")
    assert code == 0, err
    loo = json.loads((tmp_path / "loo.json").read_text())
    assert loo["n"] == len(refs) and set(loo["methods"]) == {"tds"}
    assert "0 extracted" in out  # the first evaluate cached them
    with open_survey(path, readonly=True) as survey:
        assert len(survey.runs("evaluate")) == 2

    # Queries stored in the file (as the demo stores them): the same numbers as from the CSV.
    code, _, err = run(capsys, "evaluate", "--db", path, "--stored-queries")
    assert code == 2 and "no query captures stored" in err
    with open_survey(path) as survey:
        add_virtual_captures(survey, queries)
    code, out, err = run(capsys, "evaluate", "--db", path, "--stored-queries", "--json", tmp_path / "sq.json",
                         "--method", "tds")
    assert code == 0, err
    stored = json.loads((tmp_path / "sq.json").read_text())
    assert stored["n"] == len(queries)
    assert set(stored["methods"]) == {"tds"}
    # The truth comes from the file; the images are the JPEGs stored, so the errors are close to,
    # not equal to, the PNG queries' above.
    for row, query in zip(stored["per_query"], queries, strict=True):
        np.testing.assert_allclose(row["truth"], query.true_C_w, atol=1e-12)
    assert stored["methods"]["tds"]["failures"] == 0 and stored["methods"]["tds"]["mean_3d"] < 0.6


def test_coverage_reports_missing_headings_and_localizability(capsys, survey_copy, tmp_path):
    path, _qdir, _refs, _queries = survey_copy
    code, out, err = run(capsys, "coverage", "--db", path, "--method", "centroid", "--k", "2", "--json",
                         tmp_path / "cov.json", "--plot", tmp_path / "cov.png")
    assert code == 0, err
    assert "12 missing" in out and "localizability" in out
    data = json.loads((tmp_path / "cov.json").read_text())
    assert (data["points"], data["headings"]) == (3, 8)
    assert data["complete"] == pytest.approx(0.5)
    assert len(data["missing"]) == 12 and {m["heading"] for m in data["missing"]} == {2, 4, 6, 8}
    assert data["poor"] == []
    assert data["localizability"]["mean_3d"] is not None
    assert (tmp_path / "cov.png").stat().st_size > 1000
    code, _, err = run(capsys, "coverage", "--db", path, "--no-localizability",
                       "--json", tmp_path / "c2.json")
    assert code == 0, err
    assert json.loads((tmp_path / "c2.json").read_text())["localizability"] is None
    code, _, err = run(capsys, "coverage", "--db", path, "--floor", "roof", "--no-localizability")
    assert code == 2 and "no floor 'roof'" in err and "virtual hall/ground" in err


def test_bad_localization_input_exits_2_and_writes_nothing(capsys, survey_copy, tmp_path):
    path, qdir, refs, queries = survey_copy
    before = digest(path)
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8\xff\xe0 truncated")
    good = qdir / f"{queries[0].label}.png"
    (tmp_path / "bad.csv").write_text("image,x,y\nq.png,1,2\n")
    (tmp_path / "nan.csv").write_text("image,x,y,z\nq.png,1,oops,3\n")
    cases = [
        (("localize", "--db", path, good, broken), "does not decode"),
        (("localize", "--db", path, tmp_path / "missing.png"), "no such image file"),
        (("localize", "--db", path, good, "--k", str(len(refs) + 1)), "larger than"),
        (("localize", "--db", path, good, "--max-features", "0"), "--max-features: 0 is outside 8…100000"),
        (("evaluate", "--db", path, "--queries", tmp_path / "bad.csv"), "missing column(s) z"),
        (("evaluate", "--db", path, "--queries", tmp_path / "nan.csv"), "not a number"),
        (("localize", "--db", path, good, "--intrinsics", tmp_path / "none.json"), "no such intrinsics"),
        (("localize", "--db", path, good, "--json", tmp_path / "no" / "dir.json"), "no such folder"),
        (("localize", "--db", path, good, "--json", tmp_path), "is a folder"),
        (("localize", "--db", path, good, "--min-quality", "1.5"), "--min-quality: 1.5 must be finite"),
        (("localize", "--db", path, good, "--attitude", tmp_path / "bad.csv"), "needs columns image,roll"),
        (("evaluate", "--db", path, "--leave-one-out", "--plot", tmp_path / "x.xyz"),
         "unsupported file type"),
        (("coverage", "--db", path, "--json", tmp_path / "no" / "c.json"), "no such folder"),
        (("coverage", "--db", path, "--plot", tmp_path / "c.pdf"), "unsupported file type"),
        (("report", "--db", path, tmp_path / "r.txt"), "unsupported file type"),
    ]
    for argv, message in cases:
        code, _, err = run(capsys, *argv)
        assert code == 2 and message in err and "Traceback" not in err, (argv, err)
        assert len(err.strip().splitlines()) == 1
    assert digest(path) == before


def test_features_of_the_old_extractor_are_extracted_again(survey_copy, extraction_counter):
    """A cache written under the old key (``"orb"``: 2000 strongest-first keypoints) is never
    served as the current extractor's features (500 spread): every reference is extracted again."""
    path, _qdir, refs, _queries = survey_copy
    with open_survey(path) as survey:
        for capture in survey.captures("reference"):
            old = extract_features(survey.image(capture.id), "orb", 2000, spread=False)
            survey.put_features(capture.id, "orb", old.to_bytes(), len(old))
        views, stats = db.localization.load_references(survey, ["orb"])
        assert (stats.cached, stats.extracted) == (0, len(refs))
        key = db.localization.feature_key("orb", LocalizerParams().max_features, spread=True)
        assert set(survey.features_for(key)) == {v.id for v in views}
        # The old entries stay where they were, and the new key is what is read next time.
        assert len(survey.features_for("orb")) == len(refs)
        _views, again = db.localization.load_references(survey, ["orb"], params=LocalizerParams())
        assert (again.cached, again.extracted) == (len(refs), 0)
        fresh = extract_features(survey.image(views[0].id), "orb")  # today's extractor defaults
    np.testing.assert_array_equal(views[0].features["orb"].keypoints, fresh.keypoints)
    assert all(len(v.features["orb"]) <= LocalizerParams().max_features for v in views)
    # Another budget or ORB's own selection is another cache entry, extracted once.
    assert db.localization.feature_key("orb", 500, spread=False) != key
    assert db.localization.feature_key("orb", LocalizerParams().max_features + 500) != key


def test_min_quality_reports_weaker_results_as_not_localized(capsys, survey_copy, tmp_path):
    path, qdir, _refs, queries = survey_copy
    images = [qdir / f"{q.label}.png" for q in queries]
    # The centroid of the retrieved references is never fully sure of itself.
    code, _, err = run(capsys, "localize", "--db", path, *images, "--method", "centroid",
                       "--json", tmp_path / "all.json")
    assert code == 0, err
    qualities = [entry["quality"] for entry in json.loads((tmp_path / "all.json").read_text())]
    weakest = min(range(len(qualities)), key=qualities.__getitem__)
    assert qualities[weakest] < 1.0
    threshold = min(1.0, qualities[weakest] + 1e-3)
    code, out, err = run(capsys, "localize", "--db", path, *images, "--method", "centroid",
                         "--min-quality", str(threshold), "--json", tmp_path / "strict.json")
    assert code == 0, err
    line = next(x for x in out.splitlines() if x.startswith(images[weakest].name))
    assert "not localized" in line and "below --min-quality" in line
    strict = json.loads((tmp_path / "strict.json").read_text())
    assert strict[weakest]["position"] is None and "below --min-quality" in strict[weakest]["error"]
    for entry, quality in zip(strict, qualities, strict=True):
        assert (entry["position"] is not None) == (quality >= threshold)
    with open_survey(path, readonly=True) as survey:
        rows = survey.results(survey.runs("localize")[-1]["id"])
    assert any(r["query"] == images[weakest].name and r["error"] for r in rows)


def test_fallbacks_are_visible_in_the_localize_lines_and_the_evaluate_table(capsys, survey_copy):
    path, qdir, _refs, queries = survey_copy
    image = qdir / f"{queries[0].label}.png"
    # A 0.1 mm switch distance: tds always falls back to the centroid (the paper's rule).
    code, out, err = run(capsys, "localize", "--db", path, image, "--method", "tds", "--threshold", "0.0001")
    assert code == 0, err
    assert "via centroid (fallback from tds)" in out
    code, out, err = run(capsys, "evaluate", "--db", path, "--queries", qdir / "truth.csv", "--method", "tds",
                         "--threshold", "0.0001")
    assert code == 0, err
    header = next(x for x in out.splitlines() if x.startswith("method"))
    row = next(x for x in out.splitlines() if x.startswith("tds"))
    assert header.split()[-1] == "fallbk" and row.split()[-1] == str(len(queries))


def test_attitude_csv_gives_each_query_its_phone_attitude(capsys, survey_copy, tmp_path):
    from db.csvio import read_attitude_csv
    from surveyor.geometry.attitude import matrix_to_euler, matrix_to_quaternion

    path, qdir, _refs, queries = survey_copy
    names = [f"{q.label}.png" for q in queries]
    quat = tmp_path / "q.csv"
    quat.write_text("image,qw,qx,qy,qz\n" + "".join(
        f"{n},{','.join(map(str, matrix_to_quaternion(q.phone_R_wc)))}\n"
        for n, q in zip(names, queries, strict=True)))
    euler = tmp_path / "e.csv"
    euler.write_text("image,roll,pitch,yaw\n" + "".join(
        f"{n},{','.join(str(np.degrees(a)) for a in matrix_to_euler(q.phone_R_wc))}\n"
        for n, q in zip(names, queries, strict=True)))
    for table in (read_attitude_csv(quat), read_attitude_csv(euler)):
        for n, q in zip(names, queries, strict=True):
            np.testing.assert_allclose(table[n], q.phone_R_wc, atol=1e-9)
    code, _, err = run(capsys, "localize", "--db", path, *(qdir / n for n in names), "--attitude", quat,
                         "--json", tmp_path / "prior.json")
    assert code == 0, err
    for entry, q in zip(json.loads((tmp_path / "prior.json").read_text()), queries, strict=True):
        assert np.linalg.norm(np.subtract(entry["position"], q.true_C_w)) < 0.5
    (tmp_path / "typo.csv").write_text("image,qw,qx,qy,qz\nnope.png,1,0,0,0\n")
    code, _, err = run(capsys, "localize", "--db", path, qdir / names[0], "--attitude", tmp_path / "typo.csv")
    assert code == 2 and "no query image named nope.png" in err


def test_a_run_is_recorded_only_after_its_outputs_are_written(capsys, survey_copy, tmp_path, monkeypatch):
    import surveyor.commands.localize as command
    from surveyor.errors import UserInputError

    path, qdir, _refs, _queries = survey_copy

    def full_disk(*_args, **_kwargs):
        raise UserInputError("plot.png: cannot write (No space left on device)")

    monkeypatch.setattr(command, "plot_cdf", full_disk)
    code, _, err = run(capsys, "evaluate", "--db", path, "--queries", qdir / "truth.csv", "--plot",
                       tmp_path / "plot.png")
    assert code == 2 and "No space left" in err
    with open_survey(path, readonly=True) as survey:
        assert survey.runs("evaluate") == []


def test_report_command_writes_the_html_report(capsys, survey_copy, tmp_path):
    path, *_ = survey_copy
    out = tmp_path / "report.html"
    code, stdout, err = run(capsys, "report", "--db", path, out)
    assert code == 0, err
    assert str(out) in stdout
    text = out.read_text()
    assert "<h2>Coverage</h2>" in text and "Localizability" in text
    assert text.count("data:image/png;base64") == 2  # the plan and the CDF
    assert "12/24 good" in text  # 3 points × 4 of 8 headings
    code, _, err = run(capsys, "report", "--db", path, tmp_path / "plain.html", "--no-localizability")
    assert code == 0, err
    assert "Localizability" not in (tmp_path / "plain.html").read_text()


@pytest.mark.parametrize("argv", [
    ["localize", "--db", "x.survey", "q.jpg", "--seed", "-1"],
    ["localize", "--db", "x.survey", "q.jpg", "--max-features", str(2**70)],
    ["coverage", "--db", "x.survey", "--threshold", "nan"],
    ["coverage", "--db", "x.survey", "--threshold", "-1"],
    ["evaluate", "--db", "x.survey", "--leave-one-out", "--k", "0"],
    ["localize", "--db", "x.survey", "q.jpg", "--min-quality", "inf"],
])
def test_implausible_solver_options_are_one_line_before_any_work(tmp_path, argv, capsys):
    """Issue 13 item 9: argparse's usage block and NaN/negative/huge values accepted silently."""
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("surveyor: error: argument --"), err
    assert "usage:" not in err
    assert not (tmp_path / "x.survey").exists()


def test_the_descriptive_method_name_is_accepted():
    from surveyor.commands.localize import solver_overrides

    args = cli.build_parser().parse_args(["localize", "--db", "x.survey", "q.jpg", "--method", "fused"])
    assert solver_overrides(args)["method"] == "fused"


def test_a_query_csvs_attitude_is_truth_not_the_phone_prior(tmp_path):
    """The TUM sets' queries_truth.csv carries the exact attitude: evaluating with it as the
    prior would report better than any phone allows."""
    from helpers import jpeg

    from surveyor.workflows.localize import read_query_csv
    (tmp_path / "q.jpg").write_bytes(jpeg(0, (48, 64)))
    (tmp_path / "truth.csv").write_text("image,x,y,z,qw,qx,qy,qz\nq.jpg,1,2,3,1,0,0,0\n")
    [query] = read_query_csv(tmp_path / "truth.csv")
    assert query.prior_R_wc is None
    assert list(query.truth) == [1, 2, 3]


def test_sift_features_of_the_doubling_extractor_are_not_served():
    """SIFT features cached before the finest octave was capped (``"sift:1000"``: every image
    doubled) are under another key than today's, so they are extracted again, not mixed with
    queries extracted the new way."""
    from surveyor.geometry.features import SIFT_MAX_SIDE

    key = db.localization.feature_key("sift", 1000)
    assert key == f"sift:1000:{SIFT_MAX_SIDE}px" != "sift:1000"
