"""Repository API: calibrations, grid points, captures, samples, caches, runs, settings."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import jpeg

from db import NewCapture, ResultRow, SensorSample, create_survey, open_survey
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import euler_to_matrix, look_rotation
from surveyor.geometry.camera import paper_camera


@pytest.fixture
def survey(tmp_path):
    with create_survey(tmp_path / "r.survey", site="HQ", floor="F2", declination_deg=2.5) as s:
        yield s


def test_calibration_round_trip_with_numpy_values_and_images(survey):
    images = [("v1.jpg", jpeg(1)), ("v2.jpg", jpeg(2)), ("bad.jpg", jpeg(3))]
    cid = survey.add_calibration(
        image_size=(640, 480), fx=np.float32(500.5), fy=np.float64(501.0), cx=320, cy=240,
        dist=np.array([0.1, -0.2, 0.001, 0.002, 0.03]), rms=np.float32(0.2), mean_error=0.19,
        per_view_error={"v1.jpg": np.float32(0.1), "v2.jpg": 0.3}, used=["v1.jpg", "v2.jpg"],
        rejected={"bad.jpg": "board not found"}, board=(np.int64(9), 6), square_mm=np.float32(25),
        std_intrinsics={"fx": np.float32(0.5), "fy": 0.5, "cx": 0.3, "cy": 0.3}, images=images,
        accepted=True, camera_name="pocket2")
    record = survey.calibration(cid)
    data = record.to_json()
    assert data["image_size"] == [640, 480] and data["corners"] == [9, 6] and data["square_mm"] == 25.0
    assert data["per_view_error"]["v2.jpg"] == 0.3 and data["used"] == ["v1.jpg", "v2.jpg"]
    assert data["rejected"] == {"bad.jpg": "board not found"} and data["accepted"] is True
    np.testing.assert_allclose(data["camera_matrix"], [[500.5, 0, 320], [0, 501, 240], [0, 0, 1]])
    assert survey.calibration_images(cid) == images
    (camera,) = survey.cameras()
    assert camera.name == "pocket2" and camera.camera == record.camera
    # A second calibration of the same camera replaces its current intrinsics.
    survey.add_calibration(image_size=(640, 480), fx=600, fy=600, cx=320, cy=240, dist=[0] * 5,
                           camera_id=camera.id)
    assert survey.camera(camera.id).fx == 600 and len(survey.calibrations(camera.id)) == 2
    with pytest.raises(UserInputError, match="duplicate image names"):
        survey.add_calibration(image_size=(640, 480), fx=1, fy=1, cx=1, cy=1, dist=[0] * 5,
                               images=[("a", jpeg(1)), ("a", jpeg(2))])


def test_capture_is_validated_before_anything_is_written(survey):
    cam = survey.add_camera(paper_camera(), name="c")
    survey.add_grid_point("P1", 1, 2, 1.5)
    good = {"name": "a.jpg", "image": jpeg(1), "camera_id": cam, "position": [1, 2, 1.5],
            "rotation_wc": look_rotation(0.0)}
    bad_cases = [
        ({"image": b"garbage"}, "does not decode"),
        ({"rotation_wc": np.eye(3) * 2}, "not a proper rotation"),
        ({"rotation_wc": -np.eye(3)}, "not a proper rotation"),
        ({"position": [1, np.nan, 0]}, "3 finite numbers"),
        ({"point_label": "nope"}, "no grid point"),
        ({"heading": 9}, "heading must be"),
        ({"role": "other"}, "role must be"),
    ]
    for change, message in bad_cases:
        with pytest.raises(UserInputError, match=message):
            survey.add_capture(NewCapture(**{**good, **change},
                                          sensor_samples=[SensorSample("a", 0, 1, 2, 3)]))
    assert survey.counts()["captures"] == 0 and survey.counts()["sensor_samples"] == 0
    assert survey.counts()["images"] == 0
    cid = survey.add_capture(NewCapture(**good, point_label="P1", heading=2, quality={"verdict": "pass"},
                                        rangefinder={"+x": 3.217}, operator="ana",
                                        sensor_samples=[SensorSample("accelerometer", 0.5, 0, 0, 9.81)],
                                        features={"orb": b"o", "sift": b"s"}))
    with pytest.raises(UserInputError, match="already exists"):
        survey.add_capture(NewCapture(**good))
    capture = survey.capture(cid)
    assert (capture.point_label, capture.heading, capture.operator) == ("P1", 2, "ana")
    assert capture.rangefinder == {"+x": 3.217} and capture.quality == {"verdict": "pass"}
    assert capture.width == 64 and capture.height == 48 and capture.image_format == "jpeg"
    R_euler = euler_to_matrix(*np.radians(capture.euler_deg))
    np.testing.assert_allclose(R_euler, capture.rotation_wc, atol=1e-12)
    assert survey.features_of(cid) == {"orb": b"o", "sift": b"s"}
    assert survey.sensor_samples(capture_id=cid) == [SensorSample("accelerometer", 0.5, 0, 0, 9.81)]
    assert survey.image(cid).shape == (48, 64, 3)


def test_transaction_groups_captures_all_or_nothing(survey):
    cam = survey.add_camera(paper_camera(), name="c")
    with pytest.raises(UserInputError), survey.transaction():
        survey.add_capture(NewCapture("1.jpg", jpeg(1), cam, [0, 0, 0], np.eye(3)))
        survey.add_capture(NewCapture("2.jpg", b"broken", cam, [0, 0, 0], np.eye(3)))
    assert survey.captures() == []
    with survey.transaction():
        for i in range(3):
            survey.add_capture(NewCapture(f"{i}.jpg", jpeg(i), cam, [i, 0, 0], np.eye(3)))
    assert [c.name for c in survey.captures()] == ["0.jpg", "1.jpg", "2.jpg"]


def test_identical_image_bytes_are_stored_once(survey):
    cam = survey.add_camera(paper_camera(), name="c")
    a = survey.add_capture(NewCapture("a.jpg", jpeg(1), cam, [0, 0, 0], np.eye(3)))
    b = survey.add_capture(NewCapture("b.jpg", jpeg(1), cam, [1, 0, 0], np.eye(3)))
    assert survey.capture(a).image_id == survey.capture(b).image_id and survey.counts()["images"] == 1


def test_sites_floors_points_samples_caches_runs_settings(survey, tmp_path):
    assert survey.sites()[0]["declination_deg"] == 2.5
    f2 = survey.add_floor("F3", plan_image=jpeg(5), scale_px_per_m=50.0, origin_px=(10, 20))
    assert survey.floor_plan(f2) == jpeg(5)
    pid = survey.add_grid_point("A", 1, 2, floor_id=f2, kind="dense")
    survey.add_grid_point("A", 5, 5)  # the same label on another floor is fine
    with pytest.raises(UserInputError, match="already exists"):
        survey.add_grid_point("A", 0, 0, floor_id=f2)
    survey.set_measured_position(pid, (1.01, 2.0, 1.49))
    (point,) = survey.grid_points(f2)
    np.testing.assert_allclose(point.measured, [1.01, 2.0, 1.49])
    survey.add_sensor_samples([SensorSample("magnetometer", t, 20, 0, -40) for t in (2.0, 1.0)],
                              session="log1")
    assert [s.t for s in survey.sensor_samples(session="log1")] == [1.0, 2.0]
    survey.put_cache("k", b"index")
    assert survey.cache("k") == b"index" and survey.cache("missing") is None
    run = survey.add_run("evaluate", {"k": 3}, [ResultRow("q", "tds", [1, 1, 1], [1, 1, 0]),
                                                ResultRow("q2", "tds", None, error="no texture")])
    rows = survey.results(run)
    assert rows[0]["error_3d"] == pytest.approx(1.0) and rows[0]["error_2d"] == pytest.approx(0.0)
    assert rows[1]["x"] is None and rows[1]["error"] == "no texture"
    survey.set_setting("localizer", {"features": "sift"})
    assert survey.setting("localizer") == {"features": "sift"} and survey.setting("none", 1) == 1
    survey.close()
    with open_survey(tmp_path / "r.survey", readonly=True) as again:
        assert again.setting("localizer") == {"features": "sift"}
        assert again.runs("evaluate")[0]["params"] == {"k": 3}


def test_floor_plan_round_trip_and_replacement(survey):
    floor = survey.default_floor_id()
    png = cv2.imencode(".png", np.full((30, 40, 3), 200, np.uint8))[1].tobytes()
    survey.set_floor_plan(floor, png, scale_px_per_m=25.0, origin_px=(4.0, 26.0), rotation_deg=30.0)
    row = survey.floors()[0]
    assert survey.floor_plan(floor) == png
    assert (row["scale_px_per_m"], row["origin_px_x"], row["origin_px_y"], row["rotation_deg"]) == (
        25.0, 4.0, 26.0, 30.0)
    survey.set_floor_plan(floor, None, scale_px_per_m=None)
    assert survey.floor_plan(floor) is None and survey.floors()[0]["scale_px_per_m"] is None
    for bad in ({"scale_px_per_m": 0.0}, {"scale_px_per_m": float("nan")},
                {"scale_px_per_m": 1.0, "origin_px": (float("inf"), 0.0)}):
        with pytest.raises(UserInputError):
            survey.set_floor_plan(floor, png, **bad)
    with pytest.raises(UserInputError, match="does not decode"):
        survey.set_floor_plan(floor, b"not an image", scale_px_per_m=1.0)
    with pytest.raises(UserInputError, match="no floor"):
        survey.set_floor_plan(99, png, scale_px_per_m=1.0)
    assert survey.floor_plan(floor) is None  # nothing written by the refused calls


def test_update_and_remove_grid_points(survey):
    survey.add_grid_point("a", 1.0, 2.0)
    survey.add_grid_point("b", 3.0, 2.0)
    survey.update_grid_point("a", x=1.5, z=1.4, kind="dense")
    survey.update_grid_point("a", label="a2")
    a, _ = survey.grid_points()
    assert a.label == "a2" and a.kind == "dense"
    np.testing.assert_allclose(a.planned, [1.5, 2.0, 1.4])
    with pytest.raises(UserInputError, match="already exists"):
        survey.update_grid_point("b", label="a2")
    with pytest.raises(UserInputError, match="number"):
        survey.update_grid_point("b", x="east")
    with pytest.raises(UserInputError, match="unknown field"):
        survey.update_grid_point("b", colour="red")
    with pytest.raises(UserInputError, match="no grid point"):
        survey.update_grid_point("zz", x=0.0)
    assert [p.label for p in survey.grid_points()] == ["a2", "b"]
    cam = survey.add_camera(paper_camera(), name="cam")
    survey.add_capture(NewCapture(name="b_h1.jpg", image=jpeg(5), camera_id=cam, position=[3, 2, 1.5],
                                  rotation_wc=look_rotation(0.0), point_label="b", heading=1))
    with pytest.raises(UserInputError, match="1 capture"):
        survey.remove_grid_point("b")
    survey.remove_grid_point("a2")
    assert [p.label for p in survey.grid_points()] == ["b"]
    survey.update_grid_point("b", label="b1")  # its capture follows the point
    assert survey.capture_by_name("b_h1.jpg").point_label == "b1"


def test_active_calibration(survey):
    def calibrate(fx, camera_id=None):
        return survey.add_calibration(image_size=(640, 480), fx=fx, fy=fx, cx=320, cy=240,
                                      dist=[0, 0, 0, 0, 0], camera_id=camera_id, camera_name="pocket2")

    first = calibrate(500.0)
    camera_id = survey.calibration(first).camera_id
    second = calibrate(520.0, camera_id)
    assert survey.active_calibration(camera_id).id == second
    survey.set_active_calibration(camera_id, first)
    assert survey.active_calibration(camera_id).id == first
    assert survey.camera(camera_id).fx == 500.0
    other = survey.add_camera(paper_camera(), name="other")
    assert survey.active_calibration(other) is None
    with pytest.raises(UserInputError, match="another camera"):
        survey.set_active_calibration(other, first)
    with pytest.raises(UserInputError, match="no calibration"):
        survey.set_active_calibration(camera_id, 999)


def test_a_fisheye_camera_is_never_read_as_pinhole_for_localization(survey):
    from calib_wizard.store import CalibrationData
    from db.localization import load_references
    from surveyor.geometry.camera import CameraModel

    lens = CameraModel(640, 480, 300.0, 300.0, 320.0, 240.0, (0.05, -0.01, 0.002, -0.0004))  # k1..k4
    fisheye = CalibrationData(camera=lens, lens_model="fisheye")
    calibration_id = survey.store_calibration(fisheye, camera_name="wide")
    camera_id = survey.calibration(calibration_id).camera_id
    pinhole_id = survey.add_camera(paper_camera(), name="phone")
    assert [c.model for c in survey.cameras()] == ["OPENCV_FISHEYE", "OPENCV"]
    with pytest.raises(UserInputError, match=r"camera \d+ \(wide\) has the OPENCV_FISHEYE model"):
        survey.camera(camera_id)
    assert [c.id for c in survey.pinhole_cameras()] == [pinhole_id]
    assert survey.camera(pinhole_id) == paper_camera()
    assert survey.active_calibration(camera_id).id == calibration_id  # the record itself still reads
    survey.add_grid_point("P1", 1.0, 2.0, 1.5)
    survey.add_capture(NewCapture(name="P1_h1.jpg", image=jpeg(1), camera_id=camera_id, point_label="P1",
                                  rotation_wc=look_rotation(0.0), position=[1.0, 2.0, 1.5]))
    with pytest.raises(UserInputError, match="OPENCV_FISHEYE"):
        load_references(survey, ["orb"])


def test_samples_from_a_device_are_stored_and_read_as_the_same_class(survey):
    from surveyor.devices.base import SensorSample as DeviceSample

    assert SensorSample is DeviceSample  # one class, no twin in db
    samples = [DeviceSample("acc", 1.5, 0.1, -0.2, 9.8, "virtual:"), DeviceSample("rangefinder", 2.0, 3.2)]
    survey.add_sensor_samples(samples, session="s1")
    back = survey.sensor_samples(session="s1")
    assert back == samples and back[0].xyz == (0.1, -0.2, 9.8)
