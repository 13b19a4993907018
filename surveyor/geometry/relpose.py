"""Relative pose of a query camera with respect to a reference camera (essential matrix).

Convention (pinned by tests)
----------------------------
:class:`RelativePose` ``R``, ``t`` map **reference** camera coordinates to **query** camera
coordinates::

    x_query = R @ x_ref + t          (OpenCV's recoverPose with points1 = reference)

so the query camera centre in the reference frame is ``-R.T @ t`` (unit length: the scale is
unknown), its direction in the world is ``R_wc_ref @ (-R.T @ t)``, and the query attitude is
``R_wc_query = R_wc_ref @ R.T``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel
from surveyor.geometry.features import Features, match_features

ESTIMATORS: dict[str, int] = {
    "ransac": cv2.RANSAC,
    "lmeds": cv2.LMEDS,
    "magsac": cv2.USAC_MAGSAC,
    # USAC_DEFAULT (LO-RANSAC with SPRT): ~6x faster per pair than plain RANSAC at maxIters
    # 2000, and more inliers found; what `fused` uses for its reference–reference structure.
    "usac": cv2.USAC_DEFAULT,
}
#: RANSAC iterations of the homography fitted for the degeneracy check. It runs on the
#: essential-matrix inliers, where a planar share of ≥ 45 % (what the check looks for) is found
#: with probability > 0.999 within 200 samples of 4; the default 2000 cost as much as the
#: essential matrix itself.
HOMOGRAPHY_ITERS = 200
#: Its robust estimator: USAC_FAST (SPRT, local optimisation) took 0.33 ms per pair on
#: tum_fr3_teddy's essential-matrix inliers against 4.5 ms for RANSAC with 200 iterations (whose
#: final refinement dominates), and found planar shares of 0.32 against 0.29 on average.
HOMOGRAPHY_METHOD = cv2.USAC_FAST
_EYE3 = np.eye(3)


@dataclass
class RelativePose:
    """Result of :func:`estimate_relative_pose`.

    Attributes
    ----------
    success:
        ``True`` only for a confident pose: enough inliers, enough parallax, not explained by a
        single homography (near-planar or pure-rotation pairs are *not* confident).
    reason:
        Why ``success`` is ``False`` (``None`` on success).
    R, t:
        ``(3, 3)`` rotation and ``(3,)`` unit translation, ``x_query = R x_ref + t``, refined by
        Gauss-Newton on the inliers' Sampson errors; set whenever
        an essential matrix was found, even for degenerate pairs (``degenerate`` tells), else ``None``.
    matches:
        ``(M, 2)`` index pairs ``(query keypoint, reference keypoint)``.
    inlier_mask:
        ``(M,)`` bool, inliers of the essential matrix that passed the cheirality check.
    n_matches, inliers:
        ``M`` and the number of inliers.
    degenerate:
        The pair was judged near-planar or without parallax.
    homography_ratio:
        Share of the essential-matrix inliers that one homography also explains (1 = planar/rotation).
    parallax_deg:
        Median angle between corresponding rays after removing the rotation (degrees).
    direction_sigma_deg, rotation_sigma_deg:
        First-order standard deviations (degrees) of the translation direction and the rotation,
        from the inliers' residuals (:func:`pose_uncertainty`).
    confidence:
        Heuristic quality in [0, 1] (inlier count, planarity and parallax combined).
    estimator, estimator_used:
        Requested estimator and the one that produced the result (``"magsac"`` after a retry).
    R_raw, t_raw:
        OpenCV's estimate before the refinement (the paper's pipeline has no refinement).
    solvepoly_retries:
        1 if OpenCV's ``solvePoly`` failure forced a retry with USAC_MAGSAC, else 0.
    """

    success: bool
    reason: str | None
    R: np.ndarray | None
    t: np.ndarray | None
    matches: np.ndarray
    inlier_mask: np.ndarray
    n_matches: int
    inliers: int
    estimator: str
    estimator_used: str
    degenerate: bool = False
    homography_ratio: float = float("nan")
    parallax_deg: float = float("nan")
    confidence: float = 0.0
    direction_sigma_deg: float = float("nan")
    rotation_sigma_deg: float = float("nan")
    solvepoly_retries: int = 0
    R_raw: np.ndarray | None = None
    t_raw: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def usable(self) -> bool:
        """An ``R``/``t`` exists (possibly from a degenerate, not-confident pair)."""
        return self.R is not None

    def rotation(self, raw: bool = False) -> np.ndarray:
        """``R`` (refined) or, with ``raw``, OpenCV's unrefined estimate."""
        R = self.R_raw if raw and self.R_raw is not None else self.R
        if R is None:
            raise ValueError("no pose")
        return R

    def query_direction_ref(self, raw: bool = False) -> np.ndarray:
        """Unit direction from the reference centre to the query centre, reference frame.

        ``raw`` uses OpenCV's unrefined estimate (what the paper's pipeline has).
        """
        t = self.t_raw if raw and self.t_raw is not None else self.t
        if t is None:
            raise ValueError("no pose")
        return -self.rotation(raw).T @ t

    @property
    def inlier_matches(self) -> np.ndarray:
        return self.matches[self.inlier_mask]


def normalized_points(points_px: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Undistort pixel points to the normalised image plane (``z = 1``), ``(N, 2)`` float64."""
    points = np.asarray(points_px, np.float64).reshape(-1, 1, 2)
    if points.shape[0] == 0:
        return np.zeros((0, 2))
    return cv2.undistortPoints(points, camera.K, camera.dist_array).reshape(-1, 2)


def matched_points(
    feats: Features, camera: CameraModel, index: np.ndarray, all_points: np.ndarray | None
) -> np.ndarray:
    """Normalised coordinates of ``feats.keypoints[index]``, from ``all_points`` when given."""
    if all_points is None:
        return normalized_points(feats.keypoints[index], camera)
    if len(all_points) != len(feats):
        raise ValueError(f"{len(all_points)} normalised points for {len(feats)} keypoints")
    return np.asarray(all_points, np.float64)[index]


def _failure(reason: str, matches: np.ndarray, estimator: str, **extra) -> RelativePose:
    return RelativePose(
        success=False,
        reason=reason,
        R=None,
        t=None,
        matches=matches,
        inlier_mask=np.zeros(len(matches), bool),
        n_matches=len(matches),
        inliers=0,
        estimator=estimator,
        estimator_used=extra.pop("estimator_used", estimator),
        **extra,
    )


def not_posed(matches: np.ndarray, verified: np.ndarray | None, estimator: str) -> RelativePose:
    """A pair left unposed because PnP decided the query (``Localizer.localize_all``): no ``R``/``t``
    (not ``usable``), its matches, and as inliers those the retrieval verified (``verified``)."""
    pose = _failure("not posed: the PnP pose of the reference-pair structures decided", matches, estimator)
    if verified is not None and len(verified) == len(matches):
        pose.inlier_mask = np.asarray(verified, bool).copy()
        pose.inliers = int(pose.inlier_mask.sum())
    return pose


@dataclass(frozen=True)
class PoseOptions:
    """Settings of :func:`estimate_relative_pose`.

    Attributes
    ----------
    estimator:
        ``"ransac"``, ``"lmeds"``, ``"magsac"`` (USAC_MAGSAC) or ``"usac"`` (USAC_DEFAULT).
    seed:
        Seed of OpenCV's RNG, set before each robust fit: results are deterministic.
    threshold_px:
        Inlier threshold in pixels (converted to normalised units with the mean focal length).
    ratio:
        Lowe's ratio when the pair is matched here.
    min_matches, min_inliers:
        Below these the result is a failure value.
    min_parallax_deg:
        A median de-rotated ray angle below this is "pure rotation / tiny parallax".
    max_homography_ratio:
        If one homography explains more than this share of the inliers, the pair is near-planar
        (or a rotation) and the essential matrix is unreliable: flagged degenerate.
    max_direction_sigma_deg, planar_share:
        Flag the pair degenerate when the first-order standard deviation of the translation
        direction (:func:`pose_uncertainty`) exceeds ``max_direction_sigma_deg`` while more than
        ``planar_share`` of the inliers lie on one plane (or exceeds five times it regardless).
        Board-dominated (near-planar) pairs have a well-fitting but ill-conditioned essential
        matrix: many inliers, a barely constrained direction.
    check_degeneracy:
        ``False`` skips the parallax, homography and uncertainty checks (and their cost): the
        pose is returned as confident once it has ``min_inliers``, with ``homography_ratio``,
        ``parallax_deg`` and the sigmas NaN. For callers that judge the pose themselves
        (:func:`~surveyor.geometry.structure.reference_pair_structure` checks it against the
        labelled baseline).
    """

    estimator: str = "ransac"
    seed: int = 0
    threshold_px: float = 1.0
    ratio: float = 0.8
    min_matches: int = 15
    min_inliers: int = 12
    min_parallax_deg: float = 0.5
    max_homography_ratio: float = 0.85
    max_direction_sigma_deg: float = 0.25
    planar_share: float = 0.45
    check_degeneracy: bool = True


def _find_essential(p_ref, p_q, method: int, threshold: float, seed: int):
    cv2.setRNGSeed(seed)
    return cv2.findEssentialMat(
        p_ref, p_q, np.eye(3), method=method, prob=0.999, threshold=threshold, maxIters=2000
    )


def _fit_essential(p_ref, p_q, threshold: float, opt: PoseOptions):
    """``(E, mask, estimator used, retries)`` or a failure reason string.

    OpenCV 5.1's 5-point solver raises "solvePoly" on some pairs under RANSAC/LMedS
    (deterministic); USAC_MAGSAC does not: retry with it and count it.
    """
    try:
        E, mask = _find_essential(p_ref, p_q, ESTIMATORS[opt.estimator], threshold, opt.seed)
        used, retries = opt.estimator, 0
    except cv2.error as error:
        if opt.estimator == "magsac":
            return f"essential matrix failed: {error.err}", "magsac", 0
        try:
            E, mask = _find_essential(p_ref, p_q, cv2.USAC_MAGSAC, threshold, opt.seed)
            used, retries = "magsac", 1
        except cv2.error as error2:
            return f"essential matrix failed: {error2.err}", "magsac", 1
    if E is None or mask is None or E.shape[0] < 3 or int(mask.sum()) < 5:
        return "no essential matrix (no inliers)", used, retries
    return E, mask, used, retries


def _best_decomposition(E, mask, p_ref, p_q, n_matches: int):
    """The cheirality-consistent ``(n_good, R, t, inlier_mask)`` of the stacked candidate E.

    recoverPose runs on the essential-matrix inliers only (it triangulates every point given).
    """
    e_in = np.flatnonzero(mask.reshape(-1))
    in_ref, in_q = p_ref[e_in], p_q[e_in]
    best = None
    for i in range(E.shape[0] // 3):
        n_good, R, t, pose_mask = cv2.recoverPose(E[3 * i : 3 * i + 3], in_ref, in_q, _EYE3)
        if best is None or n_good > best[0]:
            best = (n_good, R, t.reshape(3), pose_mask.reshape(-1).astype(bool))
    if best is None:  # fewer than 3 rows: no candidate (OpenCV never returns that with inliers)
        return 0, np.eye(3), np.array([0.0, 0.0, 1.0]), np.zeros(n_matches, bool)
    n_good, R, t, sub_mask = best
    inlier_mask = np.zeros(n_matches, bool)
    inlier_mask[e_in[sub_mask]] = True
    return int(n_good), R, t, inlier_mask


def _weak_pair(
    p_ref, p_q, n_good: int, threshold: float, matches, extra: dict, opt: PoseOptions
) -> RelativePose:
    """Failure of a pair with too few inliers, telling a rotation-only / flat pair (one homography
    explains the matches) from plain bad matches: the reason tells the operator what to do."""
    cv2.setRNGSeed(opt.seed)
    H, h_mask = cv2.findHomography(p_ref, p_q, HOMOGRAPHY_METHOD, threshold, maxIters=HOMOGRAPHY_ITERS)
    h_share = float(h_mask.sum()) / len(matches) if H is not None else 0.0
    if h_share > 0.8:
        reason = f"pure rotation or flat scene: one homography explains {100 * h_share:.0f} % of the matches"
    else:
        reason = f"too few inliers ({n_good} < {opt.min_inliers})"
    result = _failure(reason, matches, opt.estimator, **extra)
    result.inliers = n_good
    result.degenerate = h_share > 0.8
    result.homography_ratio = h_share
    return result


def _degeneracy(R, t, x_ref, x_q, threshold: float, focal: float, opt: PoseOptions) -> dict:
    """Parallax, planarity and direction uncertainty of a pose on its homogeneous inliers; verdict."""
    n = len(x_ref)
    # Parallax: angle between the query ray and the rotated reference ray of each inlier.
    rotated = x_ref @ R.T
    norms = np.sqrt(_row_dots(rotated, rotated)) * np.sqrt(_row_dots(x_q, x_q))
    cosang = _row_dots(rotated, x_q) / norms
    parallax = float(np.degrees(np.median(np.arccos(np.clip(cosang, -1.0, 1.0)))))
    # Homography on the essential inliers, same threshold: near-planar or rotation-only pairs.
    cv2.setRNGSeed(opt.seed)
    H, h_mask = cv2.findHomography(
        x_ref[:, :2], x_q[:, :2], HOMOGRAPHY_METHOD, threshold, maxIters=HOMOGRAPHY_ITERS
    )
    h_ratio = float(h_mask.sum()) / n if H is not None else 0.0
    sigma_t, sigma_r = _uncertainty(R, t / _norm(t), x_ref, x_q, 0.25 / focal)
    reasons = []
    # Near-planar: a dominant plane holds many inliers AND the direction is weakly constrained
    # (board-dominated stereo pairs: σ ≈ 0.29–0.6° with 47–68 % on one plane, good ones ≤ 0.18°).
    # Either alone is common in good pairs (a textured wall; a long baseline far away).
    if not sigma_t <= opt.max_direction_sigma_deg * (1.0 if h_ratio > opt.planar_share else 5.0):
        reasons.append(
            f"ill-conditioned direction (σ {sigma_t:.2f}°, {100 * h_ratio:.0f} % on one plane): "
            "near-planar scene"
        )
    if parallax < opt.min_parallax_deg:
        reasons.append(f"pure rotation / tiny parallax (median {parallax:.2f}° < {opt.min_parallax_deg}°)")
    if h_ratio > opt.max_homography_ratio:
        reasons.append(f"near-planar scene: one homography explains {100 * h_ratio:.0f} % of the inliers")
    confidence = (
        (1.0 - math.exp(-n / 60.0))
        * min(1.0, max(0.0, (1.0 - h_ratio) / (1.0 - opt.max_homography_ratio) / 2.0))
        * min(1.0, parallax / (4.0 * opt.min_parallax_deg))
        * min(1.0, opt.max_direction_sigma_deg / max(sigma_t, 1e-9))
    )
    return {
        "success": not reasons,
        "reason": "; ".join(reasons) or None,
        "degenerate": bool(reasons),
        "homography_ratio": h_ratio,
        "parallax_deg": parallax,
        "confidence": float(confidence),
        "direction_sigma_deg": sigma_t,
        "rotation_sigma_deg": sigma_r,
    }


def _options(options: PoseOptions | str | None, overrides: dict) -> PoseOptions:
    opt = PoseOptions(estimator=options) if isinstance(options, str) else options or PoseOptions()
    if overrides:
        opt = dataclasses.replace(opt, **overrides)
    if opt.estimator not in ESTIMATORS:
        raise UserInputError(
            f"unknown pose estimator {opt.estimator!r}; choose one of {', '.join(ESTIMATORS)}"
        )
    return opt


def estimate_relative_pose(
    query_feats: Features,
    query_cam: CameraModel,
    ref_feats: Features,
    ref_cam: CameraModel,
    options: PoseOptions | str | None = None,
    *,
    matches: np.ndarray | None = None,
    query_points: np.ndarray | None = None,
    ref_points: np.ndarray | None = None,
    fit_mask: np.ndarray | None = None,
    **overrides,
) -> RelativePose:
    """Estimate the relative pose of a query image with respect to a reference image.

    Each side is undistorted with its own intrinsics, the essential matrix is fitted on the
    normalised points (identity camera matrix), ``recoverPose`` keeps the cheirality-consistent
    decomposition, Gauss-Newton refines it, and parallax, a homography on the same inliers and the
    direction uncertainty flag near-planar / pure-rotation pairs (``check_degeneracy``). Always
    returns a :class:`RelativePose` (its attributes: the convention and the failure reasons).

    Parameters
    ----------
    query_feats, query_cam, ref_feats, ref_cam:
        Features (same detector) and cameras (may differ) of the two images.
    options, overrides:
        :class:`PoseOptions` (default ``PoseOptions()``) or just an estimator name; ``overrides``
        replace its fields (e.g. ``seed=1``).
    matches:
        Precomputed ``(M, 2)`` (query, reference) index pairs; matched here if ``None``.
    query_points, ref_points:
        Optional normalised coordinates of *all* keypoints of each side (undistorted once).
    fit_mask:
        Optional ``(M,)`` bool: only these matches are fitted (:func:`_pose_on_subset`).
    """
    opt = _options(options, overrides)
    if matches is None:
        matches = match_features(query_feats, ref_feats, ratio=opt.ratio)
    matches = np.asarray(matches, np.int32).reshape(-1, 2)
    if fit_mask is not None:
        keep = np.flatnonzero(np.asarray(fit_mask, bool).reshape(-1))
        if len(fit_mask) == len(matches) and max(opt.min_matches, 5) <= len(keep) < len(matches):
            pair = (query_feats, query_cam, ref_feats, ref_cam)
            return _pose_on_subset(pair, opt, matches, keep, query_points, ref_points)
    if len(matches) < max(opt.min_matches, 5):
        return _failure(
            f"too few matches ({len(matches)} < {max(opt.min_matches, 5)})", matches, opt.estimator
        )
    p_q = matched_points(query_feats, query_cam, matches[:, 0], query_points)
    p_ref = matched_points(ref_feats, ref_cam, matches[:, 1], ref_points)
    focal = 0.25 * (query_cam.fx + query_cam.fy + ref_cam.fx + ref_cam.fy)
    threshold = opt.threshold_px / focal
    fit = _fit_essential(p_ref, p_q, threshold, opt)
    if isinstance(fit[0], str):
        reason, used, retries = fit
        return _failure(reason, matches, opt.estimator, estimator_used=used, solvepoly_retries=retries)
    E, mask, used, retries = fit
    n_good, R, t, inlier_mask = _best_decomposition(E, mask, p_ref, p_q, len(matches))
    extra = {"estimator_used": used, "solvepoly_retries": retries}
    if n_good < opt.min_inliers:
        return _weak_pair(p_ref, p_q, n_good, threshold, matches, extra, opt)

    # OpenCV keeps the best minimal-sample model; a few Gauss-Newton steps on the inliers'
    # Sampson errors recover the accuracy the inliers hold.
    R_raw, t_raw = R, t / _norm(t)
    # Homogeneous inliers built once for the refinement and the degeneracy checks.
    x_ref, x_q = _homogeneous(p_ref[inlier_mask]), _homogeneous(p_q[inlier_mask])
    R, t = _refine(R, t_raw, x_ref, x_q)
    t = t / _norm(t)
    estimate = dict(R=R, t=t, R_raw=R_raw, t_raw=t_raw, matches=matches, inlier_mask=inlier_mask)
    estimate.update(n_matches=len(matches), inliers=n_good, estimator=opt.estimator, **extra)
    if not opt.check_degeneracy:
        return RelativePose(success=True, reason=None, confidence=1.0 - math.exp(-n_good / 60.0), **estimate)
    verdict = _degeneracy(R, t, x_ref, x_q, threshold, focal, opt)
    return RelativePose(**verdict, **estimate)


def _pose_on_subset(
    pair: tuple[Features, CameraModel, Features, CameraModel],
    opt: PoseOptions,
    matches: np.ndarray,
    keep: np.ndarray,
    query_points: np.ndarray | None,
    ref_points: np.ndarray | None,
) -> RelativePose:
    """The pose fitted on ``matches[keep]``, reported over all ``matches``.

    The pipeline keeps the inliers of the fundamental matrix that verified the pair, so the
    robust fit starts from a high inlier ratio: on the whole match set the 5-point USAC ran its
    2000 samples (35–55 ms) on real pairs with ~40 % inliers.
    """
    q_feats, q_cam, r_feats, r_cam = pair
    pose = estimate_relative_pose(
        q_feats,
        q_cam,
        r_feats,
        r_cam,
        opt,
        matches=matches[keep],
        query_points=query_points,
        ref_points=ref_points,
    )
    inlier_mask = np.zeros(len(matches), bool)
    inlier_mask[keep[pose.inlier_mask]] = True
    return dataclasses.replace(pose, matches=matches, inlier_mask=inlier_mask, n_matches=len(matches))


def _norm(v: np.ndarray) -> float:
    # np.linalg.norm of a 1-D array is sqrt(v.dot(v)), with far more Python around it.
    return math.sqrt(v @ v)


def _row_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.sum(a * b, axis=-1)`` of ``(..., 3)`` arrays, summed in the same order, 4x faster
    (numpy reduces a length-3 axis slowly)."""
    p = a * b
    return p[..., 0] + p[..., 1] + p[..., 2]


def _homogeneous(p: np.ndarray) -> np.ndarray:
    """``(N, 2)`` points as ``(N, 3)`` rows ``(x, y, 1)`` (float64)."""
    x = np.ones((len(p), 3))
    x[:, :2] = p
    return x


#: ``v @ _SKEW_MAP`` is the flattened cross-product matrix ``[v]×``, exactly (each entry is one
#: ``±v[i]`` plus zero products): one matmul for a whole stack of them.
_SKEW_MAP = np.array(
    [[0.0, 0, 0, 0, 0, -1, 0, 1, 0], [0.0, 0, 1, 0, 0, 0, -1, 0, 0], [0.0, -1, 0, 1, 0, 0, 0, 0, 0]]
)


def _skews(T: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[t]×`` of the rows of ``(m, 3)`` ``T`` → ``(m, 3, 3)``."""
    return (T @ _SKEW_MAP).reshape(-1, 3, 3)


def _cross(a: list[float], b: list[float]) -> list[float]:
    # On Python floats: numpy is slow for single 3-vectors (np.cross is written for broadcasting).
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _pose_frame(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ``t`` and two unit vectors orthogonal to it (the tangent plane of the direction)."""
    t = t / _norm(t)
    tl = t.tolist()
    b1 = np.array(_cross(tl, [1.0, 0.0, 0.0] if abs(tl[0]) < 0.9 else [0.0, 1.0, 0.0]))
    b1 /= _norm(b1)
    return t, b1, np.array(_cross(tl, b1.tolist()))


def _perturbed(R: np.ndarray, frame, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose moved by ``p`` = (rotation vector (3), tangent step of the direction (2))."""
    t, b1, b2 = frame
    dR, _ = cv2.Rodrigues(p[:3])
    t2 = t + p[3] * b1 + p[4] * b2
    return dR @ R, t2 / _norm(t2)


def _sampson_stack(Es: np.ndarray, x_ref: np.ndarray, x_q: np.ndarray) -> np.ndarray:
    """Signed Sampson distances (normalised units) of ``x_q^T E x_ref = 0`` for each of the
    ``(m, 3, 3)`` ``Es`` and the ``(N, 3)`` points → ``(m, N)``."""
    ex = x_ref @ Es.transpose(0, 2, 1)
    etx = x_q @ Es
    den = np.sqrt(ex[..., 0] ** 2 + ex[..., 1] ** 2 + etx[..., 0] ** 2 + etx[..., 1] ** 2)
    return _row_dots(x_q, ex) / np.maximum(den, 1e-15)


#: Forward-difference step of the Sampson Jacobians and its three rotation-vector steps' rotations.
_STEP = 1e-6
_STEP_ROTATIONS = np.array([cv2.Rodrigues(_STEP * axis)[0] for axis in _EYE3])


def _sampson_jacobian(R, t, x_ref, x_q):
    """Residuals, Jacobian and tangent frame at ``(R, t)``: forward differences of the five poses
    :func:`_perturbed` gives, built and evaluated in one stacked pass. A rotation step keeps the
    frame's ``t`` (renormalised, as there); a direction step keeps ``R`` (exact identity ``dR``)."""
    frame = _pose_frame(t)
    tf, b1, b2 = frame
    t0 = tf / _norm(tf)
    t3 = tf + _STEP * b1
    t4 = tf + _STEP * b2
    T = np.array([t, t0, t0, t0, t3 / _norm(t3), t4 / _norm(t4)])
    Rs = np.concatenate(([R], _STEP_ROTATIONS @ R, [R, R]))
    r = _sampson_stack(_skews(T) @ Rs, x_ref, x_q)
    return r[0], ((r[1:] - r[0]) / _STEP).T, frame


def _refine(R, t, x_ref, x_q, iterations: int = 5):
    """:func:`refine_pose` on homogeneous points with a unit ``t``."""
    if len(x_ref) < 6:
        return R, t
    for _ in range(iterations):
        r0, J, frame = _sampson_jacobian(R, t, x_ref, x_q)
        try:
            step = np.linalg.lstsq(J, -r0, rcond=None)[0]
        except np.linalg.LinAlgError:
            break
        R2, t2 = _perturbed(R, frame, step)
        cost = float((r0**2).sum())
        new_cost = float((_sampson_stack(_skews(t2[None]) @ R2, x_ref, x_q) ** 2).sum())
        if new_cost >= cost:
            break
        R, t = R2, t2
        # Converged: Gauss-Newton gets there in 2–3 steps on real pairs; the rest changed the
        # squared error by < 1e-5 of itself and cost as much as the first steps.
        if _norm(step) < 1e-9 or cost - new_cost < 1e-4 * cost:
            break
    return R, t


def refine_pose(
    R: np.ndarray, t: np.ndarray, p_ref: np.ndarray, p_q: np.ndarray, iterations: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton refinement of a relative pose on inlier Sampson errors (normalised points).

    Steps that do not lower the squared error are rejected, so the result is never worse; it
    stops once a step lowers it by less than 1e-4 of itself.
    """
    return _refine(R, t / _norm(t), _homogeneous(p_ref), _homogeneous(p_q), iterations)


def _uncertainty(R, t, x_ref, x_q, sigma_floor: float) -> tuple[float, float]:
    """:func:`pose_uncertainty` on homogeneous points with a unit ``t``."""
    r0, J, _ = _sampson_jacobian(R, t, x_ref, x_q)
    sigma = max(float(np.sqrt(np.mean(r0**2))), sigma_floor)
    try:
        cov = np.linalg.inv(J.T @ J) * sigma**2
    except np.linalg.LinAlgError:
        return float("inf"), float("inf")
    diag = np.clip(np.diag(cov), 0.0, None)
    return float(np.degrees(np.sqrt(diag[3:].sum()))), float(np.degrees(np.sqrt(diag[:3].sum())))


def pose_uncertainty(
    R: np.ndarray, t: np.ndarray, p_ref: np.ndarray, p_q: np.ndarray, sigma_floor: float
) -> tuple[float, float]:
    """First-order standard deviations of a relative pose, in degrees.

    The pose is perturbed on its 5-DoF manifold (rotation vector, two directions orthogonal to
    ``t``), the Jacobian of the Sampson residuals of the inliers is taken numerically and the
    covariance is ``σ² (JᵀJ)⁻¹`` with ``σ`` the residuals' RMS (at least ``sigma_floor``,
    normalised units). Returns ``(σ of the translation direction, σ of the rotation)``;
    ``inf`` when the system is singular.
    """
    return _uncertainty(R, t / _norm(t), _homogeneous(p_ref), _homogeneous(p_q), sigma_floor)
