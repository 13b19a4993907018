"""Calibrated ``uncertainty_m``: split-conformal scales per evidence family.

Every method's result carries a *raw* radius (``fused``: 2 × the first-order 1-σ of its line
covariance or PnP, 4 × the references' spread for its centroid fallback; the paper's methods: the
retrieved references' spread). A fixed factor on a first-order σ cannot hold nine errors in ten on
every survey: real poses have heavier tails than their Jacobians say, by an amount that depends on
the scene, the baselines and the camera. So the radius is scaled per survey, from the survey's own
references localized leave-one-out (:mod:`surveyor.workflows.confidence`):

* nonconformity score of a sample = its 3D error / its raw radius, the error first freed of the
  held-out reference's own label noise (a leave-one-out error is measured against a label, not
  the truth: ``|x̂ − label|² ≈ |x̂ − truth|² + |label noise|²``), see :func:`Sample.score`;
* the scale of a family is the conformal quantile of its scores, *interpolated* between order
  statistics at rank ``c · (n + 1)`` so that the expected share of fresh errors below
  ``scale · raw`` is ``c`` = :data:`COVERAGE` (the middle of the 0.80–0.95 asked), not at least
  ``c`` (the classic ⌈(n + 1) c⌉-th score covers up to ``c + 1/(n + 1)``: 10 samples give the
  largest score and 0.91 expected, all of them in-sample);
* a family is ``method/method_used`` (``fused/fused:pnp``, ``fused/fused:lines``,
  ``fused/fused:ray``, ``fused/centroid``, ``rlm/rlm``, ``tds/centroid``, …): the evidence behind
  a result, not just the method asked for;
* a family of fewer than :data:`POOL_UP_TO` scores is filled up to that weight with the rest of
  its method's scores (shrinkage: a family of 3 scores mostly follows its method, one of 12 or
  more is on its own); a family never seen takes its method's pooled scale; a method with too few
  scores keeps the uncalibrated raw radius (scale 1) and the result's note says so.

The scales travel in :class:`~surveyor.geometry.evidence.SolverParams`
(``uncertainty_scales``), so every caller of the solver gets the same radius from the same file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

#: Target share of errors below ``uncertainty_m``: the middle of the 0.80–0.95 the issue asks.
COVERAGE = 0.875
#: Fewest (effective) scores for a conformal scale: the interpolated rank c · (n + 1) must not
#: exceed n, i.e. n ≥ c / (1 − c) = 7 at c = 0.875.
MIN_SAMPLES = 7
#: A family of fewer scores is filled up to this weight with its method's other scores (evenly
#: weighted): shrinkage toward the method where the family alone says little.
POOL_UP_TO = 12.0
#: Scale of a family nothing calibrated: the raw radius as the solver computes it.
PRIOR_SCALE = 1.0
#: Share of a held-out label's noise energy subtracted from its squared leave-one-out error: the
#: expected value (1). Subtracting more (χ²₃ quantile matching) undercovers when the label noise
#: dominates the errors; the expected value is unbiased for the squared error and errs safe.
NOISE_SHARE = 1.0
_FORMAT = 2


def family(method: str, method_used: str | None) -> str:
    """The evidence family of a result: ``"<method>/<method_used>"``."""
    return f"{method}/{method_used}"


def conformal_quantile(scores: Iterable[float], coverage: float = COVERAGE,
                       weights: Iterable[float] | None = None) -> float | None:
    """Interpolated conformal quantile of the finite ``scores``: the score at cumulative weight
    ``coverage · (W + 1)`` (``W`` the total weight, 1 per score by default), linear between order
    statistics; ``None`` when that position is beyond ``W`` (too few scores)."""
    if not 0.0 < coverage < 1.0:
        raise ValueError(f"coverage must be within (0, 1), got {coverage}")
    s = np.asarray([float(x) for x in scores], float)
    w = np.ones_like(s) if weights is None else np.asarray([float(x) for x in weights], float)
    keep = np.isfinite(s) & np.isfinite(w) & (w > 0)
    s, w = s[keep], w[keep]
    total = float(w.sum())
    if s.size == 0 or coverage * (total + 1.0) > total + 1e-9:
        return None
    order = np.argsort(s, kind="stable")
    s, cum = s[order], np.cumsum(w[order])
    return float(np.interp(coverage * (total + 1.0), cum, s))


@dataclass(frozen=True)
class Sample:
    """One leave-one-out localization of a reference.

    ``noise_m2``: expected squared norm of the held-out reference's label error (the sum of its
    per-axis variances), subtracted from the squared error (:data:`NOISE_SHARE`); 0 for exact
    labels. ``ref``, ``offset``: the index of the reference and the 3D vector estimate − label
    (used to estimate the label noise, :func:`label_noise_m2`).
    """

    method: str
    method_used: str
    error_m: float
    raw_m: float
    noise_m2: float = 0.0
    ref: int | None = None
    offset: tuple[float, float, float] | None = None

    @property
    def score(self) -> float:
        if not self.raw_m > 0:
            return math.inf
        return math.sqrt(max(self.error_m**2 - NOISE_SHARE * self.noise_m2, 0.0)) / self.raw_m


def label_noise_m2(offsets: Sequence[Sequence[float]], groups: Sequence[object]) -> float:
    """Label noise energy (m², sum over axes) shared by the references of one group (a grid
    point's headings share one position fix), by the one-way random-effects method of moments on
    the leave-one-out offsets estimate − label: between-group mean square minus within-group
    mean square over the effective group size. 0 without two groups of at least two, or when the
    between-group scatter is no larger than the within-group one. Offsets more than 5× the median
    norm away are left out (a wrong localization is not label noise)."""
    r = np.asarray(offsets, float).reshape(-1, 3)
    g = np.asarray([str(x) for x in groups])
    if len(r) < 4:
        return 0.0
    norms = np.linalg.norm(r, axis=1)
    ok = norms <= 5.0 * max(float(np.median(norms)), 1e-12)
    r, g = r[ok], g[ok]
    labels, inverse, sizes = np.unique(g, return_inverse=True, return_counts=True)
    n, k = len(r), len(labels)
    if k < 2 or int(np.sum(sizes >= 2)) < 2 or n - k < 2:
        return 0.0
    means = np.zeros((k, 3))
    np.add.at(means, inverse, r)
    means /= sizes[:, None]
    grand = r.mean(axis=0)
    msw = float(np.sum((r - means[inverse]) ** 2)) / (n - k)
    msb = float(np.sum(sizes * np.sum((means - grand) ** 2, axis=1))) / (k - 1)
    n0 = (n - float(np.sum(sizes**2)) / n) / (k - 1)
    return max(0.0, (msb - msw) / n0) if n0 > 0 else 0.0


@dataclass(frozen=True)
class UncertaintyCalibration:
    """Per-family scales of the raw radius, and where each came from.

    Attributes
    ----------
    scales:
        ``(key, scale)`` pairs; a key is a family (``"fused/fused:pnp"``) or a method
        (``"fused"``, the pooled scale of its families).
    counts:
        ``(key, n)``: scores behind each key (a family's own, before pooling).
    coverage:
        The target share.
    samples:
        References localized for it.
    label_noise_m:
        The labels' noise taken out of the scores (RMS 3D norm, metres).
    """

    scales: tuple[tuple[str, float], ...]
    counts: tuple[tuple[str, int], ...]
    coverage: float = COVERAGE
    samples: int = 0
    label_noise_m: float = 0.0

    def to_bytes(self) -> bytes:
        return json.dumps({"version": _FORMAT, "scales": list(self.scales), "counts": list(self.counts),
                           "coverage": self.coverage, "samples": self.samples,
                           "label_noise_m": self.label_noise_m}).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> UncertaintyCalibration | None:
        """The stored calibration, or ``None`` if unreadable (another version's format)."""
        try:
            d = json.loads(data.decode())
            if d.get("version") != _FORMAT:
                return None
            scales = tuple((str(k), float(v)) for k, v in d["scales"])
            counts = tuple((str(k), int(v)) for k, v in d["counts"])
            return cls(scales, counts, float(d["coverage"]), int(d["samples"]), float(d["label_noise_m"]))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            return None


def _valid(s: Sample) -> bool:
    return math.isfinite(s.error_m) and math.isfinite(s.raw_m) and s.raw_m > 0


def calibrate(samples: Sequence[Sample], coverage: float = COVERAGE, min_samples: int = MIN_SAMPLES,
              references: int = 0, pool_up_to: float = POOL_UP_TO) -> UncertaintyCalibration:
    """Conformal scales per family (shrunk toward its method) and pooled per method, from the
    leave-one-out ``samples`` of ``references`` localized references."""
    valid = [s for s in samples if _valid(s)]
    by_method: dict[str, list[Sample]] = {}
    for s in valid:
        by_method.setdefault(s.method, []).append(s)
    scales, counts = [], []
    for method in sorted(by_method):
        scores = [s.score for s in by_method[method]]
        pooled = conformal_quantile(scores, coverage) if len(scores) >= min_samples else None
        if pooled is None:
            continue
        scales.append((method, pooled))
        counts.append((method, len(scores)))
        fams = sorted({s.method_used for s in by_method[method]})
        for used in fams:
            own = [s.method_used == used for s in by_method[method]]
            n_own, n_other = sum(own), len(own) - sum(own)
            w_other = min(1.0, max(0.0, pool_up_to - n_own) / n_other) if n_other else 0.0
            q = conformal_quantile(scores, coverage, [1.0 if o else w_other for o in own])
            if q is not None:
                scales.append((family(method, used), q))
                counts.append((family(method, used), n_own))
    noise = [s.noise_m2 for s in valid if s.noise_m2 > 0]
    rms = math.sqrt(float(np.mean(noise))) if noise else 0.0
    return UncertaintyCalibration(tuple(scales), tuple(counts), coverage, references, rms)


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
