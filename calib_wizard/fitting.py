"""The fits behind :func:`calib_wizard.calibrate.calibrate`: one model, model selection, outliers.

- :func:`fit_model`: ``cv2.calibrateCameraExtended`` (σ of every parameter, per-view RMS) or
  OpenCV's fisheye solver, on views that may each have a different subset of the corners.
- :func:`select_model`: the ``"auto"`` model by greedy forward selection (see
  :mod:`calib_wizard.calibrate`).
- :func:`corner_outliers` and :func:`view_outlier`: single corners far off the fitted model are
  dropped first; a whole view only when it is still an outlier after that.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from surveyor.errors import UserInputError

MODELS = ("auto", "k1k2", "k1k2p1p2", "k1k2k3", "k1k2p1p2k3", "fisheye")
PINHOLE_FLAGS = {
    "k1k2": cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3,
    "k1k2p1p2": cv2.CALIB_FIX_K3,
    "k1k2k3": cv2.CALIB_ZERO_TANGENT_DIST,
    "k1k2p1p2k3": 0,
}
#: The distortion terms each pinhole model fits (indices into k1 k2 p1 p2 k3).
FREE_DISTORTION = {"k1k2": (0, 1), "k1k2p1p2": (0, 1, 2, 3), "k1k2k3": (0, 1, 4),
                   "k1k2p1p2k3": (0, 1, 2, 3, 4)}
#: The optional groups of distortion terms and the model of each combination of them.
GROUPS = (("p1", "p2"), ("k3",))
MODEL_OF = {
    frozenset(): "k1k2",
    frozenset({("p1", "p2")}): "k1k2p1p2",
    frozenset({("k3",)}): "k1k2k3",
    frozenset({("p1", "p2"), ("k3",)}): "k1k2p1p2k3",
}
STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
#: A coefficient is significant above this many standard deviations.
SIGNIFICANT_SIGMA = 3.0
#: ... and useful when the RMS drops by at least this fraction.
USEFUL_RMS_DROP = 0.01
#: A corner is an outlier beyond this many times the median corner residual: for Gaussian
#: corner noise (Rayleigh residuals) a good corner is that far out with probability 3e-8.
CORNER_OUTLIER_FACTOR = 5.0
#: ... and never closer than this (px): on clean data 5× a 0.02 px median is still noise.
CORNER_OUTLIER_FLOOR_PX = 0.5
#: A view is never an outlier below this RMS (px): between views of clean data the errors differ
#: by factors of 2 at a few hundredths of a pixel, which says nothing about the views.
VIEW_OUTLIER_FLOOR_PX = 0.3


@dataclass
class ViewPoints:
    """One view's correspondences: detected pixels ``(M, 2)`` and board points ``(M, 3)`` mm."""

    name: str
    image: np.ndarray
    board: np.ndarray
    ids: np.ndarray

    def without(self, drop: np.ndarray) -> ViewPoints:
        """The view with the corners where ``drop`` (``(M,)`` bool) is True left out."""
        keep = ~np.asarray(drop, bool)
        return ViewPoints(self.name, self.image[keep], self.board[keep], self.ids[keep])


@dataclass
class Fit:
    """One fitted model on a set of views (in name order)."""

    model: str
    names: list[str]
    rms: float
    K: np.ndarray
    dist: np.ndarray
    std: dict[str, float]
    errors: np.ndarray
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]


def project_points(obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray,
                   dist: np.ndarray, model: str) -> np.ndarray:
    """Board points ``(N, 3)`` projected with a model, ``(N, 2)`` px."""
    if model == "fisheye":
        projected, _ = cv2.fisheye.projectPoints(
            np.asarray(obj, np.float64).reshape(-1, 1, 3), rvec, tvec, K, dist
        )
    else:
        projected, _ = cv2.projectPoints(np.asarray(obj, np.float64), rvec, tvec, K, dist)
    return projected.reshape(-1, 2)


def residual_norms(fit: Fit, views: dict[str, ViewPoints]) -> dict[str, np.ndarray]:
    """Per view, the distance of each corner from its projection, ``(M,)`` px."""
    out = {}
    for name, rvec, tvec in zip(fit.names, fit.rvecs, fit.tvecs, strict=True):
        view = views[name]
        projected = project_points(view.board, rvec, tvec, fit.K, fit.dist, fit.model)
        out[name] = np.linalg.norm(projected - view.image, axis=1)
    return out


def fit_model(model: str, names: list[str], views: dict[str, ViewPoints],
              image_size: tuple[int, int]) -> Fit:
    """Fit ``model`` (not ``"auto"``) to the views ``names``."""
    objs = [views[n].board.astype(np.float32) for n in names]
    imgs = [views[n].image.reshape(-1, 1, 2).astype(np.float32) for n in names]
    if model == "fisheye":
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        try:
            rms, K, dist, rvecs, tvecs = cv2.fisheye.calibrate(
                [o.reshape(-1, 1, 3).astype(np.float64) for o in objs],
                [i.astype(np.float64) for i in imgs], image_size, np.zeros((3, 3)), np.zeros(4), flags=flags,
                criteria=CRITERIA,
            )
        except cv2.error as error:
            raise UserInputError(f"the fisheye calibration did not converge ({error.err})") from None
        fit = Fit(model, names, float(rms), K, dist.ravel(), {}, np.zeros(len(names)),
                  [np.ravel(r) for r in rvecs], [np.ravel(t) for t in tvecs])
        norms = residual_norms(fit, views)
        fit.errors = np.array([np.sqrt(np.mean(norms[n] ** 2)) for n in names])
        return fit
    rms, K, dist, rvecs, tvecs, std_in, _, errors = cv2.calibrateCameraExtended(
        objs, imgs, image_size, np.zeros((3, 3)), np.zeros(5), flags=PINHOLE_FLAGS[model], criteria=CRITERIA
    )
    std = dict(zip(STD_NAMES, (float(v) for v in std_in.ravel()[: len(STD_NAMES)]), strict=True))
    return Fit(model, names, float(rms), K, dist.ravel()[:5].copy(), std, errors.ravel(),
               [np.ravel(r) for r in rvecs], [np.ravel(t) for t in tvecs])


def _worse_conditioned(simple: Fit, richer: Fit) -> bool:
    """True when freeing terms more than doubles the σ of any of fx, fy, cx, cy."""
    return any(richer.std[k] > 2.0 * max(simple.std[k], 1e-12) for k in ("fx", "fy", "cx", "cy"))


def _judge(current: Fit, richer: Fit, terms: tuple[str, ...]) -> tuple[bool, str]:
    """Whether adding ``terms`` (current → richer) is significant, useful and stable, and why."""
    sigmas = max(abs(richer.dist[STD_NAMES.index(t) - 4]) / max(richer.std[t], 1e-12) for t in terms)
    drop = 1.0 - richer.rms / current.rms
    label = " and ".join(terms)
    if sigmas < SIGNIFICANT_SIGMA:
        return False, f"{label} left out: not significant ({sigmas:.1f} σ)"
    if drop < USEFUL_RMS_DROP:
        return False, f"{label} left out: RMS improves only {100 * drop:.1f} %"
    if _worse_conditioned(current, richer):
        return False, f"{label} left out: the fit becomes degenerate (σ of the intrinsics more than doubles)"
    return True, f"{label} used ({sigmas:.0f} σ, RMS −{100 * drop:.1f} %)"


def select_model(names: list[str], views: dict[str, ViewPoints], image_size: tuple[int, int],
                 notes: list[str] | None) -> Fit:
    """The ``"auto"`` model: greedy forward selection from k1 k2.

    Each round tries every remaining group (tangential p1 p2; k3) on top of the current model and
    adds the accepted one with the lowest RMS; trying both keeps a large missing k3 from hiding
    real tangential terms (and the reverse). The verdicts of the last round explain the rest.
    """
    current = fit_model("k1k2", names, views, image_size)
    added: frozenset[tuple[str, ...]] = frozenset()
    verdicts: dict[tuple[str, ...], str] = {}
    while True:
        accepted = []
        for terms in GROUPS:
            if terms in added:
                continue
            richer = fit_model(MODEL_OF[added | {terms}], names, views, image_size)
            ok, verdicts[terms] = _judge(current, richer, terms)
            if ok:
                accepted.append((richer.rms, terms, richer))
        if not accepted:
            break
        _, terms, current = min(accepted, key=lambda item: item[0])
        added = added | {terms}
        if notes is not None:
            notes.append(verdicts.pop(terms))
    if notes is not None:
        notes.extend(verdicts[t] for t in GROUPS if t not in added)
    return current


def corner_outliers(fit: Fit, views: dict[str, ViewPoints]) -> tuple[dict[str, np.ndarray], float]:
    """Corners beyond :data:`CORNER_OUTLIER_FACTOR` × the median residual (at least
    :data:`CORNER_OUTLIER_FLOOR_PX`), per view (``(M,)`` bool, only views that have some), and
    that threshold in px."""
    norms = residual_norms(fit, views)
    median = float(np.median(np.concatenate(list(norms.values()))))
    threshold = max(CORNER_OUTLIER_FACTOR * median, CORNER_OUTLIER_FLOOR_PX)
    return {n: r > threshold for n, r in norms.items() if (r > threshold).any()}, threshold


def view_outlier(fit: Fit) -> tuple[int, str] | None:
    """Index and reason of the worst view if it is an outlier: its error exceeds
    ``max(2 × median, median + 3 robust σ,`` :data:`VIEW_OUTLIER_FLOOR_PX` ``)``."""
    errors = fit.errors
    median = float(np.median(errors))
    robust_sigma = 1.4826 * float(np.median(np.abs(errors - median)))
    threshold = max(2.0 * median, median + 3.0 * robust_sigma, VIEW_OUTLIER_FLOOR_PX)
    worst = int(np.argmax(errors))
    if errors[worst] <= threshold:
        return None
    return worst, (
        f"outlier: reprojection error {errors[worst]:.2f} px, {errors[worst] / median:.1f}× the "
        f"median {median:.2f} px"
    )
