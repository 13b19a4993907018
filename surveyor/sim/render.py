"""Ray casting against axis-aligned rectangles, and texture sampling with mip levels.

The scene is a list of :class:`Surface` rectangles, each perpendicular to a world axis and
visible from one side (its normal). Casting is analytic: per axis and facing side, the ray
parameter to each plane, then a range test on the two other coordinates. Pixels of one camera
share their ray directions in the camera frame (:func:`camera_rays`, cached), so a render is a
rotation of the cached rays, the cast and one ``cv2.remap`` per (surface, mip level).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import cv2
import numpy as np

from surveyor.geometry.camera import CameraModel
from surveyor.sim.textures import MIP_LEVELS, Texture

#: Bias on the mip level. The pyramid's Gaussian pre-filter already band-limits each level
#: below its texel rate, and the level follows the footprint's long axis; −1 makes renders match
#: 2–3× supersampled ones in high-frequency energy (0 is visibly soft, no mips sparkle at 1.7×).
MIP_BIAS = -1.0
_MIN_COS = 0.03


@dataclass(frozen=True, eq=False)
class Surface:
    """A textured, one-sided, axis-aligned rectangle.

    Attributes
    ----------
    name:
        Human-readable, e.g. ``"corridor south wall"``.
    axis:
        Index (0, 1, 2 = X, Y, Z) of the world axis the rectangle is perpendicular to.
    sign:
        ``+1`` or ``-1``: the visible side's normal is ``sign · e_axis``.
    coord:
        The plane's coordinate on ``axis`` (metres).
    lo, hi:
        Extent on the two other axes in increasing axis order (metres), e.g. for ``axis = 0``:
        ``lo = (y_min, z_min)``, ``hi = (y_max, z_max)``.
    origin, u, v:
        Texture frame: texel ``(col, row)`` sits at ``origin + (col + ½)·τ·u + (row + ½)·τ·v``
        (``τ`` = texel size); ``u`` and ``v`` are unit world vectors in the plane.
    texture:
        The surface's mip-mapped texture.
    shade:
        Constant brightness factor of the surface (stands in for light direction).
    """

    name: str
    axis: int
    sign: int
    coord: float
    lo: tuple[float, float]
    hi: tuple[float, float]
    origin: tuple[float, float, float]
    u: tuple[float, float, float]
    v: tuple[float, float, float]
    texture: Texture
    shade: float = 1.0

    @property
    def normal(self) -> np.ndarray:
        n = np.zeros(3)
        n[self.axis] = self.sign
        return n


@dataclass(frozen=True, eq=False)
class Lighting:
    """A world-anchored change of illumination (lamps off or on, daylight through a door).

    The radiance at a surface point ``p`` is multiplied by
    ``max(0.05, 1 + Σ_i gain_i · exp(−|p − centre_i|² / (2 radius_i²)))``.

    Attributes
    ----------
    centres:
        ``(M, 3)`` world points, metres.
    radii:
        ``(M,)`` metres.
    gains:
        ``(M,)`` relative brightness change at each centre (−0.3 = 30 % darker).
    """

    centres: np.ndarray
    radii: np.ndarray
    gains: np.ndarray

    @classmethod
    def random(cls, rng: np.random.Generator, strength: float,
               extent: tuple[float, float, float, float], count: int = 12) -> Lighting:
        """``count`` blobs of radius 1.5–5 m over the plan ``extent = (x0, x1, y0, y1)``, gains
        uniform in ``±strength``, at 0–3 m height."""
        x0, x1, y0, y1 = extent
        centres = np.column_stack([rng.uniform(x0, x1, count), rng.uniform(y0, y1, count),
                                   rng.uniform(0.0, 3.0, count)])
        return cls(centres, rng.uniform(1.5, 5.0, count), rng.uniform(-strength, strength, count))

    def gain(self, points: np.ndarray) -> np.ndarray:
        """Brightness factor at ``(N, 3)`` world points, float32 ``(N,)``."""
        p = np.asarray(points, np.float32)
        total = np.ones(len(p), np.float32)
        for centre, radius, g in zip(self.centres, self.radii, self.gains, strict=True):
            d2 = np.sum((p - centre.astype(np.float32)) ** 2, axis=1)
            total += np.float32(g) * np.exp(d2 * np.float32(-0.5 / radius**2))
        return np.maximum(total, np.float32(0.05))


def _canonical(camera: CameraModel) -> CameraModel:
    """The camera with its distortion as a tuple of floats: hashable, so caches can key on it
    (a caller may have built it with a list or an array)."""
    return replace(camera, dist=tuple(float(d) for d in camera.dist))


def camera_rays(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions (camera frame) of every pixel, and each pixel's angular size.

    Cached per camera (the first call for a 912×684 camera takes about a second).

    Returns
    -------
    rays:
        float64 ``(H·W, 3)``, row-major over the image, through pixel centres ``(u, v)`` with
        integer ``u, v`` (OpenCV's convention), lens distortion inverted.
    pixel_angle:
        float32 ``(H·W,)``: the larger angular pixel pitch (radians) at that pixel, from the
        spacing of neighbouring rays (distortion included); sets the mip level.
    """
    return _camera_rays(_canonical(camera))


@functools.lru_cache(maxsize=8)
def _camera_rays(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    # OpenCV's fixed-point inverse as the starting point (it stalls at tenths of a pixel in the
    # corners of strongly distorted lenses such as the paper's); Newton steps finish the job.
    criteria = (cv2.TERM_CRITERIA_COUNT, 10, 0.0)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x spells the criteria variant this way
        normalised = cv2.undistortPointsIter(pixels, camera.K, camera.dist_array, None, None, criteria)
    else:
        normalised = cv2.undistortPoints(pixels, camera.K, camera.dist_array, R=None, P=None,
                                         criteria=criteria)
    xy = _refine_undistorted(normalised.reshape(-1, 2), pixels.reshape(-1, 2), camera)
    rays = np.column_stack([xy, np.ones(len(xy))])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    grid = rays.reshape(camera.height, camera.width, 3)
    du = np.linalg.norm(np.gradient(grid, axis=1), axis=2)
    dv = np.linalg.norm(np.gradient(grid, axis=0), axis=2)
    pixel_angle = np.maximum(du, dv).astype(np.float32).ravel()
    rays.setflags(write=False)
    pixel_angle.setflags(write=False)
    return rays, pixel_angle


def camera_rays_f32(camera: CameraModel) -> np.ndarray:
    """:func:`camera_rays` directions as float32 ``(H·W, 3)`` (what renders cast with)."""
    return _camera_rays_f32(_canonical(camera))


@functools.lru_cache(maxsize=8)
def _camera_rays_f32(camera: CameraModel) -> np.ndarray:
    rays = _camera_rays(camera)[0].astype(np.float32)
    rays.setflags(write=False)
    return rays


def _distort(xy: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Pixel positions of undistorted normalised points ``(N, 2)`` through the camera's lens.

    OpenCV's model (radial, tangential, rational and thin-prism terms) written out in numpy:
    ``cv2.projectPoints`` is ~50× slower on a whole pixel grid. Tilted sensors (14
    coefficients) go through ``cv2.projectPoints``.
    """
    d = np.zeros(12)
    d[: min(len(camera.dist), 12)] = camera.dist[:12]
    if len(camera.dist) == 14 and any(camera.dist[12:]):
        pts = np.column_stack([xy, np.ones(len(xy))]).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), camera.K, camera.dist_array)
        return uv.reshape(-1, 2)
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    return np.column_stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy])


def _refine_undistorted(xy: np.ndarray, pixels: np.ndarray, camera: CameraModel,
                        tolerance_px: float = 1e-7, max_iterations: int = 10) -> np.ndarray:
    """Newton steps on ``distort(xy) = pixels`` until every pixel is within ``tolerance_px``.

    OpenCV's fixed-point inverse stalls at up to 0.3 px in the corners of the paper's lens.
    """
    xy = xy.copy()
    active = np.arange(len(xy))
    h = 1e-7
    for _ in range(max_iterations):
        f = _distort(xy[active], camera)
        r = pixels[active] - f
        still = np.abs(r).max(axis=1) > tolerance_px
        active, f, r = active[still], f[still], r[still]
        if not len(active):
            break
        p = xy[active]
        fx = (_distort(p + np.array([h, 0.0]), camera) - f) / h
        fy = (_distort(p + np.array([0.0, h]), camera) - f) / h
        det = fx[:, 0] * fy[:, 1] - fy[:, 0] * fx[:, 1]
        xy[active] = p + np.column_stack([fy[:, 1] * r[:, 0] - fy[:, 0] * r[:, 1],
                                          -fx[:, 1] * r[:, 0] + fx[:, 0] * r[:, 1]]) / det[:, None]
    return xy


class SceneGeometry:
    """The surfaces of a scene packed for vectorised casting."""

    def __init__(self, surfaces: list[Surface]) -> None:
        if not 0 < len(surfaces) < 4000:  # the texture-lookup keys are int16
            raise ValueError(f"a scene needs 1…3999 surfaces, got {len(surfaces)}")
        self.surfaces = list(surfaces)
        self.axis = np.array([s.axis for s in surfaces])
        self.sign = np.array([s.sign for s in surfaces])
        self.coord = np.array([s.coord for s in surfaces], np.float64)
        self.lo = np.array([s.lo for s in surfaces], np.float64)
        self.hi = np.array([s.hi for s in surfaces], np.float64)
        self.origin = np.array([s.origin for s in surfaces], np.float64)
        self.u = np.array([s.u for s in surfaces], np.float64)
        self.v = np.array([s.v for s in surfaces], np.float64)
        self.texel = np.array([s.texture.texel_m for s in surfaces], np.float32)
        self.shade = np.array([s.shade for s in surfaces], np.float32)
        # A vertical surface spanning the whole storey needs no height test: a ray leaving the
        # storey's height meets the floor or the ceiling first.
        z_lo = min((s.coord for s in surfaces if s.axis == 2), default=-np.inf)
        z_hi = max((s.coord for s in surfaces if s.axis == 2), default=np.inf)
        self.full_height = np.array([s.axis != 2 and s.lo[1] <= z_lo and s.hi[1] >= z_hi for s in surfaces])

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hit of rays from one origin.

        Parameters
        ----------
        origin:
            ``(3,)`` world point, metres.
        dirs:
            ``(N, 3)`` world directions (any length; ``t`` is in units of their length). The
            arithmetic runs in their dtype: float32 for renders, float64 for exact single rays.

        Returns
        -------
        t:
            ``(N,)`` ray parameter of the hit (dtype of ``dirs``), ``inf`` where nothing is hit.
        index:
            int32 ``(N,)`` surface index, ``-1`` where nothing is hit.
        """
        origin = np.asarray(origin, np.float64)
        dtype = np.float32 if dirs.dtype == np.float32 else np.float64
        n = len(dirs)
        t_best = np.full(n, np.inf, dtype)
        idx_best = np.full(n, -1, np.int32)
        # Only planes the origin is in front of can be seen, and only by rays heading towards them.
        in_front = (origin[self.axis] - self.coord) * self.sign > 0
        columns = np.ascontiguousarray(dirs.T)  # 1-D gathers from contiguous rows are fast
        for axis in range(3):
            o1, o2 = [a for a in range(3) if a != axis]
            d_axis = columns[axis]
            for sign in (1, -1):
                group = np.flatnonzero(in_front & (self.axis == axis) & (self.sign == sign))
                if not len(group):
                    continue
                rays = np.flatnonzero(d_axis * sign < 0)
                if not len(rays):
                    continue
                inv = (1.0 / d_axis.take(rays)).astype(dtype, copy=False)
                # Ray slopes: a ray meets the plane ``x_axis = c`` at
                # ``x_o = origin_o + (c − origin_axis) · slope_o``, so each rectangle's range test
                # is two comparisons of the slopes against per-rectangle constants.
                slope1, slope2 = columns[o1].take(rays) * inv, columns[o2].take(rays) * inv
                delta = self.coord[group] - origin[axis]
                # Each rectangle's extent as a range of slopes (division by delta flips the
                # order when the plane lies on the negative side).
                lo = (self.lo[group] - origin[[o1, o2]]) / delta[:, None]
                hi = (self.hi[group] - origin[[o1, o2]]) / delta[:, None]
                # Python floats: compared with float32 slopes they do not upcast the arrays.
                s_min, s_max = np.minimum(lo, hi).tolist(), np.maximum(lo, hi).tolist()
                idx_group = np.full(len(rays), -1, np.int32)
                # Far to near, overwriting: the nearest hit of the group wins without a depth test.
                for g in np.argsort(-np.abs(delta)):
                    k = group[g]
                    ok = slope1 >= s_min[g][0]
                    ok &= slope1 <= s_max[g][0]
                    if not self.full_height[k]:
                        ok &= slope2 >= s_min[g][1]
                        ok &= slope2 <= s_max[g][1]
                    idx_group[ok] = k
                # Distances of the group's hits (inf where none), merged with the other groups'.
                offsets = np.append(np.inf, self.coord - origin[axis]).astype(dtype)
                t_group = np.abs(offsets.take(idx_group + 1) * inv)
                better = t_group < t_best.take(rays)
                t_best[rays[better]] = t_group[better]
                idx_best[rays[better]] = idx_group[better]
        return t_best, idx_best

    def shade_pixels(self, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray, index: np.ndarray,
                     pixel_angle: np.ndarray, lighting: Lighting | None = None) -> np.ndarray:
        """Colour of every hit: trilinear (mip) texture lookup times the surface shade (and the
        ``lighting`` gain at the hit point, if given).

        ``dirs`` must be unit vectors here (the footprint uses ``t`` as a distance).
        Returns float32 ``(N, 3)`` BGR in grey levels; misses are black.
        """
        out = np.zeros((len(dirs), 3), np.float32)
        # int16 keys: numpy sorts them with a linear-time radix sort.
        order = np.argsort(index.astype(np.int16), kind="stable")
        bounds = np.flatnonzero(np.diff(index[order])) + 1
        for chunk in np.split(order, bounds):
            k = int(index[chunk[0]])
            if k >= 0:
                out[chunk] = self._shade_surface(k, origin, dirs[chunk], t[chunk], pixel_angle[chunk])
        if lighting is not None:
            hit = np.isfinite(t)
            points = origin + t[hit, None].astype(np.float64) * dirs[hit]
            out[hit] *= lighting.gain(points)[:, None]
        return out

    def _shade_surface(self, k: int, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray,
                       pixel_angle: np.ndarray) -> np.ndarray:
        """Trilinear texture lookup for the rays ``dirs`` that hit surface ``k`` at ``t``."""
        surface = self.surfaces[k]
        texture = surface.texture
        t = t.astype(np.float32, copy=False)
        # Hit point relative to the texture origin; small numbers keep float32 precise.
        rel = dirs * t[:, None]
        rel += (origin - self.origin[k]).astype(np.float32)
        s = rel @ self.u[k].astype(np.float32)
        r = rel @ self.v[k].astype(np.float32)
        cos = np.abs(dirs[:, self.axis[k]])
        np.maximum(cos, np.float32(_MIN_COS), out=cos)
        # Footprint of a pixel on the surface (long axis) in level-0 texels → mip level.
        level = np.log2(t * pixel_angle / (cos * np.float32(texture.texel_m)))
        level += np.float32(MIP_BIAS)
        np.clip(level, 0, MIP_LEVELS, out=level)
        level0 = np.minimum(level.astype(np.int8), MIP_LEVELS - 1)
        frac = (level - level0)[:, None]
        colour = np.empty((len(dirs), 3), np.float32)
        present = np.flatnonzero(np.bincount(level0, minlength=MIP_LEVELS))
        for lev in present:
            sel = slice(None) if len(present) == 1 else np.flatnonzero(level0 == lev)
            lower, upper = (_sample(texture.levels[lv], s[sel], r[sel], texture.texel_m, int(lv))
                            for lv in (lev, lev + 1))
            upper -= lower
            upper *= frac[sel]
            upper += lower
            colour[sel] = upper
        colour *= self.shade[k]
        return colour


_REMAP_WIDTH = 4096  # cv2.remap needs maps narrower than SHRT_MAX: sample points in rows of this


def _sample(image: np.ndarray, s: np.ndarray, r: np.ndarray, texel_m: float, level: int) -> np.ndarray:
    """Bilinear samples of mip ``level`` (``image``) of a texture with level-0 texels of
    ``texel_m`` at surface coordinates ``(s, r)`` in metres; float32 ``(n, 3)``.

    Level-0 texel ``j`` is centred at ``(j + ½)·texel_m``. ``cv2.pyrDown`` keeps the even
    samples, so level-``L`` texel ``i`` is centred on level-0 texel ``2^L·i``: the texel
    coordinate at level ``L`` is ``(s / texel_m − ½) / 2^L`` (not ``s / (2^L texel_m) − ½``, which
    would shift coarse levels by up to half a coarse texel and move features between views).
    """
    n = len(s)
    rows = -(-n // _REMAP_WIDTH)
    width = min(n, _REMAP_WIDTH)
    scale = np.float32(1.0 / (texel_m * 2**level))
    offset = np.float32(0.5 / 2**level)
    map_x = np.empty(rows * width, np.float32)
    map_y = np.empty(rows * width, np.float32)
    np.multiply(s, scale, out=map_x[:n])
    np.multiply(r, scale, out=map_y[:n])
    map_x[:n] -= offset
    map_y[:n] -= offset
    map_x[n:] = 0.0
    map_y[n:] = 0.0
    out = cv2.remap(image, map_x.reshape(rows, width), map_y.reshape(rows, width), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)[:n].astype(np.float32)
