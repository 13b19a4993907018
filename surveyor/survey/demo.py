"""Headless end-to-end run on the virtual building: survey, localize, evaluate (``surveyor demo``).

Also the virtual survey used by the benchmarks: :func:`virtual_world`, :func:`survey_captures`
(reference captures labelled from the virtual devices, not the ground truth) and
:func:`query_captures` (queries with the benchmark world's jitter, exposure, noise and blur and
their own phone attitude).

The benchmark world's noise (DESIGN.md) is :data:`BENCHMARK_NOISE`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from surveyor.geometry.attitude import look_rotation, rotation_angle_between, yaw_pitch_roll
from surveyor.geometry.camera import CameraModel, paper_camera
from surveyor.geometry.features import extract_features
from surveyor.geometry.methods import METHODS
from surveyor.geometry.pipeline import Localizer, LocalizerParams, ReferenceView
from surveyor.progress import Progress, report
from surveyor.sim.building import HALL, VirtualBuilding
from surveyor.sim.sensors import DisturbanceField, MagneticSite, PhoneNoise, VirtualPhone
from surveyor.survey.evaluation import Evaluation, collect, format_table, plot_cdf, position_errors
from surveyor.survey.plan import HEADINGS, heading_yaw


@dataclass(frozen=True)
class WorldNoise:
    """Noise of the virtual survey and queries (DESIGN.md, "the benchmark world").

    Attributes
    ----------
    placement_sigma_m, height_sigma_m:
        Operator placement error per horizontal axis and in height (the rangefinder's own
        ±(1.5 mm + d·5e-5) is added on top).
    heading_sigma_deg:
        RMS heading error of the location-dependent magnetic disturbance.
    acc_sigma_mps2, mag_sigma_uT:
        Phone accelerometer and magnetometer white noise per axis.
    query_yaw_jitter_deg, query_pitch_deg, query_height_m:
        Uniform ± ranges of the query's heading jitter, pitch and height offset around 1.5 m.
    exposure:
        Uniform ± relative exposure change of queries.
    pixel_noise:
        Sensor noise σ, grey levels.
    blur_px:
        Gaussian blur σ of the queries, pixels.
    """

    placement_sigma_m: float = 0.01
    height_sigma_m: float = 0.01
    heading_sigma_deg: float = 2.0
    acc_sigma_mps2: float = 0.02
    mag_sigma_uT: float = 0.3
    query_yaw_jitter_deg: float = 10.0
    query_pitch_deg: float = 5.0
    query_height_m: float = 0.1
    exposure: float = 0.2
    pixel_noise: float = 2.0
    blur_px: float = 0.7

    def describe(self) -> str:
        return (
            f"labels: placement σ {100 * self.placement_sigma_m:.0f} cm/axis, height σ "
            f"{100 * self.height_sigma_m:.0f} cm, rangefinder ±(1.5 mm + d·5e-5); phone e-compass "
            f"(acc σ {self.acc_sigma_mps2} m/s², mag σ {self.mag_sigma_uT} µT, magnetic disturbance "
            f"heading σ {self.heading_sigma_deg}°); queries: yaw ±{self.query_yaw_jitter_deg}°, pitch "
            f"±{self.query_pitch_deg}°, height 1.5 ± {self.query_height_m} m, exposure "
            f"±{100 * self.exposure:.0f} %, noise σ {self.pixel_noise} grey, blur σ {self.blur_px} px"
        )


BENCHMARK_NOISE = WorldNoise()


@dataclass
class Capture:
    """One virtual capture, in a form the project file can store.

    Attributes
    ----------
    image:
        uint8 BGR.
    camera:
        Intrinsics.
    position, R_wc:
        The label (from the virtual devices) — what the survey would store.
    point, heading:
        Grid point label and heading 1…8 (``heading`` 0 for off-grid queries).
    readings:
        Raw sensor data: ``acc`` and ``mag`` (n, 3) phone samples, ``hard_iron_uT``,
        ``range_noise_m``.
    true_position, true_R_wc:
        The ground truth (evaluation only; never given to a method).
    """

    image: np.ndarray
    camera: CameraModel
    position: np.ndarray
    R_wc: np.ndarray
    point: str
    heading: int
    readings: dict = field(default_factory=dict)
    true_position: np.ndarray | None = None
    true_R_wc: np.ndarray | None = None

    @property
    def name(self) -> str:
        return f"{self.point}_h{self.heading}"


@dataclass
class VirtualWorld:
    """The building plus the virtual phone that labels every capture."""

    building: VirtualBuilding
    phone: VirtualPhone
    camera: CameraModel
    noise: WorldNoise


def virtual_world(
    seed: int = 0,
    noise: WorldNoise = BENCHMARK_NOISE,
    camera: CameraModel | None = None,
    building: VirtualBuilding | None = None,
) -> VirtualWorld:
    """The virtual hall with a phone whose e-compass suffers the hall's magnetic disturbance."""
    rng = np.random.default_rng([seed, 7])
    site = MagneticSite()
    disturbance = DisturbanceField(site, math.radians(noise.heading_sigma_deg), rng, extent=HALL)
    phone = VirtualPhone.create(
        site,
        disturbance,
        PhoneNoise(acc_sigma_mps2=noise.acc_sigma_mps2, mag_sigma_uT=noise.mag_sigma_uT),
        rng,
    )
    return VirtualWorld(building or VirtualBuilding(seed), phone, camera or paper_camera(), noise)


def _label(world: VirtualWorld, R_true: np.ndarray, C_true: np.ndarray, rng: np.random.Generator):
    reading = world.phone.read(R_true, C_true, rng)
    R_label = world.phone.camera_attitude(reading)
    n = world.noise
    # Rangefinder: two wall readings of a few metres, ±(1.5 mm + d·5e-5) read as 2σ.
    range_noise = rng.normal(0.0, (1.5e-3 + 6.0 * 5e-5) / 2.0, 3)
    placement = rng.normal(0.0, [n.placement_sigma_m, n.placement_sigma_m, n.height_sigma_m])
    readings = {
        "acc": reading.acc,
        "mag": reading.mag,
        "hard_iron_uT": reading.hard_iron_uT,
        "range_noise_m": range_noise,
    }
    return C_true + placement + range_noise, R_label, readings


def survey_captures(
    world: VirtualWorld,
    points,
    headings=HEADINGS,
    rng: np.random.Generator | None = None,
    progress: Progress | None = None,
) -> list[Capture]:
    """Reference captures at every point × heading, labelled from the virtual devices."""
    rng = rng if rng is not None else np.random.default_rng(0)
    out = []
    total = len(points) * len(headings)
    for p in points:
        for h in headings:
            R_true = look_rotation(heading_yaw(h))
            C_true = p.position
            image = world.building.render(
                R_true, C_true, world.camera, noise_sigma=world.noise.pixel_noise / 2, rng=rng
            )
            pos, R_label, readings = _label(world, R_true, C_true, rng)
            out.append(Capture(image, world.camera, pos, R_label, p.label, h, readings, C_true, R_true))
            report(progress, len(out) / total, f"reference {p.label} heading {h}")
    return out


def query_captures(
    world: VirtualWorld,
    positions,
    yaws,
    rng: np.random.Generator,
    labels=None,
    headings=None,
    progress: Progress | None = None,
) -> list[Capture]:
    """Query images at ``positions`` (metres, z is replaced by 1.5 ± jitter) looking along ``yaws``.

    Each gets the world's yaw/pitch jitter, exposure change, noise and blur, and its own phone
    attitude as ``R_wc`` (the prior a method may use); ``true_*`` hold the ground truth.
    """
    n = world.noise
    out = []
    for i, (pos, yaw) in enumerate(zip(positions, yaws, strict=True)):
        yaw_j = yaw + math.radians(rng.uniform(-n.query_yaw_jitter_deg, n.query_yaw_jitter_deg))
        pitch = math.radians(rng.uniform(-n.query_pitch_deg, n.query_pitch_deg))
        R_true = look_rotation(yaw_j, pitch)
        C_true = np.array([pos[0], pos[1], 1.5 + rng.uniform(-n.query_height_m, n.query_height_m)])
        image = world.building.render(
            R_true,
            C_true,
            world.camera,
            exposure=1.0 + rng.uniform(-n.exposure, n.exposure),
            noise_sigma=n.pixel_noise,
            blur_sigma=n.blur_px,
            rng=rng,
        )
        reading = world.phone.read(R_true, C_true, rng)
        prior = world.phone.camera_attitude(reading)
        label = labels[i] if labels is not None else f"q{i:03d}"
        heading = headings[i] if headings is not None else 0
        out.append(
            Capture(
                image,
                world.camera,
                np.full(3, np.nan),
                prior,
                label,
                heading,
                {"acc": reading.acc, "mag": reading.mag, "hard_iron_uT": reading.hard_iron_uT},
                C_true,
                R_true,
            )
        )
        report(progress, (i + 1) / len(positions), f"query {label}")
    return out


def reference_views(
    captures: list[Capture], detectors=("orb",), max_features: int = 2000
) -> list[ReferenceView]:
    """Reference views with features extracted for ``detectors``."""
    return [
        ReferenceView(
            i,
            c.name,
            c.camera,
            c.R_wc,
            c.position,
            {d: extract_features(c.image, d, max_features) for d in detectors},
        )
        for i, c in enumerate(captures)
    ]


def label_errors(captures: list[Capture]) -> dict[str, float]:
    """RMS position (m) and heading (deg) errors of the labels, to print beside the results."""
    pos = np.array([c.position - c.true_position for c in captures])
    heading = [math.degrees(yaw_pitch_roll(c.R_wc)[0] - yaw_pitch_roll(c.true_R_wc)[0]) for c in captures]
    heading = [(h + 180) % 360 - 180 for h in heading]
    angle = [math.degrees(rotation_angle_between(c.R_wc, c.true_R_wc)) for c in captures]
    return {
        "position_rms_m": float(np.sqrt(np.mean(np.sum(pos**2, 1)))),
        "heading_rms_deg": float(np.sqrt(np.mean(np.square(heading)))),
        "attitude_max_deg": float(np.max(angle)),
    }


def run(
    out_dir: str | Path = "demo-out",
    seed: int = 0,
    progress: Progress | None = None,
    quick: bool = False,
    features: str = "sift",
) -> Evaluation:
    """The demo: survey the dense block, localize off-grid queries with every method, evaluate.

    Writes ``summary.json`` (the ``surveyor evaluate`` JSON plus the table), ``cdf_3d.png`` and
    ``cdf_2d.png`` into ``out_dir``. Returns the :class:`Evaluation`.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    progress = progress or Progress()
    t0 = time.perf_counter()
    report(progress, 0.0, "building the virtual hall")
    world = virtual_world(seed)
    rng = np.random.default_rng(seed)
    points = VirtualBuilding.dense_block()
    headings = (1, 3, 5, 7) if quick else HEADINGS
    refs = survey_captures(world, points, headings, rng, progress.sub(0.02, 0.45))
    report(progress, 0.45, "extracting reference features")
    detectors = tuple(dict.fromkeys(("orb", features)))
    views = reference_views(refs, detectors)
    localizer = Localizer(views, LocalizerParams(features=features, seed=seed))
    # Off-grid queries inside the block: between grid points, random headings among the surveyed.
    xs = [p.x for p in points]
    ys = [p.y for p in points]
    n_q = 8 if quick else 16
    qpos = np.column_stack(
        [rng.uniform(min(xs) + 0.3, max(xs) - 0.3, n_q), rng.uniform(min(ys), max(ys), n_q)]
    )
    qhead = rng.choice(headings, n_q)
    queries = query_captures(
        world,
        qpos,
        [heading_yaw(int(h)) for h in qhead],
        rng,
        headings=list(qhead),
        progress=progress.sub(0.5, 0.6),
    )
    results = []
    for i, q in enumerate(queries):
        results.append(localizer.localize_all(q.image, q.camera, q.R_wc, q.name))
        report(progress, 0.6 + 0.38 * (i + 1) / len(queries), f"localized {q.name}")
    evaluation = collect(
        [q.name for q in queries],
        [q.true_position for q in queries],
        results,
        default_method=localizer.params.method,
    )
    summaries = evaluation.summaries()
    table = format_table(
        summaries,
        f"surveyor demo: {len(queries)} off-grid queries, {len(views)} references, "
        f"features {features}, seed {seed}",
    )
    plot_cdf(
        {m: evaluation.errors(m)[0] for m in METHODS}, out_dir / "cdf_3d.png", "3D positioning error CDF"
    )
    plot_cdf(
        {m: evaluation.errors(m)[1] for m in METHODS}, out_dir / "cdf_2d.png", "2D positioning error CDF"
    )
    summary = evaluation.to_json()
    summary.update(
        table=table.splitlines(),
        noise=world.noise.describe(),
        labels=label_errors(refs),
        seconds=time.perf_counter() - t0,
    )
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    report(progress, 1.0, "done")
    evaluation.table = table  # type: ignore[attr-defined]
    return evaluation


__all__ = [
    "BENCHMARK_NOISE",
    "Capture",
    "VirtualWorld",
    "WorldNoise",
    "label_errors",
    "position_errors",
    "query_captures",
    "reference_views",
    "run",
    "survey_captures",
    "virtual_world",
]
