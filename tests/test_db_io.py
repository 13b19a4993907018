"""COLMAP and CSV import/export, intrinsics files, merge."""

from __future__ import annotations

import hashlib
import json
import math

import cv2
import numpy as np
import pytest
from helpers import CAMERAS_TXT, EXPECTED, IMAGES_TXT, jpeg

from db import NewCapture, create_survey, open_survey
from db.colmap import camera_from_colmap, colmap_params, export_colmap, import_colmap
from db.csvio import export_csv, import_csv, read_pose_csv
from db.intrinsics import load_intrinsics
from db.merge import merge_surveys
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import CameraModel


def poses(path):
    with open_survey(path, readonly=True) as survey:
        return {c.name: (c.rotation_wc, c.position, survey.camera(c.camera_id)) for c in survey.captures()}


def test_hand_written_colmap_model_gives_the_known_poses(colmap_model, tmp_path):
    model, images = colmap_model
    summary = import_colmap(model, images, tmp_path / "a.survey")
    assert (summary.captures, summary.cameras) == (5, 5)
    assert "units" in summary.units_note
    got = poses(tmp_path / "a.survey")
    assert set(got) == set(EXPECTED)
    for name, (R, C) in EXPECTED.items():
        np.testing.assert_allclose(got[name][0], R, atol=1e-12)
        np.testing.assert_allclose(got[name][1], C, atol=1e-12)
    assert got["a.jpg"][2] == CameraModel(64, 48, 50, 50, 32, 24, (0.0,) * 5)
    assert got["e.jpg"][2] == CameraModel(64, 48, 50, 51, 32, 24, (0.01, -0.002, 0.0001, -0.0002, 0.0))
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        assert [c.model for c in survey.cameras()] == ["SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL",
                                                        "RADIAL", "OPENCV"]
        assert len(survey.calibrations()) == 5
        cap = survey.capture_by_name("sub/d.jpg")
        # The upright camera looking along +X_w is the paper's Table 3 pose 1: α = 90°, β = -90°.
        np.testing.assert_allclose(cap.euler_deg[:2], [90.0, -90.0], atol=1e-9)
        assert survey.image_bytes(cap.id) == (images / "sub/d.jpg").read_bytes()


def test_colmap_round_trip_is_exact(colmap_model, tmp_path):
    model, images = colmap_model
    import_colmap(model, images, tmp_path / "a.survey")
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        assert export_colmap(survey, tmp_path / "out") == 5
    import_colmap(tmp_path / "out", tmp_path / "out" / "images", tmp_path / "b.survey")
    a, b = poses(tmp_path / "a.survey"), poses(tmp_path / "b.survey")
    assert set(a) == set(b)
    for name in a:
        np.testing.assert_allclose(b[name][0], a[name][0], atol=1e-9, rtol=0)
        np.testing.assert_allclose(b[name][1], a[name][1], atol=1e-9, rtol=0)
        assert b[name][2] == a[name][2]
    with open_survey(tmp_path / "b.survey", readonly=True) as survey:
        assert [c.model for c in survey.cameras()] == ["SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL",
                                                        "RADIAL", "OPENCV"]


def test_colmap_points2d_lines_of_integers_are_not_taken_for_images(colmap_model, tmp_path):
    model, images = colmap_model
    # A POINTS2D line of whole numbers whose 9th value is a camera id: still a POINTS2D line.
    (model / "images.txt").write_text("1 1 0 0 0 0 0 0 1 a.jpg\n"
                                      "100 200 -1 300 400 5 500 600 1 700 800 2\n"
                                      "2 1 0 0 0 -1 0 0 2 b.jpg\n\n")
    import_colmap(model, images, tmp_path / "p.survey")
    assert set(poses(tmp_path / "p.survey")) == {"a.jpg", "b.jpg"}


def test_colmap_params_fall_back_to_a_model_that_holds_the_camera():
    cam = CameraModel(640, 480, 500, 501, 320, 240, (0.1, 0.01, 0.001, 0.002, 0.003))
    model, params = colmap_params("PINHOLE", cam)
    assert model == "FULL_OPENCV"
    assert camera_from_colmap(model, 640, 480, params) == CameraModel(
        640, 480, 500, 501, 320, 240, (0.1, 0.01, 0.001, 0.002, 0.003, 0.0, 0.0, 0.0))
    assert colmap_params("OPENCV", CameraModel(640, 480, 500, 500, 320, 240))[0] == "OPENCV"


@pytest.mark.parametrize(("cameras", "images", "message"), [
    ("1 FISHEYE 64 48 50 32 24\n", "", "not supported"),
    ("1 PINHOLE 64 48 50 32 24\n", "", "takes 4 parameters"),
    ("1 PINHOLE 64 48 50 x 32 24\n", "", "not a number"),
    (CAMERAS_TXT, "1 1 0 0 0 0 0 0 9 a.jpg\n\n", "undefined camera 9"),
    (CAMERAS_TXT, "1 1 0 0 0 0 0 0 1 a.jpg\n\n2 1 0 0 0 0 0 0 1 a.jpg\n\n", "duplicate image name"),
    (CAMERAS_TXT, "1 0 0 0 0 0 0 0 1 a.jpg\n\n", "zero quaternion"),
    (CAMERAS_TXT, "1 1 0 0 0 0 0 0 1 missing.jpg\n\n", "not found"),
    (CAMERAS_TXT, "1 1 0 0 0 0 0 nan 1 a.jpg\n\n", "finite"),
    (CAMERAS_TXT, "garbage line\n", "expected IMAGE_ID"),
    ("1 PINHOLE 640 480 500 500 320 240\n", "1 1 0 0 0 0 0 0 1 a.jpg\n\n", "64×48 but its camera is 640×480"),
])
def test_bad_colmap_models_are_refused_and_write_nothing(colmap_model, tmp_path, cameras, images, message):
    model, image_dir = colmap_model
    (model / "cameras.txt").write_text(cameras)
    (model / "images.txt").write_text(images or IMAGES_TXT)
    with pytest.raises(UserInputError, match=message):
        import_colmap(model, image_dir, tmp_path / "new.survey")
    assert not (tmp_path / "new.survey").exists()
    assert not list(tmp_path.glob(".new.survey*"))


def test_undecodable_image_leaves_an_existing_target_untouched(colmap_model, tmp_path):
    model, images = colmap_model
    target = tmp_path / "existing.survey"
    create_survey(target).close()
    before = hashlib.sha256(target.read_bytes()).hexdigest()
    (images / "c.jpg").write_bytes(b"\xff\xd8\xff not really a jpeg")
    with pytest.raises(UserInputError, match=r"c\.jpg.*does not decode"):
        import_colmap(model, images, target)
    assert hashlib.sha256(target.read_bytes()).hexdigest() == before


def test_importing_the_same_names_twice_is_refused(colmap_model, tmp_path):
    model, images = colmap_model
    import_colmap(model, images, tmp_path / "a.survey")
    with pytest.raises(UserInputError, match="already holds captures named"):
        import_colmap(model, images, tmp_path / "a.survey")
    assert len(poses(tmp_path / "a.survey")) == 5


def write_csv(tmp_path, text: str, n_images: int = 3):
    for i in range(n_images):
        (tmp_path / f"i{i}.jpg").write_bytes(jpeg(i))
    path = tmp_path / "poses.csv"
    path.write_text(text)
    return path


INTRINSICS = CameraModel(64, 48, 50, 50, 32, 24, (0.1, -0.2, 0.0, 0.0, 0.0))


def test_csv_with_paper_euler_degrees(tmp_path):
    path = write_csv(tmp_path, "image,x,y,z,roll,pitch,yaw,point,heading\n"
                               "i0.jpg,1,2,1.5,90,-90,0,P1,1\ni1.jpg,1,2,1.5,90,-45,0,P1,2\n"
                               "i2.jpg,4,2,1.5,90,0,0,P2,3\n")
    assert import_csv(path, tmp_path / "a.survey", INTRINSICS) == 3
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        c0, c1, c2 = survey.captures()
        # Table 3: pose 1 looks along +X_w, each +45° of β turns 45° counter-clockwise about +Z_w.
        np.testing.assert_allclose(c0.rotation_wc[:, 2], [1, 0, 0], atol=1e-12)
        s = math.sqrt(0.5)
        np.testing.assert_allclose(c1.rotation_wc[:, 2], [s, s, 0], atol=1e-12)
        np.testing.assert_allclose(c2.rotation_wc[:, 2], [0, 1, 0], atol=1e-12)
        assert (c0.point_label, c0.heading, c2.point_label) == ("P1", 1, "P2")
        assert [p.label for p in survey.grid_points()] == ["P1", "P2"]
        assert survey.camera(c0.camera_id) == INTRINSICS


def test_csv_round_trip_is_exact_with_quaternions(tmp_path):
    rng = np.random.default_rng(3)
    lines = ["image,x,y,z,qw,qx,qy,qz"]
    for i in range(3):
        q = rng.normal(size=4)
        lines.append(f"i{i}.jpg," + ",".join(repr(float(v)) for v in (*rng.normal(size=3) * 10, *q)))
    path = write_csv(tmp_path, "\n".join(lines) + "\n")
    import_csv(path, tmp_path / "a.survey", INTRINSICS)
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        out = export_csv(survey, tmp_path / "out")
    rows_out = read_pose_csv(out)
    import_csv(out, tmp_path / "b.survey", load_intrinsics(tmp_path / "out" / "intrinsics-csv-camera.json"))
    a, b = poses(tmp_path / "a.survey"), poses(tmp_path / "b.survey")
    for name in a:
        np.testing.assert_allclose(b[name][0], a[name][0], atol=1e-9, rtol=0)
        np.testing.assert_allclose(b[name][1], a[name][1], atol=1e-9, rtol=0)
        assert b[name][2] == a[name][2] == INTRINSICS
    # The exported Euler angles describe the same rotation as the quaternion.
    from surveyor.geometry.attitude import euler_to_matrix

    text = out.read_text().splitlines()
    header = text[0].split(",")
    for line, row in zip(text[1:], rows_out, strict=True):
        values = dict(zip(header, line.split(","), strict=True))
        R = euler_to_matrix(*(math.radians(float(values[c])) for c in ("roll", "pitch", "yaw")))
        np.testing.assert_allclose(R, row.rotation_wc, atol=1e-9)


@pytest.mark.parametrize(("text", "message"), [
    ("image,x,y\ni0.jpg,1,2\n", "missing column.*z"),
    ("image,x,y,z\ni0.jpg,1,2,3\n", "needs attitude columns"),
    ("image,x,y,z,roll,pitch,yaw\ni0.jpg,1,two,3,0,0,0\n", "line 2: column 'y' is not a number: 'two'"),
    ("image,x,y,z,roll,pitch,yaw\ni0.jpg,1,2,3,0,0,0\ni0.jpg,1,2,3,0,0,0\n", "line 3: duplicate image name"),
    ("image,x,y,z,roll,pitch,yaw\ni0.jpg,1,2,inf,0,0,0\n", "not finite"),
    ("image,x,y,z,qw,qx,qy,qz\ni0.jpg,1,2,3,0,0,0,0\n", "zero quaternion"),
    ("image,x,y,z,roll,pitch,yaw\ni0.jpg,1,2,3,0,0,0,9\n", "more values than columns"),
    ("image,x,y,z,roll,pitch,yaw\nnope.jpg,1,2,3,0,0,0\n", "not found"),
    ("image,x,y,z,roll,pitch,yaw\nbad.jpg,1,2,3,0,0,0\n", "does not decode|not decoded"),
    ("image,x,y,z,roll,pitch,yaw\n", "no rows"),
    ("image,x,y,z,roll,pitch,yaw\nbig.jpg,1,2,3,0,0,0\n", "96×72 but its camera is 64×48"),
    ("", "missing column"),
    ("image,x,y,z,roll,pitch,yaw,point\ni0.jpg,1,2,3,0,0,0,P\x1b[2J\n", "line 2: point label .*control"),
])
def test_bad_csv_is_one_clear_error_and_writes_nothing(tmp_path, text, message):
    (tmp_path / "bad.jpg").write_bytes(b"GIF89a garbage")
    (tmp_path / "big.jpg").write_bytes(jpeg(9, (72, 96)))
    path = write_csv(tmp_path, text)
    with pytest.raises(UserInputError, match=message):
        import_csv(path, tmp_path / "a.survey", INTRINSICS)
    assert not (tmp_path / "a.survey").exists()


def test_intrinsics_from_json_opencv_and_ros_yaml(tmp_path):
    cli = {"image_size": [640, 480], "camera_matrix": [[500, 0, 320.5], [0, 501, 240.25], [0, 0, 1]],
           "dist": [0.1, -0.2, 0.001, 0.002, 0.0], "rms": 0.2}
    (tmp_path / "c.json").write_text(json.dumps(cli))
    storage = cv2.FileStorage(str(tmp_path / "cv.yaml"), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", 640)
    storage.write("image_height", 480)
    storage.write("camera_matrix", np.array([[500, 0, 320.5], [0, 501, 240.25], [0, 0, 1]], float))
    storage.write("distortion_coefficients", np.array([[0.1, -0.2, 0.001, 0.002, 0.0]]))
    storage.release()
    (tmp_path / "ros.yaml").write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: cam\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [500.0, 0.0, 320.5, 0.0, 501.0, 240.25, 0.0, 0.0, 1.0]\ndistortion_model: plumb_bob\n"
        "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0.1, -0.2, 0.001, 0.002, 0.0]\n")
    expected = CameraModel(640, 480, 500, 501, 320.5, 240.25, (0.1, -0.2, 0.001, 0.002, 0.0))
    for name in ("c.json", "cv.yaml", "ros.yaml"):
        assert load_intrinsics(tmp_path / name) == expected, name


@pytest.mark.parametrize(("content", "message"), [
    ("{not json", "not valid JSON"),
    ('{"image_size": [640, 480]}', "no 3×3 camera matrix"),
    ("image_width: 640\n", "no image size"),
    ("%YAML:1.0\n::: [ garbage\n", "cannot parse|no image size"),
])
def test_bad_intrinsics_files(tmp_path, content, message):
    path = tmp_path / ("i.json" if content.startswith("{") else "i.yaml")
    path.write_text(content)
    with pytest.raises(UserInputError, match=message):
        load_intrinsics(path)


def _team_survey(path, points, captures, *, camera=INTRINSICS):
    with create_survey(path, site="HQ", floor="F1") as survey:
        cam = survey.add_camera(camera, name="cam")
        for label, xyz in points.items():
            survey.add_grid_point(label, *xyz)
        for name, seed, label in captures:
            survey.add_capture(NewCapture(name, jpeg(seed), cam, [seed, 0, 1.5], look_rotation(0.1 * seed),
                                          point_label=label, heading=1, features={"orb": b"f%d" % seed}))


def test_merge_combines_teams_and_skips_identical(tmp_path):
    _team_survey(tmp_path / "a.survey", {"P1": (0, 0, 1.5), "P2": (3.6, 0, 1.5)},
                 [("a1.jpg", 1, "P1"), ("shared.jpg", 9, "P2")])
    _team_survey(tmp_path / "b.survey", {"P2": (3.6, 0, 1.5), "P3": (7.2, 0, 1.5)},
                 [("b1.jpg", 2, "P3"), ("shared.jpg", 9, "P2")])
    report = merge_surveys(tmp_path / "m.survey", [tmp_path / "a.survey", tmp_path / "b.survey"])
    assert report.conflicts == [] and report.renamed == []
    assert (report.captures, report.duplicates_skipped) == (3, 1)
    with open_survey(tmp_path / "m.survey", readonly=True) as survey:
        assert sorted(p.label for p in survey.grid_points()) == ["P1", "P2", "P3"]
        assert {c.name: c.point_label for c in survey.captures()} == {
            "a1.jpg": "P1", "shared.jpg": "P2", "b1.jpg": "P3"}
        b1 = survey.capture_by_name("b1.jpg")
        assert survey.features(b1.id, "orb") == b"f2"
        assert survey.image_bytes(b1.id) == jpeg(2)
        assert len(survey.cameras()) == 1


def test_merge_reports_conflicting_labels_and_overwrites_nothing(tmp_path):
    _team_survey(tmp_path / "a.survey", {"P1": (0, 0, 1.5)}, [("x.jpg", 1, "P1")])
    _team_survey(tmp_path / "b.survey", {"P1": (5, 0, 1.5)}, [("x.jpg", 2, "P1")])
    inputs = [tmp_path / "a.survey", tmp_path / "b.survey"]
    with pytest.raises(UserInputError, match=r"2 conflict.*grid point 'P1'.*capture 'x.jpg'"):
        merge_surveys(tmp_path / "m.survey", inputs)
    assert not (tmp_path / "m.survey").exists()
    report = merge_surveys(tmp_path / "m.survey", inputs, rename=True)
    assert len(report.conflicts) == 2
    assert any("'P1@b'" in line for line in report.renamed)
    with open_survey(tmp_path / "m.survey", readonly=True) as survey:
        points = {p.label: p.planned.tolist() for p in survey.grid_points()}
        assert points == {"P1": [0, 0, 1.5], "P1@b": [5, 0, 1.5]}
        assert {c.name: c.point_label for c in survey.captures()} == {"x.jpg": "P1", "x@b.jpg": "P1@b"}
