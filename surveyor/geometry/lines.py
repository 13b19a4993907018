"""World lines from relative poses, and points closest to a set of lines.

A reference camera at ``C_ref`` with attitude ``R_wc_ref`` and a relative pose ``R, t``
(``x_query = R x_ref + t``, see :mod:`surveyor.geometry.relpose`) put the query camera on the
line ``X(s) = C_ref + s · d`` with ``d = R_wc_ref @ (-R.T @ t)`` (unit) and, for a correct pose,
``s > 0`` (``s`` is the unknown distance in metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surveyor.geometry.relpose import RelativePose


@dataclass(frozen=True)
class WorldLine:
    """A line ``origin + s · direction`` in the world frame (metres).

    Attributes
    ----------
    origin:
        ``(3,)`` reference camera centre.
    direction:
        ``(3,)`` unit direction towards the query.
    weight:
        Non-negative weight in weighted solvers (1 by default).
    """

    origin: np.ndarray
    direction: np.ndarray
    weight: float = 1.0


def line_from_pose(
    C_ref: np.ndarray, R_wc_ref: np.ndarray, pose: RelativePose, weight: float = 1.0, raw: bool = False
) -> WorldLine:
    """The world line on which ``pose`` puts the query (see the module docstring).

    ``raw`` uses the pose before refinement (the paper's pipeline).
    """
    d = np.asarray(R_wc_ref, np.float64) @ pose.query_direction_ref(raw)
    return WorldLine(np.asarray(C_ref, np.float64).copy(), d / np.linalg.norm(d), float(weight))


def _stack(lines: list[WorldLine]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    origins = np.array([ln.origin for ln in lines], np.float64).reshape(-1, 3)
    directions = np.array([ln.direction for ln in lines], np.float64).reshape(-1, 3)
    weights = np.array([ln.weight for ln in lines], np.float64)
    return origins, directions, weights


def line_parameters(point: np.ndarray, lines: list[WorldLine]) -> np.ndarray:
    """``(k,)`` signed parameter ``s`` of the foot of ``point`` on each line (metres)."""
    origins, directions, _ = _stack(lines)
    return np.einsum("ij,ij->i", np.asarray(point) - origins, directions)


def point_line_distances(point: np.ndarray, lines: list[WorldLine]) -> np.ndarray:
    """``(k,)`` distances (metres) of ``point`` to each (infinite) line."""
    origins, directions, _ = _stack(lines)
    rel = np.asarray(point) - origins
    along = np.einsum("ij,ij->i", rel, directions)
    return np.linalg.norm(rel - along[:, None] * directions, axis=1)


@dataclass(frozen=True)
class LinePoint:
    """Result of :func:`least_squares_point`.

    Attributes
    ----------
    point:
        ``(3,)`` the point of least (weighted) squared distance to the lines.
    params:
        ``(k,)`` line parameters ``α_k`` of the feet of the perpendiculars (Eq. 38/42).
    rank:
        Numerical rank of the ``3k × (3 + k)`` system (``3 + k`` when the solution is unique).
    singular_values:
        Of the (weighted) system, descending.
    note:
        Empty, or what was done about a rank deficiency.
    """

    point: np.ndarray
    params: np.ndarray
    rank: int
    singular_values: np.ndarray
    note: str = ""

    @property
    def unique(self) -> bool:
        return self.rank == 3 + len(self.params)


def least_squares_point(lines: list[WorldLine], weighted: bool = False, rcond: float = 1e-9) -> LinePoint:
    """Point of least squared distance to ``k ≥ 1`` lines: the paper's 3D RLM (Eq. 24–42).

    Solves ``Φ φ = p`` with ``Φ = [I₃ | -d_k e_kᵀ]`` stacked over the lines (``3k × (3 + k)``),
    ``φ = (X, Y, Z, α_1 … α_k)`` and ``p`` the stacked origins, by the SVD pseudo-inverse
    (Eq. 36/40), which also covers rank deficiency. Coordinates are centred on the origins'
    centroid first, so in the rank-deficient cases the minimum-norm solution is the one nearest
    that centroid rather than the world origin:

    - one line → its origin (nothing else is known);
    - parallel lines → the point on the line of solutions nearest the origins' centroid.

    Parameters
    ----------
    lines:
        The lines; with ``weighted`` their ``weight`` scales each line's three rows by
        ``sqrt(weight)``.
    rcond:
        Relative cut-off of singular values (of the largest).
    """
    if not lines:
        raise ValueError("least_squares_point needs at least one line")
    origins, directions, weights = _stack(lines)
    if not (np.isfinite(origins).all() and np.isfinite(directions).all()):
        raise ValueError("line origins and directions must be finite")
    k = len(lines)
    centre = origins.mean(axis=0)
    phi = np.zeros((3 * k, 3 + k))
    for i in range(k):
        phi[3 * i : 3 * i + 3, :3] = np.eye(3)
        phi[3 * i : 3 * i + 3, 3 + i] = -directions[i]
    p = (origins - centre).reshape(-1)
    if weighted:
        root = np.sqrt(np.repeat(np.clip(weights, 0.0, None), 3))
        phi, p = phi * root[:, None], p * root
    U, S, Vt = np.linalg.svd(phi, full_matrices=False)
    keep = rcond * S[0] < S
    rank = int(keep.sum())
    solution = Vt[keep].T @ ((U[:, keep].T @ p) / S[keep])
    note = ""
    if rank < 3 + k:
        note = (
            "one line: its origin"
            if k == 1
            else "rank-deficient (parallel lines): the solution nearest the references"
        )
    return LinePoint(solution[:3] + centre, solution[3:], rank, S, note)


def floor_intersection(a: WorldLine, b: WorldLine, min_sin: float = 1e-6) -> np.ndarray | None:
    """Intersection ``(2,)`` of the floor (x, y) projections of two lines, or ``None`` if parallel."""
    pa, pb = a.origin[:2], b.origin[:2]
    da, db = a.direction[:2], b.direction[:2]
    na, nb = np.linalg.norm(da), np.linalg.norm(db)
    if na < 1e-9 or nb < 1e-9:
        return None
    da, db = da / na, db / nb
    cross = da[0] * db[1] - da[1] * db[0]
    if abs(cross) < min_sin:
        return None
    diff = pb - pa
    s = (diff[0] * db[1] - diff[1] * db[0]) / cross
    return pa + s * da


def floor_distances(point_xy: np.ndarray, lines: list[WorldLine]) -> np.ndarray:
    """``(k,)`` distances in the floor plane of ``point_xy`` to the lines' projections (metres)."""
    out = np.empty(len(lines))
    for i, ln in enumerate(lines):
        d = ln.direction[:2]
        n = np.linalg.norm(d)
        rel = np.asarray(point_xy) - ln.origin[:2]
        out[i] = np.linalg.norm(rel) if n < 1e-9 else abs(rel[0] * d[1] - rel[1] * d[0]) / n
    return out
