"""Attitude: the paper's Euler angles, quaternions, COLMAP poses and the phone e-compass.

Every rotation called ``R_wc`` takes camera coordinates to world coordinates
(``x_w = R_wc @ x_c + C_w``); world Z is up, the camera frame is OpenCV's (x right, y down,
z along the optical axis). All angles are radians.

The paper's Eq. (1)–(5) print ``R = Rx(α) Ry(β) Rz(γ)`` with *passive* elementary matrices
(Eq. 2–4, the transposes of the usual active ones). Its Table 3 shows that the printed matrix
takes camera to world, so :func:`euler_to_matrix` returns ``R_wc``: roll α = 90°, γ = 0 and
β = −90° looks along +X_w, and each +45° of β turns the view 45° counter-clockwise about +Z_w.

Phone attitude follows NXP AN4248 (tilt-compensated e-compass) in its NED body convention; see
:func:`tilt_compensated_compass` and :func:`camera_attitude_from_phone`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

ArrayLike = Sequence[float] | np.ndarray

STANDARD_GRAVITY = 9.80665  # m/s²

# x_p = R_pc @ x_c: camera axes (columns) written in the phone's Android axes
# (x right edge, y top edge, z out of the screen).
MOUNT_REAR_PORTRAIT = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
"""The phone's own rear camera, phone upright in portrait (the default mount)."""
MOUNT_REAR_LANDSCAPE = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""The rear camera with the phone in landscape, its top edge to the operator's left."""
MOUNTS = {"rear-portrait": MOUNT_REAR_PORTRAIT, "rear-landscape": MOUNT_REAR_LANDSCAPE}

# Camera axes in AN4248's forward-right-down body frame: forward = optical axis z_c,
# right = x_c, down = y_c.
_R_BODY_CAMERA = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _rx(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _as_vector3(value: ArrayLike, name: str) -> np.ndarray:
    vector = np.asarray(value, dtype=np.float64).reshape(-1)
    if vector.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got shape {np.shape(value)}")
    if not np.isfinite(vector).all():
        raise ValueError(f"{name} has a non-finite component: {vector.tolist()}")
    return vector


def _as_rotation(R: ArrayLike, name: str = "R") -> np.ndarray:
    matrix = np.asarray(R, dtype=np.float64)
    if matrix.shape != (3, 3) or not np.isfinite(matrix).all():
        raise ValueError(f"{name} must be a finite 3×3 matrix")
    if not np.allclose(matrix @ matrix.T, np.eye(3), atol=1e-6) or np.linalg.det(matrix) < 0:
        raise ValueError(f"{name} is not a rotation matrix")
    return matrix


# --- the paper's Euler angles (Eq. 1–5) -------------------------------------------------------


def euler_to_matrix(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """The paper's Eq. (5): ``R_wc = Rx(α) Ry(β) Rz(γ)`` with its passive matrices (Eq. 2–4).

    Parameters
    ----------
    alpha, beta, gamma:
        Roll, pitch and yaw in radians, as the paper names them.

    Returns
    -------
    (3, 3) rotation taking camera to world coordinates (Table 3).
    """
    # Eq. (2)–(4) are the transposes of the active rotations.
    return _rx(alpha).T @ _ry(beta).T @ _rz(gamma).T


def matrix_to_euler(R: ArrayLike) -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_matrix`: ``(alpha, beta, gamma)`` in radians.

    Of the two angle sets that give every rotation, the one with roll α in [0, π] is returned, so
    an upright camera (α ≈ 90°) gets its full heading circle in β, as in the paper's Table 3.
    At gimbal lock (β = ±90°) only α ± γ is defined; γ is set to 0.
    """
    matrix = _as_rotation(R)
    cos_beta_abs = math.hypot(matrix[0, 0], matrix[0, 1])
    if cos_beta_abs < 1e-9:
        sin_beta = -matrix[0, 2]
        beta = math.copysign(math.pi / 2, sin_beta)
        if sin_beta < 0:  # rows give sin/cos of α + γ
            alpha = math.atan2(-matrix[1, 0], matrix[1, 1])
        else:  # rows give sin/cos of α − γ
            alpha = math.atan2(matrix[1, 0], matrix[1, 1])
        return alpha, beta, 0.0
    branch = -1.0 if matrix[1, 2] < 0 else 1.0  # the sign of cos β that keeps sin α ≥ 0
    # "+ 0.0" turns −0.0 into +0.0 so that exact 180° comes out as +π, not −π.
    alpha = math.atan2(branch * matrix[1, 2] + 0.0, branch * matrix[2, 2])
    beta = math.atan2(-matrix[0, 2] + 0.0, branch * cos_beta_abs)
    gamma = math.atan2(branch * matrix[0, 1] + 0.0, branch * matrix[0, 0])
    return alpha, beta, gamma


# --- viewing direction ------------------------------------------------------------------------


def look_rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """``R_wc`` of a camera looking along azimuth ``yaw`` at elevation ``pitch``.

    Parameters
    ----------
    yaw:
        Azimuth of the optical axis, counter-clockwise from +X_w about +Z_w (radians).
    pitch:
        Elevation of the optical axis above the floor plane (radians, positive up).
    roll:
        Rotation about the optical axis (radians, positive turns the image clockwise as seen
        by the camera, i.e. a right-handed turn about +z_c).

    ``look_rotation((h - 1) · 45°)`` is the paper's heading ``h`` (Table 3).
    """
    forward = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.cross(forward, right)
    level = np.column_stack([right, down, forward])
    return level @ _rz(roll)


def yaw_pitch_roll(R_wc: ArrayLike) -> tuple[float, float, float]:
    """Inverse of :func:`look_rotation`: ``(yaw, pitch, roll)`` of a camera in radians."""
    matrix = _as_rotation(R_wc, "R_wc")
    forward = matrix[:, 2]
    pitch = math.asin(max(-1.0, min(1.0, forward[2])))
    if math.hypot(forward[0], forward[1]) < 1e-12:
        # Looking straight up or down: the heading is the direction the image's top points to.
        up_in_image = -matrix[:, 1] if forward[2] < 0 else matrix[:, 1]
        yaw = math.atan2(up_in_image[1], up_in_image[0])
    else:
        yaw = math.atan2(forward[1], forward[0])
    level = look_rotation(yaw, pitch, 0.0)
    relative = level.T @ matrix  # a rotation about z_c only
    roll = math.atan2(relative[1, 0], relative[0, 0])
    return yaw, pitch, roll


def rotation_angle_between(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle in radians of the rotation ``R_a.T @ R_b`` (geodesic distance, 0…π)."""
    relative = np.asarray(R_a, dtype=np.float64).T @ np.asarray(R_b, dtype=np.float64)
    cosine = (np.trace(relative) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, cosine)))


# --- quaternions and COLMAP -------------------------------------------------------------------


def matrix_to_quaternion(R: ArrayLike) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w ≥ 0`` of a rotation matrix (Shepperd's method)."""
    m = _as_rotation(R)
    trace = np.trace(m)
    candidates = np.array([trace, m[0, 0], m[1, 1], m[2, 2]])
    largest = int(np.argmax(candidates))
    if largest == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = np.array([s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif largest == 1:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif largest == 2:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quaternion_to_matrix(q: ArrayLike) -> np.ndarray:
    """Rotation matrix of a quaternion ``(w, x, y, z)`` (normalised first; zero is an error)."""
    quaternion = np.asarray(q, dtype=np.float64).reshape(-1)
    if quaternion.shape != (4,) or not np.isfinite(quaternion).all():
        raise ValueError("a quaternion needs 4 finite components (w, x, y, z)")
    norm = np.linalg.norm(quaternion)
    if norm < 1e-12:
        raise ValueError("the zero quaternion is not a rotation")
    w, x, y, z = quaternion / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def colmap_from_pose(R_wc: ArrayLike, C_w: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP's world-to-camera ``(qvec (w, x, y, z), tvec)`` of a camera pose.

    ``R_cw = R_wc.T`` and ``t = -R_cw @ C_w`` (``images.txt``: ``QW QX QY QZ TX TY TZ``).
    """
    R_cw = _as_rotation(R_wc, "R_wc").T
    centre = _as_vector3(C_w, "C_w")
    return matrix_to_quaternion(R_cw), -R_cw @ centre


def pose_from_colmap(qvec: ArrayLike, tvec: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`colmap_from_pose`: ``(R_wc, C_w)`` from COLMAP's ``qvec`` and ``tvec``."""
    R_cw = quaternion_to_matrix(qvec)
    t = _as_vector3(tvec, "tvec")
    return R_cw.T, -R_cw.T @ t


# --- e-compass (NXP AN4248) -------------------------------------------------------------------


def tilt_compensated_compass(
    acc: ArrayLike, mag: ArrayLike, hard_iron: ArrayLike | None = None
) -> tuple[float, float, float]:
    """AN4248 tilt-compensated e-compass: ``(roll φ, pitch θ, yaw ψ)`` in radians.

    Parameters
    ----------
    acc:
        ``Gp``, the gravity direction in the NED-style body frame (x forward, y right, z down):
        level and still gives ``(0, 0, +g)`` — the negative of an Android accelerometer reading.
        Any unit.
    mag:
        ``Bp``, the magnetometer in the same body frame (µT or any unit).
    hard_iron:
        ``V``, the hard-iron offset subtracted from ``mag`` (same unit), default zero.

    Returns
    -------
    roll in (−π, π], pitch in [−π/2, π/2], yaw = magnetic heading clockwise from magnetic north in
    (−π, π]. The rotation is ``Gp = Rx(φ) Ry(θ) Rz(ψ) · (0, 0, g)`` with AN4248's matrices.
    """
    gp = _as_vector3(acc, "acc")
    bp = _as_vector3(mag, "mag")
    if hard_iron is not None:
        bp = bp - _as_vector3(hard_iron, "hard_iron")
    if np.linalg.norm(gp) < 1e-9:
        raise ValueError("the accelerometer reads zero: no gravity direction")
    if np.linalg.norm(bp) < 1e-9:
        raise ValueError("the magnetometer reads zero: no field direction")
    roll = math.atan2(gp[1], gp[2])
    sin_roll, cos_roll = math.sin(roll), math.cos(roll)
    pitch = math.atan2(-gp[0], gp[1] * sin_roll + gp[2] * cos_roll)
    sin_pitch, cos_pitch = math.sin(pitch), math.cos(pitch)
    bfx = bp[0] * cos_pitch + bp[1] * sin_pitch * sin_roll + bp[2] * sin_pitch * cos_roll
    bfy = bp[1] * cos_roll - bp[2] * sin_roll
    if math.hypot(bfx, bfy) < 1e-9 * np.linalg.norm(bp):
        raise ValueError("the magnetic field is parallel to gravity: heading undefined")
    return roll, pitch, math.atan2(-bfy, bfx)


def android_to_an4248(acc: ArrayLike, mag: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Android readings (x right edge, y top edge, z out of screen) to AN4248's body frame.

    The phone's top edge is forward. The accelerometer's specific force is negated into the
    gravity direction: ``Gp = (−ay, −ax, az)``, ``Bp = (my, mx, −mz)``.
    """
    a = _as_vector3(acc, "acc")
    m = _as_vector3(mag, "mag")
    return np.array([-a[1], -a[0], a[2]]), np.array([m[1], m[0], -m[2]])


def world_from_ned(x_axis_bearing: float = 0.0, declination: float = 0.0) -> np.ndarray:
    """Rotation taking magnetic north-east-down vectors to the world frame.

    Parameters
    ----------
    x_axis_bearing:
        The site's plan orientation: compass bearing of +X_w, clockwise from true north (rad).
    declination:
        Magnetic declination, positive when magnetic north is east of true north (rad).
    """
    north = np.array([math.cos(x_axis_bearing), math.sin(x_axis_bearing), 0.0])
    east = np.array([math.sin(x_axis_bearing), -math.cos(x_axis_bearing), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    # A magnetic bearing ψ is the true bearing ψ + declination: a turn about "down".
    return np.column_stack([north, east, down]) @ _rz(declination)


def _mount_matrix(mount: str | ArrayLike) -> np.ndarray:
    if isinstance(mount, str):
        if mount not in MOUNTS:
            raise ValueError(f"unknown mount {mount!r}; known: {', '.join(MOUNTS)}")
        return MOUNTS[mount]
    return _as_rotation(mount, "mount")


def camera_attitude_from_phone(
    acc: ArrayLike,
    mag: ArrayLike,
    mount: str | ArrayLike = "rear-portrait",
    declination: float = 0.0,
    x_axis_bearing: float = 0.0,
    hard_iron: ArrayLike | None = None,
) -> np.ndarray:
    """The camera's ``R_wc`` from one phone accelerometer + magnetometer reading.

    Parameters
    ----------
    acc:
        Android accelerometer (specific force, m/s²; flat and still ≈ (0, 0, +9.81)).
    mag:
        Android magnetometer (µT), same axes.
    mount:
        ``R_pc`` taking camera coordinates to phone coordinates (``x_p = R_pc @ x_c``), or a name
        in :data:`MOUNTS`; default the phone's own rear camera held upright.
    declination, x_axis_bearing:
        Per-site settings, radians: see :func:`world_from_ned`.
    hard_iron:
        Magnetometer hard-iron offset in phone axes (µT).

    The readings are turned into the camera's forward-right-down body frame, passed through
    :func:`tilt_compensated_compass`, and the resulting NED attitude is rotated into the world.
    """
    R_pc = _mount_matrix(mount)
    a_p = _as_vector3(acc, "acc")
    m_p = _as_vector3(mag, "mag")
    if hard_iron is not None:
        m_p = m_p - _as_vector3(hard_iron, "hard_iron")
    to_body = _R_BODY_CAMERA @ R_pc.T
    roll, pitch, yaw = tilt_compensated_compass(-(to_body @ a_p), to_body @ m_p)
    R_ned_body = _rz(yaw) @ _ry(pitch) @ _rx(roll)
    return world_from_ned(x_axis_bearing, declination) @ R_ned_body @ _R_BODY_CAMERA


def expected_phone_readings(
    R_wc: ArrayLike,
    field_ned_uT: ArrayLike,
    mount: str | ArrayLike = "rear-portrait",
    declination: float = 0.0,
    x_axis_bearing: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The noise-free Android ``(acc m/s², mag µT)`` of a still phone whose camera has ``R_wc``.

    The forward model of :func:`camera_attitude_from_phone` (used by the virtual phone and tests).
    ``field_ned_uT`` is the local geomagnetic field in magnetic north-east-down, e.g.
    ``B · (cos δ, 0, sin δ)`` for inclination δ.
    """
    R_pc = _mount_matrix(mount)
    R_pw = R_pc @ _as_rotation(R_wc, "R_wc").T
    field_world = world_from_ned(x_axis_bearing, declination) @ _as_vector3(field_ned_uT, "field")
    specific_force_world = np.array([0.0, 0.0, STANDARD_GRAVITY])
    return R_pw @ specific_force_world, R_pw @ field_world
