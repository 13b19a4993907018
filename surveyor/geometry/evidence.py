"""The evidence the position methods share, their settings and their result type.

:class:`PairEvidence` (one retrieved reference and the query's relative pose to it),
:class:`SolverParams`, :class:`MethodResult`, and the small helpers every method uses
(:func:`average_rotation`, :func:`centroid_result`, :func:`method_result`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.lines import WorldLine, line_from_pose, point_line_distances
from surveyor.geometry.relpose import RelativePose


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
        ``fused``: pairs with fewer essential-matrix inliers are not trusted.
    max_prior_deg:
        ``fused``: a pair whose implied query attitude differs from the phone's by more than this
        (degrees) has a wrong relative rotation and is dropped.
    max_line_sigmas:
        ``fused``: a line whose residual at the solution exceeds this many of its own standard
        deviations (or that has the query behind its reference) is dropped.
    label_sigma_deg:
        Attitude uncertainty of a reference label (degrees), added to each pose's own direction
        uncertainty when weighting lines.
    pnp_min_inliers:
        ``fused``: minimum PnP inliers for a metric 6-DoF estimate to count.
    pnp_line_agreement:
        ``fused``: the PnP position is taken when the trusted lines pass it within this median
        number of their own standard deviations.
    paper_poses:
        Let the paper's methods (top1 … tds) use OpenCV's unrefined pair poses, as the paper's
        pipeline has them (the benchmark's Table 4 rows); by default they get the refined poses
        ``fused`` uses.
    uncertainty_scales:
        ``(family or method, scale)`` pairs of the survey's calibration
        (:mod:`surveyor.geometry.confidence`): ``uncertainty_m`` = scale × the raw radius of the
        result's evidence family; empty: the raw radius (uncalibrated).
    uncertainty_floor_m:
        ``uncertainty_m`` is never below this (metres).
    """

    threshold_m: float = 0.3
    min_inliers: int = 15
    max_prior_deg: float = 10.0
    max_line_sigmas: float = 4.0
    label_sigma_deg: float = 2.0
    pnp_min_inliers: int = 15
    pnp_line_agreement: float = 3.0
    paper_poses: bool = False
    uncertainty_scales: tuple[tuple[str, float], ...] = ()
    uncertainty_floor_m: float = 0.0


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
        3D radius (metres) meant to hold about nine errors in ten: the method's raw radius
        scaled by the survey's calibration (:func:`surveyor.geometry.methods.solve`); NaN only
        without a position.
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


def check_pairs(pairs: Sequence[PairEvidence]) -> None:
    if not pairs:
        raise UserInputError("no retrieved references to localize from")
    for p in pairs:
        if not (np.isfinite(p.C_w).all() and np.isfinite(p.R_wc).all()):
            raise UserInputError(f"reference {p.name!r} has a non-finite position or attitude")


def centroid(pairs: Sequence[PairEvidence]) -> np.ndarray:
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


def method_result(method, used_name, position, pairs, used, R_wc=None, raw=False, **kw) -> MethodResult:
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


def centroid_result(pairs, params, method="centroid", note=""):
    raw = params.paper_poses and method != "fused"
    return method_result(
        method, "centroid", centroid(pairs), pairs, np.ones(len(pairs), bool), raw=raw, note=note
    )


def usable_mask(pairs):
    return np.array([p.pose.usable for p in pairs], bool)
