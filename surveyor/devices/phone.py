"""Phone attitude sources: the sample buffer, validation, clock mapping and attitude estimation.

Every source (network streams: :mod:`.phone_net` and the modules it names; logs in
:mod:`.phone_file`; the virtual phone in :mod:`.virtual`) feeds
:meth:`PhoneSourceBase._add_sample` with Android-axes samples (accelerometer = specific force
with gravity, m/s²; magnetometer µT). Samples with a non-finite time, NaN or absurd values
(|acc| far from g, a zero or huge field) are counted in ``rejects`` and dropped; each sensor's
buffer is bounded (:data:`MAX_SAMPLES_PER_SENSOR`, oldest dropped and counted).

:func:`estimate_attitude` turns the samples around the shutter time into the camera's ``R_wc``:
the component-wise median of each sensor in the window (robust to a bump), the AN4248 e-compass
of :func:`surveyor.geometry.attitude.camera_attitude_from_phone`, and the spread around it of
the attitudes of 0.1 s blocks of samples (sensor noise averaged, motion kept); a spread above
the tolerance sets ``hold_still``.
"""

from __future__ import annotations

import bisect
import math
import numbers
import threading
from collections import deque

import numpy as np

from surveyor.devices.base import (
    AttitudeEstimate,
    Clock,
    DeviceBase,
    DeviceError,
    SensorSample,
    StaleReadingError,
)
from surveyor.devices.phone_pressure import PressureBuffer, merged
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import (
    MOUNTS,
    STANDARD_GRAVITY,
    camera_attitude_from_phone,
    rotation_angle_between,
    yaw_pitch_roll,
)

ACC_TOLERANCE_MPS2 = 3.0
"""A sample whose |acc| differs from g by more than this is rejected (a bump, not gravity)."""
FIELD_RANGE_UT = (5.0, 200.0)
"""Plausible magnetic field magnitudes (the Earth's is 25–65 µT; indoors it varies)."""
SPREAD_BLOCK_S = 0.1
"""Block length (s) of the steadiness spread: sensor white noise is averaged within a block."""
MAX_SAMPLES_PER_SENSOR = 65_536
"""Buffer bound per sensor (≈ 2 min at 500 Hz): a flood drops the oldest (counted); memory stays flat."""


UPSIDE_DOWN_DEG = 120.0
"""A camera rolled further than this from upright is no survey capture: the phone data is misread."""


def tilt_from_upright_deg(acc: np.ndarray, mount: str | np.ndarray) -> float:
    """Angle (deg) between the specific force and the camera's up for ``mount`` (0 = upright)."""
    R_pc = MOUNTS[mount] if isinstance(mount, str) else np.asarray(mount, float)
    up_phone = R_pc @ np.array([0.0, -1.0, 0.0])  # image y points down: the camera's up is −y_c
    norm = float(np.linalg.norm(acc))
    if norm == 0.0:
        return 0.0
    return math.degrees(math.acos(float(np.clip(np.dot(acc, up_phone) / norm, -1.0, 1.0))))


class UpsideDownError(DeviceError):
    """The phone's gravity says the camera is upside down: wrong platform sign or wrong mount."""


def check_sample(sensor: str, xyz: tuple[float, float, float]) -> str | None:
    """The reason a sample is absurd, or None."""
    if len(xyz) != 3 or not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in xyz):
        return "not three numbers"
    if not all(math.isfinite(v) for v in xyz):
        return "non-finite sample"
    norm = math.sqrt(sum(v * v for v in xyz))
    if sensor == "acc":
        if abs(norm - STANDARD_GRAVITY) > ACC_TOLERANCE_MPS2:
            return "|acc| far from g"
    elif norm < FIELD_RANGE_UT[0]:
        return "magnetic field near zero"
    elif norm > FIELD_RANGE_UT[1]:
        return "magnetic field too strong"
    return None


class ClockSync:
    """Maps a phone's clock onto the host clock: ``host = phone + offset``.

    The offset is the minimum of ``arrival − phone_time`` over the last ``window_s`` of
    arrivals (the least-delayed sample bounds the offset best). A jump of more than ``reset_s``
    (the phone restarted its experiment, or its clock was set) starts over.
    """

    def __init__(self, window_s: float = 10.0, reset_s: float = 5.0) -> None:
        self.window_s = window_s
        self.reset_s = reset_s
        self._history: deque[tuple[float, float]] = deque()

    def observe(self, newest_phone_t: float, arrival: float) -> None:
        """Record that a batch whose newest sample has ``newest_phone_t`` arrived at ``arrival``.

        Call once per batch, before :meth:`to_host` for its samples, so that one batch is mapped
        with one offset (per-sample updates would squeeze the batch's times together).
        """
        candidate = arrival - newest_phone_t
        if self._history and abs(candidate - self.offset) > self.reset_s:
            self._history.clear()
        while self._history and self._history[0][0] < arrival - self.window_s:
            self._history.popleft()
        self._history.append((arrival, candidate))

    def to_host(self, phone_t: float) -> float:
        return phone_t + self.offset

    @property
    def offset(self) -> float:
        return min(c for _, c in self._history) if self._history else 0.0

    def reset(self) -> None:
        self._history.clear()


class _Series:
    """Time-sorted samples of one sensor (times may arrive slightly out of order)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.xyz: list[tuple[float, float, float]] = []

    def add(self, t: float, xyz: tuple[float, float, float]) -> None:
        if not self.t or t >= self.t[-1]:
            self.t.append(t)
            self.xyz.append(xyz)
        else:
            i = bisect.bisect_right(self.t, t)
            self.t.insert(i, t)
            self.xyz.insert(i, xyz)

    def drop_before(self, t: float) -> None:
        i = bisect.bisect_left(self.t, t)
        if i:
            del self.t[:i]
            del self.xyz[:i]

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        i, j = bisect.bisect_left(self.t, t0), bisect.bisect_right(self.t, t1)
        return np.asarray(self.t[i:j], np.float64), np.asarray(self.xyz[i:j], np.float64).reshape(-1, 3)


def block_spread_rad(
    R_wc: np.ndarray,
    acc_t: np.ndarray,
    acc: np.ndarray,
    mag_t: np.ndarray,
    mag: np.ndarray,
    compass: tuple,
    block_s: float = SPREAD_BLOCK_S,
) -> float:
    """RMS angle between ``R_wc`` and the attitudes of consecutive ~``block_s`` blocks of samples.

    ``compass`` = ``(mount, declination_rad, x_axis_bearing_rad)`` as for
    :func:`~surveyor.geometry.attitude.camera_attitude_from_phone`; inf when no block gives one.
    """
    # Each accelerometer sample is paired with the magnetometer sample nearest in time.
    nearest = np.clip(np.searchsorted(mag_t, acc_t), 0, len(mag_t) - 1)
    earlier = np.clip(nearest - 1, 0, len(mag_t) - 1)
    use_earlier = np.abs(mag_t[earlier] - acc_t) < np.abs(mag_t[nearest] - acc_t)
    partner = np.where(use_earlier, earlier, nearest)
    # Steadiness is judged on the attitudes of consecutive ~block_s blocks of samples (median per
    # block), not of single samples: a single-sample e-compass attitude jitters by ≈ 0.7° RMS on
    # a perfectly still phone (0.3 µT noise across a 25 µT horizontal field), which would hide
    # the motion being looked for under the sensor's white noise. Block medians bring a still
    # phone down to a few tenths of a degree while a turn or a swing of the phone shows in full.
    order = np.argsort(acc_t, kind="stable")
    span = float(acc_t.max() - acc_t.min())
    n_blocks = min(len(order), max(2, round(span / block_s)))
    angles = []
    for block in np.array_split(order, n_blocks):
        try:
            R_i = camera_attitude_from_phone(np.median(acc[block], axis=0),
                                             np.median(mag[partner[block]], axis=0),
                                             *compass)
        except ValueError:
            continue
        angles.append(rotation_angle_between(R_wc, R_i))
    spread = float(np.sqrt(np.mean(np.square(angles)))) if angles else math.inf
    return spread


def estimate_attitude(
    t: float,
    acc_t: np.ndarray,
    acc: np.ndarray,
    mag_t: np.ndarray,
    mag: np.ndarray,
    *,
    mount: str | np.ndarray = "rear-portrait",
    declination_rad: float = 0.0,
    x_axis_bearing_rad: float = 0.0,
    hold_still_rad: float = math.radians(2.0),
    min_samples: int = 3,
    block_s: float = SPREAD_BLOCK_S,
) -> AttitudeEstimate:
    """The camera attitude from the phone samples of one window.

    Parameters
    ----------
    t:
        The instant the estimate is for (s).
    acc_t, acc:
        ``(n,)`` times and ``(n, 3)`` Android accelerometer samples (m/s²).
    mag_t, mag:
        ``(m,)`` times and ``(m, 3)`` calibrated magnetometer samples (µT).
    mount, declination_rad, x_axis_bearing_rad:
        See :func:`surveyor.geometry.attitude.camera_attitude_from_phone`.
    hold_still_rad:
        Spread above which ``hold_still`` is set. The spread is the RMS angle, around the
        window's attitude, of the attitudes of consecutive blocks of about ``block_s`` seconds
        of samples (median per block; at least 2 blocks).
    min_samples:
        Fewer samples of either sensor raise :class:`StaleReadingError`, and so do samples that
        lie all before or all after ``t``.
    """
    if len(acc) < min_samples or len(mag) < min_samples:
        raise StaleReadingError(
            f"too few phone samples around the shutter: {len(acc)} accelerometer, {len(mag)} magnetometer"
        )
    for name, times in (("accelerometer", acc_t), ("magnetometer", mag_t)):
        # Samples only before (or only after) the shutter mean the stream stopped (or started)
        # inside the window: they do not describe the moment of the capture.
        if times.min() > t or times.max() < t:
            raise StaleReadingError(f"the {name} samples do not bracket the shutter time (stream gap)")
    acc_median = np.median(acc, axis=0)
    mag_median = np.median(mag, axis=0)
    try:
        R_wc = camera_attitude_from_phone(acc_median, mag_median, mount, declination_rad, x_axis_bearing_rad)
    except ValueError as error:  # field parallel to gravity etc.
        raise StaleReadingError(f"no attitude from these samples: {error}") from None
    spread = block_spread_rad(
        R_wc, acc_t, acc, mag_t, mag, (mount, declination_rad, x_axis_bearing_rad), block_s
    )
    yaw, pitch, roll = yaw_pitch_roll(R_wc)
    return AttitudeEstimate(
        t=t,
        R_wc=R_wc,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        spread_rad=spread,
        hold_still=spread > hold_still_rad,
        n_acc=len(acc),
        n_mag=len(mag),
        g_norm_mps2=float(np.linalg.norm(acc_median)),
        field_uT=float(np.linalg.norm(mag_median)),
    )


class PhoneSourceBase(DeviceBase):
    """Buffer + validation + :meth:`attitude_at` shared by all phone sources.

    Parameters
    ----------
    mount:
        Camera → phone rotation ``R_pc`` (or a name in ``attitude.MOUNTS``).
    declination_rad, x_axis_bearing_rad:
        Per-site settings (magnetic declination; compass bearing of world +X).
    hold_still_rad:
        Spread tolerance for the ``hold_still`` flag.
    buffer_s:
        How much history is kept (s).
    """

    kind = "phone"

    def __init__(
        self,
        url: str,
        clock: Clock | None = None,
        *,
        mount: str | np.ndarray = "rear-portrait",
        declination_rad: float = 0.0,
        x_axis_bearing_rad: float = 0.0,
        hold_still_rad: float = math.radians(2.0),
        buffer_s: float = 120.0,
    ) -> None:
        super().__init__(url, clock)
        self.mount = mount
        self.declination_rad = declination_rad
        self.x_axis_bearing_rad = x_axis_bearing_rad
        self.hold_still_rad = hold_still_rad
        self.buffer_s = buffer_s
        self._lock = threading.Lock()
        self._series = {"acc": _Series(), "mag": _Series()}
        self.accepted = 0
        # Sources with a barometer (phyphox, Sensor Logger, SensorStream, logs, the virtual phone)
        # feed it; the others leave it empty.
        self.pressure = PressureBuffer(self.rejects)

    def _add_sample(self, sensor: str, t: float, xyz: tuple[float, float, float]) -> bool:
        """Validate and store one sample (host time ``t``); False when it was rejected."""
        reason = "non-finite time" if not math.isfinite(t) else check_sample(sensor, xyz)
        if reason is not None:
            self.rejects.reject(reason, f"{sensor} t={t!r} {xyz}")
            return False
        with self._lock:
            series = self._series[sensor]
            series.add(t, (float(xyz[0]), float(xyz[1]), float(xyz[2])))
            if len(series.t) % 256 == 0:
                series.drop_before(series.t[-1] - self.buffer_s)
            overflow = len(series.t) - MAX_SAMPLES_PER_SENSOR
            if overflow > 0:
                overflow += MAX_SAMPLES_PER_SENSOR // 16  # in chunks: one list shift per 4096 samples
                del series.t[:overflow]
                del series.xyz[:overflow]
            self.accepted += 1
        if overflow > 0:
            self.rejects.reject("buffer full (oldest dropped)", f"{sensor}: {overflow}")
        return True

    def newest_t(self) -> float:
        """Time of the newest sample of the sensor that lags most (−inf when one has none)."""
        with self._lock:
            return min((s.t[-1] if s.t else -math.inf) for s in self._series.values())

    def samples(self, since: float) -> list[SensorSample]:
        """All samples with ``t > since``, oldest first: ``acc``/``mag`` interleaved and, when the
        source has a barometer, ``"pressure"`` samples (hPa)."""
        return merged(self._attitude_samples(since), self.pressure.samples(since, self.url))

    def pressure_at(self, t: float, window_s: float = 1.0) -> float:
        """Median pressure (hPa) around host time ``t`` (:class:`StaleReadingError` without samples there)."""
        return self.pressure.at(t, window_s)

    def _attitude_samples(self, since: float) -> list[SensorSample]:
        out: list[SensorSample] = []
        with self._lock:
            for sensor, series in self._series.items():
                i = bisect.bisect_right(series.t, since)
                out.extend(
                    SensorSample(sensor, t, *xyz, source=self.url)
                    for t, xyz in zip(series.t[i:], series.xyz[i:], strict=True)
                )
        out.sort(key=lambda sample: sample.t)
        return out

    def attitude_at(self, t: float, window_s: float = 0.6) -> AttitudeEstimate:
        """The camera attitude from the samples in ``[t − window_s/2, t + window_s/2]``.

        Raises :class:`StaleReadingError` when the window holds fewer than 3 samples of either
        sensor (the phone stopped streaming, or the samples have not arrived yet).
        """
        half = window_s / 2.0
        with self._lock:
            acc_t, acc = self._series["acc"].window(t - half, t + half)
            mag_t, mag = self._series["mag"].window(t - half, t + half)
        if len(acc) and tilt_from_upright_deg(np.median(acc, axis=0), self.mount) > UPSIDE_DOWN_DEG:
            # Never report an upside-down camera: the usual cause is a sign convention, not the user.
            raise UpsideDownError(
                f"the phone's gravity puts the camera upside down: an iOS stream without "
                f"\"Standardise Units & Frames\" needs platform=ios (or the mount= is wrong) — {self.url}"
            )
        return estimate_attitude(
            t,
            acc_t,
            acc,
            mag_t,
            mag,
            mount=self.mount,
            declination_rad=self.declination_rad,
            x_axis_bearing_rad=self.x_axis_bearing_rad,
            hold_still_rad=self.hold_still_rad,
        )


PHONE_PARAMS = frozenset({"mount", "declination_deg", "x_axis_bearing_deg", "hold_still_deg"})
"""URL parameters every phone source takes (angles in degrees, as at the user interface)."""


def phone_options(url, context: dict) -> dict:
    """Keyword arguments for :class:`PhoneSourceBase` from URL parameters and the context.

    The context (the site's settings) wins over nothing, the URL wins over the context.
    """
    options = {
        "mount": context.get("R_pc", context.get("mount", "rear-portrait")),
        "declination_rad": context.get("declination_rad", 0.0),
        "x_axis_bearing_rad": context.get("x_axis_bearing_rad", 0.0),
    }
    if "mount" in url.params:
        if url.params["mount"] not in MOUNTS:
            raise UserInputError(
                f"{url.text}: unknown mount {url.params['mount']!r} (known: {', '.join(MOUNTS)})"
            )
        options["mount"] = url.params["mount"]
    if "declination_deg" in url.params:
        options["declination_rad"] = math.radians(url.get_float("declination_deg", 0.0))
    if "x_axis_bearing_deg" in url.params:
        options["x_axis_bearing_rad"] = math.radians(url.get_float("x_axis_bearing_deg", 0.0))
    options["hold_still_rad"] = math.radians(url.get_float("hold_still_deg", 2.0, 0.0, 90.0))
    return options
