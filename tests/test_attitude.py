"""Attitude conventions: the paper's Table 3, Eq. (5) both ways, AN4248, phone → camera R_wc."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from surveyor.geometry import attitude as att
from surveyor.survey.plan import heading_yaw

TABLE3 = Path(__file__).resolve().parents[2] / "shared" / "paper" / "table3.json"


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return att.quaternion_to_matrix(q)


@pytest.fixture(scope="module")
def table3_poses():
    if not TABLE3.exists():
        pytest.skip(f"shared data not found at {TABLE3}")
    return json.loads(TABLE3.read_text())["poses"]


def test_table3_euler_to_matrix(table3_poses):
    assert len(table3_poses) == 8
    for pose in table3_poses:
        R = att.euler_to_matrix(
            *np.radians([pose["roll_alpha_deg"], pose["pitch_beta_deg"], pose["yaw_gamma_deg"]])
        )
        np.testing.assert_allclose(R, pose["R"], atol=1e-9)
        np.testing.assert_allclose(R[:, 2], pose["optical_axis_world"], atol=1e-9)


def test_table3_matrix_to_euler_gives_the_printed_angles(table3_poses):
    for pose in table3_poses:
        R = np.array(pose["R"])
        angles = np.degrees(att.matrix_to_euler(R))
        expected = [pose["roll_alpha_deg"], pose["pitch_beta_deg"], pose["yaw_gamma_deg"]]
        np.testing.assert_allclose(angles, expected, atol=1e-6)


def test_table3_headings_are_look_rotations(table3_poses):
    for pose in table3_poses:
        np.testing.assert_allclose(att.look_rotation(heading_yaw(pose["pose"])), pose["R"], atol=1e-9)


def test_euler_round_trip_exact():
    rng = np.random.default_rng(1)
    for _ in range(500):
        R = random_rotation(rng)
        np.testing.assert_allclose(att.euler_to_matrix(*att.matrix_to_euler(R)), R, atol=1e-9)
    for alpha, beta, gamma in rng.uniform([0, -np.pi / 2, -np.pi], [np.pi, np.pi / 2, np.pi], (200, 3)):
        np.testing.assert_allclose(
            att.matrix_to_euler(att.euler_to_matrix(alpha, beta, gamma)), [alpha, beta, gamma], atol=1e-9
        )


def test_euler_gimbal_lock_round_trip():
    for beta in (-math.pi / 2, math.pi / 2):
        for alpha in (0.3, 1.2, 2.9):
            R = att.euler_to_matrix(alpha, beta, 0.0)
            a, b, g = att.matrix_to_euler(R)
            assert g == 0.0 and b == pytest.approx(beta, abs=1e-12)
            np.testing.assert_allclose(att.euler_to_matrix(a, b, g), R, atol=1e-12)


def test_equation_5_printed_form():
    alpha, beta, gamma = 0.3, -0.7, 1.9
    ca, sa, cb, sb, cg, sg = (
        math.cos(alpha),
        math.sin(alpha),
        math.cos(beta),
        math.sin(beta),
        math.cos(gamma),
        math.sin(gamma),
    )
    eq5 = np.array(
        [
            [cb * cg, cb * sg, -sb],
            [-ca * sg + sa * sb * cg, ca * cg + sa * sb * sg, sa * cb],
            [sa * sg + ca * sb * cg, -sa * cg + ca * sb * sg, ca * cb],
        ]
    )
    np.testing.assert_allclose(att.euler_to_matrix(alpha, beta, gamma), eq5, atol=1e-12)


def test_upright_camera_euler_relation():
    # An upright camera at yaw ψ is the paper's (α = 90°, β = ψ − 90°, γ = 0).
    for yaw in np.radians(np.arange(-180, 180, 15)):
        np.testing.assert_allclose(
            att.look_rotation(yaw), att.euler_to_matrix(math.pi / 2, yaw - math.pi / 2, 0.0), atol=1e-12
        )


def test_look_rotation_round_trip_and_frame():
    rng = np.random.default_rng(2)
    for yaw, pitch, roll in rng.uniform([-3.1, -1.5, -3.1], [3.1, 1.5, 3.1], (300, 3)):
        R = att.look_rotation(yaw, pitch, roll)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(att.yaw_pitch_roll(R), [yaw, pitch, roll], atol=1e-9)
    level = att.look_rotation(0.0)
    np.testing.assert_allclose(level[:, 1], [0, 0, -1], atol=1e-12)  # image y points down
    up = att.look_rotation(0.0, pitch=0.2)
    assert up[2, 2] > 0  # positive pitch looks up


def test_quaternion_round_trip_and_canonical_sign():
    rng = np.random.default_rng(3)
    for _ in range(500):
        R = random_rotation(rng)
        q = att.matrix_to_quaternion(R)
        assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(att.quaternion_to_matrix(q), R, atol=1e-12)
    for angle in (math.pi, math.pi - 1e-7):  # near 180°, where the trace branch fails
        R = att._rx(angle) @ att._rz(0.4)
        np.testing.assert_allclose(att.quaternion_to_matrix(att.matrix_to_quaternion(R)), R, atol=1e-12)
    with pytest.raises(ValueError):
        att.quaternion_to_matrix([0, 0, 0, 0])


def test_colmap_round_trip():
    rng = np.random.default_rng(4)
    for _ in range(100):
        R_wc, C_w = random_rotation(rng), rng.normal(size=3) * 5
        qvec, tvec = att.colmap_from_pose(R_wc, C_w)
        R_cw = att.quaternion_to_matrix(qvec)
        np.testing.assert_allclose(R_cw, R_wc.T, atol=1e-12)
        np.testing.assert_allclose(R_cw @ C_w + tvec, 0, atol=1e-12)  # centre maps to the origin
        R_back, C_back = att.pose_from_colmap(qvec, tvec)
        np.testing.assert_allclose(R_back, R_wc, atol=1e-12)
        np.testing.assert_allclose(C_back, C_w, atol=1e-12)


def an4248_forward(roll, pitch, yaw, field=50.0, inclination=1.0471975511965976):  # 60°
    """AN4248's own forward model: Gp = Rx(φ)Ry(θ)Rz(ψ)(0,0,g), Bp likewise for the field."""
    R_body_ned = att._rx(roll).T @ att._ry(pitch).T @ att._rz(yaw).T
    b_ned = field * np.array([math.cos(inclination), 0.0, math.sin(inclination)])
    return R_body_ned @ np.array([0.0, 0.0, att.STANDARD_GRAVITY]), R_body_ned @ b_ned


def test_an4248_worked_example():
    gp, bp = an4248_forward(*np.radians([10, 20, 30]))
    # The numbers printed in protocols/hid-and-ecompass.md (4 digits).
    np.testing.assert_allclose(gp, [-3.3541, 1.6002, 9.0752], atol=2e-4)
    np.testing.assert_allclose(bp, [5.535, -3.959, 49.535], atol=2e-3)
    np.testing.assert_allclose(np.degrees(att.tilt_compensated_compass(gp, bp)), [10, 20, 30], atol=1e-9)
    # The same phone in Android axes.
    acc = np.array([-1.600, 3.354, 9.075])
    mag = np.array([-3.96, 5.54, -49.53])
    gp_a, bp_a = att.android_to_an4248(acc, mag)
    np.testing.assert_allclose(np.degrees(att.tilt_compensated_compass(gp_a, bp_a)), [10, 20, 30], atol=0.05)


def test_an4248_matches_ahrs_docstring_example():
    angles = att.tilt_compensated_compass(
        [4.098297, 8.663757, 2.1355896], [-28.71550512, -25.92743566, 4.75683931]
    )
    np.testing.assert_allclose(np.degrees(angles), [76.1528, -24.6689, 146.0263], atol=1e-3)


def test_an4248_round_trip_and_hard_iron():
    rng = np.random.default_rng(5)
    offset = np.array([12.0, -7.0, 30.0])
    for roll, pitch, yaw in rng.uniform([-3.1, -1.5, -3.1], [3.1, 1.5, 3.1], (300, 3)):
        gp, bp = an4248_forward(roll, pitch, yaw)
        np.testing.assert_allclose(
            att.tilt_compensated_compass(gp, bp + offset, hard_iron=offset), [roll, pitch, yaw], atol=1e-9
        )


@pytest.mark.parametrize("mount", ["rear-portrait", "rear-landscape"])
def test_phone_to_camera_round_trip(mount):
    rng = np.random.default_rng(6)
    field = 48.0 * np.array([math.cos(1.1), 0.0, math.sin(1.1)])
    for _ in range(200):
        yaw, pitch, roll = rng.uniform([-3.1, -1.2, -0.5], [3.1, 1.2, 0.5])
        declination, bearing = rng.uniform(-0.3, 0.3), rng.uniform(-3, 3)
        R_wc = att.look_rotation(yaw, pitch, roll)
        acc, mag = att.expected_phone_readings(R_wc, field, mount, declination, bearing)
        R_est = att.camera_attitude_from_phone(acc, mag, mount, declination, bearing)
        np.testing.assert_allclose(R_est, R_wc, atol=1e-9)


def test_phone_flat_reads_plus_g_and_rear_camera_looks_down():
    R_wc = att.look_rotation(0.0, pitch=-math.pi / 2 + 1e-9)  # rear camera straight down: phone flat
    acc, _ = att.expected_phone_readings(R_wc, [30.0, 0.0, 40.0])
    np.testing.assert_allclose(acc, [0, 0, att.STANDARD_GRAVITY], atol=1e-6)


def test_heading_follows_magnetic_north_and_declination():
    # Upright phone, camera looking to magnetic north; world +X points true north.
    field = [30.0, 0.0, 40.0]
    look_north = att.look_rotation(0.0)
    acc, mag = att.expected_phone_readings(look_north, field, declination=0.0, x_axis_bearing=0.0)
    yaw, _, _ = att.yaw_pitch_roll(att.camera_attitude_from_phone(acc, mag))
    assert yaw == pytest.approx(0.0, abs=1e-9)
    # With +X_w pointing east (bearing 90°), north is +Y_w: yaw +90°.
    R = att.camera_attitude_from_phone(acc, mag, x_axis_bearing=math.pi / 2)
    assert att.yaw_pitch_roll(R)[0] == pytest.approx(math.pi / 2, abs=1e-9)
    # Declination 10° east: magnetic north is 10° clockwise of true north → yaw −10° in W.
    R = att.camera_attitude_from_phone(acc, mag, declination=math.radians(10))
    assert math.degrees(att.yaw_pitch_roll(R)[0]) == pytest.approx(-10.0, abs=1e-9)


@pytest.mark.parametrize(
    "acc, mag",
    [
        ([np.nan, 0, 9.8], [30, 0, 40]),
        ([0, 0, 9.8], [30, np.inf, 40]),
        ([0, 0, 0], [30, 0, 40]),
        ([0, 0, 9.8], [0, 0, 0]),
        ([0, 0, 9.8], [0, 0, 40]),  # field parallel to gravity
        ([0, 9.8], [30, 0, 40]),
    ],
)
def test_degenerate_sensor_values_are_clear_errors(acc, mag):
    with pytest.raises(ValueError):
        att.camera_attitude_from_phone(acc, mag)


def test_rotation_angle_between():
    assert att.rotation_angle_between(np.eye(3), att._rz(0.3)) == pytest.approx(0.3)
    with pytest.raises(ValueError):
        att.matrix_to_euler(np.diag([1.0, 1.0, -1.0]))
