"""Position methods: from a query's pair poses with its retrieved references to a position.

Every method takes the same evidence, the list of :class:`PairEvidence` (one per retrieved
reference, in retrieval order), so pose work is shared and only the solve differs.

==========  =====================================================================================
method      what it does
==========  =====================================================================================
top1        position of the best retrieved reference (paper Table 4, "image retrieval")
centroid    centroid of the retrieved positions (paper §3.2.4)
dis         2D: pairwise intersections of the floor-projected lines, the one with the least summed
            distance to the other lines (refs [32, 33])
ndis        as ``dis``, the distances weighted by the lines' correct-match counts (ref [34])
rlm         3D point of least squared distance to the lines, SVD (paper Eq. 24–42)
tds         ``rlm``, or ``centroid`` when the two are more than ``threshold_m`` apart (§3.2.4)
ours        metric structure between the references + PnP (6-DoF), else robust scale-free lines
            (gated by inliers, pose conditioning, the query's phone attitude and ``s > 0``,
            regularised along badly conditioned directions), else the centroid
==========  =====================================================================================

The paper's methods use every pair that produced an essential matrix, as the paper does; ``ours``
uses only the pairs it can trust.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.attitude import rotation_angle_between
from surveyor.geometry.lines import (
    WorldLine,
    floor_distances,
    floor_intersection,
    least_squares_point,
    line_from_pose,
    line_parameters,
    point_line_distances,
)
from surveyor.geometry.relpose import PnPPose, RelativePose

METHODS: tuple[str, ...] = ("top1", "centroid", "dis", "ndis", "rlm", "tds", "ours")
DEFAULT_METHOD = "ours"


@dataclass
class PairEvidence:
    """One retrieved reference and the query's relative pose to it.

    Attributes
    ----------
    ref_id, name:
        The reference's identifier and display name.
    C_w, R_wc:
        ``(3,)`` labelled centre (metres) and ``(3, 3)`` labelled attitude of the reference.
    pose:
        :class:`~surveyor.geometry.relpose.RelativePose` of the query w.r.t. this reference.
    score:
        Retrieval score (higher is better).
    """

    ref_id: object
    name: str
    C_w: np.ndarray
    R_wc: np.ndarray
    pose: RelativePose
    score: float = 0.0

    def line(self, weight: float = 1.0, raw: bool = False) -> WorldLine:
        """The pair's world line (``raw``: from the unrefined pose, as the paper has it)."""
        return line_from_pose(self.C_w, self.R_wc, self.pose, weight, raw)

    def query_rotation(self, raw: bool = False) -> np.ndarray:
        """The query ``R_wc`` this pair implies (``R_wc_ref @ R.T``)."""
        return self.R_wc @ self.pose.rotation(raw).T


@dataclass(frozen=True)
class SolverParams:
    """Settings of the position methods.

    Attributes
    ----------
    threshold_m:
        ``tds`` switch distance (the paper's τ = 0.3 m).
    min_inliers:
        ``ours``: pairs with fewer essential-matrix inliers are not trusted.
    max_prior_deg:
        ``ours``: a pair whose implied query attitude differs from the phone's by more than this
        (degrees) has a wrong relative rotation and is dropped.
    min_condition:
        ``ours``: below this smallest eigenvalue of the mean line projector (dimensionless,
        ``sin²θ/2`` for two lines at angle ``θ``) the weak direction is regularised toward the
        references' centroid.
    max_angular_residual_deg:
        ``ours``: with three or more lines, a line missing the solution by more than this angle
        (seen from its reference) is dropped.
    label_sigma_deg:
        Attitude uncertainty of a reference label (degrees), added to each pose's own direction
        uncertainty when weighting lines.
    pnp_min_inliers:
        ``ours``: minimum PnP inliers for a metric 6-DoF estimate to count.
    paper_poses:
        Let the paper's methods (top1 … tds) use OpenCV's unrefined pair poses, as the paper's
        pipeline has them (the benchmark's Table 4 rows); by default they get the refined poses
        ``ours`` uses.
    """

    threshold_m: float = 0.3
    min_inliers: int = 15
    max_prior_deg: float = 10.0
    min_condition: float = 0.03
    max_angular_residual_deg: float = 10.0
    label_sigma_deg: float = 2.0
    pnp_min_inliers: int = 15
    paper_poses: bool = False


@dataclass
class MethodResult:
    """Outcome of one method on one query.

    Attributes
    ----------
    method, method_used:
        The method asked for and what actually produced ``position`` (e.g. ``tds`` → ``rlm``).
    position:
        ``(3,)`` world position (metres), or ``None`` when the query could not be localized.
    R_wc:
        ``(3, 3)`` estimated query attitude (rotation average of the pairs used, or PnP), or ``None``.
    residuals_m:
        ``(k,)`` distance of ``position`` to each pair's line (NaN where a pair has no pose).
    used:
        ``(k,)`` whether each pair contributed.
    inliers:
        ``(k,)`` essential-matrix inliers of each pair.
    quality:
        In [0, 1]: 1 for a well-conditioned, consistent solution.
    uncertainty_m:
        Rough 1-σ position uncertainty (metres), NaN when unknown.
    note:
        How the result came about (fallbacks, rank deficiency).
    error:
        Why ``position`` is ``None``.
    solve_ms:
        Time spent in the solve.
    """

    method: str
    method_used: str
    position: np.ndarray | None
    R_wc: np.ndarray | None
    residuals_m: np.ndarray
    used: np.ndarray
    inliers: np.ndarray
    quality: float = 0.0
    uncertainty_m: float = float("nan")
    note: str = ""
    error: str | None = None
    solve_ms: float = 0.0
    extra: dict = field(default_factory=dict)


def average_rotation(rotations: Sequence[np.ndarray], weights: Sequence[float] | None = None) -> np.ndarray:
    """Weighted chordal L2 mean of rotations (projection of the weighted sum onto SO(3))."""
    if len(rotations) == 0:
        raise ValueError("no rotations to average")
    w = np.ones(len(rotations)) if weights is None else np.asarray(weights, float)
    M = np.einsum("i,ijk->jk", w, np.asarray(rotations, float))
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _check_pairs(pairs: Sequence[PairEvidence]) -> None:
    if not pairs:
        raise UserInputError("no retrieved references to localize from")
    for p in pairs:
        if not (np.isfinite(p.C_w).all() and np.isfinite(p.R_wc).all()):
            raise UserInputError(f"reference {p.name!r} has a non-finite position or attitude")


def _centroid(pairs: Sequence[PairEvidence]) -> np.ndarray:
    return np.mean([p.C_w for p in pairs], axis=0)


def _pose_rotation(pairs: Sequence[PairEvidence], mask: np.ndarray, raw: bool = False) -> np.ndarray | None:
    chosen = [p for p, m in zip(pairs, mask, strict=True) if m and p.pose.usable]
    if not chosen:
        return None
    return average_rotation([p.query_rotation(raw) for p in chosen], [max(p.pose.inliers, 1) for p in chosen])


def _residuals(position: np.ndarray | None, pairs: Sequence[PairEvidence], raw: bool = False) -> np.ndarray:
    out = np.full(len(pairs), np.nan)
    if position is None:
        return out
    for i, p in enumerate(pairs):
        if p.pose.usable:
            out[i] = point_line_distances(position, [p.line(raw=raw)])[0]
    return out


def _result(method, used_name, position, pairs, used, R_wc=None, raw=False, **kw) -> MethodResult:
    used = np.asarray(used, bool)
    if R_wc is None:
        R_wc = _pose_rotation(pairs, used, raw)
    return MethodResult(
        method=method,
        method_used=used_name,
        position=None if position is None else np.asarray(position, float),
        R_wc=R_wc,
        residuals_m=_residuals(position, pairs, raw),
        used=used,
        inliers=np.array([p.pose.inliers for p in pairs], int),
        **kw,
    )


# ------------------------------------------------------------------ the paper's methods


def _top1(pairs, params, method="top1"):
    used = np.zeros(len(pairs), bool)
    used[0] = True
    return _result(
        method,
        "top1",
        pairs[0].C_w,
        pairs,
        used,
        R_wc=pairs[0].query_rotation(params.paper_poses) if pairs[0].pose.usable else None,
        raw=params.paper_poses,
        quality=0.0,
    )


def _centroid_result(pairs, params, method="centroid", note=""):
    raw = params.paper_poses and method != "ours"
    return _result(method, "centroid", _centroid(pairs), pairs, np.ones(len(pairs), bool), raw=raw, note=note)


def _usable(pairs):
    return np.array([p.pose.usable for p in pairs], bool)


def _rlm(pairs, params, method="rlm"):
    mask = _usable(pairs)
    if not mask.any():
        return _centroid_result(pairs, params, method, note="no pair pose: centroid")
    lines = [p.line(raw=params.paper_poses) for p, m in zip(pairs, mask, strict=True) if m]
    sol = least_squares_point(lines)
    return _result(
        method, "rlm", sol.point, pairs, mask, raw=params.paper_poses, note=sol.note, extra={"rank": sol.rank}
    )


def _tds(pairs, params, method="tds"):
    rlm = _rlm(pairs, params, method)
    centroid = _centroid(pairs)
    if rlm.method_used != "rlm" or np.linalg.norm(rlm.position - centroid) > params.threshold_m:
        return _centroid_result(
            pairs, params, method, note=f"rlm farther than {params.threshold_m} m from centroid"
        )
    return rlm


def _dis(pairs, params, method="dis", weighted=False):
    mask = _usable(pairs)
    idx = np.flatnonzero(mask)
    lines = [pairs[i].line(raw=params.paper_poses) for i in idx]
    weights = np.array([max(pairs[i].pose.inliers, 1) for i in idx], float) if weighted else np.ones(len(idx))
    best, best_cost = None, math.inf
    for a in range(len(lines)):
        for b in range(a + 1, len(lines)):
            xy = floor_intersection(lines[a], lines[b])
            if xy is None:
                continue
            others = [m for m in range(len(lines)) if m not in (a, b)]
            cost = (
                float(np.sum(weights[others] * floor_distances(xy, [lines[m] for m in others])))
                if others
                else 0.0
            )
            if cost < best_cost:
                best, best_cost = xy, cost
    if best is None:
        return _centroid_result(pairs, params, method, note="no intersecting floor lines: centroid")
    z = float(np.mean([p.C_w[2] for p in pairs]))
    return _result(
        method,
        "ndis" if weighted else "dis",
        np.array([best[0], best[1], z]),
        pairs,
        mask,
        raw=params.paper_poses,
    )


def _ndis(pairs, params, method="ndis"):
    return _dis(pairs, params, method, weighted=True)


# ------------------------------------------------------------------ ours


def _trusted(pairs: Sequence[PairEvidence], prior_R_wc, params: SolverParams) -> tuple[np.ndarray, list[str]]:
    """Which pairs ``ours`` trusts, and why the others were dropped."""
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


def robust_line_point(
    lines: list[WorldLine], anchor: np.ndarray, params: SolverParams
) -> tuple[np.ndarray, np.ndarray, float, str]:
    """Weighted least-squares point of lines with sign, outlier and conditioning safeguards.

    Scale-free throughout: lines are tested by angles, conditioning by a dimensionless eigenvalue.

    Returns ``(point, kept mask, smallest eigenvalue, note)``.
    """
    kept = np.ones(len(lines), bool)
    notes = []
    while True:
        active = [ln for ln, k in zip(lines, kept, strict=True) if k]
        w = np.array([ln.weight for ln in active])
        w = w / w.sum()
        P = np.array([np.eye(3) - np.outer(ln.direction, ln.direction) for ln in active])
        A = np.einsum("i,ijk->jk", w, P)
        b = np.einsum("i,ijk,ik->j", w, P, np.array([ln.origin for ln in active]))
        evals, evecs = np.linalg.eigh(A)
        # Regularise only the badly conditioned directions toward the anchor (the centroid): along
        # them the lines say nothing, so the references' centroid is the best guess there.
        reg = np.zeros((3, 3))
        for lam, v in zip(evals, evecs.T, strict=True):
            if lam < params.min_condition:
                reg += (params.min_condition - lam) * np.outer(v, v)
        point = np.linalg.solve(A + reg, b + reg @ anchor)
        s = line_parameters(point, active)
        dist = point_line_distances(point, active)
        angular = np.degrees(np.arctan2(dist, np.maximum(s, 1e-9)))
        angular[s <= 0] = 180.0  # behind the reference: the query must lie in front (s > 0)
        worst = int(np.argmax(angular))
        n_active = len(active)
        if (n_active > 2 and angular[worst] > params.max_angular_residual_deg) or (
            n_active == 2 and s[worst] <= 0
        ):
            kept[np.flatnonzero(kept)[worst]] = False
            notes.append("dropped a line" + (" behind its reference" if s[worst] <= 0 else " off the others"))
            if kept.sum() < 2:
                break
            continue
        return point, kept, float(evals[0]), "; ".join(notes)
    # One trusted line left: the point on its forward ray nearest the anchor.
    ln = lines[int(np.flatnonzero(kept)[0])]
    s = max(float(line_parameters(anchor, [ln])[0]), 0.0)
    notes.append("one line: nearest point to the centroid on its ray")
    return ln.origin + s * ln.direction, kept, 0.0, "; ".join(notes)


def _fuse_pnp(
    estimates: list[PnPPose], pairs, prior_R_wc, params
) -> tuple[np.ndarray, np.ndarray, list] | None:
    good = []
    spread = max((np.linalg.norm(a.C_w - b.C_w) for a in pairs for b in pairs), default=0.0)
    centroid = _centroid(pairs)
    for e in estimates:
        if e.inliers < params.pnp_min_inliers:
            continue
        if (
            prior_R_wc is not None
            and math.degrees(rotation_angle_between(e.R_wc, prior_R_wc)) > params.max_prior_deg
        ):
            continue
        # Scale-free sanity: a query seeing the same scene as its references is within a few
        # reference spreads of them.
        if spread > 0 and np.linalg.norm(e.C_w - centroid) > 3.0 * spread:
            continue
        good.append(e)
    if not good:
        return None
    C = np.array([e.C_w for e in good])
    w = np.array([e.inliers for e in good], float)
    # Weighted medoid, then the weighted mean of the estimates near it.
    cost = [(w * np.linalg.norm(C - c, axis=1)).sum() for c in C]
    medoid = C[int(np.argmin(cost))]
    near = np.linalg.norm(C - medoid, axis=1) <= max(0.15 * spread, 1e-9)
    position = (w[near, None] * C[near]).sum(0) / w[near].sum()
    R = average_rotation([e.R_wc for e, n in zip(good, near, strict=True) if n], w[near])
    return position, R, [e for e, n in zip(good, near, strict=True) if n]


def _ours(pairs, params, prior_R_wc=None, pnp=None, method="ours"):
    keep, why = _trusted(pairs, prior_R_wc, params)
    centroid = _centroid(pairs)
    note = "; ".join(why)
    if pnp:
        fused = _fuse_pnp(pnp, pairs, prior_R_wc, params)
        if fused is not None:
            position, R, used_est = fused
            ids = {e.ref_a for e in used_est} | {e.ref_b for e in used_est}
            used = np.array([p.ref_id in ids for p in pairs], bool)
            spread = np.std([e.C_w for e in used_est], axis=0).sum() if len(used_est) > 1 else float("nan")
            return _result(
                method,
                "ours:pnp",
                position,
                pairs,
                used,
                R_wc=R,
                quality=1.0,
                uncertainty_m=float(spread),
                note=note,
                extra={"pnp_inliers": [e.inliers for e in used_est]},
            )
    if keep.sum() >= 2:
        idx = np.flatnonzero(keep)
        sigma = np.radians(
            [math.hypot(pairs[i].pose.direction_sigma_deg, params.label_sigma_deg) for i in idx]
        )
        lines = [pairs[i].line(1.0 / s**2) for i, s in zip(idx, sigma, strict=True)]
        point, kept, lam, line_note = robust_line_point(lines, centroid, params)
        used = np.zeros(len(pairs), bool)
        used[idx[kept]] = True
        active = [ln for ln, k in zip(lines, kept, strict=True) if k]
        rms = float(np.sqrt(np.mean(point_line_distances(point, active) ** 2)))
        quality = min(1.0, lam / params.min_condition) * min(1.0, kept.sum() / 3.0)
        return _result(
            method,
            "ours:lines",
            point,
            pairs,
            used,
            quality=quality,
            uncertainty_m=rms / math.sqrt(max(lam, 1e-6)) if kept.sum() > 2 else float("nan"),
            note="; ".join(n for n in (note, line_note) if n),
        )
    if keep.sum() == 1:
        i = int(np.flatnonzero(keep)[0])
        point, _, _, line_note = robust_line_point([pairs[i].line()], centroid, params)
        return _result(
            method,
            "ours:ray",
            point,
            pairs,
            keep,
            quality=0.2,
            note="; ".join(n for n in (note, line_note) if n),
        )
    return _centroid_result(
        pairs, params, method, note="no trusted pair: centroid" + (f" ({note})" if note else "")
    )


_SOLVERS = {
    "top1": _top1,
    "centroid": _centroid_result,
    "dis": _dis,
    "ndis": _ndis,
    "rlm": _rlm,
    "tds": _tds,
}


def solve(
    method: str,
    pairs: Sequence[PairEvidence],
    prior_R_wc: np.ndarray | None = None,
    params: SolverParams | None = None,
    pnp: list[PnPPose] | None = None,
) -> MethodResult:
    """Position of a query from its pair evidence with one method.

    Parameters
    ----------
    method:
        One of :data:`METHODS`.
    pairs:
        Pair evidence in retrieval order (best first); at least one.
    prior_R_wc:
        The query's own attitude from its phone (``ours`` uses it to reject bad pair rotations);
        ignored if not finite.
    params:
        :class:`SolverParams`.
    pnp:
        Metric 6-DoF query poses from reference-pair structures (``ours`` only).
    """
    params = params or SolverParams()
    if method not in METHODS:
        raise UserInputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    _check_pairs(pairs)
    if prior_R_wc is not None and not np.isfinite(prior_R_wc).all():
        prior_R_wc = None
    start = time.perf_counter()
    if method == "ours":
        result = _ours(pairs, params, prior_R_wc, pnp)
    else:
        result = _SOLVERS[method](pairs, params, method=method)
    result.solve_ms = 1000.0 * (time.perf_counter() - start)
    return result


def solve_all(
    pairs: Sequence[PairEvidence],
    prior_R_wc: np.ndarray | None = None,
    params: SolverParams | None = None,
    pnp: list[PnPPose] | None = None,
    methods: Sequence[str] = METHODS,
) -> dict[str, MethodResult]:
    """:func:`solve` for several methods on the same evidence."""
    return {m: solve(m, pairs, prior_R_wc, params, pnp) for m in methods}
