"""Sub-pixel corner refinement in a window that follows the board, checked on the saddle model.

A checkerboard corner is the crossing of two straight edges: every image gradient near it is
orthogonal to the line from the corner to where the gradient is (``cornerSubPix``'s and
Bouguet's ``cornerfinder`` condition). :func:`refine_corners_local` solves for the point that
best satisfies this over a window *centred* on the current estimate and iterates until the step
is below 0.01 px; blurred by any point-symmetric kernel the image stays symmetric under a
half-turn about the crossing, so the errors of the condition cancel when the window is centred
there. Measured against a quadratic saddle fit in the same window (mrgingham's, libcbdetect's
model), the gradient form matched the published intrinsics of the real Bouguet sets better
(fx within 0.5 px instead of 1.5 px) at the same accuracy on renders, so the saddle model is used
to *check* each corner instead (below).

Why the window follows the board: on a tilted board the projected squares are narrow in one
direction, so a square window in pixels (``cornerSubPix``) either reaches the neighbouring
squares' edges, which break the symmetry, or is too small to average the noise out. Here each
corner's window is the parallelogram spanned by its own projected square sides (from the
neighbouring corners): ``corner + s·u + t·v`` for ``|s|, |t| ≤`` :data:`WINDOW_SQUARES` (and at
most :data:`MAX_HALF_WINDOW_PX`), so it covers the same part of the board at any tilt, distance
and resolution, and never reaches another corner. In ``(s, t)`` the corner is a right-angle
crossing whatever the perspective.

A quadratic ``a s² + b s t + c t² + d s + e t + f`` fitted over each window says whether it is a
corner at all: a saddle (``4ac − b² < 0``), with a contrast comparable to the view's other
corners, that stayed near where the detector put it. Corners failing that (glare, a finger, a
shadow edge) are reported, so that the caller drops those corners instead of the whole view.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Half-size of the refinement window in projected squares (0.5 would touch the neighbours'
#: edges once blurred); 0.35 measured: synthetic tilt series 0.016–0.029 px mean error, the shared
#: Bouguet sets RMS 0.172 / 0.175 px with fx within 0.4 px of the published values.
WINDOW_SQUARES = 0.35
#: ... and at most this many pixels: on large squares (100+ px) a window of a third of a square
#: sampled at a few points per side would step over the edges, which are a few pixels wide.
MAX_HALF_WINDOW_PX = 20
#: A corner whose saddle contrast is below this fraction of the view's median is not trusted.
MIN_RELATIVE_CONTRAST = 0.25
#: A corner that wandered further than this (in squares) from the detector's estimate is lost.
MAX_SHIFT_SQUARES = 0.25
_MAX_ITERATIONS = 6
_STEP_DONE_PX = 0.01


@dataclass(frozen=True)
class Refined:
    """Refined corners and which of them are trustworthy.

    Attributes
    ----------
    points:
        ``(N, 2)`` float32 pixels, same order as the input.
    good:
        ``(N,)`` bool: a saddle of normal contrast that stayed near its start.
    """

    points: np.ndarray
    good: np.ndarray


def grid_axes(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projected square sides at each corner of a ``(rows, cols, 2)`` grid: ``(u, v)``, each
    ``(rows, cols, 2)``; ``u`` along the columns, ``v`` along the rows (central differences,
    one-sided on the border)."""
    u, v = np.empty_like(grid), np.empty_like(grid)
    u[:, 1:-1] = (grid[:, 2:] - grid[:, :-2]) / 2
    u[:, 0], u[:, -1] = grid[:, 1] - grid[:, 0], grid[:, -1] - grid[:, -2]
    v[1:-1] = (grid[2:] - grid[:-2]) / 2
    v[0], v[-1] = grid[1] - grid[0], grid[-1] - grid[-2]
    return u, v


def _samples(u: np.ndarray, v: np.ndarray, half: float) -> tuple[np.ndarray, float]:
    """Window sample offsets in squares, ``(n*n, 2)``, and the half-size used: ``half`` squares,
    but at most :data:`MAX_HALF_WINDOW_PX` along the longest projected side, sampled at about one
    point per pixel (9 to 2 × MAX + 1 per side)."""
    longest = float(max(np.linalg.norm(u, axis=1).max(), np.linalg.norm(v, axis=1).max()))
    half = min(half, MAX_HALF_WINDOW_PX / max(longest, 1e-9))
    n = int(np.clip(2 * round(half * longest) + 1, 9, 2 * MAX_HALF_WINDOW_PX + 1))
    s = np.linspace(-half, half, n)
    grid_s, grid_t = np.meshgrid(s, s)
    return np.column_stack([grid_s.ravel(), grid_t.ravel()]), half


def _window_points(q: np.ndarray, u: np.ndarray, v: np.ndarray,
                   st: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(N, n*n)`` x and y of every corner's window samples."""
    px = q[:, None, 0] + st[None, :, 0] * u[:, None, 0] + st[None, :, 1] * v[:, None, 0]
    py = q[:, None, 1] + st[None, :, 0] * u[:, None, 1] + st[None, :, 1] * v[:, None, 1]
    return px, py


def _sample(image: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    return cv2.remap(image, px.astype(np.float32), py.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float64)


def _orthogonality_step(gx: np.ndarray, gy: np.ndarray, px: np.ndarray, py: np.ndarray,
                        weights: np.ndarray) -> np.ndarray:
    """The point ``q`` minimising ``Σ w (g · (p − q))²`` over each window, ``(N, 2)``."""
    ax, ay = _sample(gx, px, py), _sample(gy, px, py)
    wxx, wxy, wyy = (weights * ax * ax).sum(1), (weights * ax * ay).sum(1), (weights * ay * ay).sum(1)
    bx = (weights * (ax * ax * px + ax * ay * py)).sum(1)
    by = (weights * (ax * ay * px + ay * ay * py)).sum(1)
    det = wxx * wyy - wxy ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.column_stack([(wyy * bx - wxy * by) / det, (wxx * by - wxy * bx) / det])


def _is_corner(image: np.ndarray, q: np.ndarray, u: np.ndarray, v: np.ndarray, st: np.ndarray,
               weights: np.ndarray) -> np.ndarray:
    """The saddle test: the quadratic fitted over each window is a saddle whose contrast is
    comparable to the other corners' (``(N,)`` bool)."""
    px, py = _window_points(q, u, v, st)
    s, t = st[:, 0], st[:, 1]
    root = np.sqrt(weights)
    design = np.column_stack([s * s, s * t, t * t, s, t, np.ones_like(s)]) * root[:, None]
    # einsum, not @: OpenBLAS's threaded product of these thin matrices is 10× slower on a busy machine.
    a, b, c, *_ = np.einsum("kn,cn->kc", np.linalg.pinv(design), _sample(image, px, py) * root[None, :])
    saddle = 4 * a * c - b * b < 0
    contrast = np.abs(b)
    typical = float(np.median(contrast[saddle])) if saddle.any() else 0.0
    return saddle & (contrast >= MIN_RELATIVE_CONTRAST * typical)


def _shift_in_squares(moved: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(ds, dt)`` with ``moved = ds·u + dt·v`` per corner, ``(N, 2)``."""
    cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.column_stack([(moved[:, 0] * v[:, 1] - moved[:, 1] * v[:, 0]) / cross,
                                (u[:, 0] * moved[:, 1] - u[:, 1] * moved[:, 0]) / cross])


def refine_corners_local(gray: np.ndarray, points: np.ndarray, u: np.ndarray, v: np.ndarray, *,
                         half: float = WINDOW_SQUARES) -> Refined:
    """Refine corners ``points`` ``(N, 2)`` whose projected square sides are ``u``, ``v`` ``(N, 2)``.

    ``gray`` is ``(H, W)`` uint8 or float. Works on any set of corners (a full grid or the
    visible part of a ChArUco board) as long as each has its ``u`` and ``v``. ``half`` is the
    window's half-size in squares (smaller on a ChArUco board: the markers must stay outside).
    """
    image = np.asarray(gray, np.float32)
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    gy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    start = np.asarray(points, np.float64).reshape(-1, 2)
    q = start.copy()
    st, half = _samples(u, v, half)
    # Gaussian weights over the window (σ = half the window) favour the part nearest the corner.
    weights = np.exp(-(st ** 2).sum(axis=1) / (2 * (half / 2) ** 2))
    active = np.ones(len(q), bool)
    for _ in range(_MAX_ITERATIONS):
        px, py = _window_points(q[active], u[active], v[active], st)
        new = _orthogonality_step(gx, gy, px, py, weights)
        finite = np.isfinite(new).all(axis=1)
        step = np.where(finite[:, None], new - q[active], 0.0)
        q[active] += step
        moving = finite & (np.linalg.norm(step, axis=1) >= _STEP_DONE_PX)
        active[np.flatnonzero(active)[~moving]] = False
        if not active.any():
            break
    near = np.all(np.abs(np.nan_to_num(_shift_in_squares(q - start, u, v), nan=np.inf))
                  <= MAX_SHIFT_SQUARES, axis=1)
    good = near & _is_corner(image, q, u, v, st, weights)
    return Refined(q.astype(np.float32), good)


def refine_grid(gray: np.ndarray, corners: np.ndarray, rows: int, cols: int) -> Refined:
    """:func:`refine_corners_local` for a full ``rows × cols`` grid of corners ``(rows*cols, 2)``."""
    grid = np.asarray(corners, np.float64).reshape(rows, cols, 2)
    u, v = grid_axes(grid)
    return refine_corners_local(gray, grid.reshape(-1, 2), u.reshape(-1, 2), v.reshape(-1, 2))
