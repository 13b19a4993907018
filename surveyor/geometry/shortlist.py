"""Choosing which retrieved references to pose: sensor-aided filtering and spatial diversity.

Two steps between the ranking of :mod:`surveyor.geometry.retrieval` and the pose stage:

* :func:`facing_references` — with the query phone's attitude, a reference whose optical axis
  points more than ``max_angle_deg`` away from the query's cannot show the same scene and is no
  candidate (what an image-only system cannot know; the e-compass heading is good to a few
  degrees, far inside any useful cone).
* :func:`diverse_selection` — among the geometrically verified candidates, the best-verified one
  first, then the best-verified of those far enough from the ones already chosen. A sequential
  database (a walk, a video) ranks neighbours 1 cm apart together; their lines to the query are
  nearly parallel and their baseline too short to triangulate, so the best ``k`` by score carry
  almost no geometry. The minimum distance is a share of the verified candidates' own spread, so
  the rule is scale-free.
* :func:`verified_enough`, :func:`verification_stop` — when the verification of a shortlist may
  stop early.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

#: The share of the candidates' spread that :func:`diverse_selection` wants between the posed ones
#: (and :func:`verification_stop` waits for).
SPREAD_SHARE = 0.2


def facing_references(reference_R_wc: np.ndarray, prior_R_wc: np.ndarray, max_angle_deg: float) -> np.ndarray:
    """``(N,)`` bool: references whose optical axis is within ``max_angle_deg`` of the query's.

    ``reference_R_wc`` is ``(N, 3, 3)`` (camera → world), ``prior_R_wc`` the query's ``(3, 3)``
    attitude; the optical axis is the third column.
    """
    axes = np.asarray(reference_R_wc, float)[:, :, 2]
    query_axis = np.asarray(prior_R_wc, float)[:, 2]
    return axes @ query_axis >= math.cos(math.radians(max_angle_deg))


def diverse_selection(
    positions: np.ndarray,
    inliers: Sequence[float],
    count: int,
    *,
    min_inliers: int = 15,
    spread_share: float = SPREAD_SHARE,
    strong_share: float = 0.25,
) -> list[int]:
    """Indices (into ``positions``) of up to ``count`` candidates, best first, spread in space.

    Parameters
    ----------
    positions:
        ``(M, 3)`` labelled centres of the verified candidates.
    inliers:
        Their verification inliers (the evidence that a candidate shows the query's scene).
    count:
        How many to return (fewer only if there are fewer candidates).
    min_inliers:
        Candidates below this are "weak": used only when the strong ones run out.
    strong_share:
        Candidates below this share of the best-verified one's inliers are weak too: a handful of
        inliers beside hundreds is a look-alike (another floor, a repeated texture), and the
        spread must not be measured from it (it would be chosen first, for being far).
    spread_share:
        A strong candidate closer than this share of the strong candidates' spread (largest
        distance from the best one) to an already chosen one waits until no farther one is left.

    Returns
    -------
    list[int]
        The best-verified candidate first, then the best-verified of those at least the minimum
        distance from every chosen one, then (to fill ``count``) the remaining strong ones and
        finally the weak ones, each by inliers.
    """
    positions = np.asarray(positions, float).reshape(-1, 3)
    inl = np.asarray(inliers, float)
    order = [int(i) for i in np.argsort(-inl, kind="stable")]
    if not order:
        return []
    floor = max(min_inliers, strong_share * inl.max())
    strong = [i for i in order if inl[i] >= floor]
    weak = [i for i in order if inl[i] < floor]
    if not strong:
        return order[:count]
    spread = float(np.max(np.linalg.norm(positions[strong] - positions[strong[0]], axis=1)))
    chosen = _spaced(positions, strong, count, spread_share * spread)
    rest = [i for i in strong if i not in chosen] + weak
    return (chosen + rest)[:count]


def _spaced(positions: np.ndarray, order: list[int], count: int, min_dist: float) -> list[int]:
    """The first of ``order``, then each next one at least ``min_dist`` from every one taken,
    up to ``count`` (greedily, in that order)."""
    chosen = order[:1]
    for i in order[1:]:
        if len(chosen) >= count:
            break
        if np.min(np.linalg.norm(positions[chosen] - positions[i], axis=1)) >= min_dist:
            chosen.append(i)
    return chosen


def verified_enough(
    positions: np.ndarray, inliers: Sequence[float], count: int, *, min_inliers: float, min_dist: float
) -> bool:
    """Whether the candidates verified so far leave nothing for the rest of the shortlist to add.

    ``True`` once ``2 × count`` of them have ``min_inliers`` and ``count`` of those strong ones are
    at least ``min_dist`` apart from each other (taken greedily in verification order), so the
    spatial diversity of :func:`diverse_selection` is already available. ``positions``: ``(M, 3)``
    labelled centres of the verified candidates, ``inliers`` theirs.
    """
    strong = [int(i) for i in np.flatnonzero(np.asarray(inliers, float) >= min_inliers)]
    if len(strong) < 2 * count:
        return False
    return len(_spaced(np.asarray(positions, float).reshape(-1, 3), strong, count, min_dist)) >= count


def verification_stop(
    reference_C_w: np.ndarray,
    shortlist: Sequence[int],
    count: int,
    min_inliers: float,
    spread_share: float = SPREAD_SHARE,
) -> Callable[[list], bool]:
    """The ``enough`` rule of :func:`~surveyor.geometry.retrieval.verify_candidates` for a
    shortlist (indices into ``reference_C_w``, best-ranked first): :func:`verified_enough` with
    ``count`` (the references to pose), ``min_inliers`` (strong: the pipeline gives twice what a
    trusted pair needs) and a distance of ``spread_share`` (that of :func:`diverse_selection`) of
    the shortlist's own spread (largest distance from its first candidate), fixed before any
    verification so that the rule cannot be moved by what is verified."""
    C_w = np.asarray(reference_C_w, float)
    pos = C_w[list(shortlist)]
    min_dist = spread_share * float(np.max(np.linalg.norm(pos - pos[0], axis=1))) if len(pos) else 0.0

    def enough(done: list) -> bool:
        positions = C_w[[v.reference_index for v in done]]
        return verified_enough(positions, [v.inliers for v in done], count, min_inliers=min_inliers,
                               min_dist=min_dist)

    return enough
