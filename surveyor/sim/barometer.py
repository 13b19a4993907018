"""The virtual barometer: air pressure by height and time, as a phone's pressure sensor reads it.

Physics (the numbers of issue 14; units hPa, metres, seconds):

* **Height**: pressure falls by :data:`HPA_PER_M` = 0.12 hPa per metre near sea level
  (hydrostatic ``ρ·g`` ≈ 1.2 kg/m³ · 9.81 m/s² = 11.8 Pa/m); over a building's 10–50 m the
  linear law is exact to well under the sensor's noise.
* **Weather** (:class:`Weather`): the same for every floor and every phone at one moment — a
  slow sinusoid (the semi-diurnal atmospheric tide, period 12 h) plus a seeded smooth random
  trend (passing weather systems), together about 1 hPa over a few hours. It is a deterministic
  function of time, so two phones in the building see the same weather.
* **Sensor** (:class:`BarometerSpec`): white noise per sample (σ 0.03 hPa, the order of a
  phone's BMP/LPS-class sensor at its high-rate setting), a per-phone offset (σ 0.5 hPa: their
  absolute accuracy is ±0.5…1 hPa while the relative accuracy is a few Pa — which is why
  absolute pressure from *another* phone cannot tell floors 0.46 hPa apart without calibrating
  that offset out), and a 0.01 hPa output resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from surveyor.survey.barometer import HPA_PER_M

SITE_PRESSURE_HPA = 1013.25
"""Pressure at world ``z = 0`` (the ground floor) before the weather (hPa)."""
SURVEY_EPOCH_S = 1_767_258_000.0
"""2026-01-01 09:00 UTC: the virtual survey's clock starts here (POSIX seconds)."""


@dataclass(frozen=True)
class WeatherSpec:
    """The weather's pressure drift (hPa): a 12 h sinusoid plus a smooth random trend.

    Weather changes smoothly (a front takes hours): the trend's *slope* is a random walk
    (initial slope σ ``slope_hpa_per_h``, changing by ``slope_walk_hpa_per_h_sqrt_h`` per √hour),
    so the pressure itself has no minute-scale jitter beyond the sensor's. With the tide's
    0.4 hPa amplitude the drift is about 1 hPa over three hours.
    """

    tide_amplitude_hpa: float = 0.4
    tide_period_s: float = 12 * 3600.0
    slope_hpa_per_h: float = 0.25
    slope_walk_hpa_per_h_sqrt_h: float = 0.15
    step_s: float = 60.0


class Weather:
    """The site's weather drift: ``drift_hpa(t)`` for POSIX seconds ``t`` (deterministic by seed).

    The trend is drawn on a ``step_s`` grid from :data:`SURVEY_EPOCH_S` (one independent stream
    per seed; extended on demand, never redrawn) and interpolated linearly between steps.
    """

    def __init__(self, seed: int = 0, spec: WeatherSpec | None = None) -> None:
        self.spec = spec or WeatherSpec()
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x6261_726F]))
        self._phase = float(self._rng.uniform(0.0, 2.0 * math.pi))
        self._slope = float(self._rng.normal(0.0, self.spec.slope_hpa_per_h))  # hPa/h at the end
        self._trend = np.zeros(1)

    def _extend(self, n: int) -> None:
        if n <= len(self._trend):
            return
        s = self.spec
        step_h = s.step_s / 3600.0
        kicks = self._rng.normal(0.0, s.slope_walk_hpa_per_h_sqrt_h * math.sqrt(step_h), n - len(self._trend))
        slopes = self._slope + np.cumsum(kicks)
        self._slope = float(slopes[-1])
        self._trend = np.concatenate([self._trend, self._trend[-1] + np.cumsum(slopes * step_h)])

    def drift_hpa(self, t: float | np.ndarray) -> np.ndarray:
        """The weather's pressure change (hPa) at POSIX time(s) ``t`` (before the epoch: no trend)."""
        s = self.spec
        tt = np.asarray(t, np.float64)
        x = np.maximum(tt - SURVEY_EPOCH_S, 0.0) / s.step_s
        self._extend(int(np.max(x, initial=0.0)) + 2)
        trend = np.interp(x, np.arange(len(self._trend)), self._trend)
        tide = s.tide_amplitude_hpa * np.sin(2.0 * math.pi * (tt - SURVEY_EPOCH_S) / s.tide_period_s
                                             + self._phase)
        return trend + tide

    def pressure_hpa(self, z_m: float | np.ndarray, t: float | np.ndarray) -> np.ndarray:
        """True air pressure (hPa) at world height ``z_m`` and time ``t``."""
        return SITE_PRESSURE_HPA - HPA_PER_M * np.asarray(z_m, np.float64) + self.drift_hpa(t)


@dataclass(frozen=True)
class BarometerSpec:
    """A phone's pressure sensor: noise per sample, offset spread across phones, rate, resolution."""

    noise_sigma_hpa: float = 0.03
    offset_sigma_hpa: float = 0.5
    rate_hz: float = 10.0
    resolution_hpa: float = 0.01
    window_s: float = 1.0
    """How long a capture's window of samples lasts (s)."""


@dataclass
class VirtualBarometer:
    """One phone's barometer: its own constant offset (drawn with :meth:`create`) in ``weather``."""

    weather: Weather
    spec: BarometerSpec = field(default_factory=BarometerSpec)
    offset_hpa: float = 0.0

    @classmethod
    def create(cls, weather: Weather, rng: np.random.Generator,
               spec: BarometerSpec | None = None) -> VirtualBarometer:
        spec = spec or BarometerSpec()
        return cls(weather, spec, float(rng.normal(0.0, spec.offset_sigma_hpa)))

    def read(self, z_m: float, t: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``(times, hPa)`` of one capture window starting at ``t`` at world height ``z_m``."""
        s = self.spec
        n = max(1, round(s.window_s * s.rate_hz))
        times = t + np.arange(n) / s.rate_hz
        p = self.weather.pressure_hpa(z_m, times) + self.offset_hpa + rng.normal(0.0, s.noise_sigma_hpa, n)
        if s.resolution_hpa > 0:
            p = np.round(p / s.resolution_hpa) * s.resolution_hpa
        return times, p
