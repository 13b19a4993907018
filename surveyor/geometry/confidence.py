"""Calibrated ``uncertainty_m``: split-conformal scales per evidence family.

Every method's result carries a *raw* radius (``fused``: 2 × the first-order 1-σ of its line
covariance or PnP, 4 × the references' spread for its centroid fallback; the paper's methods: the
retrieved references' spread). A fixed factor on a first-order σ cannot hold nine errors in ten on
every survey: real poses have heavier tails than their Jacobians say, by an amount that depends on
the scene, the baselines and the camera. So the radius is scaled per survey, from the survey's own
references localized leave-one-out (:mod:`surveyor.workflows.confidence`):

* nonconformity score of a sample = its 3D error / its raw radius;
* the scale of a family is the split-conformal quantile of its scores: the ⌈(n + 1) · c⌉-th
  smallest of n (c = :data:`COVERAGE`), which for exchangeable queries makes
  P(error ≤ scale · raw) ≥ c;
* a family is ``method/method_used`` (``fused/fused:pnp``, ``fused/fused:lines``,
  ``fused/fused:ray``, ``fused/centroid``, ``rlm/rlm``, ``tds/centroid``, …): the evidence behind
  a result, not just the method asked for;
* a family with fewer than :data:`MIN_SAMPLES` scores takes the pooled scale of its method; a
  method with too few takes the uncalibrated prior (scale 1), and the calibration says so
  (:attr:`UncertaintyCalibration.sources`).

The scales travel in :class:`~surveyor.geometry.evidence.SolverParams`
(``uncertainty_scales``), so every caller of the solver gets the same radius from the same file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

#: Conformal level. The issue asks for 0.80–0.95 of the errors below ``uncertainty_m``; split
#: conformal with n exchangeable scores covers at least c and (continuous scores) at most
#: c + 1 / (n + 1), so c = 0.85 lands inside the band from n ≈ 10 on, not at its edge.
COVERAGE = 0.85
#: Fewest scores for a family (or a method, pooled) to get its own conformal scale (the rank
#: ⌈(n + 1) · 0.85⌉ exists from n = 6 on; a couple more keep one outlier from setting it).
MIN_SAMPLES = 8
#: Scale of a family nothing calibrated: the raw radius as the solver computes it.
PRIOR_SCALE = 1.0


def family(method: str, method_used: str | None) -> str:
    """The evidence family of a result: ``"<method>/<method_used>"``."""
    return f"{method}/{method_used}"


def conformal_quantile(scores: Iterable[float], coverage: float = COVERAGE) -> float | None:
    """Split-conformal quantile: the ⌈(n + 1) · coverage⌉-th smallest finite score, or ``None``
    when there are too few scores for that rank (it would exceed n)."""
    if not 0.0 < coverage < 1.0:
        raise ValueError(f"coverage must be within (0, 1), got {coverage}")
    s = np.sort([float(x) for x in scores if math.isfinite(float(x))])
    rank = math.ceil((len(s) + 1) * coverage)
    if len(s) == 0 or rank > len(s):
        return None
    return float(s[rank - 1])


@dataclass(frozen=True)
class Sample:
    """One leave-one-out localization of a reference: the family, the error, the raw radius."""

    method: str
    method_used: str
    error_m: float
    raw_m: float

    @property
    def score(self) -> float:
        return self.error_m / self.raw_m if self.raw_m > 0 else math.inf


@dataclass(frozen=True)
class UncertaintyCalibration:
    """Per-family scales of the raw radius, and where each came from.

    Attributes
    ----------
    scales:
        ``(key, scale)`` pairs; a key is a family (``"fused/fused:pnp"``) or a method
        (``"fused"``, the pooled scale of its families).
    counts:
        ``(key, n)``: scores behind each key.
    coverage:
        The conformal level.
    samples:
        References localized for it.
    """

    scales: tuple[tuple[str, float], ...]
    counts: tuple[tuple[str, int], ...]
    coverage: float = COVERAGE
    samples: int = 0

    def to_bytes(self) -> bytes:
        return json.dumps({"version": 1, "scales": list(self.scales), "counts": list(self.counts),
                           "coverage": self.coverage, "samples": self.samples}).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> UncertaintyCalibration | None:
        """The stored calibration, or ``None`` if unreadable (another version's format)."""
        try:
            d = json.loads(data.decode())
            if d.get("version") != 1:
                return None
            scales = tuple((str(k), float(v)) for k, v in d["scales"])
            counts = tuple((str(k), int(v)) for k, v in d["counts"])
            return cls(scales, counts, float(d["coverage"]), int(d["samples"]))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            return None

    def sources(self) -> dict[str, str]:
        """Key → ``"n scores"`` for the table of the calibration."""
        return {k: f"{n} scores" for k, n in self.counts}


def calibrate(samples: Sequence[Sample], coverage: float = COVERAGE, min_samples: int = MIN_SAMPLES,
              references: int = 0) -> UncertaintyCalibration:
    """Conformal scales per family (and pooled per method) from the leave-one-out ``samples`` of
    ``references`` localized references."""
    by_key: dict[str, list[float]] = {}
    for s in samples:
        if not (math.isfinite(s.error_m) and math.isfinite(s.raw_m) and s.raw_m > 0):
            continue
        by_key.setdefault(family(s.method, s.method_used), []).append(s.score)
        by_key.setdefault(s.method, []).append(s.score)
    scales, counts = [], []
    for key in sorted(by_key):
        scores = by_key[key]
        q = conformal_quantile(scores, coverage) if len(scores) >= min_samples else None
        if q is not None:
            scales.append((key, q))
            counts.append((key, len(scores)))
    return UncertaintyCalibration(tuple(scales), tuple(counts), coverage, references)


def scale_for(scales: Sequence[tuple[str, float]], method: str, method_used: str | None) -> tuple[float, str]:
    """The scale of a result's raw radius and its source: the family's own conformal scale, else
    its method's pooled one, else :data:`PRIOR_SCALE` (``"uncalibrated"``)."""
    table = dict(scales)
    key = family(method, method_used)
    if key in table:
        return table[key], key
    if method in table:
        return table[method], method
    return PRIOR_SCALE, "uncalibrated"


def calibrated_radius(raw_m: float, method: str, method_used: str | None,
                      scales: Sequence[tuple[str, float]], floor_m: float = 0.0) -> float:
    """``scale · raw`` (at least ``floor_m``); NaN stays NaN."""
    if not math.isfinite(raw_m):
        return raw_m
    scale, _ = scale_for(scales, method, method_used)
    return max(scale * raw_m, floor_m)


def coverage_of(errors: Sequence[float | None], radii: Sequence[float | None]) -> float | None:
    """Share of the localized results whose error is at most their radius (a missing radius
    counts as not covering)."""
    pairs = [(e, r) for e, r in zip(errors, radii, strict=True) if e is not None and math.isfinite(e)]
    if not pairs:
        return None
    return sum(1 for e, r in pairs if r is not None and math.isfinite(r) and e <= r) / len(pairs)
