"""Virtual devices, the e-compass from live samples, and the 10-minute capture soak with dropouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from surveyor.devices.base import DeviceError, DeviceState, StaleReadingError
from surveyor.devices.capture_loop import run_capture_loop
from surveyor.devices.clock import ManualClock
from surveyor.devices.phone import estimate_attitude
from surveyor.devices.registry import open_device
from surveyor.devices.virtual import FaultSchedule, VirtualOperatorPose
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation, rotation_angle_between
from surveyor.geometry.camera import paper_camera
from surveyor.sim.building import VirtualBuilding
from surveyor.survey.quality import QualitySettings, Verdict, check_steadiness


@pytest.fixture(scope="module")
def building():
    # Coarse textures: these tests cast rays and read sensors; they do not look at images.
    return VirtualBuilding(0, wall_texel_m=0.05, floor_texel_m=0.1)


def virtual_phone(building, clock: ManualClock, seed: int):
    """A virtual phone on ``clock`` and the operator pose that carries it."""
    operator = VirtualOperatorPose()
    rng = np.random.default_rng(seed)
    phone = open_device("phone", "virtual:", building=building, operator=operator, clock=clock, rng=rng)
    return phone, operator


def stand_somewhere(operator: VirtualOperatorPose, rng: np.random.Generator) -> np.ndarray:
    """Put the operator at a random corridor place and attitude; returns the true ``R_wc``."""
    yaw, pitch = rng.uniform(-math.pi, math.pi), rng.uniform(-0.3, 0.3)
    truth = look_rotation(yaw, pitch, rng.uniform(-0.1, 0.1))
    operator.set(truth, (rng.uniform(2, 26), rng.uniform(-1, 1), 1.5))
    return truth


def test_ecompass_from_live_samples_matches_the_true_attitude(building):
    clock = ManualClock(1000.0)
    phone, operator = virtual_phone(building, clock, 3)
    rng = np.random.default_rng(4)
    errors = []
    for _ in range(40):
        truth = stand_somewhere(operator, rng)
        clock.sleep(1.0)  # the samples of the last second come from this pose
        estimate = phone.attitude_at(clock.now() - 0.4, 0.6)
        assert estimate.n_acc >= 25 and estimate.n_mag >= 25
        assert not estimate.hold_still
        assert estimate.g_norm_mps2 == pytest.approx(9.81, abs=0.2)
        errors.append(math.degrees(rotation_angle_between(estimate.R_wc, truth)))
    # The building's disturbance gives heading errors σ ≈ 2° (up to ~5°); tilt is much better.
    assert np.median(errors) < 3.0
    assert max(errors) < 8.0
    phone.close()


def test_attitude_window_needs_samples_and_flags_motion():
    t = np.linspace(0, 0.6, 30)
    acc = np.tile([0.0, 9.81, 0.0], (30, 1))
    mag = np.tile([0.0, 20.0, -40.0], (30, 1))
    with pytest.raises(StaleReadingError, match="too few"):
        estimate_attitude(0.3, t[:2], acc[:2], t, mag)
    still = estimate_attitude(0.3, t, acc, t, mag)
    assert still.spread_rad < 1e-9 and not still.hold_still
    swinging = acc.copy()
    swinging[:, 0] = 3.0 * np.sin(np.linspace(0, 6, 30))  # the phone swings ±17°
    moving = estimate_attitude(0.3, t, swinging, t, mag)
    assert moving.hold_still and moving.spread_rad > math.radians(2)


def test_virtual_rangefinder_reads_the_ray_cast_and_drops_out(building):
    clock = ManualClock(0.0)
    operator = VirtualOperatorPose(look_rotation(0.0), (2.0, 0.0, 1.5))
    faults = FaultSchedule(((5.0, 7.0),))
    rf = open_device(
        "rangefinder",
        "virtual:",
        building=building,
        operator=operator,
        clock=clock,
        rng=np.random.default_rng(0),
        faults=faults,
    )
    truth = building.cast_ray((2.0, 0.0, 1.5), (1.0, 0.0, 0.0))
    assert rf.measure_distance_m().distance_m == pytest.approx(truth, abs=0.01)
    clock.sleep(5.5)
    assert rf.status.state == DeviceState.DISCONNECTED
    with pytest.raises(DeviceError, match="not connected"):
        rf.measure_distance_m()
    clock.sleep(2.0)
    assert rf.status.state == DeviceState.READY


def test_capture_soak_ten_minutes_with_random_dropouts(building):
    """600 captures at 1/s; both devices drop out at random; nothing stale is ever stored."""
    clock = ManualClock(10_000.0)
    rng = np.random.default_rng(2026)
    operator = VirtualOperatorPose(look_rotation(0.3, -0.05), (6.0, 0.2, 1.5))
    rf_faults = FaultSchedule.random(rng, clock.now(), 620.0, mean_up_s=30.0, down_s=(0.5, 6.0))
    phone_faults = FaultSchedule.random(rng, clock.now(), 620.0, mean_up_s=30.0, down_s=(0.5, 6.0))
    rf = open_device(
        "rangefinder",
        "virtual:",
        building=building,
        operator=operator,
        clock=clock,
        rng=np.random.default_rng(1),
        faults=rf_faults,
    )
    phone = open_device(
        "phone",
        "virtual:",
        building=building,
        operator=operator,
        clock=clock,
        rng=np.random.default_rng(2),
        faults=phone_faults,
    )
    rf.start_continuous()
    result = run_capture_loop(
        rf, phone, clock, n_captures=600, interval_s=1.0, max_distance_age_s=0.5, window_s=0.6
    )
    assert len(result.stored) + len(result.dropped) == 600
    assert 0 < len(result.dropped) < 300 and len(result.stored) > 300
    assert clock.now() - 10_000.0 == pytest.approx(600.0, abs=2.0)  # nothing waited unboundedly
    for capture in result.stored:
        assert capture.distance.is_fresh(capture.shutter_t, 0.5)
        assert not rf_faults.down(capture.distance.timestamp)
        assert capture.attitude.n_acc >= 3 and capture.attitude.n_mag >= 3
        assert not phone_faults.down(capture.shutter_t)
        assert math.degrees(rotation_angle_between(capture.attitude.R_wc, operator.get()[0])) < 8.0
    # Every capture during an outage is reported as dropped, naming the device.
    dropped = {d.index: d.reason for d in result.dropped}
    for capture_index in range(600):
        t = 10_000.0 + capture_index
        if rf_faults.down(t) and not rf_faults.down(t - 0.5):
            continue  # the outage began within the age limit: the reading is still fresh
        if rf_faults.down(t):
            assert dropped[capture_index].startswith("rangefinder")
        elif phone_faults.down(t - 0.3) and phone_faults.down(t + 0.3):
            assert capture_index in dropped and dropped[capture_index].startswith("phone")
    assert any("disconnected" in change for _, change in result.status_changes)
    assert phone.dropped_samples > 0


def test_still_virtual_phone_passes_the_steadiness_check_and_a_turning_one_warns(building):
    """Sensor noise alone stays well under the 1° "hold still" warning; a slow turn crosses it."""
    settings = QualitySettings()
    hold = settings.hold_window_s
    clock = ManualClock(500.0)
    phone, operator = virtual_phone(building, clock, 5)
    rng = np.random.default_rng(6)
    still = []
    for _ in range(30):
        stand_somewhere(operator, rng)
        clock.sleep(hold + 0.5)
        still.append(math.degrees(phone.attitude_at(clock.now() - hold / 2, hold).spread_rad))
    assert max(still) < 0.8 * settings.steadiness_warn_deg
    assert all(check_steadiness(s, settings).verdict == Verdict.PASS for s in still)
    # Turning at 6°/s while "holding still": 6° over the window, ≈ 1.7° RMS about its middle.
    yaw0 = 0.4
    for k in range(int(hold / 0.02) + 10):
        operator.set(look_rotation(yaw0 + math.radians(6.0) * 0.02 * k))
        clock.sleep(0.02)
        phone.newest_t()  # the virtual phone samples the operator's pose when it is read
    turning = phone.attitude_at(clock.now() - hold / 2, hold)
    assert check_steadiness(math.degrees(turning.spread_rad), settings).verdict == Verdict.WARN
    assert 1.2 < math.degrees(turning.spread_rad) < 2.5
    phone.close()


def test_virtual_camera_preview_scale_from_the_url(building):
    camera = paper_camera()
    default = open_device("camera", "virtual:", building=building, camera_model=camera,
                          clock=ManualClock(0.0))
    assert (default.preview_camera.width, default.preview_camera.height) == (228, 171)  # unchanged: 0.25
    default.close()
    half = open_device("camera", "virtual:?preview_scale=0.5", building=building, camera_model=camera,
                       clock=ManualClock(0.0))
    assert half.preview_camera == camera.scaled(456, 342)
    assert half.read_frame().image.shape == (342, 456, 3)
    assert half.capture_still().image.shape == (684, 912, 3)
    half.close()
    for bad in ("0", "1.5", "-0.5", "big"):
        with pytest.raises(UserInputError, match="preview_scale"):
            open_device("camera", f"virtual:?preview_scale={bad}", building=building, clock=ManualClock(0.0))
