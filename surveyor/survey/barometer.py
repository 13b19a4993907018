"""Floor from air pressure: the pressure-to-floor table of a survey and the floor of a reading.

Pure (numpy only). Units: hPa, seconds (POSIX or any one clock), metres.

**The table** (:meth:`FloorTable.calibrate`): every reference capture records the survey phone's
pressure. One phone, one day, so the readings differ only by the floor and by the weather:
``p_i = a_floor(i) + d(t_i) + noise``. The floor levels ``a_f`` and the drift ``d`` (continuous,
piecewise linear with a knot every ``knot_s``, ``d = 0`` at the first capture, a second-difference
penalty so a gap without captures — the stairs, lunch — is bridged by a straight line) are fitted
together by weighted least squares. Walking floor by floor, each floor's own captures show the
drift while it was surveyed and the drift's continuity across the stairs ties the floors
together; a drift of ~1 hPa over the survey (two floors' worth) is removed, not mistaken for a
floor.

**A reading** (:meth:`FloorTable.classify`): the query phone's pressure, minus the query
phone's offset to the survey phone (see :func:`estimate_offset`), is compared with every
floor's expected pressure at that time; floors within ``z_max`` standard deviations are the
candidates (two when the reading falls between floors), none means the reading fits no
surveyed floor. Outside the survey's time span the drift is unknown and the uncertainty grows
like a random walk (:data:`DRIFT_HPA_PER_SQRT_H`).

**Different phones**: phone barometers are accurate *relatively* (a few Pa) but their absolute
offset differs by ±0.5…1 hPa — one to two floors. Absolute pressure from another phone is never
compared with the table as it is: the offset is either given (a side-by-side reading with the
survey phone, or the survey phone itself: 0) or estimated from a session's localized queries
(:func:`estimate_offset`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np

HPA_PER_M = 0.12
"""Pressure drop per metre of height near sea level (hPa/m)."""
DRIFT_HPA_PER_SQRT_H = 0.5
"""Assumed weather drift outside the survey's span: σ grows as this × √hours (conservative)."""
PLAUSIBLE_HPA = (300.0, 1100.0)
"""Readings outside this range are no air pressure (a unit mix-up: kPa, Pa, inHg)."""


def check_pressure(hpa: float) -> str | None:
    """Why ``hpa`` is not a plausible air pressure, or ``None``."""
    if not math.isfinite(hpa):
        return "non-finite pressure"
    if not PLAUSIBLE_HPA[0] <= hpa <= PLAUSIBLE_HPA[1]:
        return f"pressure {hpa:g} hPa outside {PLAUSIBLE_HPA[0]:g}…{PLAUSIBLE_HPA[1]:g} hPa (kPa or Pa?)"
    return None


def window_pressure(times: Sequence[float], values: Sequence[float]) -> tuple[float, float, int]:
    """``(time, hPa, n)`` of a capture window: the median time and the median of the plausible values."""
    t = np.asarray(times, np.float64)
    p = np.asarray(values, np.float64)
    keep = np.isfinite(t) & np.array([check_pressure(float(v)) is None for v in p], bool)
    if not keep.any():
        raise ValueError("no plausible pressure sample in the window")
    return float(np.median(t[keep])), float(np.median(p[keep])), int(keep.sum())


@dataclass(frozen=True)
class PressureObservation:
    """One reference capture's pressure: its floor (any hashable key), time (s) and reading (hPa)."""

    floor: Hashable
    t: float
    hpa: float


@dataclass(frozen=True)
class FloorEstimate:
    """The floor(s) a pressure reading fits.

    ``status``: ``"ok"`` (one candidate), ``"ambiguous"`` (several: the reading lies between
    floors, or the uncertainty is large) or ``"outside"`` (fits no surveyed floor: no candidates).
    ``residuals_hpa``: reading − expected pressure per floor; ``sigma_hpa``: the uncertainty used.
    """

    best: Hashable
    candidates: tuple
    status: str
    residuals_hpa: dict
    sigma_hpa: float


@dataclass
class FloorTable:
    """Pressure per floor with the survey's weather drift removed (see the module docstring).

    Attributes
    ----------
    levels_hpa:
        Floor key → pressure at reference height when the drift is 0 (the first capture's time).
    sigma_level_hpa:
        Floor key → standard error of its level.
    knots_t, drift_knots_hpa:
        The drift's knots (time, hPa); linear between them, constant beyond.
    residual_sigma_hpa:
        RMS scatter of one capture's reading about the fit.
    counts:
        Floor key → captures it was calibrated from.
    """

    levels_hpa: dict
    sigma_level_hpa: dict
    knots_t: np.ndarray
    drift_knots_hpa: np.ndarray
    residual_sigma_hpa: float
    counts: dict

    @classmethod
    def calibrate(cls, observations: Sequence[PressureObservation], knot_s: float = 900.0,
                  drift_hpa_per_sqrt_h: float = DRIFT_HPA_PER_SQRT_H) -> FloorTable:
        """Fit floor levels and drift to the reference captures' readings (at least 2 per floor)."""
        obs = [o for o in observations if check_pressure(o.hpa) is None and math.isfinite(o.t)]
        floors = list(dict.fromkeys(o.floor for o in obs))
        counts = {f: sum(1 for o in obs if o.floor == f) for f in floors}
        if not floors or min(counts.values()) < 2:
            raise ValueError("a pressure table needs at least 2 readings per floor")
        t = np.array([o.t for o in obs])
        p = np.array([o.hpa for o in obs])
        t0, t1 = float(t.min()), float(t.max())
        n_knots = max(2, math.ceil((t1 - t0) / knot_s) + 1)
        knots = t0 + np.arange(n_knots) * max(knot_s, 1e-9)
        hat = _hat_basis(t, knots)[:, 1:]  # d(t0) = 0: the first knot is not a free parameter
        onehot = np.zeros((len(obs), len(floors)))
        onehot[np.arange(len(obs)), [floors.index(o.floor) for o in obs]] = 1.0
        # Second differences of the drift knots, weighted by what a random walk allows between knots.
        curv_sigma = drift_hpa_per_sqrt_h * math.sqrt(knot_s / 3600.0) * math.sqrt(2.0)
        second = np.zeros((max(n_knots - 2, 0), n_knots))
        for k in range(n_knots - 2):
            second[k, k:k + 3] = (1.0, -2.0, 1.0)
        obs_sigma = 0.02  # one capture's window median: a first guess, re-estimated below
        for _ in range(2):
            A = np.vstack([np.hstack([onehot, hat]) / obs_sigma,
                           np.hstack([np.zeros((len(second), len(floors))), second[:, 1:] / curv_sigma])])
            b = np.concatenate([p / obs_sigma, np.zeros(len(second))])
            x, *_ = np.linalg.lstsq(A, b, rcond=None)
            residual = p - np.hstack([onehot, hat]) @ x
            dof = max(len(obs) - len(floors) - (n_knots - 1), 1)
            obs_sigma = max(float(np.sqrt(np.sum(residual**2) / dof)), 1e-3)
        cov = np.linalg.pinv(A.T @ A)
        levels = {f: float(x[i]) for i, f in enumerate(floors)}
        sigma = {f: float(math.sqrt(max(cov[i, i], 0.0))) for i, f in enumerate(floors)}
        drift = np.concatenate([[0.0], x[len(floors):]])
        return cls(levels, sigma, knots, drift, obs_sigma, counts)

    @property
    def floors(self) -> list:
        """Floor keys, highest pressure (lowest floor) first."""
        return sorted(self.levels_hpa, key=lambda f: -self.levels_hpa[f])

    @property
    def span(self) -> tuple[float, float]:
        return float(self.knots_t[0]), float(self.knots_t[-1])

    def drift_hpa(self, t: float) -> float:
        """The fitted weather drift at ``t`` (held constant outside the survey's span)."""
        return float(np.interp(t, self.knots_t, self.drift_knots_hpa))

    def expected_hpa(self, floor: Hashable, t: float | None) -> float:
        """Pressure the survey phone would read on ``floor`` at ``t`` (``None``: drift ignored)."""
        return self.levels_hpa[floor] + (0.0 if t is None else self.drift_hpa(t))

    def min_spacing_hpa(self) -> float:
        """Smallest pressure step between floors (inf with one floor)."""
        values = sorted(self.levels_hpa.values())
        return min((b - a for a, b in itertools.pairwise(values)), default=math.inf)

    def time_sigma_hpa(self, t: float | None) -> float:
        """Extra uncertainty of the drift at ``t``: 0 inside the span; unknown time: the drift's range."""
        if t is None:
            return float(np.ptp(self.drift_knots_hpa)) / 2 + DRIFT_HPA_PER_SQRT_H
        t0, t1 = self.span
        outside_h = max(t0 - t, t - t1, 0.0) / 3600.0
        return DRIFT_HPA_PER_SQRT_H * math.sqrt(outside_h)

    def classify(self, hpa: float, t: float | None, *, offset_hpa: float = 0.0, offset_sigma_hpa: float = 0.0,
                 query_sigma_hpa: float = 0.05, z_max: float = 3.0,
                 offset_tracks_weather: bool = False) -> FloorEstimate:
        """The floors a reading ``hpa`` at ``t`` fits, after removing the query phone's ``offset_hpa``.

        ``query_sigma_hpa`` covers the query's own noise and its height above the floor (a phone
        held 0.3 m higher or lower reads 0.036 hPa less or more). ``offset_tracks_weather``: the
        offset was estimated at the query's time (a session vote), so it already holds the weather
        since the survey and the drift's extrapolation adds no uncertainty.
        """
        residuals = {f: hpa - offset_hpa - self.expected_hpa(f, t) for f in self.levels_hpa}
        best = min(residuals, key=lambda f: abs(residuals[f]))
        drift_sigma = 0.0 if offset_tracks_weather else self.time_sigma_hpa(t)
        base = query_sigma_hpa**2 + offset_sigma_hpa**2 + drift_sigma**2
        sigma = {f: math.sqrt(base + self.sigma_level_hpa[f] ** 2 + self.residual_sigma_hpa**2)
                 for f in residuals}
        candidates = tuple(f for f in self.floors if abs(residuals[f]) <= z_max * sigma[f])
        status = "ok" if len(candidates) == 1 else "ambiguous" if candidates else "outside"
        return FloorEstimate(best, candidates, status, residuals, sigma[best])


def _hat_basis(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Linear-interpolation weights ``(len(t), len(knots))`` of times ``t`` on ``knots``."""
    out = np.zeros((len(t), len(knots)))
    for j, row in enumerate(np.eye(len(knots))):
        out[:, j] = np.interp(t, knots, row)
    return out


@dataclass(frozen=True)
class OffsetEstimate:
    """The query phone's pressure offset to the survey phone, estimated from a session.

    ``support``: summed weight of the readings agreeing with it; ``runner_up``: the best support
    of an offset at least half a floor away; ``ok``: clear enough to use; ``reason`` says why not.
    """

    offset_hpa: float
    sigma_hpa: float
    support: float
    runner_up: float
    n: int
    ok: bool
    reason: str = ""


def estimate_offset(implied_hpa: Sequence[float] | np.ndarray,
                    weights: Sequence[float] | np.ndarray | None = None, *,
                    floor_spacing_hpa: float, bandwidth_hpa: float = 0.06, min_support: float = 3.0,
                    min_ratio: float = 1.5) -> OffsetEstimate:
    """The offset most of a session's visually localized queries agree on (a kernel vote).

    Each query localized by its images on floor ``f`` implies ``offset = p_query − expected(f, t)``
    (with ``weights``: a query may split its vote among the floors of its retrieved references).
    Where the images can tell floors apart the implied offsets agree; on repeated floors the
    images pick among the look-alike floors, so the implied offsets spread over whole floor
    steps — but the true floor is among them at least as often as any single wrong one, so the
    vote is still won by the true offset once enough queries are in. The winner must have
    ``min_support`` weight and ``min_ratio`` × the support of any offset half a floor or more away.
    """
    v = np.asarray(implied_hpa, np.float64)
    w = np.ones(len(v)) if weights is None else np.asarray(weights, np.float64)
    keep = np.isfinite(v) & np.isfinite(w) & (w > 0)
    v, w = v[keep], w[keep]
    if not len(v):
        return OffsetEstimate(math.nan, math.inf, 0.0, 0.0, 0, False,
                              "no localized query with a pressure reading")
    grid = np.arange(v.min() - 3 * bandwidth_hpa, v.max() + 3 * bandwidth_hpa, bandwidth_hpa / 4)
    density = (w[None, :] * np.exp(-0.5 * ((grid[:, None] - v[None, :]) / bandwidth_hpa) ** 2)).sum(axis=1)
    peak = float(grid[int(np.argmax(density))])
    near = np.abs(v - peak) <= 2 * bandwidth_hpa
    offset = float(np.average(v[near], weights=w[near]))
    support = float(w[near].sum())
    far = np.abs(grid - offset) >= floor_spacing_hpa / 2
    peaks = grid[far][np.argsort(-density[far])][:5]
    others = [float(w[np.abs(v - g) <= 2 * bandwidth_hpa].sum()) for g in peaks]
    runner_up = max(others, default=0.0)
    spread = bandwidth_hpa
    if near.sum() > 1:
        spread = float(np.sqrt(np.average((v[near] - offset) ** 2, weights=w[near])))
    sigma = max(max(spread, 0.01) / math.sqrt(max(near.sum(), 1)), 0.02)
    reason = ""
    if support < min_support:
        reason = f"only {support:.1f} localized queries agree on an offset (need {min_support:g})"
    elif support < min_ratio * runner_up:
        reason = (f"two offsets a floor apart are about equally supported ({support:.1f} vs "
                  f"{runner_up:.1f}): the localized queries do not pin the phone's offset")
    return OffsetEstimate(offset, sigma, support, runner_up, len(v), not reason, reason)


def session_offsets(times_s: Sequence[float], implied_hpa: Sequence[float], weights: Sequence[float],
                    at_s: Sequence[float], *, floor_spacing_hpa: float, tau_s: float = 1200.0,
                    **vote: float) -> list[OffsetEstimate]:
    """:func:`estimate_offset` at each time of ``at_s`` from the session's implied offsets, each
    weighted by ``exp(−Δt² / 2τ²)``: the offset follows the weather through a long session."""
    t = np.asarray(times_s, np.float64)
    w = np.asarray(weights, np.float64)
    out = []
    for when in at_s:
        local = w * np.exp(-0.5 * ((t - when) / tau_s) ** 2)
        out.append(estimate_offset(implied_hpa, local, floor_spacing_hpa=floor_spacing_hpa, **vote))
    return out
