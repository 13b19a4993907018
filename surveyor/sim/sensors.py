"""Virtual sensors: laser rangefinder, phone accelerometer + magnetometer, indoor magnetic field.

The phone's readings come from the true camera attitude through the attitude forward model
(:func:`surveyor.geometry.attitude.expected_phone_readings`), then get what a real phone adds:
white noise, a bias per capture, a hard-iron offset (the phone reports an estimate of it with a
small residual), and the building's smooth magnetic disturbance, which is what makes indoor
e-compass headings err by a few degrees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from surveyor.geometry.attitude import (
    camera_attitude_from_phone,
    expected_phone_readings,
    world_from_ned,
)

# --- magnetic field ---------------------------------------------------------------------------


@dataclass(frozen=True)
class MagneticSite:
    """The geomagnetic field and plan orientation of the virtual site.

    Attributes
    ----------
    field_uT:
        Total field strength, µT.
    inclination_rad:
        Dip angle, positive down (northern hemisphere).
    declination_rad:
        Magnetic declination (magnetic north east of true north is positive).
    x_axis_bearing_rad:
        Compass bearing of world +X (clockwise from true north): the plan's orientation.
    """

    field_uT: float = 50.0
    inclination_rad: float = math.radians(60.0)
    declination_rad: float = math.radians(4.0)
    x_axis_bearing_rad: float = math.radians(30.0)

    @property
    def field_ned(self) -> np.ndarray:
        """Undisturbed field in magnetic north-east-down, µT ``(3,)``."""
        return self.field_uT * np.array([math.cos(self.inclination_rad), 0.0, math.sin(self.inclination_rad)])

    @property
    def world_from_ned(self) -> np.ndarray:
        """Rotation taking magnetic NED vectors to the world frame."""
        return world_from_ned(self.x_axis_bearing_rad, self.declination_rad)

    @property
    def field_world(self) -> np.ndarray:
        """Undisturbed field in the world frame, µT ``(3,)``."""
        return self.world_from_ned @ self.field_ned


class DisturbanceField:
    """A smooth, location-dependent magnetic disturbance (steel in walls and columns), µT.

    A sum of random plane waves with wavelengths of 1.5–8 m, soft-limited in magnitude (so the
    heading error stays below about 2.6 σ, "up to about 5°" for σ = 2°) and scaled so that over
    the floor the heading error it causes has the standard deviation ``heading_sigma_rad`` (the
    error at one spot is the same for every heading: the field is fixed in the building).

    Parameters
    ----------
    site:
        The undisturbed field the heading errors are measured against.
    heading_sigma_rad:
        Target RMS of the horizontal disturbance across the Earth's horizontal field, as an angle.
    rng:
        Draws the wave directions, wavelengths, phases and amplitudes.
    regions:
        Rectangles ``(x_min, x_max, y_min, y_max)`` of the floor the scale is calibrated over
        (the free space), metres.
    n_waves:
        Number of plane waves.
    """

    def __init__(self, site: MagneticSite, heading_sigma_rad: float, rng: np.random.Generator,
                 regions: Sequence[tuple[float, float, float, float]], n_waves: int = 24) -> None:
        if heading_sigma_rad < 0:
            raise ValueError("heading_sigma_rad must be ≥ 0")
        azimuth = rng.uniform(0, 2 * np.pi, n_waves)
        elevation = rng.uniform(-0.3, 0.3, n_waves)
        wavelength = rng.uniform(1.5, 8.0, n_waves)
        direction = np.column_stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                     np.sin(elevation)])
        self._k = 2 * np.pi * direction / wavelength[:, None]
        self._phase = rng.uniform(0, 2 * np.pi, n_waves)
        self._amplitude = rng.standard_normal((n_waves, 3))
        # Calibrate the overall scale on a 0.3 m grid at camera height.
        grids = [np.meshgrid(np.arange(x0, x1, 0.3), np.arange(y0, y1, 0.3)) for x0, x1, y0, y1 in regions]
        pts = np.concatenate([np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 1.5)])
                              for gx, gy in grids])
        horizontal = site.field_world * np.array([1.0, 1.0, 0.0])
        b_h = float(np.linalg.norm(horizontal))
        across = np.cross([0.0, 0.0, 1.0], horizontal / b_h)
        self._limit = math.tan(2.6 * heading_sigma_rad) * b_h
        raw = self._raw(pts)
        target = math.tan(heading_sigma_rad) * b_h
        self._scale = 0.0
        if target > 0:
            # The RMS across the field grows monotonically with the scale: bisect for the target.
            lo, hi = 0.0, 10.0 * target / max(float(np.sqrt(np.mean((raw @ across) ** 2))), 1e-12)
            for _ in range(60):
                self._scale = 0.5 * (lo + hi)
                rms = float(np.sqrt(np.mean((self._limited(raw) @ across) ** 2)))
                lo, hi = (self._scale, hi) if rms < target else (lo, self._scale)

    def _raw(self, points: np.ndarray) -> np.ndarray:
        return np.cos(points @ self._k.T + self._phase) @ self._amplitude

    def _limited(self, raw: np.ndarray) -> np.ndarray:
        """``scale · raw`` with its magnitude soft-limited to ``limit`` (``tanh``)."""
        v = self._scale * raw
        norm = np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
        return v * (self._limit * np.tanh(norm / self._limit) / norm)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Disturbance in the world frame at ``(3,)`` or ``(N, 3)`` world points, µT (same shape)."""
        p = np.asarray(points, np.float64)
        if self._scale == 0.0:
            return np.zeros(p.shape)
        return self._limited(self._raw(p.reshape(-1, 3))).reshape(p.shape)


# --- rangefinder ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RangefinderSpec:
    """Accuracy ``±(base_m + d · scale)`` (read as 2σ, i.e. 95 %) and maximum range."""

    base_m: float = 1.5e-3
    scale: float = 5e-5
    max_range_m: float = 50.0

    def sigma_m(self, distance_m: float) -> float:
        """Standard deviation of one reading at ``distance_m``."""
        return (self.base_m + distance_m * self.scale) / 2.0


class VirtualRangefinder:
    """A handheld laser rangefinder in the virtual building.

    ``read_distance_m(origin, direction, rng)`` ray-casts along ``direction`` and returns the
    distance with the spec's noise, rounded to the device's 0.1 mm resolution; ``nan`` when the
    target is beyond the maximum range (real devices report "out of range").
    """

    def __init__(self, building, spec: RangefinderSpec | None = None) -> None:
        self.building = building
        self.spec = spec or RangefinderSpec()

    def read_distance_m(self, origin: np.ndarray, direction: np.ndarray, rng: np.random.Generator) -> float:
        truth = self.building.cast_ray(origin, direction, self.spec.max_range_m)
        if not math.isfinite(truth):
            return math.nan
        return round(truth + rng.normal(0.0, self.spec.sigma_m(truth)), 4)


# --- phone ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhoneNoise:
    """Error model of the phone's accelerometer and magnetometer.

    Attributes
    ----------
    acc_sigma_mps2:
        White noise per sample and axis, m/s².
    acc_bias_sigma_mps2:
        Bias per capture and axis (bias instability, the phone's seat in the mount), m/s²;
        this sets the tilt error (≈ bias / g).
    mag_sigma_uT:
        White noise per sample and axis, µT.
    hard_iron_uT:
        Standard deviation of the phone's true hard-iron offset per axis, µT.
    hard_iron_residual_uT:
        Error of the phone's own hard-iron estimate per axis, µT (a calibrated phone).
    samples:
        Readings per capture (averaged by the labeller).
    """

    acc_sigma_mps2: float = 0.02
    acc_bias_sigma_mps2: float = 0.05
    mag_sigma_uT: float = 0.3
    hard_iron_uT: float = 20.0
    hard_iron_residual_uT: float = 0.25
    samples: int = 10


@dataclass
class PhoneReading:
    """One capture's raw phone data, Android axes.

    ``acc``: ``(n, 3)`` m/s² (specific force); ``mag``: ``(n, 3)`` µT, uncalibrated (hard iron
    included); ``hard_iron_uT``: the phone's estimate of its offset, subtract it from ``mag``.
    """

    acc: np.ndarray
    mag: np.ndarray
    hard_iron_uT: np.ndarray


@dataclass
class VirtualPhone:
    """A phone fixed to the camera by ``mount`` (``R_pc``, camera → phone axes).

    Build with :meth:`create` to draw the phone's hard-iron offset and estimate from an ``rng``.
    """

    site: MagneticSite
    disturbance: DisturbanceField | None
    noise: PhoneNoise
    hard_iron_uT: np.ndarray
    hard_iron_estimate_uT: np.ndarray
    mount: str | np.ndarray = "rear-portrait"

    @classmethod
    def create(cls, site: MagneticSite, disturbance: DisturbanceField | None, noise: PhoneNoise,
               rng: np.random.Generator, mount: str | np.ndarray = "rear-portrait") -> VirtualPhone:
        hard_iron = rng.normal(0.0, noise.hard_iron_uT, 3)
        estimate = hard_iron + rng.normal(0.0, noise.hard_iron_residual_uT, 3)
        return cls(site, disturbance, noise, hard_iron, estimate, mount)

    def read(self, R_wc: np.ndarray, C_w: np.ndarray, rng: np.random.Generator) -> PhoneReading:
        """Raw samples of a still phone whose camera has attitude ``R_wc`` at ``C_w``."""
        field_world = self.site.field_world
        if self.disturbance is not None:
            field_world = field_world + self.disturbance(np.asarray(C_w, np.float64))
        field_ned = self.site.world_from_ned.T @ field_world
        acc0, mag0 = expected_phone_readings(R_wc, field_ned, self.mount, self.site.declination_rad,
                                             self.site.x_axis_bearing_rad)
        n = self.noise.samples
        bias = rng.normal(0.0, self.noise.acc_bias_sigma_mps2, 3)
        acc = acc0 + bias + rng.normal(0.0, self.noise.acc_sigma_mps2, (n, 3))
        mag = mag0 + self.hard_iron_uT + rng.normal(0.0, self.noise.mag_sigma_uT, (n, 3))
        return PhoneReading(acc, mag, self.hard_iron_estimate_uT.copy())

    def camera_attitude(self, reading: PhoneReading) -> np.ndarray:
        """The e-compass ``R_wc`` of the camera from a reading (mean of the samples)."""
        return camera_attitude_from_phone(reading.acc.mean(axis=0), reading.mag.mean(axis=0), self.mount,
                                          self.site.declination_rad, self.site.x_axis_bearing_rad,
                                          hard_iron=reading.hard_iron_uT)

