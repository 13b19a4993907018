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
fused       metric structure between the references + PnP (6-DoF), else robust scale-free lines
            (gated by inliers, pose conditioning, the query's phone attitude and ``s > 0``,
            regularised along badly conditioned directions), else the centroid
==========  =====================================================================================

The paper's methods use every pair that produced an essential matrix, as the paper does; ``fused``
uses only the pairs it can trust.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.confidence import calibrated_radius, scale_for
from surveyor.geometry.evidence import (
    MethodResult,
    PairEvidence,
    SolverParams,
    average_rotation,
    centroid,
    centroid_result,
    check_pairs,
    method_result,
    usable_mask,
)
from surveyor.geometry.fusion import fused
from surveyor.geometry.lines import floor_distances, floor_intersection, least_squares_point
from surveyor.geometry.structure import PnPPose

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "METHOD_ALIASES",
    "MethodResult",
    "PairEvidence",
    "SolverParams",
    "average_rotation",
    "canonical_method",
    "solve",
    "solve_all",
]

METHODS: tuple[str, ...] = ("top1", "centroid", "dis", "ndis", "rlm", "tds", "fused")
DEFAULT_METHOD = "fused"
#: Older names still accepted for a method: ``ours`` was ``fused``'s name until 2026-12-17, and
#: project files written before then store it in their solver settings.
METHOD_ALIASES: dict[str, str] = {"ours": "fused"}


def canonical_method(name: str) -> str:
    """The :data:`METHODS` key of ``name`` (a key or an older name such as ``"ours"``).

    Raises
    ------
    UserInputError
        Neither a method nor an alias.
    """
    key = METHOD_ALIASES.get(name, name)
    if key not in METHODS:
        choices = ", ".join((*METHODS, *METHOD_ALIASES))
        raise UserInputError(f"unknown method {name!r}; choose one of {choices}")
    return key


# ------------------------------------------------------------------ the paper's methods


def _top1(pairs, params, method="top1"):
    used = np.zeros(len(pairs), bool)
    used[0] = True
    return method_result(
        method,
        "top1",
        pairs[0].C_w,
        pairs,
        used,
        R_wc=pairs[0].query_rotation(params.paper_poses) if pairs[0].pose.usable else None,
        raw=params.paper_poses,
        quality=0.0,
    )


def _rlm(pairs, params, method="rlm"):
    mask = usable_mask(pairs)
    if not mask.any():
        return centroid_result(pairs, params, method, note="no pair pose: centroid")
    lines = [p.line(raw=params.paper_poses) for p, m in zip(pairs, mask, strict=True) if m]
    sol = least_squares_point(lines)
    return method_result(
        method, "rlm", sol.point, pairs, mask, raw=params.paper_poses, note=sol.note, extra={"rank": sol.rank}
    )


def _tds(pairs, params, method="tds"):
    rlm = _rlm(pairs, params, method)
    middle = centroid(pairs)
    if rlm.method_used != "rlm" or np.linalg.norm(rlm.position - middle) > params.threshold_m:
        return centroid_result(
            pairs, params, method, note=f"rlm farther than {params.threshold_m} m from centroid"
        )
    return rlm


def _dis(pairs, params, method="dis", weighted=False):
    mask = usable_mask(pairs)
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
        return centroid_result(pairs, params, method, note="no intersecting floor lines: centroid")
    z = float(np.mean([p.C_w[2] for p in pairs]))
    return method_result(
        method,
        "ndis" if weighted else "dis",
        np.array([best[0], best[1], z]),
        pairs,
        mask,
        raw=params.paper_poses,
    )


def _ndis(pairs, params, method="ndis"):
    return _dis(pairs, params, method, weighted=True)


def spread_radius(pairs: Sequence[PairEvidence]) -> float:
    """Raw radius of the paper's methods: the retrieved references' spread (largest distance from
    their centroid, at least 1 mm); their errors scale with it, the calibration sets the factor."""
    middle = centroid(pairs)
    return max(float(np.max(np.linalg.norm([p.C_w - middle for p in pairs], axis=1))), 1e-3)


_SOLVERS = {
    "top1": _top1,
    "centroid": centroid_result,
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
        The query's own attitude from its phone (``fused`` uses it to reject bad pair rotations);
        ignored if not finite.
    params:
        :class:`SolverParams`.
    pnp:
        Metric 6-DoF query poses from reference-pair structures (``fused`` only).
    """
    params = params or SolverParams()
    method = canonical_method(method)
    check_pairs(pairs)
    if prior_R_wc is not None and not np.isfinite(prior_R_wc).all():
        prior_R_wc = None
    start = time.perf_counter()
    if method == "fused":
        result = fused(pairs, params, prior_R_wc, pnp)
    else:
        result = _SOLVERS[method](pairs, params, method=method)
    if result.position is not None:
        raw = result.uncertainty_m if math.isfinite(result.uncertainty_m) else spread_radius(pairs)
        result.uncertainty_m = calibrated_radius(
            raw, method, result.method_used, params.uncertainty_scales, params.uncertainty_floor_m
        )
        _, source = scale_for(params.uncertainty_scales, method, result.method_used)
        if params.uncertainty_scales and source == "uncalibrated":
            # The survey's calibration never saw this evidence: say the radius is the raw one.
            result.note = "; ".join(n for n in (result.note, "uncertainty_m uncalibrated (raw radius)") if n)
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
