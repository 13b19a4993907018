"""Metric structure between two labelled references, and PnP of a query against it.

The labelled centres of two references fix the scale of their image-based relative pose, so the
points triangulated between them are metric; a query matched to one of them then gets a full
6-DoF pose by PnP (:func:`pnp_pose`) — what ``fused`` prefers when the lines agree with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from surveyor.geometry.camera import CameraModel
from surveyor.geometry.features import Features
from surveyor.geometry.relpose import PoseOptions, estimate_relative_pose, matched_points


@dataclass(frozen=True)
class PairStructure:
    """Metric 3D points triangulated between two references whose centres are known.

    Attributes
    ----------
    ref_a, ref_b:
        Identifiers of the two references (``a`` is the anchor frame).
    keypoint_index:
        ``(P,)`` keypoint indices in reference ``a``'s features.
    points_a:
        ``(P, 3)`` points in reference ``a``'s camera frame, metres.
    baseline_m:
        ``|C_b − C_a|`` from the labels, which fixes the scale.
    direction_error_deg:
        Angle between the essential-matrix baseline direction and the labelled one (in ``a``).
    """

    ref_a: object
    ref_b: object
    keypoint_index: np.ndarray
    points_a: np.ndarray
    baseline_m: float
    direction_error_deg: float


def reference_pair_structure(
    feats_a: Features,
    cam_a: CameraModel,
    C_a: np.ndarray,
    R_wc_a: np.ndarray,
    feats_b: Features,
    cam_b: CameraModel,
    C_b: np.ndarray,
    ref_a: object = 0,
    ref_b: object = 1,
    estimator: str = "ransac",
    seed: int = 0,
    max_direction_error_deg: float = 12.0,
    min_triangulation_deg: float = 1.0,
    max_reprojection_px: float = 1.5,
    matches: np.ndarray | None = None,
    points_a: np.ndarray | None = None,
    points_b: np.ndarray | None = None,
) -> PairStructure | None:
    """Triangulate metric structure between references ``a`` and ``b``.

    Their relative pose comes from the images (the labelled attitudes are too noisy, a few
    degrees, for triangulation); the labelled centres give the scale (``|C_b − C_a|``) and a
    sanity check: the image baseline direction must agree with the labelled one within
    ``max_direction_error_deg`` (a scale-free angle). Points are kept when in front of both
    cameras, reprojecting within ``max_reprojection_px`` and seen under at least
    ``min_triangulation_deg``. ``matches`` are optional precomputed ``(b index, a index)`` pairs;
    ``points_a``, ``points_b`` optional normalised coordinates of all keypoints of each image
    (:func:`normalized_points`). The estimator defaults to the caller's; the pipeline uses
    ``"usac"`` here (these poses are internal to ``fused``).

    Returns ``None`` when the pair gives no trustworthy structure.
    """
    baseline = float(np.linalg.norm(np.asarray(C_b, float) - np.asarray(C_a, float)))
    if not np.isfinite(baseline) or baseline < 1e-3:
        return None
    # Reference b plays the "query" role: x_b = R x_a + t.
    pose = estimate_relative_pose(
        feats_b,
        cam_b,
        feats_a,
        cam_a,
        PoseOptions(estimator=estimator, seed=seed, check_degeneracy=False),
        matches=matches,
        query_points=points_b,
        ref_points=points_a,
    )  # no degeneracy checks: judged below by the labelled baseline direction and per point
    if pose.R is None or pose.t is None or pose.inliers < 20:
        return None
    labelled = np.asarray(R_wc_a, float).T @ (np.asarray(C_b, float) - np.asarray(C_a, float)) / baseline
    err = float(np.degrees(np.arccos(np.clip(labelled @ pose.query_direction_ref(), -1.0, 1.0))))
    if err > max_direction_error_deg:
        return None
    m = pose.inlier_matches
    p_b = matched_points(feats_b, cam_b, m[:, 0], points_b)
    p_a = matched_points(feats_a, cam_a, m[:, 1], points_a)
    P_a = np.hstack([np.eye(3), np.zeros((3, 1))])
    P_b = np.hstack([pose.R, (pose.t * baseline).reshape(3, 1)])
    X = cv2.triangulatePoints(P_a, P_b, p_a.T, p_b.T)
    X = (X[:3] / X[3]).T
    X_b = X @ pose.R.T + pose.t * baseline
    with np.errstate(divide="ignore", invalid="ignore"):
        reproj_a = np.linalg.norm(X[:, :2] / X[:, 2:3] - p_a, axis=1)
        reproj_b = np.linalg.norm(X_b[:, :2] / X_b[:, 2:3] - p_b, axis=1)
        ray_b = X - (-pose.R.T @ pose.t * baseline)
        cos_tri = np.sum(X * ray_b, 1) / (np.linalg.norm(X, axis=1) * np.linalg.norm(ray_b, axis=1))
    focal = 0.5 * (cam_a.fx + cam_a.fy)
    good = (
        (X[:, 2] > 0)
        & (X_b[:, 2] > 0)
        & (np.maximum(reproj_a, reproj_b) * focal < max_reprojection_px)
        & (np.degrees(np.arccos(np.clip(cos_tri, -1.0, 1.0))) > min_triangulation_deg)
    )
    if good.sum() < 12:
        return None
    return PairStructure(ref_a, ref_b, m[good, 1].copy(), X[good], baseline, err)


@dataclass(frozen=True)
class PnPPose:
    """A query pose from PnP against a :class:`PairStructure` (world frame).

    Attributes
    ----------
    C_w:
        ``(3,)`` query camera centre, metres.
    R_wc:
        ``(3, 3)`` query attitude.
    inliers, correspondences:
        PnP inliers and 2D–3D correspondences tried.
    reprojection_px:
        RMS reprojection error of the inliers, pixels.
    ref_a, ref_b:
        The structure's references.
    sigma_m:
        First-order 1-σ radius of ``C_w`` from the reprojection residuals (metres).
    """

    C_w: np.ndarray
    R_wc: np.ndarray
    inliers: int
    correspondences: int
    reprojection_px: float
    ref_a: object
    ref_b: object
    sigma_m: float = float("nan")


def pnp_pose(
    query_feats: Features,
    query_cam: CameraModel,
    query_matches_a: np.ndarray,
    structure: PairStructure,
    C_a: np.ndarray,
    R_wc_a: np.ndarray,
    seed: int = 0,
    threshold_px: float = 2.0,
    min_inliers: int = 5,
    query_points: np.ndarray | None = None,
    iterations: int = 300,
) -> PnPPose | None:
    """Full 6-DoF query pose from 2D–3D correspondences with a reference pair's structure.

    ``query_matches_a`` are ``(M, 2)`` (query keypoint, reference-``a`` keypoint) matches; those
    whose reference keypoint was triangulated give the correspondences. ``None`` if fewer than
    ``min_inliers`` survive PnP-RANSAC (EPnP, at most ``iterations`` samples, then LM on the
    inliers). ``query_points``: optional normalised coordinates of all query keypoints.

    The default floor is EPnP-RANSAC's own sample size (5): a pose from few inliers is returned
    and its ``inliers`` say how weak it is. ``fused`` counts estimates below its
    ``pnp_min_inliers`` only when independent evidence corroborates them (on tum_fr3_teddy's
    queries past the end of the walk, 6–11 inliers gave poses 1–8 cm off where every ray was
    parallel); a fit of 12 or more was required before 2026-12-17.
    """
    lookup = np.full(int(structure.keypoint_index.max()) + 1, -1, np.int64)
    lookup[structure.keypoint_index] = np.arange(len(structure.keypoint_index))
    m = np.asarray(query_matches_a).reshape(-1, 2)
    m = m[m[:, 1] < len(lookup)]
    idx = lookup[m[:, 1]]
    keep = idx >= 0
    if keep.sum() < max(min_inliers, 6):
        return None
    obj = structure.points_a[idx[keep]]
    img = matched_points(query_feats, query_cam, m[keep, 0], query_points)
    focal = 0.5 * (query_cam.fx + query_cam.fy)
    cv2.setRNGSeed(seed)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj,
        img,
        np.eye(3),
        None,
        iterationsCount=iterations,
        reprojectionError=threshold_px / focal,
        confidence=0.999,
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not ok or inl is None or len(inl) < min_inliers:
        return None
    inl = inl.reshape(-1)
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], np.eye(3), None, rvec, tvec)
    R_qa, _ = cv2.Rodrigues(rvec)
    proj = obj[inl] @ R_qa.T + tvec.reshape(3)
    if (proj[:, 2] <= 0).any():
        return None
    rms = float(np.sqrt(np.mean(np.sum((proj[:, :2] / proj[:, 2:3] - img[inl]) ** 2, 1)))) * focal
    C_q_a = -R_qa.T @ tvec.reshape(3)
    # The residuals' RMS underestimates the noise by the 6 fitted parameters (2n residuals):
    # × √(2n / (2n − 6)), 1.4 at 6 inliers, 1.1 at 15.
    noise = max(rms, 0.5) / focal * math.sqrt(2 * len(inl) / max(2 * len(inl) - 6, 1))
    R_wc_a = np.asarray(R_wc_a, float)
    return PnPPose(
        np.asarray(C_a, float) + R_wc_a @ C_q_a,
        R_wc_a @ R_qa.T,
        len(inl),
        int(keep.sum()),
        rms,
        structure.ref_a,
        structure.ref_b,
        _centre_sigma(obj[inl], rvec, tvec, noise),
    )


def _centre_sigma(obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, sigma: float) -> float:
    """First-order 1-σ radius (metres) of a PnP camera centre ``C = −Rᵀt``.

    Covariance of ``(rvec, tvec)`` from the reprojection Jacobian (``σ² (JᵀJ)⁻¹``, ``σ`` the
    residuals' RMS in normalised units), carried to the centre by its numerical Jacobian. It
    ignores the error of the triangulated points, which the caller's factor covers.
    """
    _, J = cv2.projectPoints(obj, rvec, tvec, np.eye(3), None)
    J = J[:, :6]
    try:
        cov = np.linalg.inv(J.T @ J) * sigma**2
    except np.linalg.LinAlgError:
        return float("inf")
    t = tvec.reshape(3)

    def centre(r: np.ndarray) -> np.ndarray:
        return -cv2.Rodrigues(r)[0].T @ t

    r0 = rvec.reshape(3)
    base = centre(r0)
    A = np.zeros((3, 6))
    for i in range(3):
        step = np.zeros(3)
        step[i] = 1e-6
        A[:, i] = (centre(r0 + step) - base) / 1e-6
    A[:, 3:] = -cv2.Rodrigues(r0)[0].T
    return float(np.sqrt(max(np.trace(A @ cov @ A.T), 0.0)))
