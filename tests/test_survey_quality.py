"""Shutter quality checks: thresholds, verdicts, wrap-around, settings validation."""

import math

import cv2
import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.survey.quality import (
    QualityReport,
    QualitySettings,
    Verdict,
    assess_capture,
    attitude_spread_deg,
    check_age,
    check_heading,
    check_level,
    check_position,
    check_steadiness,
    heading_error_deg,
    measure_image,
    worst,
)

SETTINGS = QualitySettings()


def textured(width=912, height=684, seed=0):
    """A detailed BGR image: random blocks of several sizes plus edges (mean ≈ 128)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width), np.float64)
    for cell in (4, 16, 64):
        small = rng.uniform(0, 255, size=(height // cell + 1, width // cell + 1))
        img += np.kron(small, np.ones((cell, cell)))[:height, :width] / 3
    return cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)


def test_sharp_image_passes_and_blur_fails():
    sharp = textured()
    report = assess_capture(image=sharp)
    assert report.verdict == Verdict.PASS, report.to_dict()
    blurred = cv2.GaussianBlur(sharp, (0, 0), 6)
    report = assess_capture(image=blurred)
    assert report.get("sharpness").verdict == Verdict.FAIL
    assert "blurred" in report.reasons
    assert measure_image(blurred).sharpness < measure_image(sharp).sharpness / 10


def test_sharpness_is_comparable_across_resolutions():
    """The same scene at 2× resolution scores about the same (working width normalises it)."""
    base = textured(912, 684)
    big = cv2.resize(base, (1824, 1368), interpolation=cv2.INTER_NEAREST)
    a, b = measure_image(base).sharpness, measure_image(big).sharpness
    assert b == pytest.approx(a, rel=0.15)


@pytest.mark.parametrize(("gain", "offset", "reason"), [
    (0.15, 0, "too dark"), (0.2, 225, "too bright"), (6.0, -600, "clipped shadows")])
def test_exposure(gain, offset, reason):
    img = np.clip(textured().astype(np.float64) * gain + offset, 0, 255).astype(np.uint8)
    check = assess_capture(image=img).get("exposure")
    assert check.verdict == Verdict.FAIL
    assert check.reason == reason
    assert "%" in check.message


def test_flat_image_has_few_features():
    flat = np.full((684, 912), 128, np.uint8)
    report = assess_capture(image=flat)
    assert report.get("features").verdict == Verdict.FAIL
    assert report.get("features").value < SETTINGS.features_fail
    assert report.verdict == Verdict.FAIL


def test_image_inputs_of_other_types():
    gray16 = (textured()[:, :, 0].astype(np.uint16) << 8)
    assert assess_capture(image=gray16).get("features").verdict == Verdict.PASS
    as_float = textured().astype(np.float32) / 255
    assert measure_image(as_float).brightness == pytest.approx(measure_image(textured()).brightness, abs=1)
    with pytest.raises(UserInputError):
        measure_image(np.zeros((4, 4), np.uint8))


def test_heading_error_wraps_around_180():
    # Heading 5 is yaw 180°; a yaw of -178° is 2° counter-clockwise of it.
    assert heading_error_deg(math.radians(-178), 5) == pytest.approx(2.0)
    assert heading_error_deg(math.radians(178), 5) == pytest.approx(-2.0)
    assert heading_error_deg(math.radians(355), 1) == pytest.approx(-5.0)
    assert check_heading(math.radians(-178), 5, SETTINGS).verdict == Verdict.PASS
    warn = check_heading(math.radians(52), 2, SETTINGS)
    assert warn.verdict == Verdict.WARN and "turn right" in warn.message
    fail = check_heading(math.radians(-20), 1, SETTINGS)
    assert fail.verdict == Verdict.FAIL and "turn left" in fail.message and fail.reason == "heading off"
    assert check_heading(math.nan, 1, SETTINGS).verdict == Verdict.FAIL


def test_steadiness_wrap_and_counts():
    yaw = math.pi
    steady = [[yaw - 0.002, 0.0, 0.0], [-yaw + 0.002, 0.001, 0.0], [yaw, 0.0, 0.001]]
    assert attitude_spread_deg(steady) < 0.3  # samples either side of ±180° are close
    assert check_steadiness(attitude_spread_deg(steady), SETTINGS).verdict == Verdict.PASS
    shaky = [[0.0, 0.0, 0.0], [math.radians(4), 0.0, 0.0], [math.radians(8), 0.0, 0.0]]
    assert attitude_spread_deg(shaky) == pytest.approx(4.0, abs=0.01)
    assert check_steadiness(attitude_spread_deg(shaky), SETTINGS).verdict == Verdict.FAIL
    assert check_steadiness(2.0, SETTINGS).reason == "hold still"
    assert math.isnan(attitude_spread_deg([[0.0, 0.0, 0.0]]))
    one = check_steadiness(math.nan, SETTINGS)
    assert one.verdict == Verdict.WARN and one.reason == "attitude not steady yet"
    with_nan = [[0.0, 0.0, 0.0], [math.nan, 0, 0], [0.001, 0, 0]]
    assert attitude_spread_deg(with_nan) < 0.1


def test_level_age_and_position():
    assert check_level(math.radians(1), math.radians(-1), SETTINGS).verdict == Verdict.PASS
    assert check_level(0.0, math.radians(-9), SETTINGS).reason == "tilted"
    assert check_age("phone", 0.1, SETTINGS).verdict == Verdict.PASS
    assert check_age("phone", 1.0, SETTINGS).verdict == Verdict.WARN
    assert check_age("rangefinder", 500.0, SETTINGS).reason == "stale rangefinder"
    missing = check_age("rangefinder", None, SETTINGS)
    assert missing.verdict == Verdict.FAIL and missing.reason == "no rangefinder reading"
    assert check_age("phone", math.nan, SETTINGS).verdict == Verdict.FAIL
    assert check_position([0.01, 0.02, 0.0], SETTINGS).verdict == Verdict.PASS
    off = check_position([0.1, 0.0, 0.0], SETTINGS)
    assert off.verdict == Verdict.WARN and "10.0 cm" in off.message
    assert check_position([math.nan, 0, 0], SETTINGS).verdict == Verdict.FAIL


def test_report_combines_and_round_trips():
    report = assess_capture(
        spread_deg=0.2, yaw_rad=math.radians(30), pitch_rad=0.0,
        roll_rad=0.0, target_heading=1, reading_ages_s={"rangefinder": 40.0, "phone": 0.1},
        deviation_m=[0.0, 0.0, 0.0])
    assert report.verdict == Verdict.FAIL
    assert report.reasons == ["heading off", "stale rangefinder"]  # fails before warnings
    restored = QualityReport.from_dict(report.to_dict())
    assert restored.verdict == report.verdict and restored.reasons == report.reasons
    assert worst([]) == Verdict.PASS and worst(["warn", Verdict.PASS]) == Verdict.WARN
    assert assess_capture().verdict == Verdict.PASS and assess_capture().checks == ()


def test_settings_validation_and_round_trip():
    custom = QualitySettings(heading_warn_deg=3.0)
    assert QualitySettings.from_dict(custom.to_dict()) == custom
    with pytest.raises(UserInputError, match="unknown"):
        QualitySettings.from_dict({"blur": 3})
    with pytest.raises(UserInputError, match="version"):
        QualitySettings(version=99)
    with pytest.raises(UserInputError, match="≤"):
        QualitySettings(heading_warn_deg=20.0)
    with pytest.raises(UserInputError, match="≥"):
        QualitySettings(sharpness_warn=1.0)
    with pytest.raises(UserInputError, match="finite"):
        QualitySettings(position_fail_m=math.nan)
    with pytest.raises(UserInputError):
        QualitySettings(phone_age_warn_s=-1.0)
    assert QualitySettings.from_dict({"working_width_px": 640.0}).working_width_px == 640
    assert isinstance(QualitySettings.from_dict({"working_width_px": 640.0}).working_width_px, int)
    with pytest.raises(UserInputError, match="whole number"):
        QualitySettings(orb_max_features=10.5)
    with pytest.raises(UserInputError, match="shadow_level"):
        QualitySettings(shadow_level=250, highlight_level=240)
    tight = QualitySettings(heading_warn_deg=1.0, heading_fail_deg=2.0)
    assert check_heading(math.radians(1.5), 1, tight).verdict == Verdict.WARN


def test_virtual_building_shots_pass_and_their_faults_are_caught():
    """The thresholds suit the virtual building: a good shot passes, a shaken or dark one does not."""
    from surveyor.geometry.attitude import look_rotation
    from surveyor.geometry.camera import paper_camera
    from surveyor.sim.building import VirtualBuilding

    building = VirtualBuilding(seed=0)
    camera = paper_camera().scaled(456, 342)
    point = building.dense_block()[10]
    R = look_rotation(math.radians(90))
    rng = np.random.default_rng(0)
    good = building.render(R, point.position, camera, noise_sigma=2.0, rng=rng)
    assert assess_capture(image=good).verdict == Verdict.PASS
    shaken = building.render(R, point.position, camera, noise_sigma=2.0, blur_sigma=4.0, rng=rng)
    assert assess_capture(image=shaken).get("sharpness").verdict != Verdict.PASS
    dark = building.render(R, point.position, camera, exposure=0.15, rng=rng)
    assert "too dark" in assess_capture(image=dark).reasons
