"""The benchmark world: virtual reference surveys and query images with realistic label noise.

Reference labels come from the virtual devices, never from the ground truth: the position from
the rangefinder (shots along ±X, ±Y and down to known plan surfaces) taken by an operator who
holds it about 1 cm off the camera centre, the attitude from the tilt-compensated e-compass of the
virtual phone. :data:`BENCHMARK_NOISE` fixes every number (DESIGN.md, "The benchmark world");
changing it is changing the benchmark.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from surveyor.geometry.attitude import look_rotation, yaw_pitch_roll
from surveyor.geometry.camera import CameraModel, paper_camera
from surveyor.progress import Progress, report
from surveyor.sim.building import CORRIDOR, HALL, VirtualBuilding
from surveyor.sim.render import Lighting
from surveyor.sim.sensors import (
    DisturbanceField,
    MagneticSite,
    PhoneNoise,
    PhoneReading,
    RangefinderSpec,
    VirtualPhone,
    VirtualRangefinder,
)
from surveyor.survey.plan import HEADINGS, GridPoint, heading_yaw, make_labels
from surveyor.survey.position import (
    FloorReferences,
    RangefinderSetup,
    RangeReading,
    ReferencePlane,
    position_from_readings,
)


@dataclass(frozen=True)
class WorldNoise:
    """Every noise figure of a virtual survey and its queries (units in the names)."""

    # Reference positions: operator placement of the rangefinder relative to the camera centre.
    placement_sigma_m: float = 0.01
    height_sigma_m: float = 0.01
    rangefinder: RangefinderSpec = field(default_factory=RangefinderSpec)
    # Reference attitude: phone sensors and the building's magnetic disturbance.
    phone: PhoneNoise = field(default_factory=PhoneNoise)
    site: MagneticSite = field(default_factory=MagneticSite)
    disturbance_heading_sigma_deg: float = 1.8
    # How the tripod is actually set up (the truth; labels never see these directly).
    reference_yaw_jitter_deg: float = 2.0
    reference_tilt_sigma_deg: float = 0.3
    camera_height_m: float = 1.5
    reference_exposure_jitter: float = 0.05
    reference_noise_sigma: float = 1.0
    # Queries.
    query_yaw_jitter_deg: float = 10.0
    query_pitch_jitter_deg: float = 5.0
    query_roll_jitter_deg: float = 2.0
    query_height_jitter_m: float = 0.1
    query_exposure_jitter: float = 0.2
    query_noise_sigma: float = 2.0
    query_blur_sigma_px: tuple[float, float] = (0.3, 0.9)
    # Not in DESIGN.md's benchmark (0 keeps it as specified): world-anchored light changes
    # between survey and query, ±this fraction (see surveyor.sim.render.Lighting).
    query_lighting_variation: float = 0.0

    def describe(self) -> str:
        """Human-readable, one setting per line (printed by benchmarks next to their results)."""
        p, r, s = self.phone, self.rangefinder, self.site
        lines = [
            "Benchmark world (surveyor.sim.world):",
            "  references: 912x684, paper Table 1 intrinsics + distortion, "
            f"camera {self.camera_height_m:.2f} m above the floor",
            f"  position labels: rangefinder ±({r.base_m * 1e3:.1f} mm + d·{r.scale:g}) (2σ), "
            f"range {r.max_range_m:.0f} m; operator placement σ {self.placement_sigma_m * 100:.1f} cm "
            f"per horizontal axis, {self.height_sigma_m * 100:.1f} cm in height",
            f"  attitude labels: e-compass, acc σ {p.acc_sigma_mps2} m/s² + bias σ {p.acc_bias_sigma_mps2} "
            f"m/s² per capture, mag σ {p.mag_sigma_uT} µT/axis, hard iron σ {p.hard_iron_uT} µT "
            f"(estimate residual σ {p.hard_iron_residual_uT} µT), {p.samples} samples averaged",
            f"  magnetic site: {s.field_uT} µT, inclination {math.degrees(s.inclination_rad):.0f}°, "
            f"declination {math.degrees(s.declination_rad):.1f}°, +X bearing "
            f"{math.degrees(s.x_axis_bearing_rad):.0f}°; disturbance heading σ "
            f"{self.disturbance_heading_sigma_deg}° (total e-compass heading σ ≈ 2°, tilt σ ≈ 0.3°)",
            f"  reference set-up: yaw ±{self.reference_yaw_jitter_deg}° about the heading, tilt σ "
            f"{self.reference_tilt_sigma_deg}°, exposure ±{self.reference_exposure_jitter * 100:.0f} %, "
            f"noise σ {self.reference_noise_sigma} grey levels",
            f"  queries: yaw ±{self.query_yaw_jitter_deg}° about the 8 headings, pitch "
            f"±{self.query_pitch_jitter_deg}°, roll ±{self.query_roll_jitter_deg}°, height "
            f"{self.camera_height_m}±{self.query_height_jitter_m} m, exposure "
            f"±{self.query_exposure_jitter * 100:.0f} %, noise σ {self.query_noise_sigma} grey levels, "
            f"blur σ {self.query_blur_sigma_px[0]}–{self.query_blur_sigma_px[1]} px, own phone attitude "
            "with the same sensor noise",
        ]
        if self.query_lighting_variation:
            lines[-1] += f", lighting ±{self.query_lighting_variation * 100:.0f} %"
        return "\n".join(lines)

    def as_dict(self) -> dict:
        """Flat ``{name: value}`` for result files (nested settings as sub-dicts)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = ({g.name: getattr(value, g.name) for g in fields(value)}
                           if hasattr(value, "__dataclass_fields__") else value)
        return out


BENCHMARK_NOISE = WorldNoise()
"""The fixed noise of the benchmark world (DESIGN.md). Print ``BENCHMARK_NOISE.describe()``."""


@dataclass
class VirtualCapture:
    """One reference capture of a virtual survey.

    Attributes
    ----------
    label, heading:
        Grid point label and nominal heading (1…8).
    image:
        uint8 BGR ``(H, W, 3)``.
    camera:
        The intrinsics the image was rendered with.
    label_C_w, label_R_wc:
        What the survey records: position from the rangefinder, attitude from the e-compass.
    true_C_w, true_R_wc:
        Ground truth (for evaluation only).
    acc, mag, hard_iron_uT:
        Raw phone samples ``(n, 3)`` (Android axes, m/s² and uncalibrated µT) and the phone's
        hard-iron estimate ``(3,)``.
    rangefinder_m:
        The readings the position was derived from: ``{"+x"|"-x"|"+y"|"-y"|"down": metres}``.
    exposure:
        Exposure factor of this capture.
    """

    label: str
    heading: int
    image: np.ndarray
    camera: CameraModel
    label_C_w: np.ndarray
    label_R_wc: np.ndarray
    true_C_w: np.ndarray
    true_R_wc: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    hard_iron_uT: np.ndarray
    rangefinder_m: dict[str, float]
    exposure: float
    floor: int = 0
    """Index of the floor in a :class:`~surveyor.sim.floors.MultiFloorBuilding` (0 on one floor)."""
    pressure_t: np.ndarray | None = None
    """POSIX times (s) of the phone's barometer samples in the capture window, or ``None``."""
    pressure_hpa: np.ndarray | None = None
    """The barometer samples (hPa), or ``None`` (no barometer simulated)."""


@dataclass
class VirtualQuery:
    """A query image with its ground truth and the query phone's own attitude estimate."""

    label: str
    heading: int
    image: np.ndarray
    camera: CameraModel
    true_C_w: np.ndarray
    true_R_wc: np.ndarray
    phone_R_wc: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    hard_iron_uT: np.ndarray
    exposure: float
    floor: int = 0
    pressure_t: np.ndarray | None = None
    pressure_hpa: np.ndarray | None = None


@functools.lru_cache(maxsize=8)
def _disturbance(seed: int, site: MagneticSite, heading_sigma_deg: float) -> DisturbanceField:
    # Seeded by the building, not the caller's rng: the field belongs to the building.
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x6D61_6700]))
    return DisturbanceField(site, math.radians(heading_sigma_deg), rng, (CORRIDOR, HALL))


def disturbance_field(building: VirtualBuilding, noise: WorldNoise = BENCHMARK_NOISE) -> DisturbanceField:
    """The building's magnetic disturbance under ``noise`` (deterministic by building seed)."""
    return _disturbance(building.seed, noise.site, noise.disturbance_heading_sigma_deg)


def make_phone(building: VirtualBuilding, rng: np.random.Generator, noise: WorldNoise = BENCHMARK_NOISE,
               mount: str | np.ndarray = "rear-portrait") -> VirtualPhone:
    """A virtual phone (own hard-iron offset drawn from ``rng``) in ``building``'s field."""
    return VirtualPhone.create(noise.site, disturbance_field(building, noise), noise.phone, rng, mount)


_AXES = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0)}


def measure_position(building: VirtualBuilding, device_C_w: np.ndarray, rng: np.random.Generator,
                     spec: RangefinderSpec | None = None) -> tuple[np.ndarray, dict[str, float]]:
    """Position of a rangefinder at ``device_C_w`` from shots to known plan surfaces.

    Shoots along ±X, ±Y and straight down; per horizontal axis the shorter valid reading is used
    (smaller error), with the plan coordinate of the surface it hits; height is the downward
    reading (floor at z = 0). The coordinates come from the survey core
    (:func:`surveyor.survey.position.position_from_readings`, no mount offset), so the virtual
    survey labels its captures the way a real one does. Returns the measured ``(3,)`` position
    and all readings.
    """
    spec = spec or RangefinderSpec()
    finder = VirtualRangefinder(building, spec)
    readings: dict[str, float] = {}
    planes: list[ReferencePlane] = []
    used: list[RangeReading] = []
    for axis, (plus, minus) in enumerate((("+x", "-x"), ("+y", "-y"))):
        best: tuple[float, str, float] | None = None
        for name in (plus, minus):
            direction = np.array(_AXES[name])
            reading = finder.read_distance_m(device_C_w, direction, rng)
            readings[name] = reading
            if math.isfinite(reading) and (best is None or reading < best[0]):
                _, surface = building.hit_surface(device_C_w, direction)
                assert surface is not None  # a finite reading hit a surface
                best = (reading, name, surface.coord)
        if best is None:
            raise ValueError(f"no rangefinder reading along ±{'xy'[axis]} from {device_C_w.tolist()}")
        distance, name, coord = best
        planes.append(ReferencePlane(f"wall {name}", "xy"[axis], float(coord)))
        used.append(RangeReading(f"wall {name}", name, distance))
    readings["down"] = finder.read_distance_m(device_C_w, np.array([0.0, 0.0, -1.0]), rng)
    if not math.isfinite(readings["down"]):
        raise ValueError(f"no rangefinder reading down to the floor from {device_C_w.tolist()}")
    # The building's floor is z = 0: FloorReferences' default floor plane.
    used.append(RangeReading("floor", "-z", readings["down"]))
    fix = position_from_readings(used, FloorReferences(planes),
                                 RangefinderSetup(max_range_m=spec.max_range_m))
    return fix.position, readings


def _render_kwargs(rng: np.random.Generator, exposure_jitter: float, noise_sigma: float,
                   blur_range: tuple[float, float]) -> dict:
    return {"exposure": float(1.0 + rng.uniform(-exposure_jitter, exposure_jitter)),
            "noise_sigma": noise_sigma, "blur_sigma": float(rng.uniform(*blur_range)), "rng": rng}


def capture_references(building: VirtualBuilding, points: Sequence[GridPoint],
                       noise: WorldNoise = BENCHMARK_NOISE, rng: np.random.Generator | None = None,
                       headings: Sequence[int] = HEADINGS,
                       camera: CameraModel | None = None, phone: VirtualPhone | None = None,
                       progress: Progress | None = None) -> list[VirtualCapture]:
    """A virtual reference survey: every point × every heading, labelled by the virtual devices.

    Per point the tripod stands at the planned position (the truth), the operator measures it
    once with the rangefinder (held ``placement_sigma_m`` off the camera centre); per heading
    the camera is turned to the heading (with set-up jitter), the image is rendered and the
    phone read; its e-compass gives the attitude label.

    Parameters
    ----------
    rng:
        Drives every random draw; required (``np.random.default_rng(seed)``).
    camera:
        Default :func:`paper_camera` (912×684, Table 1).
    phone:
        Default: a phone drawn from ``rng`` with :func:`make_phone`.
    progress:
        Reports per capture; cancellable.
    """
    if rng is None:
        raise ValueError("capture_references needs an rng (np.random.default_rng(seed))")
    camera = camera or paper_camera()
    phone = phone or make_phone(building, rng, noise)
    captures: list[VirtualCapture] = []
    total = max(len(points) * len(headings), 1)
    for point in points:
        true_C = point.position
        if not building.contains(true_C, margin_m=0.3):
            raise ValueError(f"grid point {point.label} at {true_C.tolist()} is not in the free space")
        offset = rng.normal(0.0, [noise.placement_sigma_m, noise.placement_sigma_m, noise.height_sigma_m])
        label_C, readings = measure_position(building, true_C + offset, rng, noise.rangefinder)
        for heading in headings:
            report(progress, len(captures) / total, f"reference {point.label} heading {heading}")
            yaw = heading_yaw(heading) + math.radians(rng.uniform(-1, 1) * noise.reference_yaw_jitter_deg)
            tilt = np.radians(rng.normal(0.0, noise.reference_tilt_sigma_deg, 2))
            true_R = look_rotation(yaw, tilt[0], tilt[1])
            kwargs = _render_kwargs(rng, noise.reference_exposure_jitter, noise.reference_noise_sigma,
                                    (0.0, 0.0))
            image = building.render(true_R, true_C, camera, **kwargs)
            reading = phone.read(true_R, true_C, rng)
            captures.append(VirtualCapture(point.label, heading, image, camera, label_C.copy(),
                                           phone.camera_attitude(reading), true_C.copy(), true_R,
                                           reading.acc, reading.mag, reading.hard_iron_uT, dict(readings),
                                           kwargs["exposure"]))
    report(progress, 1.0, f"{len(captures)} references")
    return captures


def _as_point(item: GridPoint | Sequence[float], index: int, z: float) -> GridPoint:
    if isinstance(item, GridPoint):
        return item
    xyz = [float(v) for v in np.asarray(item, np.float64).ravel()]
    if len(xyz) not in (2, 3):
        raise ValueError(f"a query position needs x, y[, z], got {xyz}")
    return GridPoint(f"Q{index + 1:02d}", xyz[0], xyz[1], xyz[2] if len(xyz) == 3 else z, "manual")


def make_queries(building: VirtualBuilding, positions_or_points: Iterable[GridPoint | Sequence[float]],
                 rng: np.random.Generator, noise: WorldNoise = BENCHMARK_NOISE,
                 headings: Sequence[int] = HEADINGS, camera: CameraModel | None = None,
                 phone: VirtualPhone | None = None, progress: Progress | None = None) -> list[VirtualQuery]:
    """Query images at the given places, one per heading, with the benchmark's query noise.

    Each query: yaw uniform within ±``query_yaw_jitter_deg`` of the heading, pitch and roll
    uniform within their jitter, height = point z (default 1.5 m) ± ``query_height_jitter_m``,
    exposure ±20 %, blur and sensor noise; the query phone (default: a fresh phone drawn from
    ``rng``, i.e. another device than the survey's) gives ``phone_R_wc``.
    """
    camera = camera or paper_camera()
    phone = phone or make_phone(building, rng, noise)
    points = [_as_point(p, i, noise.camera_height_m) for i, p in enumerate(positions_or_points)]
    queries: list[VirtualQuery] = []
    total = max(len(points) * len(headings), 1)
    for point in points:
        for heading in headings:
            report(progress, len(queries) / total, f"query {point.label} heading {heading}")
            C = point.position + np.array([0.0, 0.0, rng.uniform(-1, 1) * noise.query_height_jitter_m])
            if not building.contains(C, margin_m=0.3):
                raise ValueError(f"query {point.label} at {C.round(3).tolist()} is not in the free space")
            yaw = heading_yaw(heading) + math.radians(rng.uniform(-1, 1) * noise.query_yaw_jitter_deg)
            pitch = math.radians(rng.uniform(-1, 1) * noise.query_pitch_jitter_deg)
            roll = math.radians(rng.uniform(-1, 1) * noise.query_roll_jitter_deg)
            R = look_rotation(yaw, pitch, roll)
            kwargs = _render_kwargs(rng, noise.query_exposure_jitter, noise.query_noise_sigma,
                                    noise.query_blur_sigma_px)
            if noise.query_lighting_variation > 0:
                kwargs["lighting"] = Lighting.random(rng, noise.query_lighting_variation,
                                                     (CORRIDOR[0], HALL[1], HALL[2], HALL[3]))
            image = building.render(R, C, camera, **kwargs)
            reading: PhoneReading = phone.read(R, C, rng)
            queries.append(VirtualQuery(point.label, heading, image, camera, C, R,
                                        phone.camera_attitude(reading), reading.acc, reading.mag,
                                        reading.hard_iron_uT, kwargs["exposure"]))
    report(progress, 1.0, f"{len(queries)} queries")
    return queries


def off_grid_points(building: VirtualBuilding, count: int, rng: np.random.Generator,
                    region: str = "all", clearance_m: float = 1.0, prefix: str = "Q") -> list[GridPoint]:
    """Random query places (camera height 1.5 m) with every heading seeing a surface ≥ ``clearance_m`` away.

    ``region``: ``"hall"``, ``"corridor"`` or ``"all"``. Labels ``Q01…``.
    """
    boxes = {"hall": [HALL], "corridor": [CORRIDOR], "all": [CORRIDOR, HALL]}
    if region not in boxes:
        raise ValueError(f"region must be one of {', '.join(boxes)}, got {region!r}")
    areas = np.array([(b[1] - b[0]) * (b[3] - b[2]) for b in boxes[region]])
    out: list[GridPoint] = []
    labels = make_labels(count, prefix=prefix)
    for _ in range(10000 * max(count, 1)):
        if len(out) == count:
            break
        x0, x1, y0, y1 = boxes[region][rng.choice(len(areas), p=areas / areas.sum())]
        p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), 1.5])
        if not building.contains(p, margin_m=clearance_m):
            continue
        if all(building.cast_ray(p, (math.cos(a), math.sin(a), 0.0)) >= clearance_m
               for a in np.radians(np.arange(0, 360, 45))):
            out.append(GridPoint(labels[len(out)], float(p[0]), float(p[1]), 1.5, "manual"))
    if len(out) < count:
        raise ValueError(f"could not place {count} points with {clearance_m} m clearance in {region}")
    return out


def attitude_errors_deg(R_true: np.ndarray, R_label: np.ndarray) -> tuple[float, float]:
    """``(heading error, tilt error)`` of a labelled attitude in degrees.

    Heading: signed yaw difference (label − truth) wrapped to ±180°; tilt: angle between the
    two attitudes' up directions (gravity in camera axes), ≥ 0.
    """
    d_yaw = yaw_pitch_roll(R_label)[0] - yaw_pitch_roll(R_true)[0]
    up_true = np.asarray(R_true).T @ [0.0, 0.0, 1.0]
    up_label = np.asarray(R_label).T @ [0.0, 0.0, 1.0]
    tilt = math.acos(min(1.0, float(up_true @ up_label)))
    return math.degrees((d_yaw + math.pi) % (2 * math.pi) - math.pi), math.degrees(tilt)


def measure_label_noise(building: VirtualBuilding, rng: np.random.Generator, n_points: int = 200,
                        n_phones: int = 4, noise: WorldNoise = BENCHMARK_NOISE) -> dict[str, float]:
    """The label errors ``noise`` actually produces (no rendering; a few seconds).

    Draws ``n_points`` off-grid places, ``n_phones`` phones, a random attitude per place and
    phone (queries' pitch/roll range), and one rangefinder position measurement per place.

    Returns
    -------
    ``heading_sigma_deg``, ``heading_p95_deg``, ``heading_max_deg`` (e-compass yaw error),
    ``tilt_sigma_deg`` (per axis, RMS of the tilt angle / √2), ``position_sigma_m`` (RMS per
    horizontal axis) and ``height_sigma_m``.
    """
    points = off_grid_points(building, n_points, rng, clearance_m=0.5)
    heading, tilt, position = [], [], []
    for _ in range(n_phones):
        phone = make_phone(building, rng, noise)
        for p in points:
            R = look_rotation(rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(-1, 1) * 5),
                              math.radians(rng.uniform(-1, 1) * 2))
            dh, dt = attitude_errors_deg(R, phone.camera_attitude(phone.read(R, p.position, rng)))
            heading.append(dh)
            tilt.append(dt)
    for p in points:
        offset = rng.normal(0.0, [noise.placement_sigma_m, noise.placement_sigma_m, noise.height_sigma_m])
        measured, _ = measure_position(building, p.position + offset, rng, noise.rangefinder)
        position.append(measured - p.position)
    h, t, e = np.array(heading), np.array(tilt), np.array(position)
    return {
        "heading_sigma_deg": float(h.std()),
        "heading_p95_deg": float(np.percentile(np.abs(h), 95)),
        "heading_max_deg": float(np.abs(h).max()),
        "tilt_sigma_deg": float(np.sqrt(np.mean(t**2) / 2)),
        "position_sigma_m": float(np.sqrt(np.mean(e[:, :2] ** 2))),
        "height_sigma_m": float(np.sqrt(np.mean(e[:, 2] ** 2))),
    }
