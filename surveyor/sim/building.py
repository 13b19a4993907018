"""The virtual building: one floor after the paper's scene II (a corridor opening into a hall).

World frame: Z up, metres, floor at ``z = 0``, ceiling at :data:`CEILING_M`. The corridor runs
along +X (heading 1 looks down it), the square hall continues it::

      y
      ^        corridor x 0…28.8, y ±1.5          hall x 28.8…40.8, y ±6
      |   ____________________________________ ________________
      |  |  pilasters, doors on both walls    |   [col]  [col] |
      +--|- - - C01 … C08 (3.6 m) - - - - - - -  dense a…x     |  -> x
         |____________________________________|   [col]  [col] |
                                              |________________|

Surfaces are textured procedurally (:mod:`surveyor.sim.textures`) from ``seed``; rendering is
ray casting (:mod:`surveyor.sim.render`) through the lens model of a :class:`CameraModel`, so
the images show that camera's distortion exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from surveyor.geometry.camera import CameraModel, paper_camera
from surveyor.sim import textures as tx
from surveyor.sim.render import Lighting, SceneGeometry, Surface, camera_rays, camera_rays_f32
from surveyor.survey.plan import (
    CORRIDOR_SPACING_M,
    DEFAULT_CAMERA_HEIGHT_M,
    DENSE_SPACING_M,
    GridPoint,
    line_of_points,
    paper_dense_block,
)

CEILING_M = 3.0
CORRIDOR = (0.0, 28.8, -1.5, 1.5)
"""Corridor free space ``(x_min, x_max, y_min, y_max)``, metres."""
HALL = (28.8, 40.8, -6.0, 6.0)
"""Hall free space ``(x_min, x_max, y_min, y_max)``, metres."""
COLUMNS = ((31.2, -3.6), (38.4, -3.6), (31.2, 3.6), (38.4, 3.6))
"""Centres of the hall's square columns, metres."""
COLUMN_HALF_M = 0.25
PILASTERS = ((7.2, -1), (14.4, -1), (21.6, -1), (3.6, 1), (10.8, 1), (18.0, 1), (25.2, 1))
"""Pilasters on the corridor walls: ``(x centre, side)``, side −1 = south wall, +1 = north wall;
each 0.4 m wide and 0.25 m deep (occluders and corners)."""
PILASTER_HALF_WIDTH_M = 0.2
PILASTER_DEPTH_M = 0.25
WALL_TEXEL_M = 0.005
FLOOR_TEXEL_M = 0.01
#: Shade by facing direction: light comes mostly from the ceiling, walls differ a little.
_SHADE = {(0, 1): 0.97, (0, -1): 0.93, (1, 1): 0.88, (1, -1): 0.9, (2, 1): 1.0, (2, -1): 0.82}


@dataclass(frozen=True)
class _WallSpec:
    """A wall strip, floor to ceiling: normal ``sign · e_axis``, at ``coord``, spanning ``a0…a1``
    on the other horizontal axis; ``doors`` are door centres on that axis (world metres)."""

    name: str
    axis: int
    sign: int
    coord: float
    a0: float
    a1: float
    doors: tuple[float, ...] = ()
    kind: str = "wall"


def _walls() -> list[_WallSpec]:
    cx0, cx1, cy0, cy1 = CORRIDOR
    hx0, hx1, hy0, hy1 = HALL
    specs = [
        _WallSpec("corridor west end", 0, 1, cx0, cy0, cy1),
        _WallSpec("corridor south wall", 1, 1, cy0, cx0, cx1, doors=(3.0, 10.3, 17.0, 23.5)),
        _WallSpec("corridor north wall", 1, -1, cy1, cx0, cx1, doors=(5.5, 12.5, 20.0, 27.0)),
        _WallSpec("hall west wall south", 0, 1, hx0, hy0, cy0, doors=(-4.0,)),
        _WallSpec("hall west wall north", 0, 1, hx0, cy1, hy1),
        _WallSpec("hall south wall", 1, 1, hy0, hx0, hx1, doors=(31.0, 37.5)),
        _WallSpec("hall north wall", 1, -1, hy1, hx0, hx1, doors=(34.0, 39.4)),
        _WallSpec("hall east wall", 0, -1, hx1, hy0, hy1, doors=(3.8,)),
    ]
    for x, side in PILASTERS:
        wall_y = cy1 if side > 0 else cy0
        face = wall_y - side * PILASTER_DEPTH_M
        lo, hi = sorted((wall_y, face))
        w = PILASTER_HALF_WIDTH_M
        specs += [
            _WallSpec(f"pilaster {x:.1f} front", 1, -side, face, x - w, x + w, kind="pilaster"),
            _WallSpec(f"pilaster {x:.1f} west", 0, -1, x - w, lo, hi, kind="pilaster"),
            _WallSpec(f"pilaster {x:.1f} east", 0, 1, x + w, lo, hi, kind="pilaster"),
        ]
    for x, y in COLUMNS:
        h = COLUMN_HALF_M
        specs += [
            _WallSpec(f"column {x:.1f},{y:.1f} -x", 0, -1, x - h, y - h, y + h, kind="column"),
            _WallSpec(f"column {x:.1f},{y:.1f} +x", 0, 1, x + h, y - h, y + h, kind="column"),
            _WallSpec(f"column {x:.1f},{y:.1f} -y", 1, -1, y - h, x - h, x + h, kind="column"),
            _WallSpec(f"column {x:.1f},{y:.1f} +y", 1, 1, y + h, x - h, x + h, kind="column"),
        ]
    return specs



MARKERS: dict[str, tuple[float, float, float]] = {
    "west end": (0.0, 0.4, 1.5),
    "hall east south": (40.8, -1.0, 1.6),
    "hall east north": (40.8, 2.2, 1.4),
    "hall north": (35.6, 6.0, 1.5),
}
"""Fiducials (black disc r = 6 cm on a 24 cm white square) on walls: name → world centre."""


def _solids() -> list[tuple[float, float, float, float]]:
    """Plan boxes ``(x0, x1, y0, y1)`` of the columns and pilasters (not free space)."""
    boxes = [(x - COLUMN_HALF_M, x + COLUMN_HALF_M, y - COLUMN_HALF_M, y + COLUMN_HALF_M) for x, y in COLUMNS]
    for x, side in PILASTERS:
        wall_y = CORRIDOR[3] if side > 0 else CORRIDOR[2]
        y0, y1 = sorted((wall_y, wall_y - side * PILASTER_DEPTH_M))
        boxes.append((x - PILASTER_HALF_WIDTH_M, x + PILASTER_HALF_WIDTH_M, y0, y1))
    return boxes


def _wall_frame(spec: _WallSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Texture frame of a wall as seen from the room: origin top-left, u to the right, v down."""
    normal = np.zeros(3)
    normal[spec.axis] = spec.sign
    u = np.cross(-normal, [0.0, 0.0, 1.0])
    other = 1 - spec.axis  # the horizontal axis along the wall
    origin = np.zeros(3)
    origin[spec.axis] = spec.coord
    origin[other] = spec.a0 if u[other] > 0 else spec.a1
    origin[2] = CEILING_M
    return origin, u, np.array([0.0, 0.0, -1.0])


class VirtualBuilding:
    """The scene II floor with its textures; renders views and casts rangefinder rays.

    Parameters
    ----------
    seed:
        Seeds every texture; the same seed gives bit-identical renders.
    wall_texel_m, floor_texel_m:
        Texture resolution of walls/columns and of floor/ceiling, metres per texel. Coarser
        values build faster (tests) at the cost of detail close up.
    """

    def __init__(self, seed: int = 0, wall_texel_m: float = WALL_TEXEL_M,
                 floor_texel_m: float = FLOOR_TEXEL_M) -> None:
        if not (wall_texel_m > 0 and floor_texel_m > 0):
            raise ValueError("texel sizes must be positive")
        self.seed = int(seed)
        self.ceiling_m = CEILING_M
        self.markers = {name: np.array(p, np.float64) for name, p in MARKERS.items()}
        specs = _walls()
        # One independent stream per surface: a texture does not change when another is edited.
        streams = [np.random.default_rng(c) for c in np.random.SeedSequence(self.seed).spawn(len(specs) + 4)]
        surfaces = [self._wall_surface(spec, rng, wall_texel_m)
                    for spec, rng in zip(specs, streams, strict=False)]
        for j, (x0, x1, y0, y1) in enumerate((CORRIDOR, HALL)):
            rng_f, rng_c = streams[len(specs) + 2 * j], streams[len(specs) + 2 * j + 1]
            floor = tx.floor_tiles(rng_f, x1 - x0, y1 - y0, floor_texel_m)
            ceiling = tx.ceiling_tiles(rng_c, x1 - x0, y1 - y0, floor_texel_m)
            surfaces.append(Surface(f"floor {j}", 2, 1, 0.0, (x0, y0), (x1, y1), (x0, y1, 0.0),
                                    (1.0, 0.0, 0.0), (0.0, -1.0, 0.0),
                                    tx.Texture.from_image(floor, floor_texel_m), _SHADE[(2, 1)]))
            surfaces.append(Surface(f"ceiling {j}", 2, -1, CEILING_M, (x0, y0), (x1, y1),
                                    (x0, y0, CEILING_M), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                    tx.Texture.from_image(ceiling, floor_texel_m), _SHADE[(2, -1)]))
        self.surfaces = surfaces
        self._scene = SceneGeometry(surfaces)

    def _wall_surface(self, spec: _WallSpec, rng: np.random.Generator, texel_m: float) -> Surface:
        origin, u, v = _wall_frame(spec)
        other = 1 - spec.axis
        width = spec.a1 - spec.a0

        def along(world_coord: float) -> float:
            return (world_coord - origin[other]) * u[other]

        markers = []
        for p in self.markers.values():
            if abs(p[spec.axis] - spec.coord) < 1e-9 and spec.a0 < p[other] < spec.a1:
                markers.append((along(p[other]), p[2]))
        if spec.kind in ("column", "pilaster"):
            image = tx.concrete(rng, width, CEILING_M, texel_m)
        else:
            doors = tuple(along(c) - 0.45 for c in spec.doors)
            # The hall's walls are seen from further away than the corridor's: more, bigger items.
            density = 1.6 if spec.name.startswith("hall") else 1.3
            image = tx.wall(rng, width, CEILING_M, texel_m, doors_m=doors, markers_m=tuple(markers),
                            density=density)
        lo = (spec.a0, 0.0)
        hi = (spec.a1, CEILING_M)
        return Surface(spec.name, spec.axis, spec.sign, spec.coord, lo, hi, tuple(origin), tuple(u),
                       tuple(v), tx.Texture.from_image(image, texel_m), _SHADE[(spec.axis, spec.sign)])

    # --- queries about the space --------------------------------------------------------------

    def contains(self, point: np.ndarray | tuple[float, float, float], margin_m: float = 0.0) -> bool:
        """Whether a world point is in the free space (not in a wall, column or pilaster).

        ``margin_m`` demands that much clearance from every wall, floor, ceiling and solid.
        """
        x, y, z = (float(c) for c in point)
        if not (margin_m <= z <= self.ceiling_m - margin_m):
            return False
        in_room = any(x0 + margin_m <= x <= x1 - margin_m and y0 + margin_m <= y <= y1 - margin_m
                      for x0, x1, y0, y1 in (CORRIDOR, HALL))
        # Where the corridor opens into the hall the margin to the junction plane does not apply.
        in_room = in_room or (CORRIDOR[0] + margin_m <= x <= HALL[1] - margin_m
                              and CORRIDOR[2] + margin_m <= y <= CORRIDOR[3] - margin_m)
        return in_room and not any(x0 - margin_m < x < x1 + margin_m and y0 - margin_m < y < y1 + margin_m
                                   for x0, x1, y0, y1 in _solids())

    def cast_ray(self, origin: np.ndarray | tuple[float, ...], direction: np.ndarray | tuple[float, ...],
                 max_range_m: float = math.inf) -> float:
        """Distance in metres from ``origin`` along ``direction`` to the first surface.

        Returns ``inf`` when nothing is hit within ``max_range_m`` (or the origin is outside).
        """
        d = np.asarray(direction, np.float64).reshape(1, 3)
        norm = float(np.linalg.norm(d))
        if not np.isfinite(d).all() or norm == 0.0:
            raise ValueError(f"ray direction must be a finite non-zero vector, got {d.ravel().tolist()}")
        t, _ = self._scene.cast(np.asarray(origin, np.float64), d / norm)
        return float(t[0]) if t[0] <= max_range_m else math.inf

    def hit_surface(self, origin, direction) -> tuple[float, Surface | None]:
        """Like :meth:`cast_ray`, plus the :class:`Surface` hit (``None`` when nothing is)."""
        d = np.asarray(direction, np.float64).reshape(1, 3)
        t, idx = self._scene.cast(np.asarray(origin, np.float64), d / np.linalg.norm(d))
        return float(t[0]), (self.surfaces[idx[0]] if idx[0] >= 0 else None)

    def wall_segments(self) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """Plan view of every vertical surface as 2D segments ``((x0, y0), (x1, y1))`` (drawing)."""
        out = []
        for s in self.surfaces:
            if s.axis == 2:
                continue
            if s.axis == 0:
                out.append(((s.coord, s.lo[0]), (s.coord, s.hi[0])))
            else:
                out.append(((s.lo[0], s.coord), (s.hi[0], s.coord)))
        return out

    # --- rendering ----------------------------------------------------------------------------

    def _trace(self, R_wc, C_w, camera: CameraModel):
        R_wc = np.asarray(R_wc, np.float64)
        C_w = np.asarray(C_w, np.float64).reshape(3)
        if R_wc.shape != (3, 3) or not np.isfinite(R_wc).all() or not np.isfinite(C_w).all():
            raise ValueError("R_wc must be a finite 3×3 rotation and C_w a finite 3-vector")
        if not self.contains(C_w):
            raise ValueError(f"camera centre {C_w.round(3).tolist()} is outside the building's free space")
        pixel_angle = camera_rays(camera)[1]
        # cv2.transform: a SIMD 3×3 product, much faster than numpy's matmul on (N, 3) arrays.
        rays = camera_rays_f32(camera).reshape(-1, 1, 3)
        dirs = cv2.transform(rays, R_wc.astype(np.float32)).reshape(-1, 3)
        t, idx = self._scene.cast(C_w, dirs)
        return C_w, dirs, t, idx, pixel_angle

    def render(self, R_wc: np.ndarray, C_w: np.ndarray, camera: CameraModel | None = None,
               exposure: float = 1.0, noise_sigma: float = 0.0, blur_sigma: float = 0.0,
               rng: np.random.Generator | None = None, lighting: Lighting | None = None,
               supersample: int = 1) -> np.ndarray:
        """Render the view of a camera at pose ``(R_wc, C_w)``.

        Parameters
        ----------
        R_wc:
            ``(3, 3)`` camera-to-world rotation (OpenCV camera axes).
        C_w:
            ``(3,)`` camera centre in world metres; must be inside the free space.
        camera:
            Intrinsics and distortion; default :func:`paper_camera` (912×684).
        exposure:
            Multiplies the radiance (1 = nominal; 0.8…1.2 models auto-exposure changes).
        noise_sigma:
            Standard deviation of additive Gaussian sensor noise, grey levels.
        blur_sigma:
            Gaussian blur (pixels) applied before the noise (defocus / shake).
        rng:
            Source of the noise; required when ``noise_sigma > 0``.
        lighting:
            Optional world-anchored illumination change (:class:`Lighting`).
        supersample:
            Render ``s × s`` rays per pixel and box-filter them: anti-aliased geometric edges
            (textures are already pre-filtered) at ``s²`` times the cost.

        Returns
        -------
        uint8 BGR image ``(camera.height, camera.width, 3)``.
        """
        camera = camera or paper_camera()
        if not (exposure > 0 and noise_sigma >= 0 and blur_sigma >= 0):
            raise ValueError("exposure must be positive, noise and blur non-negative")
        if noise_sigma > 0 and rng is None:
            raise ValueError("noise_sigma > 0 needs an rng (renders are deterministic otherwise)")
        if supersample not in range(1, 5):
            raise ValueError(f"supersample must be 1…4, got {supersample}")
        # CameraModel.scaled keeps pixel centres aligned ((c + ½)·s − ½), so each s × s block of
        # fine pixels averages (INTER_AREA below) to exactly the coarse pixel.
        fine = camera if supersample == 1 else camera.scaled(camera.width * supersample,
                                                              camera.height * supersample)
        C_w, dirs, t, idx, pixel_angle = self._trace(R_wc, C_w, fine)
        colour = self._scene.shade_pixels(C_w, dirs, t, idx, pixel_angle, lighting)
        image = colour.reshape(fine.height, fine.width, 3)
        if supersample > 1:
            image = cv2.resize(image, camera.size, interpolation=cv2.INTER_AREA)
        if exposure != 1.0:
            image *= np.float32(exposure)
        if blur_sigma > 0:
            image = cv2.GaussianBlur(image, (0, 0), blur_sigma)
        if noise_sigma > 0:
            if rng is None:
                raise ValueError("noise_sigma > 0 needs rng= (a seeded generator)")
            noise = rng.standard_normal(image.shape, dtype=np.float32)
            noise *= np.float32(noise_sigma)
            image += noise
        image += np.float32(0.5)  # round to nearest on the cast below
        np.clip(image, 0, 255, out=image)
        return image.astype(np.uint8)

    def render_depth(self, R_wc: np.ndarray, C_w: np.ndarray, camera: CameraModel | None = None,
                     kind: str = "range") -> np.ndarray:
        """Per-pixel distance, float32 ``(H, W)`` metres (``inf`` where nothing is hit).

        ``kind="range"``: along the pixel's ray; ``kind="z"``: along the optical axis (OpenCV
        depth, so ``X_c = z · (x_n, y_n, 1)`` with undistorted normalised coordinates).
        """
        if kind not in ("range", "z"):
            raise ValueError(f"kind must be 'range' or 'z', got {kind!r}")
        camera = camera or paper_camera()
        _, _, t, _, _ = self._trace(R_wc, C_w, camera)
        if kind == "z":
            t = t * camera_rays(camera)[0][:, 2]
        return t.astype(np.float32).reshape(camera.height, camera.width)

    def render_surface_ids(self, R_wc: np.ndarray, C_w: np.ndarray, camera: CameraModel | None = None
                           ) -> np.ndarray:
        """Index into :attr:`surfaces` of the surface seen at each pixel, int32 ``(H, W)``, −1 = none."""
        camera = camera or paper_camera()
        _, _, _, idx, _ = self._trace(R_wc, C_w, camera)
        return idx.reshape(camera.height, camera.width)

    # --- the survey plan ----------------------------------------------------------------------

    @staticmethod
    def corridor_grid(z: float = DEFAULT_CAMERA_HEIGHT_M) -> list[GridPoint]:
        """The 3.6 m reference grid on the corridor centre line: ``C01`` at x = 1.8 … ``C08`` at 27.0."""
        return line_of_points((1.8, 0.0), (27.0, 0.0), CORRIDOR_SPACING_M, z=z, kind="corridor", prefix="C")

    @staticmethod
    def dense_block(z: float = DEFAULT_CAMERA_HEIGHT_M) -> list[GridPoint]:
        """The paper's 24-point 0.6 m block in the hall, 8 along X × 3 across, labelled ``a…x``.

        Labels run across the centre line first: ``a, b, c`` at x = 32.7 (y = −0.6, 0, +0.6),
        ``d, e, f`` at 33.3, …; so ``k`` (x = 34.5, y = 0) has ``j``/``l`` beside it and ``h``/``n``
        0.6 m before and after it (the paper's Fig. 19a), and the test points
        ``e, h, k, n, q, t`` are the interior points on the centre line.
        """
        x0 = (HALL[0] + HALL[1]) / 2 - 3.5 * DENSE_SPACING_M
        return paper_dense_block((x0, -DENSE_SPACING_M), z=z, along="x")

    def survey_plan(self, z: float = DEFAULT_CAMERA_HEIGHT_M) -> list[GridPoint]:
        """Corridor grid followed by the dense block."""
        return self.corridor_grid(z) + self.dense_block(z)


#: The dense block's test points (interior, 8 neighbours at ≤ 0.85 m), as in the paper.
TEST_POINTS = ("e", "h", "k", "n", "q", "t")
