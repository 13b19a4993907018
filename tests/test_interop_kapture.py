"""kapture through NAVER LABS' own ``kapture`` package (``pip install surveyor[interop]``).

- Surveyor → kapture: ``kapture.io.csv.kapture_from_dir`` loads our ``mapping/`` and ``query/``;
  sensors, records and trajectories are ours (the device centre from kapture's own
  ``PoseTransform.inverse()``).
- kapture → Surveyor: a mapping/query dataset built with kapture's API and written by
  ``kapture_to_dir`` imports with its roles, sensor names and poses.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import jpeg

from db import NewCapture, create_survey, open_survey
from db.kapture import export_kapture, import_kapture
from surveyor.geometry.attitude import quaternion_to_matrix
from surveyor.geometry.camera import CameraModel

kapture = pytest.importorskip("kapture")
kapture_csv = pytest.importorskip("kapture.io.csv")
pytestmark = pytest.mark.interop


def random_poses(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield quaternion_to_matrix(rng.normal(size=4)), rng.normal(size=3) * 5


def test_kapture_reads_our_export(tmp_path):
    import quaternion  # numpy-quaternion, a dependency of kapture

    with create_survey(tmp_path / "a.survey") as survey:
        cam = survey.add_camera(CameraModel(64, 48, 50, 51, 32, 24, (0.01, -0.002, 0.0001, -0.0002, 0.0)),
                                name="pocket2", model="OPENCV")
        for i, (R_wc, C) in enumerate(random_poses(5, 3)):
            survey.add_capture(NewCapture(f"seq/c{i}.jpg", jpeg(i), cam, C, R_wc,
                                          role="query" if i >= 3 else "reference"))
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        export_kapture(survey, tmp_path / "k")
        ours = {c.name: c for c in survey.captures()}
    seen = {}
    for split, role in (("mapping", "reference"), ("query", "query")):
        data = kapture_csv.kapture_from_dir(str(tmp_path / "k" / split))
        (sensor_id, sensor), = data.sensors.items()
        assert sensor.name == "pocket2" and sensor.camera_type == kapture.CameraType.OPENCV
        assert [float(v) for v in sensor.camera_params] == [64, 48, 50, 51, 32, 24, 0.01, -0.002, 0.0001,
                                                            -0.0002]
        for timestamp, device, name in kapture.flatten(data.records_camera):
            capture = ours[name]
            assert capture.role == role and device == sensor_id
            pose = data.trajectories[timestamp, device]
            np.testing.assert_allclose(pose.inverse().t.ravel(), capture.position, atol=1e-12)
            R_cw = quaternion.as_rotation_matrix(pose.r)
            np.testing.assert_allclose(R_cw, capture.rotation_wc.T, atol=1e-12)
            seen[name] = role
    assert set(seen) == set(ours)


def test_we_import_what_kapture_writes(tmp_path):
    import quaternion  # numpy-quaternion, a dependency of kapture

    truth = {}
    for split, offset in (("mapping", 0), ("query", 100)):
        sensors = kapture.Sensors()
        sensors["cam0"] = kapture.Camera(kapture.CameraType.SIMPLE_RADIAL, [64, 48, 50.0, 32.0, 24.0, 0.01],
                                         name=f"{split}-phone")
        records, trajectories = kapture.RecordsCamera(), kapture.Trajectories()
        for i, (R_wc, C) in enumerate(random_poses(3, 5 + offset)):
            name = f"{split}/img{i}.jpg"
            records[offset + i, "cam0"] = name
            trajectories[offset + i, "cam0"] = kapture.PoseTransform(
                r=quaternion.from_rotation_matrix(R_wc.T), t=-R_wc.T @ C)
            truth[name] = (R_wc, C, "reference" if split == "mapping" else "query")
        folder = tmp_path / "k" / split
        kapture_csv.kapture_to_dir(str(folder), kapture.Kapture(sensors=sensors, records_camera=records,
                                                                trajectories=trajectories))
        for name in records.data_list():
            image = folder / "sensors" / "records_data" / name
            image.parent.mkdir(parents=True, exist_ok=True)
            image.write_bytes(jpeg(len(truth)))
    summary = import_kapture(tmp_path / "k", tmp_path / "a.survey")
    assert summary.captures == 6
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        assert {c.name for c in survey.cameras()} == {"mapping-phone", "query-phone"}
        for capture in survey.captures():
            R_wc, C, role = truth[capture.name]
            assert capture.role == role
            np.testing.assert_allclose(capture.position, C, atol=1e-12)
            np.testing.assert_allclose(capture.rotation_wc, R_wc, atol=1e-12)


def test_a_camera_in_a_rig_gets_the_pose_kaptures_rigs_remove_gives(tmp_path):
    import quaternion

    sensors = kapture.Sensors()
    sensors["left"] = kapture.Camera(kapture.CameraType.PINHOLE, [64, 48, 50.0, 50.0, 32.0, 24.0],
                                     name="left")
    rigs = kapture.Rigs()
    R_lr, _ = next(random_poses(1, 21))  # the camera's place in the rig: rotated and 12 cm aside
    rigs["head", "left"] = kapture.PoseTransform(r=quaternion.from_rotation_matrix(R_lr), t=[0.12, 0.0, 0.03])
    records, trajectories = kapture.RecordsCamera(), kapture.Trajectories()
    for i, (R_wc, C) in enumerate(random_poses(3, 22)):
        records[i, "left"] = f"img{i}.jpg"
        trajectories[i, "head"] = kapture.PoseTransform(r=quaternion.from_rotation_matrix(R_wc.T),
                                                        t=-R_wc.T @ C)
    folder = tmp_path / "k"
    data = kapture.Kapture(sensors=sensors, rigs=rigs, records_camera=records, trajectories=trajectories)
    kapture_csv.kapture_to_dir(str(folder), data)
    for i in range(3):
        (folder / "sensors" / "records_data" / f"img{i}.jpg").parent.mkdir(parents=True, exist_ok=True)
        (folder / "sensors" / "records_data" / f"img{i}.jpg").write_bytes(jpeg(i))
    import_kapture(folder, tmp_path / "a.survey")
    expected = kapture.rigs_remove(trajectories, rigs)
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        for i in range(3):
            capture = survey.capture_by_name(f"img{i}.jpg")
            pose = expected[i, "left"]
            np.testing.assert_allclose(capture.position, pose.inverse().t.ravel(), atol=1e-12)
            R_cw = quaternion.as_rotation_matrix(pose.r)
            np.testing.assert_allclose(capture.rotation_wc.T, R_cw, atol=1e-12)
