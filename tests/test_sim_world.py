"""Virtual sensors and the benchmark world: label noise is what BENCHMARK_NOISE promises."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest

from surveyor.geometry.attitude import look_rotation, yaw_pitch_roll
from surveyor.geometry.camera import paper_camera
from surveyor.sim import BENCHMARK_NOISE, VirtualBuilding, capture_references, make_queries, off_grid_points
from surveyor.sim.sensors import MagneticSite, PhoneNoise, RangefinderSpec, VirtualPhone, VirtualRangefinder
from surveyor.sim.world import attitude_errors_deg, make_phone, measure_label_noise, measure_position
from surveyor.survey.plan import GridPoint, heading_yaw

TINY = paper_camera().scaled(160, 120)


@functools.lru_cache(maxsize=1)
def coarse_building() -> VirtualBuilding:
    # Same geometry and field as the full building; coarse textures build fast.
    return VirtualBuilding(0, wall_texel_m=0.04, floor_texel_m=0.08)


def test_noise_free_phone_recovers_the_attitude_exactly():
    site = MagneticSite()
    quiet = PhoneNoise(0.0, 0.0, 0.0, hard_iron_uT=25.0, hard_iron_residual_uT=0.0, samples=1)
    rng = np.random.default_rng(0)
    for mount in ("rear-portrait", "rear-landscape"):
        phone = VirtualPhone.create(site, None, quiet, rng, mount)
        assert np.linalg.norm(phone.hard_iron_uT) > 1.0  # raw samples really carry an offset
        for _ in range(20):
            R = look_rotation(rng.uniform(-math.pi, math.pi), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
            reading = phone.read(R, np.array([10.0, 0.0, 1.5]), rng)
            assert np.allclose(phone.camera_attitude(reading), R, atol=1e-9)


def test_benchmark_label_errors_have_the_promised_statistics():
    stats = measure_label_noise(coarse_building(), np.random.default_rng(7), n_points=150, n_phones=4)
    assert 1.6 < stats["heading_sigma_deg"] < 2.4
    assert stats["heading_p95_deg"] < 5.0
    assert stats["heading_max_deg"] < 9.0
    assert 0.22 < stats["tilt_sigma_deg"] < 0.4
    # Operator placement σ 1 cm dominates the rangefinder's ≤ 1 mm.
    assert 0.008 < stats["position_sigma_m"] < 0.012
    assert 0.007 < stats["height_sigma_m"] < 0.013


def test_heading_errors_are_unbiased():
    b = coarse_building()
    rng = np.random.default_rng(8)
    phone = make_phone(b, rng)
    errors = []
    for p in off_grid_points(b, 200, rng, clearance_m=0.5):
        R = look_rotation(rng.uniform(0, 2 * math.pi))
        errors.append(attitude_errors_deg(R, phone.camera_attitude(phone.read(R, p.position, rng)))[0])
    assert abs(np.mean(errors)) < 0.5


def test_disturbance_is_smooth_and_location_dependent():
    from surveyor.sim.world import disturbance_field

    field = disturbance_field(coarse_building())
    p = np.array([34.5, 0.0, 1.5])
    step, jump = np.array([0.05, 0.0, 0.0]), np.array([3.0, 2.0, 0.0])
    near, far = field(p + step), field(p + jump)
    assert np.linalg.norm(field(p) - near) < 0.2 * np.linalg.norm(field(p) - far) + 0.05
    assert field(np.array([p, p + jump])).shape == (2, 3)


def test_rangefinder_noise_matches_its_spec():
    b = coarse_building()
    finder = VirtualRangefinder(b)
    rng = np.random.default_rng(1)
    origin, direction = np.array([10.0, 0.0, 1.5]), np.array([-1.0, 0.0, 0.0])  # 10 m to the end wall
    readings = np.array([finder.read_distance_m(origin, direction, rng) for _ in range(4000)])
    sigma = RangefinderSpec().sigma_m(10.0)
    assert abs(readings.mean() - 10.0) < 3 * sigma / math.sqrt(len(readings)) + 1e-4
    assert readings.std() == pytest.approx(sigma, rel=0.1)
    assert np.allclose(readings, np.round(readings, 4))
    short = VirtualRangefinder(b, RangefinderSpec(max_range_m=5.0))
    assert math.isnan(short.read_distance_m(origin, direction, rng))


def test_position_labels_come_from_the_rangefinder_with_operator_error():
    b = coarse_building()
    rng = np.random.default_rng(2)
    truth = np.array([34.5, 0.0, 1.5])
    errors = []
    for _ in range(300):
        offset = rng.normal(0.0, [0.01, 0.01, 0.01])
        measured, readings = measure_position(b, truth + offset, rng)
        assert set(readings) == {"+x", "-x", "+y", "-y", "down"}
        errors.append(measured - truth)
    errors = np.array(errors)
    assert np.all(np.abs(errors.mean(axis=0)) < 0.002)
    assert np.allclose(errors.std(axis=0), 0.01, rtol=0.15)


def test_capture_references_labels_are_device_derived_and_reproducible():
    b = coarse_building()
    point = GridPoint("k", 34.5, 0.0, 1.5, "dense")
    runs = [capture_references(b, [point], rng=np.random.default_rng(3), headings=(1, 3), camera=TINY)
            for _ in range(2)]
    caps = runs[0]
    assert [(c.label, c.heading) for c in caps] == [("k", 1), ("k", 3)]
    for c, again in zip(caps, runs[1], strict=True):
        assert np.array_equal(c.image, again.image) and np.array_equal(c.label_R_wc, again.label_R_wc)
        assert c.image.shape == (120, 160, 3) and c.camera == TINY
        assert 0 < np.linalg.norm(c.label_C_w - c.true_C_w) < 0.06
        assert np.array_equal(c.true_C_w, point.position)
        dh, dt = attitude_errors_deg(c.true_R_wc, c.label_R_wc)
        assert 0 < abs(dh) < 8 and dt < 2
        assert abs(math.degrees(yaw_pitch_roll(c.true_R_wc)[0] - heading_yaw(c.heading))) <= 2.0 + 1e-9
        assert c.acc.shape == c.mag.shape == (BENCHMARK_NOISE.phone.samples, 3)
        assert c.rangefinder_m["down"] == pytest.approx(1.5, abs=0.05)
    # One rangefinder measurement per point, shared by its headings.
    assert np.array_equal(caps[0].label_C_w, caps[1].label_C_w)
    assert not np.array_equal(caps[0].image, caps[1].image)
    with pytest.raises(ValueError, match="rng"):
        capture_references(b, [point], camera=TINY)


def test_queries_follow_the_benchmark_jitter():
    b = coarse_building()
    rng = np.random.default_rng(4)
    queries = make_queries(b, [(34.2, 0.3), GridPoint("k", 34.5, 0.0)], rng, camera=TINY)
    assert len(queries) == 16
    assert [q.label for q in queries[:8]] == ["Q01"] * 8 and queries[8].label == "k"
    for q in queries:
        yaw, pitch, roll = yaw_pitch_roll(q.true_R_wc)
        d_yaw = (yaw - heading_yaw(q.heading) + math.pi) % (2 * math.pi) - math.pi
        assert abs(math.degrees(d_yaw)) <= 10 + 1e-9
        assert abs(math.degrees(pitch)) <= 5 + 1e-9 and abs(math.degrees(roll)) <= 2 + 1e-9
        assert 1.4 <= q.true_C_w[2] <= 1.6
        assert 0.8 <= q.exposure <= 1.2
        dh, dt = attitude_errors_deg(q.true_R_wc, q.phone_R_wc)
        assert abs(dh) < 9 and dt < 2
    with pytest.raises(ValueError, match="free space"):
        make_queries(b, [(31.2, -3.6)], rng, camera=TINY)  # inside a column


def test_off_grid_points_keep_clear_of_walls():
    b = coarse_building()
    points = off_grid_points(b, 10, np.random.default_rng(5), region="hall", clearance_m=1.2)
    assert [p.label for p in points] == [f"Q{i:02d}" for i in range(1, 11)]
    for p in points:
        assert b.contains(p.position, margin_m=1.2)
    with pytest.raises(ValueError, match="region"):
        off_grid_points(b, 1, np.random.default_rng(5), region="roof")


def test_benchmark_noise_is_frozen_and_printable():
    with pytest.raises(dataclasses.FrozenInstanceError):
        BENCHMARK_NOISE.query_noise_sigma = 0.0  # type: ignore[misc]
    text = BENCHMARK_NOISE.describe()
    for needle in ("912x684", "1.0 cm", "0.3 µT", "±10.0°", "±20 %", "σ 2.0 grey"):
        assert needle in text
    assert BENCHMARK_NOISE.as_dict()["phone"]["mag_sigma_uT"] == 0.3


def test_query_lighting_variation_is_optional_and_described():
    b = coarse_building()
    lit = dataclasses.replace(BENCHMARK_NOISE, query_lighting_variation=0.3)
    assert "lighting ±30 %" in lit.describe() and "lighting" not in BENCHMARK_NOISE.describe()
    plain = make_queries(b, [(34.2, 0.3)], np.random.default_rng(6), headings=(1,), camera=TINY)
    varied = make_queries(b, [(34.2, 0.3)], np.random.default_rng(6), noise=lit, headings=(1,), camera=TINY)
    # Same pose draws (lighting is drawn after them), different light.
    assert np.array_equal(plain[0].true_R_wc, varied[0].true_R_wc)
    assert np.abs(plain[0].image.astype(float) - varied[0].image).mean() > 2.0
