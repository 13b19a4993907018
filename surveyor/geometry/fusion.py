"""``fused`` (called ``ours`` until 2026-12-17): metric PnP, weighted lines or the centroid, by evidence.

1. Trust a pair only with enough inliers and (given the query phone's attitude) a relative rotation
   that agrees with it (:func:`trusted_pairs`).
2. Lines of the trusted pairs: each line's perpendicular uncertainty grows with the distance along
   it (``s · σ``, σ the pair's angular uncertainty), plus a weak prior on the references'
   centroid (σ = their spread) for the directions the lines leave open (a sequential database's
   nearly parallel rays). Solved by iteratively reweighted least squares; a line whose residual
   is many σ off, or that has the query behind its reference, is dropped
   (:func:`metric_line_point`). The inverse normal matrix is the position covariance.
3. PnP against the metric structure of reference pairs (:func:`fuse_pnp`) is taken unless it
   rests on a single estimate that two or more lines agreeing among themselves contradict
   (median normalised residual of the lines at the PnP position large: :func:`_lines_contradict`).
   Resting on two or more structures that agree, it is taken before any line is looked at
   (:func:`conclusive_pnp`): the pipeline then skips the pair poses altogether.
4. Without such a PnP pose: PnP estimates below ``pnp_min_inliers`` (down to
   :func:`~surveyor.geometry.structure.pnp_pose`'s floor) when corroborated and not contradicted
   (:func:`_corroborated_weak_pnp`), taken where the lines leave a direction to the weak centroid
   prior (:attr:`LineFix.unresolved`: one ray, or a walk's nearly parallel rays, whose position
   along the walk only the prior held) or are less precise than it; else, with one line left,
   the posed pairs below ``min_inliers`` beside it at a quarter of the weight
   (:func:`_with_soft_lines`).
5. Otherwise the centroid, labelled ``centroid`` in ``method_used``.

``uncertainty_m`` here is the *raw* 3D radius of the evidence: from the line covariance, the
first-order σ and the spread of the PnP estimates, or the references' spread for the centroid.
:func:`surveyor.geometry.methods.solve` scales it by the survey's calibration
(:mod:`surveyor.geometry.confidence`, ``SolverParams.uncertainty_scales``) so that its target
share of the errors (:data:`~surveyor.geometry.confidence.COVERAGE`) falls below it; without a
calibration the raw radius is reported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeGuard

import numpy as np

from surveyor.geometry.attitude import rotation_angle_between
from surveyor.geometry.evidence import (
    MethodResult,
    PairEvidence,
    SolverParams,
    average_rotation,
    centroid,
    centroid_result,
    method_result,
)
from surveyor.geometry.structure import PnPPose

#: A fused PnP pose: position, rotation and the estimates it rests on (:func:`fuse_pnp`).
PnPFix = tuple[np.ndarray, np.ndarray, list[PnPPose]]
#: Raw radius = this × the 1-σ radius: the 3D error of an isotropic Gaussian is below
#: 2.5 σ_r (σ_r = √trace Σ) with probability ≈ 0.95 and below 1.3 σ_r with ≈ 0.8. Real pose
#: errors have heavier tails, by a survey-dependent amount: the calibration's scale corrects it.
UNCERTAINTY_FACTOR = 2.0
#: PnP's first-order σ covers the query's reprojection noise only; the triangulated points it
#: rests on carry about as much again from each of the two references' images.
PNP_STRUCTURE_FACTOR = math.sqrt(3.0)
#: The centroid fallback's ``uncertainty_m`` in units of the references' spread (largest distance
#: from their centroid): a query no pair located lies near them, not necessarily among them.
CENTROID_UNCERTAINTY = 4.0
#: The lines leave a direction open when the weak centroid prior carries more than this share
#: of the information along it (the prior's weight over the total: more than the lines' own).
PRIOR_DOMINATES = 0.5


def trusted_pairs(
    pairs: Sequence[PairEvidence], prior_R_wc, params: SolverParams
) -> tuple[np.ndarray, list[str]]:
    """Which pairs ``fused`` trusts, and why the others were dropped."""
    keep = np.zeros(len(pairs), bool)
    why = []
    for i, p in enumerate(pairs):
        pose = p.pose
        if not pose.usable:
            why.append(f"{p.name}: {pose.reason}")
        elif pose.inliers < params.min_inliers:
            why.append(f"{p.name}: {pose.inliers} inliers")
        elif (
            prior_R_wc is not None
            and math.degrees(rotation_angle_between(p.query_rotation(), prior_R_wc)) > params.max_prior_deg
        ):
            why.append(f"{p.name}: rotation disagrees with the phone attitude")
        else:
            keep[i] = True
    return keep, why


@dataclass
class LineFix:
    """Result of :func:`metric_line_point`: the point, its covariance, the lines kept, a note."""

    point: np.ndarray
    covariance: np.ndarray
    kept: np.ndarray
    note: str
    variance_factor: float = 1.0
    #: Largest share of the information in any direction that came from the weak centroid
    #: prior rather than the lines (1 along a single ray, ≈ 0 where lines cross well).
    prior_share: float = 0.0

    @property
    def unresolved(self) -> bool:
        """The lines leave a direction to the centroid prior: it weighs more there than they do."""
        return self.prior_share > PRIOR_DOMINATES

    @property
    def sigma_m(self) -> float:
        """1-σ radius, √trace of the covariance (metres)."""
        return float(math.sqrt(max(np.trace(self.covariance), 0.0)))


def _solve_lines(origins, directions, sigmas, anchor, anchor_sigma):
    """IRLS: each line weighted by ``1 / (s σ)²`` at the current point, plus the anchor prior."""
    P = np.eye(3)[None] - directions[:, :, None] * directions[:, None, :]
    prior = np.eye(3) / anchor_sigma**2
    x = anchor
    floor = 0.05 * anchor_sigma  # a point at a reference must not get infinite weight
    for _ in range(8):
        s = np.maximum(np.einsum("ij,ij->i", x - origins, directions), floor)
        w = 1.0 / (s * sigmas) ** 2
        A = np.einsum("i,ijk->jk", w, P) + prior
        b = np.einsum("i,ijk,ik->j", w, P, origins) + prior @ anchor
        x_new = np.linalg.solve(A, b)
        done = np.linalg.norm(x_new - x) < 1e-6 * anchor_sigma
        x = x_new
        if done:
            break
    return x, np.linalg.inv(A)


def metric_line_point(
    origins: np.ndarray,
    directions: np.ndarray,
    sigmas_rad: np.ndarray,
    anchor: np.ndarray,
    anchor_sigma: float,
    max_sigmas: float = 4.0,
) -> LineFix:
    """Most probable point of lines with angular uncertainties, and a weak prior at ``anchor``.

    ``origins``, ``directions``: ``(n, 3)`` reference centres and unit directions towards the
    query; ``sigmas_rad``: ``(n,)`` angular 1-σ of each direction. A line whose perpendicular
    residual exceeds ``max_sigmas`` of its own σ at the solution (or that has the solution behind
    its reference) is dropped, worst first, while more than one line is left.
    """
    origins = np.asarray(origins, float).reshape(-1, 3)
    directions = np.asarray(directions, float).reshape(-1, 3)
    sigmas = np.asarray(sigmas_rad, float).reshape(-1)
    kept = np.ones(len(origins), bool)
    notes = []
    while True:
        idx = np.flatnonzero(kept)
        point, cov = _solve_lines(origins[idx], directions[idx], sigmas[idx], anchor, anchor_sigma)
        rel = point - origins[idx]
        s = np.einsum("ij,ij->i", rel, directions[idx])
        perp = np.linalg.norm(rel - s[:, None] * directions[idx], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            normalised = np.where(s > 0, perp / (np.maximum(s, 1e-12) * sigmas[idx]), np.inf)
        worst = int(np.argmax(normalised))
        if len(idx) > 1 and normalised[worst] > max_sigmas:
            kept[idx[worst]] = False
            notes.append("dropped a line" + (" behind its reference" if s[worst] <= 0 else " off the others"))
            continue
        # A-posteriori variance factor: lines that scatter more than their σ say (real poses
        # often do) widen the covariance by χ² / degrees of freedom (2 per line, 3 unknowns).
        dof = 2 * len(idx) - 3
        factor = max(1.0, float(np.sum(normalised**2)) / dof) if dof > 0 else 1.0
        share = float(np.max(np.linalg.eigvalsh(cov))) / anchor_sigma**2
        return LineFix(point, cov * factor, kept, "; ".join(notes), factor, min(share, 1.0))


def _line_sigmas(pairs: Sequence[PairEvidence], idx: np.ndarray, params: SolverParams) -> np.ndarray:
    own = np.array([pairs[i].pose.direction_sigma_deg for i in idx], float)
    own = np.where(np.isfinite(own), own, 0.0)
    return np.radians(np.hypot(own, params.label_sigma_deg))


def fuse_pnp(
    estimates: list[PnPPose], pairs, prior_R_wc, params, min_inliers: int | None = None
) -> PnPFix | None:
    """Weighted medoid of the plausible PnP estimates, then the mean of those near it.

    ``min_inliers`` (default ``params.pnp_min_inliers``) is the fewest PnP inliers an estimate
    needs to count.
    """
    good = []
    refs = np.array([p.C_w for p in pairs], float).reshape(-1, 3)
    gaps = refs[:, None] - refs[None]
    spread = float(np.sqrt((gaps * gaps).sum(-1)).max()) if len(refs) else 0.0  # largest pair distance
    middle = centroid(pairs)
    floor = params.pnp_min_inliers if min_inliers is None else min_inliers
    for e in estimates:
        if e.inliers < floor:
            continue
        if (
            prior_R_wc is not None
            and math.degrees(rotation_angle_between(e.R_wc, prior_R_wc)) > params.max_prior_deg
        ):
            continue
        # Scale-free sanity: a query seeing the same scene as its references is within a few
        # reference spreads of them.
        if spread > 0 and np.linalg.norm(e.C_w - middle) > 3.0 * spread:
            continue
        good.append(e)
    if not good:
        return None
    C = np.array([e.C_w for e in good])
    w = np.array([e.inliers for e in good], float)
    cost = [(w * np.linalg.norm(C - c, axis=1)).sum() for c in C]
    medoid = C[int(np.argmin(cost))]
    near = np.linalg.norm(C - medoid, axis=1) <= max(0.15 * spread, 1e-9)
    position = (w[near, None] * C[near]).sum(0) / w[near].sum()
    R = average_rotation([e.R_wc for e, n in zip(good, near, strict=True) if n], w[near])
    return position, R, [e for e, n in zip(good, near, strict=True) if n]


def conclusive_pnp(
    estimates: list[PnPPose] | None, pairs, prior_R_wc, params
) -> PnPFix | None:
    """:func:`fuse_pnp`'s fix when it rests on two or more reference-pair structures, which
    ``fused`` takes whatever the pair poses say (so they need not be estimated), else ``None``.

    It reads only the references' positions from ``pairs``, not their poses.
    """
    fix = fuse_pnp(estimates, pairs, prior_R_wc, params) if estimates else None
    return fix if _agreed(fix) else None


def _agreed(fix: PnPFix | None) -> TypeGuard[PnPFix]:
    """Whether a fused PnP fix rests on two or more reference-pair structures."""
    return fix is not None and len(fix[2]) > 1


#: A pair with a pose but fewer inliers than ``min_inliers`` counts, beside a single trusted
#: line, with its direction σ multiplied by this (a quarter of the weight).
SOFT_LINE_SIGMA_FACTOR = 2.0


def _with_soft_lines(pairs, params, keep, fix, idx, middle, spread):
    """Add the posed pairs below ``min_inliers`` to a single trusted line, with softer weight.

    The new fix and the indices of its lines into ``pairs``, or ``None`` (none to add, or the
    trusted line would not stay with at least one of them).
    """
    soft = np.array(
        [
            not k and p.pose.usable and p.pose.inliers < params.min_inliers
            for p, k in zip(pairs, keep, strict=True)
        ],
        bool,
    )
    if not soft.any():
        return None
    one = idx[fix.kept]
    both = np.concatenate([one, np.flatnonzero(soft)])
    origins, directions, sigmas = _line_arrays(pairs, both, params)
    sigmas[1:] *= SOFT_LINE_SIGMA_FACTOR
    new = metric_line_point(origins, directions, sigmas, middle, 2.0 * spread, params.max_line_sigmas)
    if not new.kept[0] or new.kept.sum() < 2:
        return None
    note = f"{int(new.kept.sum()) - 1} posed pair(s) below min_inliers at lower weight"
    new.note = "; ".join(n for n in (new.note, note) if n)
    return new, both


def _line_arrays(pairs, idx, params):
    origins = np.array([pairs[i].C_w for i in idx]).reshape(-1, 3)
    directions = np.array([pairs[i].line().direction for i in idx]).reshape(-1, 3)
    return origins, directions, _line_sigmas(pairs, idx, params)


def _contradicted(e: PnPPose, pairs, keep, params, fix, lines) -> bool:
    """Whether a weak PnP estimate is contradicted by line evidence that is itself consistent.

    Two kinds: the kept trusted lines, when there are two or more that agree among themselves
    (χ²/dof within ``pnp_line_agreement²``), pass it at a median of more than
    ``pnp_line_agreement`` of their σ; or its anchor's own pose, when confident (not flagged
    near-planar or degenerate), puts it off that ray or behind it. The anchor's essential matrix
    comes from the same query matches as the 2D–3D correspondences: a PnP pose at the anchor
    itself or off its ray is a chance fit of few points. (An untrusted anchor's ray counts at the
    softer σ of :data:`SOFT_LINE_SIGMA_FACTOR`.)
    """
    agree = params.pnp_line_agreement
    if _lines_contradict(e.C_w, fix, lines, params):
        return True
    for i, p in enumerate(pairs):
        if p.ref_id != e.ref_a or not (p.pose.usable and p.pose.success):
            continue
        sigma = _line_sigmas(pairs, np.array([i]), params) * (1.0 if keep[i] else SOFT_LINE_SIGMA_FACTOR)
        if float(_normalised_residuals(e.C_w, p.C_w[None], p.line().direction[None], sigma)[0]) > agree:
            return True
    return False


def _lines_contradict(point, fix, kept_lines, params) -> bool:
    """Whether two or more kept trusted lines (``kept_lines``: their origins, directions and σ)
    that agree among themselves (χ²/dof within ``pnp_line_agreement²``) pass ``point`` at a
    median of more than ``pnp_line_agreement`` of their σ."""
    agree = params.pnp_line_agreement
    if fix is None or fix.kept.sum() < 2 or fix.variance_factor > agree**2:
        return False
    return float(np.median(_normalised_residuals(point, *kept_lines))) > agree


def _corroborated_weak_pnp(pnp, pairs, prior_R_wc, params, keep, fix, kept_lines):
    """PnP estimates with fewer inliers than ``pnp_min_inliers``, taken only when corroborated.

    Used when the lines leave the position open in some direction (one ray, nearly parallel
    rays, or none): there it is otherwise pinned only by the weak centroid prior, while a metric
    pose, even from few inliers, fixes it. A weak estimate may be a chance fit, so estimates
    that consistent line evidence contradicts are set aside (:func:`_contradicted`) and the
    rest count only if independent evidence agrees: a second reference-pair structure giving
    the same position (the fused estimates' own agreement), or every kept trusted line passing
    it within ``pnp_line_agreement`` of its σ. ``kept_lines``: the origins, directions and σ of
    ``fix``'s kept lines.
    """
    admissible = [e for e in pnp if not _contradicted(e, pairs, keep, params, fix, kept_lines)]
    weak = fuse_pnp(admissible, pairs, prior_R_wc, params, min_inliers=0) if admissible else None
    if weak is None or len({(e.ref_a, e.ref_b) for e in weak[2]}) > 1:
        return weak
    residuals = _normalised_residuals(weak[0], *kept_lines)
    return weak if len(residuals) and float(np.max(residuals)) <= params.pnp_line_agreement else None


def _normalised_residuals(point, origins, directions, sigmas) -> np.ndarray:
    rel = point - origins
    s = np.einsum("ij,ij->i", rel, directions)
    perp = np.linalg.norm(rel - s[:, None] * directions, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > 0, perp / (np.maximum(s, 1e-12) * sigmas), np.inf)


def _pnp_sigma(used_est: list[PnPPose]) -> float:
    """1-σ radius (m) of the fused mean of PnP estimates: their scatter / √n, with each one's own
    first-order σ (× :data:`PNP_STRUCTURE_FACTOR` for the triangulated points' errors)."""
    n = len(used_est)
    scatter = (
        float(np.linalg.norm(np.std([e.C_w for e in used_est], axis=0))) / math.sqrt(n) if n > 1 else 0.0
    )
    return math.hypot(scatter, PNP_STRUCTURE_FACTOR * min(e.sigma_m for e in used_est))


def _pnp_result(pairs, pnp_fix, note, method, params) -> MethodResult:
    position, R, used_est = pnp_fix
    ids = {e.ref_a for e in used_est} | {e.ref_b for e in used_est}
    used = np.array([p.ref_id in ids for p in pairs], bool)
    n = len(used_est)
    sigma = _pnp_sigma(used_est)
    return method_result(
        method,
        "fused:pnp",
        position,
        pairs,
        used,
        R_wc=R,
        # Below pnp_min_inliers (a corroborated weak pose) the quality falls with the support.
        quality=(1.0 if n > 1 else 0.8) * min(1.0, max(e.inliers for e in used_est) / params.pnp_min_inliers),
        uncertainty_m=UNCERTAINTY_FACTOR * sigma,
        note=note,
        extra={"pnp_inliers": [e.inliers for e in used_est]},
    )


def fused(pairs, params, prior_R_wc=None, pnp=None, method="fused") -> MethodResult:
    """The ``fused`` method (see the module docstring)."""
    pnp_fix = fuse_pnp(pnp, pairs, prior_R_wc, params) if pnp else None
    if _agreed(pnp_fix):  # conclusive_pnp: what the pairs say could not change the answer
        note = f"PnP of {len(pnp_fix[2])} reference-pair structures that agree"
        return _pnp_result(pairs, pnp_fix, note, method, params)
    keep, why = trusted_pairs(pairs, prior_R_wc, params)
    middle = centroid(pairs)
    spread = max(float(np.max(np.linalg.norm([p.C_w - middle for p in pairs], axis=1))), 1e-3)
    note = "; ".join(why)
    fix, idx = None, np.flatnonzero(keep)
    origins, directions, sigmas = lines = _line_arrays(pairs, idx, params)
    if len(idx):
        fix = metric_line_point(origins, directions, sigmas, middle, 2.0 * spread, params.max_line_sigmas)
    n_lines = int(fix.kept.sum()) if fix is not None else 0
    kept_lines = tuple(a[fix.kept] for a in lines) if fix is not None else lines
    if pnp_fix is None and pnp:
        weak = _corroborated_weak_pnp(pnp, pairs, prior_R_wc, params, keep, fix, kept_lines)
        # Taken where the lines leave the position to the centroid prior, or are less precise.
        if weak is not None and (fix is None or fix.unresolved or _pnp_sigma(weak[2]) < fix.sigma_m):
            pnp_fix = weak
            most = max(e.inliers for e in weak[2])
            note = "; ".join(
                n for n in (note, f"PnP of {most} inliers (< pnp_min_inliers), corroborated") if n
            )
    if pnp_fix is None and n_lines == 1:
        soft = _with_soft_lines(pairs, params, keep, fix, idx, middle, spread)
        if soft is not None:
            fix, idx = soft
            n_lines = int(fix.kept.sum())
    if pnp_fix is not None:
        # PnP is refused only when one structure's pose is contradicted by lines that agree among
        # themselves: it is taken when the lines pass it, when several reference-pair structures
        # gave the same pose (here: corroborated weak ones; strong ones were taken above), when
        # the lines scatter beyond their own σ (then they cannot speak against it) or when there
        # are no two lines to check it with (the metric pose beats a ray or the centroid).
        if _agreed(pnp_fix) or not _lines_contradict(pnp_fix[0], fix, kept_lines, params):
            return _pnp_result(pairs, pnp_fix, note, method, params)
        note = "; ".join(n for n in (note, "PnP disagrees with the lines") if n)
    if fix is not None and n_lines >= 1:
        used = np.zeros(len(pairs), bool)
        used[idx[fix.kept]] = True
        name = "fused:lines" if n_lines >= 2 else "fused:ray"
        return method_result(
            method,
            name,
            fix.point,
            pairs,
            used,
            quality=min(1.0, n_lines / 3.0) * math.exp(-fix.sigma_m / spread),
            uncertainty_m=UNCERTAINTY_FACTOR * fix.sigma_m,
            note="; ".join(n for n in (note, fix.note) if n),
        )
    result = centroid_result(
        pairs, params, method, note="no trusted pair: centroid" + (f" ({note})" if note else "")
    )
    # Nothing located the query among the references: it may be anywhere near them.
    result.uncertainty_m = CENTROID_UNCERTAINTY * spread
    return result
