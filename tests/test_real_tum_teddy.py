"""The default solver on a slice of a real image set (TUM RGB-D fr3/teddy, ../shared/data/loc).

Real Kinect v1 images (640×480) with motion-capture poses (TUM Computer Vision Group, CC BY 4.0;
Sturm et al., IROS 2012; the set's README gives the source commit and the split). The slice: the
last 30 references of the walk (about 35 cm of path) and four queries 6–20 cm beyond them, run
through the production path (COLMAP model imported into a survey file, references loaded with
cached features, the localizer ``surveyor evaluate`` builds) with the shipped defaults.

The bound is what the defaults before the real-image work (ORB-500 pose features, a 4-candidate
shortlist, lines regularised toward the centroid) did not reach on these queries: they gave
5.5–17 cm (about the distance to the nearest reference) and no uncertainty; the current defaults
give 0.1–0.9 cm (checked by running this file against the commit before, 1eadd21).
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from db.colmap import import_colmap
from db.localization import build_localizer, load_references
from db.repository import open_survey
from surveyor.geometry.attitude import quaternion_to_matrix
from surveyor.geometry.pipeline import LocalizerParams

SET = Path(__file__).resolve().parents[2] / "shared" / "data" / "loc" / "tum_fr3_teddy"
QUERIES = ("1341841878.126808.jpg", "1341841878.233932.jpg", "1341841878.326827.jpg", "1341841878.426720.jpg")
N_REFERENCES = 30

pytestmark = pytest.mark.skipif(
    not (SET / "model" / "images.txt").exists(), reason="real data set not present"
)


def _slice_model(out: Path) -> None:
    """The COLMAP model restricted to the last ``N_REFERENCES`` images (in time order)."""
    out.mkdir()
    (out / "cameras.txt").write_text((SET / "model" / "cameras.txt").read_text())
    lines = (SET / "model" / "images.txt").read_text().splitlines()
    header = [ln for ln in lines if ln.startswith("#")]
    body = [ln for ln in lines if not ln.startswith("#")]
    pairs = range(0, len(body), 2)
    images = [(body[i], body[i + 1] if i + 1 < len(body) else "") for i in pairs if body[i].strip()]
    images.sort(key=lambda im: im[0].split()[-1])
    keep = images[-N_REFERENCES:]
    (out / "images.txt").write_text("\n".join(header + [x for im in keep for x in im]) + "\n")
    (out / "points3D.txt").write_text("")


def _truth() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    with (SET / "queries_truth.csv").open() as f:
        rows = {r["image"]: r for r in csv.DictReader(f)}
    return {
        name: (
            np.array([float(rows[name][k]) for k in "xyz"]),
            quaternion_to_matrix([float(rows[name][k]) for k in ("qw", "qx", "qy", "qz")]),
        )
        for name in QUERIES
    }


@pytest.fixture(scope="module")
def errors(tmp_path_factory) -> dict[str, list[float]]:
    tmp = tmp_path_factory.mktemp("teddy")
    _slice_model(tmp / "model")
    import_colmap(tmp / "model", SET / "images", tmp / "teddy.survey")
    params = LocalizerParams()
    with open_survey(tmp / "teddy.survey") as survey:
        views, _ = load_references(survey, {params.features, params.retrieval_features}, params=params)
        localizer = build_localizer(survey, views, params)
        camera = survey.camera(survey.captures("reference")[0].camera_id)
    rng = np.random.default_rng(0)
    out: dict[str, list[float]] = {"none": [], "prior": [], "uncertainty": []}
    for name, (C, R) in _truth().items():
        image = cv2.imread(str(SET / "queries" / name), cv2.IMREAD_COLOR)
        plain = localizer.localize(image, camera, name=name)
        # A phone-like attitude: the truth turned by about 2° about the vertical.
        yaw = np.radians(rng.normal(0.0, 2.0))
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        aided = localizer.localize(image, camera, prior_R_wc=Rz @ R, name=name)
        out["none"].append(float(np.linalg.norm(plain.position - C)))
        out["prior"].append(float(np.linalg.norm(aided.position - C)))
        out["uncertainty"].append(plain.uncertainty_m)
    return out


def test_default_localizes_real_queries_to_centimetres(errors):
    # The old defaults: 0.055, 0.099, 0.138, 0.168 m.
    assert max(errors["none"]) < 0.05, errors["none"]
    assert max(errors["prior"]) < 0.05, errors["prior"]


def test_every_result_reports_an_uncertainty(errors):
    assert all(np.isfinite(u) and u > 0 for u in errors["uncertainty"]), errors["uncertainty"]
