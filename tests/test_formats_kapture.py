"""kapture against the format's published example: NAVER LABS' ``samples/7scenes/kapture/stairs``.

Source: github.com/naver/kapture, ``samples/7scenes/kapture/stairs/{mapping,query}/sensors/``
(commit 4736478d, kapture format 1.0): ``sensors.txt``, ``records_camera.txt`` and
``trajectories.txt`` quoted line for line below (the first three records of each split; the
mapping split's ``sensors.txt`` at that commit is the query split's, quoted once). The images are
not text, so small 640×480 stand-ins are written under the same names. The ground truth of the
same frames in the original 7-Scenes layout (``samples/7scenes/microsoft/stairs/seq-01/
frame-000000.pose.txt``, camera-to-world 4×4) pins down that trajectories are world-to-camera.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from helpers import jpeg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from db import NewCapture, create_survey, open_survey
from db.kapture import export_kapture, import_kapture, read_kapture_set
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import CameraModel

SENSORS = """# kapture format: 1.0
# sensor_id, name, sensor_type, [sensor_params]+
kinect, kinect, camera, SIMPLE_PINHOLE, 640, 480, 585, 320, 240
"""
MAPPING_RECORDS = """# kapture format: 1.0
# timestamp, device_id, image_path
3, kinect, seq-02/frame-000000.color.jpg
4, kinect, seq-02/frame-000001.color.jpg
5, kinect, seq-02/frame-000002.color.jpg
"""
MAPPING_TRAJECTORIES = """# kapture format: 1.0
# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz
       3, kinect, -0.929722647952211, -0.24675440440192828, -0.2324044325538157, -0.14393137782400894, \
-0.00503863730971317, 0.6972231699126821, 0.5502656723624622
       4, kinect, -0.9299781651923248, -0.24612075890444146, -0.23247393881782705, -0.14325170879380242, \
-0.00445938636986018, 0.6967736594207402, 0.5495799502873664
       5, kinect, -0.9300682818431877, -0.24434061910913493, -0.23376359069878538, -0.14361488998789695, \
-0.0029788397767846753, 0.6948216768064877, 0.5466544773505927
"""
QUERY_RECORDS = """# kapture format: 1.0
# timestamp, device_id, image_path
0, kinect, seq-01/frame-000000.color.jpg
1, kinect, seq-01/frame-000001.color.jpg
2, kinect, seq-01/frame-000002.color.jpg
"""
QUERY_TRAJECTORIES = """# kapture format: 1.0
# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz
       0, kinect, 0.9665401515509139, 0.18685280880272245, -0.13466004384707828, -0.11292845466742372, \
1.4652781541217295, 0.031529801989331294, 0.5687254320518813
       1, kinect, 0.966589056988121, 0.18692042310929569, -0.13435986392887625, -0.112755387013086, \
1.465352943503805, 0.031223161486779567, 0.5677286745629248
       2, kinect, 0.9665479815074712, 0.1866596463227193, -0.13474506360171426, -0.11307936908861649, \
1.4648883477408017, 0.030407372899030036, 0.5685876082871394
"""
# samples/7scenes/microsoft/stairs/seq-01/frame-000000.pose.txt (camera-to-world), and seq-02's.
POSE_SEQ01_FRAME0 = np.array([[9.3817085e-001, -2.6860735e-001, 2.1809216e-001, -1.4903377e+000],
                              [1.6796641e-001, 9.0461522e-001, 3.9159104e-001, -4.9737796e-001],
                              [-3.0248943e-001, -3.3076438e-001, 8.9383817e-001, -5.4694783e-002],
                              [0, 0, 0, 1]])
POSE_SEQ02_FRAME0 = np.array([[8.5050189e-001, 3.8230777e-001, -3.6109391e-001, -6.3573577e-002],
                              [-1.5293230e-001, 8.3675885e-001, 5.2570587e-001, -8.7349087e-001],
                              [5.0314975e-001, -3.9190623e-001, 7.7016282e-001, -1.4802009e-001],
                              [0, 0, 0, 1]])


def write_split(root, split, records, trajectories, seed):
    sensors = root / split / "sensors"
    sensors.mkdir(parents=True)
    (sensors / "sensors.txt").write_text(SENSORS)
    (sensors / "records_camera.txt").write_text(records)
    (sensors / "trajectories.txt").write_text(trajectories)
    for i, line in enumerate(records.splitlines()[2:]):
        image = sensors / "records_data" / line.split(", ")[2]
        image.parent.mkdir(parents=True, exist_ok=True)
        image.write_bytes(jpeg(seed + i, (480, 640)))


@pytest.fixture
def stairs(tmp_path):
    root = tmp_path / "stairs"
    write_split(root, "mapping", MAPPING_RECORDS, MAPPING_TRAJECTORIES, 0)
    write_split(root, "query", QUERY_RECORDS, QUERY_TRAJECTORIES, 10)
    return root


def test_published_sample_keeps_roles_sensor_and_the_7scenes_ground_truth(stairs, tmp_path):
    summary = import_kapture(stairs, tmp_path / "s.survey")
    assert summary.captures == 6
    with open_survey(tmp_path / "s.survey", readonly=True) as survey:
        caps = {c.name: c for c in survey.captures()}
        assert {n: c.role for n, c in caps.items()} == {
            **{f"seq-02/frame-00000{i}.color.jpg": "reference" for i in range(3)},
            **{f"seq-01/frame-00000{i}.color.jpg": "query" for i in range(3)}}
        assert {c.name for c in survey.cameras()} == {"kinect", "kinect-2"}  # one per split
        assert survey.camera(caps["seq-01/frame-000000.color.jpg"].camera_id) == CameraModel(
            640, 480, 585, 585, 320, 240, (0.0,) * 5)
        for name, pose in (("seq-01/frame-000000.color.jpg", POSE_SEQ01_FRAME0),
                           ("seq-02/frame-000000.color.jpg", POSE_SEQ02_FRAME0)):
            # The published 7-Scenes pose (7 significant digits, not quite orthonormal).
            np.testing.assert_allclose(caps[name].position, pose[:3, 3], atol=1e-7)
            np.testing.assert_allclose(caps[name].rotation_wc, pose[:3, :3], atol=2e-4)


# The same sample in kapture 1.1 (later commits): the camera is kinect_rgb in the rig "kinect",
# trajectories are the rig's. sensors.txt: mapping split at commit 60e2f103; rigs.txt: query split
# at 4f737115; records_camera.txt at 600ca63a; trajectories.txt at 89625d9d (first three rows).
SENSORS_11 = """# kapture format: 1.1
# sensor_id, name, sensor_type, [sensor_params]+
kinect_rgb, kinect_rgb, camera, SIMPLE_PINHOLE, 640, 480, 525, 320, 240
kinect_depth, kinect_depth, depth, SIMPLE_PINHOLE, 640, 480, 585, 320, 240
kinect_depth_reg, kinect_depth_reg, depth, SIMPLE_PINHOLE, 640, 480, 525, 320, 240
"""
RIGS = """# kapture format: 1.0
# rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz
kinect, kinect_rgb,  1.0,  0.0,  0.0,  0.0,  0.0,  0.0,  0.0
kinect, kinect_depth,  1.0,  0.0,  0.0,  0.0,  0.0,  0.0,  0.0
"""


def test_published_sample_in_kapture_1_1_with_its_rig(tmp_path):
    write_split(tmp_path, "query", QUERY_RECORDS.replace("1.0", "1.1").replace("kinect", "kinect_rgb"),
                QUERY_TRAJECTORIES.replace("1.0", "1.1"), 10)
    sensors = tmp_path / "query" / "sensors"
    (sensors / "sensors.txt").write_text(SENSORS_11)
    (sensors / "rigs.txt").write_text(RIGS)
    import_kapture(tmp_path / "query", tmp_path / "s.survey", role="query")
    with open_survey(tmp_path / "s.survey", readonly=True) as survey:
        capture = survey.capture_by_name("seq-01/frame-000000.color.jpg")
        assert capture.role == "query" and [c.name for c in survey.cameras()] == ["kinect_rgb"]
        assert survey.camera(capture.camera_id).fx == 525
        np.testing.assert_allclose(capture.position, POSE_SEQ01_FRAME0[:3, 3], atol=1e-7)
        np.testing.assert_allclose(capture.rotation_wc, POSE_SEQ01_FRAME0[:3, :3], atol=2e-4)


def test_kapture_round_trip_keeps_roles_sensors_trajectories_and_labels(tmp_path):
    with create_survey(tmp_path / "a.survey") as survey:
        cam = survey.add_camera(CameraModel(64, 48, 50, 51, 32, 24, (0.01, -0.002, 0, 0, 0)), name="pocket2")
        survey.add_grid_point("P01", 1.0, 2.0, 1.5, kind="corridor")
        for i, role in enumerate(("reference", "reference", "query")):
            survey.add_capture(NewCapture(f"h{i}/c{i}.jpg", jpeg(i), cam, [i * 1.1, 2.0, 1.5],
                                          look_rotation(0.9 * i), role=role,
                                          point_label="P01" if i < 2 else None, heading=i + 1))
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        assert export_kapture(survey, tmp_path / "k") == {"mapping": 2, "query": 1}
    assert (tmp_path / "k" / "mapping" / "sensors" / "records_data" / "h0" / "c0.jpg").read_bytes() == jpeg(0)
    import_kapture(tmp_path / "k", tmp_path / "b.survey")
    with open_survey(tmp_path / "a.survey", readonly=True) as a, open_survey(tmp_path / "b.survey",
                                                                             readonly=True) as b:
        before, after = {c.name: c for c in a.captures()}, {c.name: c for c in b.captures()}
        for name, c in before.items():
            got = after[name]
            assert (got.role, got.point_label, got.heading) == (c.role, c.point_label, c.heading)
            np.testing.assert_allclose(got.position, c.position, atol=1e-12)
            np.testing.assert_allclose(got.rotation_wc, c.rotation_wc, atol=1e-12)
            assert b.camera(got.camera_id) == a.camera(c.camera_id)
        assert {p.label: p.kind for p in b.grid_points()} == {"P01": "corridor"}
        assert {c.name for c in b.cameras()} == {"pocket2", "pocket2-2"}


@pytest.mark.parametrize(("edit", "message"), [
    (lambda r: (r / "query/sensors/trajectories.txt").write_text(QUERY_TRAJECTORIES.splitlines()[0] + "\n"),
     "has no pose in trajectories.txt"),
    (lambda r: (r / "query/sensors/sensors.txt").write_text(SENSORS.replace("SIMPLE_PINHOLE, 640, 480, 585",
                                                                            "OPENCV_FISHEYE, 640, 480, 585")),
     "camera model OPENCV_FISHEYE is not supported"),
    (lambda r: (r / "query/sensors/records_camera.txt").write_text("0, kinect, ../../../etc/x.jpg\n"),
     "refused"),
    (lambda r: (r / "query/sensors/records_camera.txt").write_text(
        "0, phone, seq-01/frame-000000.color.jpg\n"), "not a camera of sensors.txt"),
    (lambda r: (r / "query/sensors/sensors.txt").write_text("# kapture format: 7.0\n"), "kapture format 7.0"),
    (lambda r: (r / "query/sensors/rigs.txt").write_text(
        "outer, rig, 1, 0, 0, 0, 0, 0, 0\nrig, kinect, 1, 0, 0, 0, 0, 0, 0\n"), "rigs inside rigs"),
    (lambda r: (r / "surveyor.json").write_text('{"format": "surveyor-labels", "version": 1, '
                                                '"captures": {"ghost.jpg": {"role": "query"}}}'),
     "names images the model lacks: ghost.jpg"),
    (lambda r: (r / "query/sensors/trajectories.txt").write_text("0, kinect, 0, 0, 0, 0, 1, 2, 3\n"),
     "zero quaternion, not a rotation"),
    (lambda r: (r / "query/sensors/trajectories.txt").write_text("0, kinect, 1, 0, 0, 0, x, 0, 0\n"),
     "'x' is not a number"),
])
def test_bad_kapture_is_one_clear_line_and_writes_nothing(stairs, tmp_path, edit, message):
    edit(stairs)
    with pytest.raises(UserInputError, match=message):
        import_kapture(stairs, tmp_path / "s.survey")
    assert not (tmp_path / "s.survey").exists()


def test_names_kapture_cannot_hold_are_refused_before_writing(tmp_path):
    with create_survey(tmp_path / "a.survey") as survey:
        cam = survey.add_camera(CameraModel(64, 48, 50, 50, 32, 24), name="cam")
        survey.add_capture(NewCapture("a,b.jpg", jpeg(1), cam, [0, 0, 1.5], look_rotation(0.0)))
    with open_survey(tmp_path / "a.survey", readonly=True) as survey, \
            pytest.raises(UserInputError, match="comma or a line break"):
        export_kapture(survey, tmp_path / "k")
    assert not (tmp_path / "k").exists()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["sensors.txt", "records_camera.txt", "trajectories.txt", "rigs.txt"]),
       st.integers(0, 2000), st.text(alphabet=st.sampled_from(", \n#-.e0123456789xé\x00/"), max_size=8))
def test_any_edit_of_a_kapture_file_is_a_dataset_or_one_clear_line(stairs, tmp_path_factory, file, at, junk):
    root = tmp_path_factory.mktemp("k") / "stairs"
    shutil.copytree(stairs, root)  # a fresh copy for every example
    path = root / "query" / "sensors" / file
    text = path.read_text() if path.exists() else ""
    at = at % (len(text) + 1)
    path.write_text(text[:at] + junk + text[at + len(junk):])
    try:
        kset = read_kapture_set(root / "query")
    except UserInputError as error:
        assert "\n" not in str(error)
        return
    assert all(np.isfinite(image.C_w).all() for image in kset.images)
