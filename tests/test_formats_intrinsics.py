"""Intrinsics files carry their lens model; readers refuse what they cannot use; hostile values.

Real third-party sources quoted here:
- OpenCV's calibration tutorial output, ``samples/cpp/tutorial_code/calib3d/camera_calibration/
  out_camera_data.yml`` (opencv/opencv, the OpenCV 2.4 sample's capitalised keys), first keys.
- ``camera_info_manager_py`` (``src/camera_info_manager/camera_info_manager.py``,
  ``saveCalibrationFile``): ``yaml.dump`` of ``{'image_width', …, 'camera_matrix': {'data': ci.K}}``
  with the rospy message's tuples, so PyYAML's block style with ``!!python/tuple`` tags.
- ROS ``camera_calibration_parsers`` (ros-perception/image_common, ``src/parse_yml.cpp``,
  ``readCalibrationYml``): matrices are ``{rows, cols, data}``, ``rows*cols`` values read;
  ``distortion_model`` missing means plumb_bob. :func:`ros_parser_read` below follows it.
- ROS ``camera_calibration`` (ros-perception/image_pipeline, ``calibrator.py``, ``set_alpha``):
  for a fisheye camera ``P[:3, :3] = K`` (divided by 1 + alpha, alpha 0 after calibration).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from helpers import jpeg, run
from hypothesis import given, settings
from hypothesis import strategies as st

from calib_wizard import io
from calib_wizard.calibrate import CalibrationResult
from db import open_survey
from db.intrinsics import load_intrinsics
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel

K = np.array([[500.0, 0.0, 320.5], [0.0, 501.0, 240.25], [0.0, 0.0, 1.0]])
FISHEYE = CalibrationResult(image_size=(640, 480), board=None, camera_matrix=K,
                            dist=np.array([0.05, -0.01, 0.002, -0.0004]), model="fisheye", rms=0.2,
                            per_view_error={})
PINHOLE = CalibrationResult(image_size=(640, 480), board=None, camera_matrix=K,
                            dist=np.array([0.1, -0.2, 0.001, 0.002, 0.03]), model="k1k2p1p2k3", rms=0.2,
                            per_view_error={})


def write_all(result: CalibrationResult, folder, name="left cam: #1"):
    io.write_json(result, folder / "c.json")
    io.write_opencv_yaml(result, folder / "c.yaml")
    io.write_ros_yaml(result, folder / "ros.yaml", camera_name=name)
    return [folder / "c.json", folder / "c.yaml", folder / "ros.yaml"]


def test_a_fisheye_file_this_tool_wrote_is_never_read_as_pinhole(tmp_path):
    for path in write_all(FISHEYE, tmp_path):
        with pytest.raises(UserInputError, match=r"'(fisheye|equidistant)' lens model with 4 coefficients"):
            load_intrinsics(path)
        back = io.load(path)  # the calibration wizard takes fisheye
        assert back.is_fisheye, path.name
        np.testing.assert_array_equal(back.dist, FISHEYE.dist)
        np.testing.assert_array_equal(back.camera_matrix, K)


def test_pinhole_files_of_every_format_give_the_same_camera(tmp_path):
    expected = CameraModel(640, 480, 500, 501, 320.5, 240.25, (0.1, -0.2, 0.001, 0.002, 0.03))
    for path in write_all(PINHOLE, tmp_path):
        assert load_intrinsics(path) == expected, path.name
        assert io.load(path).model == "k1k2p1p2k3"


def test_a_model_neither_reader_knows_is_refused_by_name(tmp_path):
    text = io.to_ros_yaml(PINHOLE).replace("plumb_bob", "double_sphere")
    (tmp_path / "ds.yaml").write_text(text)
    with pytest.raises(UserInputError, match="'double_sphere' lens model"):
        load_intrinsics(tmp_path / "ds.yaml")
    with pytest.raises(UserInputError, match="'double_sphere' is not supported"):
        io.load(tmp_path / "ds.yaml")
    # A file whose two model fields disagree is refused rather than guessed.
    storage = cv2.FileStorage(str(tmp_path / "both.yaml"), cv2.FILE_STORAGE_WRITE)
    for key, value in (("image_width", 640), ("image_height", 480), ("fisheye_model", 1),
                       ("distortion_model", "plumb_bob"), ("camera_matrix", K),
                       ("distortion_coefficients", np.zeros((5, 1)))):
        storage.write(key, value)
    storage.release()
    with pytest.raises(UserInputError, match="contradicts fisheye_model 1"):
        load_intrinsics(tmp_path / "both.yaml")


def test_fisheye_projection_matrix_is_the_camera_matrix_as_ross_calibrator_writes_it():
    data = yaml.safe_load(io.to_ros_yaml(FISHEYE))
    P = np.array(data["projection_matrix"]["data"]).reshape(3, 4)
    np.testing.assert_array_equal(P[:, :3], K)
    np.testing.assert_array_equal(P[:, 3], 0)
    assert data["distortion_model"] == "equidistant"
    pinhole = yaml.safe_load(io.to_ros_yaml(PINHOLE))
    new_k, _ = cv2.getOptimalNewCameraMatrix(K, PINHOLE.dist, (640, 480), 0.0, (640, 480))
    np.testing.assert_allclose(np.array(pinhole["projection_matrix"]["data"]).reshape(3, 4)[:, :3], new_k)


def ros_parser_read(text: str) -> dict:
    """readCalibrationYml of ROS's camera_calibration_parsers (parse_yml.cpp), in Python."""
    doc = yaml.safe_load(text)

    def matrix(node, rows, cols):
        assert node["rows"] == rows and node["cols"] == cols  # the C++ asserts these
        return [float(node["data"][i]) for i in range(rows * cols)]

    dist = doc["distortion_coefficients"]
    return {"camera_name": doc.get("camera_name", "unknown"), "width": int(doc["image_width"]),
            "height": int(doc["image_height"]), "K": matrix(doc["camera_matrix"], 3, 3),
            "R": matrix(doc["rectification_matrix"], 3, 3), "P": matrix(doc["projection_matrix"], 3, 4),
            "distortion_model": doc.get("distortion_model", "plumb_bob"),
            "D": [float(dist["data"][i]) for i in range(dist["rows"] * dist["cols"])]}


@pytest.mark.parametrize("name", ["left cam: #1", "narrow_stereo", "- dash", "yes", "12", "'quoted'",
                                  "über {x}", "a\\b\"c"])
def test_ros_camera_name_survives_pyyaml_and_ross_parser(name):
    text = io.to_ros_yaml(PINHOLE, camera_name=name)
    parsed = ros_parser_read(text)
    assert parsed["camera_name"] == name
    assert parsed["K"] == K.ravel().tolist() and parsed["D"] == PINHOLE.dist.tolist()
    assert parsed["distortion_model"] == "plumb_bob" and parsed["R"] == np.eye(3).ravel().tolist()
    assert io.from_ros_yaml(text).image_size == (640, 480)


def test_camera_info_manager_py_block_style_with_python_tuples(tmp_path):
    # saveCalibrationFile: yaml.dump(calib) of the message fields (tuples in rospy).
    calib = {"image_width": 640, "image_height": 480, "camera_name": "axis_camera",
             "distortion_model": "plumb_bob",
             "distortion_coefficients": {"data": (-0.2612979415687, 0.0535106471476, -0.0043299611806,
                                                  0.0002979023290, 0.0)},
             "camera_matrix": {"data": (259.79888071407669, 0.0, 332.0316187674498, 0.0,
                                        258.00868558667878, 252.46066959143357, 0.0, 0.0, 1.0)},
             "rectification_matrix": {"data": (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)},
             "projection_matrix": {"data": (259.79888071407669, 0.0, 332.0316187674498, 0.0, 0.0,
                                            258.00868558667878, 252.46066959143357, 0.0, 0.0, 0.0, 1.0,
                                            0.0)}}
    text = yaml.dump(calib)
    assert "!!python/tuple" in text and "\n  - 259.7988807140767\n" in text  # block style, as written
    (tmp_path / "axis.yaml").write_text(text)
    camera = load_intrinsics(tmp_path / "axis.yaml")
    assert (camera.fx, camera.cy, camera.dist[0]) == (259.79888071407669, 252.46066959143357,
                                                      -0.2612979415687)
    assert io.load(tmp_path / "axis.yaml").camera_matrix[0, 2] == 332.0316187674498


# The first keys of OpenCV's tutorial output (opencv/opencv, samples/cpp/tutorial_code/calib3d/
# camera_calibration/out_camera_data.yml), byte for byte.
OPENCV_24_SAMPLE = """%YAML:1.0
calibration_Time: "08/19/11 20:44:38"
nrOfFrames: 8
image_Width: 640
image_Height: 480
board_Width: 9
board_Height: 6
square_Size: 50.
FixAspectRatio: 1.
# flags:  +fix_aspectRatio +fix_principal_point +zero_tangent_dist
flagValue: 14
Camera_Matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 6.5746697810243404e+002, 0., 3.1950000000000000e+002, 0.,
       6.5746697810243404e+002, 2.3950000000000000e+002, 0., 0., 1. ]
Distortion_Coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -4.1802327018241026e-001, 5.0715243805833121e-001, 0., 0.,
       -5.7843596847939704e-001 ]
Avg_Reprojection_Error: 3.8441346462381665e-001
"""


def test_opencv_24_capitalised_keys(tmp_path):
    (tmp_path / "out_camera_data.yml").write_text(OPENCV_24_SAMPLE)
    camera = load_intrinsics(tmp_path / "out_camera_data.yml")
    assert camera == CameraModel(640, 480, 657.46697810243404, 657.46697810243404, 319.5, 239.5,
                                 (-0.41802327018241026, 0.50715243805833121, 0.0, 0.0,
                                  -0.57843596847939704))
    result = io.load(tmp_path / "out_camera_data.yml")
    assert result.board is not None and result.board.pattern_size == (9, 6)
    assert result.rms == pytest.approx(0.38441346462381665)


@pytest.mark.parametrize("suffix", [".yaml", ".xml", ".json"])  # OpenCV picks the format by it
def test_opencv_filestorage_round_trip_through_cv2(tmp_path, suffix):
    path = tmp_path / f"c{suffix}"
    io.write_opencv_yaml(PINHOLE, path)
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)  # OpenCV reads what we wrote
    np.testing.assert_array_equal(storage.getNode("camera_matrix").mat(), K)
    np.testing.assert_array_equal(storage.getNode("distortion_coefficients").mat().ravel(), PINHOLE.dist)
    assert storage.getNode("distortion_model").string() == "k1k2p1p2k3"
    storage.release()
    # ... and we read what OpenCV writes (XML or YAML, OpenCV's own sample keys).
    other = tmp_path / f"opencv{suffix}"
    storage = cv2.FileStorage(str(other), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", 640)
    storage.write("image_height", 480)
    storage.write("camera_matrix", K)
    storage.write("distortion_coefficients", PINHOLE.dist.reshape(1, 5))
    storage.release()
    assert load_intrinsics(other) == load_intrinsics(path) == CameraModel(
        640, 480, 500, 501, 320.5, 240.25, tuple(PINHOLE.dist))


@pytest.mark.parametrize(("payload", "message"), [
    ({"image_size": [640, 480], "camera_matrix": "abc"}, "camera_matrix is not a list of numbers"),
    ({"image_size": [640, 480], "camera_matrix": [[0, 0, 320], [0, 500, 240], [0, 0, 1]]},
     "focal lengths must be positive, got fx = 0"),
    ({"image_size": [640, 480], "fx": float("nan"), "fy": 500, "cx": 320, "cy": 240},
     "camera_matrix holds a value that is not a finite number"),
    ({"image_size": [640, 480], "camera_matrix": K.tolist(), "dist": [0.1, float("inf")]},
     "distortion_coefficients holds a value that is not a finite number"),
    ({"image_size": [640, 480], "camera_matrix": [[500, 0], [0, 500]]}, "needs 9 numbers, got 4"),
    ({"image_size": "big", "camera_matrix": K.tolist()}, "image size is not a list of numbers"),
    ({"image_size": [640.5, 480], "camera_matrix": K.tolist()}, "two whole numbers"),
    ({"image_size": [6400000, 480], "camera_matrix": K.tolist()}, "two whole numbers"),
    ({"image_size": [64, 48], "camera_matrix": K.tolist()}, "outside the 64×48 image"),
    ({"image_size": [640, 480], "camera_matrix": [[500, 3, 320], [0, 500, 240], [0, 0, 1]]}, "skew"),
    ({"image_size": [640, 480], "camera_matrix": [[500, 0, 320], [0, 500, 240], [0, 1, 1]]},
     "not of the form"),
    ({"image_size": [640, 480], "camera_matrix": K.tolist(), "dist": {"k1": 0.1}},
     "distortion_coefficients is not a list of numbers"),
    ({"image_size": [640, 480], "camera_matrix": K.tolist(), "model": "fisheye",
      "dist": [0.1, 0.0, 0.0, 0.0]}, "'fisheye' lens model"),
    ([1, 2, 3], "no key: value map"),
])
def test_hostile_intrinsics_values_give_one_clear_line(tmp_path, payload, message):
    path = tmp_path / "i.json"
    path.write_text(json.dumps(payload))  # json writes NaN/Infinity, as Python's reader accepts
    with pytest.raises(UserInputError, match=message):
        load_intrinsics(path)


@pytest.mark.parametrize("payload", [{"image_size": [640, 480], "camera_matrix": "abc"},
                                     {"image_size": [640, 480], "fx": 0, "fy": 500, "cx": 320, "cy": 240},
                                     {"image_size": [640, 480], "camera_matrix": K.tolist(),
                                      "model": "fisheye", "dist": [0.1, 0.0, 0.0, 0.0]}])
def test_hostile_intrinsics_at_the_command_line(tmp_path, capsys, payload):
    path = tmp_path / "i.json"
    path.write_text(json.dumps(payload))
    # One line on stderr, exit 2, nothing created.
    (tmp_path / "a.jpg").write_bytes(jpeg(1, (480, 640)))
    (tmp_path / "p.csv").write_text("image,x,y,z,roll,pitch,yaw\na.jpg,0,0,1.5,90,-90,0\n")
    code, _out, err = run(capsys, "import", "csv", tmp_path / "p.csv", "--intrinsics", path,
                          "--db", tmp_path / "a.survey")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not (tmp_path / "a.survey").exists()


@pytest.mark.parametrize(("data", "message"), [
    (b"image_width: 640\x00\n", "NUL byte"),
    (b"image_width: \xff\xfe640\n", "not UTF-8"),
    (b"image_width: [640\n", "not valid YAML at line"),
    (b"%YAML:1.0\n::: [ garbage\n", "cannot parse|no image size"),
    (b"%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: [\n",
     r"cannot parse as OpenCV YAML/XML/JSON \(line 5: Missing , between the elements\)"),
    (b"- just\n- a list\n", "no key: value map"),
])
def test_hostile_intrinsics_bytes(tmp_path, data, message):
    (tmp_path / "i.yaml").write_bytes(data)
    with pytest.raises(UserInputError, match=message):
        load_intrinsics(tmp_path / "i.yaml")


def test_localize_refuses_a_fisheye_intrinsics_file_before_any_work(tmp_path, capsys):
    io.write_json(FISHEYE, tmp_path / "fisheye.json")
    (tmp_path / "q.jpg").write_bytes(jpeg(1, (480, 640)))
    code, _out, err = run(capsys, "localize", "--db", tmp_path / "none.survey", tmp_path / "q.jpg",
                          "--intrinsics", tmp_path / "fisheye.json")
    assert code == 2 and "'fisheye' lens model with 4 coefficients" in err, err
    assert len(err.strip().splitlines()) == 1


# camera_info files as people publish them. davi1055/project, c++_project/made4/code/workspace/src/
# jubot/jubot_driver/config/camera_calib/cam_480p.yaml.b ("camera_model" for the model key):
CAM_480P = """image_width: 640
image_height: 480
camera_name: camera_link
camera_matrix:
  rows: 3
  cols: 3
  data: [ 580.46715,    0.     ,  315.27153,
            0.     ,  576.62721,  247.47257,
            0.     ,    0.     ,    1.     ]
camera_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.134462, -0.311908, 0.002304, 0.003083, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [ 1.,  0.,  0.,
          0.,  1.,  0.,
          0.,  0.,  1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [ 587.73773,    0.     ,  316.77307,    0.     ,
            0.     ,  585.66626,  248.29638,    0.     ,
            0.     ,    0.     ,    1.     ,    0.     ]
"""
# avary-f/robotics_final_project, camera_calibration.py (a misspelt "distortion_coefficents" and a
# missing comma in the projection matrix; \x20: the file's trailing spaces):
NARROW_STEREO = """image_width: 1280
image_height: 800
camera_name: narrow_stereo
camera_matrix:\x20
    rows: 3
    cols: 3
    data: [415.12614, 0., 665.52373,
           0., 410.49986, 460.14929,
           0., 0., 1.               ]
distortion_model: plumb_bob
distortion_coefficents:\x20
    rows: 1
    cols: 5
    data: [-0.017697, -0.007270, 0.005751, -0.000139, 0.]
rectification_matrix:\x20
    rows: 3
    cols: 3
    data: [1., 0., 0.,
           0., 1., 0.,
           0., 0., 1.]
projection_matrix:
    rows: 3
    cols: 4
    data: [415.12614, 0., 665.52373, 0.,
           0., 410.27547, 459.89776, 0.
           0., 0., 1., 0.]"""


def test_camera_info_files_from_the_wild(tmp_path):
    (tmp_path / "cam_480p.yaml").write_text(CAM_480P)
    assert load_intrinsics(tmp_path / "cam_480p.yaml") == CameraModel(
        640, 480, 580.46715, 576.62721, 315.27153, 247.47257, (0.134462, -0.311908, 0.002304, 0.003083, 0.0))
    # A misspelt distortion key must not silently mean "no distortion".
    (tmp_path / "narrow.yaml").write_text(NARROW_STEREO)
    with pytest.raises(UserInputError, match=r"unknown key 'distortion_coefficents' \(distortion_coeff"):
        load_intrinsics(tmp_path / "narrow.yaml")
    (tmp_path / "fixed.yaml").write_text(NARROW_STEREO.replace("coefficents", "coefficients"))
    assert load_intrinsics(tmp_path / "fixed.yaml").dist == (-0.017697, -0.00727, 0.005751, -0.000139, 0.0)


@pytest.mark.parametrize(("models", "expected"), [
    ({"camera_model": "pinhole", "distortion_model": "radtan"}, None),
    ({"camera_model": "pinhole", "distortion_model": "equidistant"}, "'equidistant' lens model"),
    ({"camera_model": "omni", "distortion_model": "radtan"}, "'omni' lens model"),
    ({"distortion_model": "rational_polynomial"}, None),
])
def test_models_said_by_two_keys(tmp_path, models, expected):
    dist = [0.1, -0.2, 0.001, 0.002, 0.03, 0.0, 0.0, 0.0] if "rational" in str(models) else [0.1, 0, 0, 0]
    (tmp_path / "i.json").write_text(json.dumps({"image_size": [640, 480], "camera_matrix": K.tolist(),
                                                 "dist": dist, **models}))
    if expected is None:
        assert len(load_intrinsics(tmp_path / "i.json").dist) in (5, 8)
    else:
        with pytest.raises(UserInputError, match=expected):
            load_intrinsics(tmp_path / "i.json")


@pytest.mark.parametrize(("name", "expected"), [("left cam: #1", "left cam: #1"), ("bad\x1b[2J", None)])
def test_import_csv_names_the_camera_as_the_ros_file_does(tmp_path, capsys, name, expected):
    io.write_ros_yaml(CalibrationResult(image_size=(640, 480), board=None, camera_matrix=K,
                                        dist=np.zeros(5), model="k1k2p1p2k3", rms=0.1, per_view_error={}),
                      tmp_path / "cam.yaml", camera_name=name)
    (tmp_path / "a.jpg").write_bytes(jpeg(1, (480, 640)))
    (tmp_path / "p.csv").write_text("image,x,y,z,roll,pitch,yaw\na.jpg,0,0,1.5,90,-90,0\n")
    code, _out, err = run(capsys, "import", "csv", tmp_path / "p.csv", "--intrinsics", tmp_path / "cam.yaml",
                          "--db", tmp_path / "a.survey")
    if expected is None:
        assert code == 2 and "camera_name" in err and "control characters" in err, err
        return
    assert code == 0, err
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        assert [c.name for c in survey.cameras()] == [expected]


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["ros", "json", "opencv"]), st.integers(0, 3000),
       st.text(alphabet=st.sampled_from(":[]{},-!#&*\"' \n0123456789.eE-nafisheyequidt\x00é"), max_size=10))
def test_any_edit_of_an_intrinsics_file_is_a_camera_or_one_clear_line(tmp_path_factory, kind, at, junk):
    folder = tmp_path_factory.mktemp("i")
    path = folder / {"ros": "c.yaml", "json": "c.json", "opencv": "c.yml"}[kind]
    if kind == "ros":
        io.write_ros_yaml(PINHOLE, path, camera_name="left cam: #1")
    else:
        (io.write_json if kind == "json" else io.write_opencv_yaml)(PINHOLE, path)
    text = path.read_text()
    at %= len(text) + 1
    path.write_text(text[:at] + junk + text[at + len(junk):])
    try:
        camera = load_intrinsics(path)
    except UserInputError as error:
        assert "\n" not in str(error).strip()
        return
    assert camera.fx > 0 and camera.fy > 0 and 0 <= camera.cx <= camera.width
    assert all(np.isfinite(camera.dist))


def _accepted_by_opencv(undistort, count: int) -> bool:
    try:
        undistort(np.zeros((1, 1, 2)), K, np.zeros(count))
    except cv2.error:
        return False
    return True


@pytest.mark.parametrize("model", ["k1k2p1p2k3", "fisheye"])
def test_distortion_counts_are_the_ones_opencv_takes(tmp_path, model):
    undistort = cv2.fisheye.undistortPoints if model == "fisheye" else cv2.undistortPoints
    path = tmp_path / "i.json"
    for count in range(1, 16):
        path.write_text(json.dumps({"image_size": [640, 480], "camera_matrix": K.tolist(), "model": model,
                                    "dist": [0.01] * count}))
        if _accepted_by_opencv(undistort, count):  # the real library decides, not a list of ours
            assert len(io.read_intrinsics(path).dist) == count
        else:
            with pytest.raises(UserInputError, match=rf"i\.json: {count} distortion coefficients"):
                io.read_intrinsics(path)


def _partial_view_calibration() -> CalibrationResult:
    """Two views: one sees the whole 9×6 board, one only the corners a hand covered the rest of."""
    from calib_wizard.board import Board

    board = Board(9, 6, 30.0)
    poses, points, ids = {}, {}, {}
    for k, keep in enumerate((np.arange(54), np.array([0, 1, 2, 9, 10, 11, 30, 31, 53]))):
        rvec, tvec = np.array([0.1, -0.2 + 0.1 * k, 0.05]), np.array([-120.0, -80.0, 600.0 + 50 * k])
        projected, _ = cv2.projectPoints(board.object_points(), rvec, tvec, K, PINHOLE.dist)
        poses[f"v{k}.png"] = (rvec, tvec)
        points[f"v{k}.png"] = projected.reshape(-1, 2)[keep].astype(np.float32) + 0.25
        if len(keep) != board.n_corners:
            ids[f"v{k}.png"] = keep
    return CalibrationResult(image_size=(640, 480), board=board, camera_matrix=K, dist=PINHOLE.dist,
                             model="k1k2p1p2k3", rms=0.3, per_view_error={}, poses=poses,
                             image_points=points, corner_ids=ids)


def test_json_round_trip_keeps_each_views_corner_ids():
    result = _partial_view_calibration()
    data = json.loads(json.dumps(io.to_json_dict(result)))
    assert data["views"]["v1.png"]["ids"] == [0, 1, 2, 9, 10, 11, 30, 31, 53]
    back = io.from_json_dict(data)
    for name in ("v0.png", "v1.png"):
        assert back.has_residuals(name)
        np.testing.assert_allclose(back.residuals(name), result.residuals(name), atol=1e-4)
    # A file from before views carried ids: whole views still show residuals, a partial one none
    # (its corners' board positions are unknown), unless calibrate --json's corner_ids map says them.
    for view in data["views"].values():
        del view["ids"]
    old = io.from_json_dict(data)
    assert old.has_residuals("v0.png") and not old.has_residuals("v1.png")
    data["corner_ids"] = {"v1.png": [0, 1, 2, 9, 10, 11, 30, 31, 53]}
    np.testing.assert_allclose(io.from_json_dict(data).residuals("v1.png"), result.residuals("v1.png"),
                               atol=1e-4)
    data["views"]["v1.png"]["ids"] = [0, 1, 2]
    with pytest.raises(UserInputError, match="3 corner ids for 9 corners"):
        io.from_json_dict(data)
