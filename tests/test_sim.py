"""The virtual building: determinism, geometry of the renders, features, rangefinder, plan."""

from __future__ import annotations

import functools
import math
import time

import cv2
import numpy as np
import pytest

from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.sim.building import MARKERS, TEST_POINTS, VirtualBuilding

SMALL = paper_camera().scaled(304, 228)


@functools.lru_cache(maxsize=2)
def building(seed: int = 0) -> VirtualBuilding:
    return VirtualBuilding(seed)


def _project(camera, R_wc, C_w, X_w):
    R_cw = R_wc.T
    rvec, _ = cv2.Rodrigues(R_cw)
    tvec = -R_cw @ C_w
    pts, _ = cv2.projectPoints(np.asarray(X_w, np.float64).reshape(-1, 1, 3), rvec, tvec, camera.K,
                               camera.dist_array)
    return pts.reshape(-1, 2)


def test_render_is_deterministic_by_seed():
    R, C = look_rotation(math.radians(30)), np.array([12.0, 0.2, 1.5])
    a = building(0).render(R, C, SMALL)
    assert a.shape == (228, 304, 3) and a.dtype == np.uint8
    assert np.array_equal(a, VirtualBuilding(0, wall_texel_m=0.005).render(R, C, SMALL))
    assert np.abs(a.astype(int) - building(1).render(R, C, SMALL).astype(int)).mean() > 10
    noisy = [building(0).render(R, C, SMALL, exposure=1.1, noise_sigma=2.0, blur_sigma=0.6,
                                rng=np.random.default_rng(5)) for _ in range(2)]
    assert np.array_equal(noisy[0], noisy[1])
    assert 1.0 < np.abs(noisy[0].astype(float) - a).mean() < 40


def test_rays_invert_the_lens_exactly():
    camera = paper_camera()
    R, C = look_rotation(math.radians(100), math.radians(4), math.radians(-3)), np.array([33.1, 0.4, 1.45])
    depth = building().render_depth(R, C, camera)
    assert np.isfinite(depth).all() and depth.min() > 0.5
    rng = np.random.default_rng(0)
    v = rng.integers(0, camera.height, 400)
    u = rng.integers(0, camera.width, 400)
    # Include the corners, where the distortion is strongest.
    u = np.r_[u, 0, camera.width - 1, 0, camera.width - 1]
    v = np.r_[v, 0, 0, camera.height - 1, camera.height - 1]
    from surveyor.sim.render import camera_rays

    rays = camera_rays(camera)[0].reshape(camera.height, camera.width, 3)[v, u]
    X = C + depth[v, u, None] * (rays @ R.T)
    uv = _project(camera, R, C, X)
    assert np.abs(uv - np.column_stack([u, v])).max() < 1e-3
    z = building().render_depth(R, C, camera, kind="z")
    assert np.allclose(z[v, u], depth[v, u] * rays[:, 2], rtol=1e-5)
    # The per-camera cache keys on the lens values, however the distortion was given.
    from surveyor.geometry.camera import CameraModel

    as_list = CameraModel(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy,
                          list(camera.dist))
    assert camera_rays(as_list)[0] is camera_rays(camera)[0]


def _marker_offset(camera, supersample=1):
    """Distance (px) between the rendered centre of a wall fiducial and its cv2.projectPoints."""
    marker = np.array(MARKERS["hall east south"])
    C = np.array([37.4, 0.4, 1.5])
    # Look off to one side so the marker sits well away from the principal point.
    R = look_rotation(math.radians(-10), math.radians(5))
    image = building().render(R, C, camera, supersample=supersample)
    expected = _project(camera, R, C, marker)[0]
    assert 0.1 * camera.width < expected[0] < 0.9 * camera.width
    half = round(camera.width / 36)  # the 24 cm white square is ≈ camera.width / 18 across here
    x0, y0 = (expected - half).astype(int)
    size = 2 * half + 1
    patch = 255.0 - cv2.cvtColor(image[y0:y0 + size, x0:x0 + size], cv2.COLOR_BGR2GRAY).astype(float)
    patch[patch < 128] = 0  # keep the black disc only (the white square is background)
    ys, xs = np.mgrid[0:size, 0:size]
    centre = np.array([(xs * patch).sum(), (ys * patch).sum()]) / patch.sum() + (x0, y0)
    return float(np.linalg.norm(centre - expected))


def test_wall_marker_appears_where_opencv_projects_it():
    """Texture mapping + distortion: a fiducial's centre lands at cv2.projectPoints' pixel."""
    assert _marker_offset(paper_camera()) < 0.35


def test_column_corner_edge_is_at_its_projection():
    camera = SMALL
    C = np.array([34.0, -1.0, 1.5])
    R = look_rotation(math.atan2(-3.6 + 1.0, 31.2 - 34.0))
    b = building()
    ids = b.render_surface_ids(R, C, camera)
    names = [b.surfaces[i].name for i in np.unique(ids)]
    assert any(n.startswith("column 31.2,-3.6") for n in names)
    # The column's visible +x/+y faces meet at its corner (31.45, -3.35): at every height the
    # surface id changes between the two pixels around the projected corner.
    for z in (0.8, 1.5, 2.2):
        u, v = _project(camera, R, C, [31.45, -3.35, z])[0]
        left = b.surfaces[ids[round(v), math.floor(u) - 1]].name
        right = b.surfaces[ids[round(v), math.ceil(u) + 1]].name
        assert left != right and "column 31.2,-3.6" in left + right


_PAIR = ((np.array([34.5, 0.0, 1.5]), look_rotation(math.radians(45))),  # point k
         (np.array([35.1, 0.0, 1.5]), look_rotation(math.radians(52), math.radians(2))))  # point n


@functools.lru_cache(maxsize=1)
def _pair_images():
    return tuple(cv2.cvtColor(building().render(R, C, paper_camera()), cv2.COLOR_BGR2GRAY) for C, R in _PAIR)


def _matches(detector, norm):
    """Ratio-test matches of the k/n pair as undistorted normalised points ``(n, 1, 2)`` each."""
    camera = paper_camera()
    img1, img2 = _pair_images()
    k1, d1 = detector.detectAndCompute(img1, None)
    k2, d2 = detector.detectAndCompute(img2, None)
    good = [m for m, n in cv2.BFMatcher(norm).knnMatch(d1, d2, k=2) if m.distance < 0.8 * n.distance]
    p1 = np.float64([k1[m.queryIdx].pt for m in good]).reshape(-1, 1, 2)
    p2 = np.float64([k2[m.trainIdx].pt for m in good]).reshape(-1, 1, 2)
    return (cv2.undistortPoints(p1, camera.K, camera.dist_array),
            cv2.undistortPoints(p2, camera.K, camera.dist_array))


def _true_relative_pose():
    (C1, R1), (C2, R2) = _PAIR
    return R2.T @ R1, R2.T @ (C1 - C2)  # x_c2 = R x_c1 + t


def _sampson_px(n1, n2):
    """Sampson distance of each match to the true epipolar geometry, in pixels (≈ · fx)."""
    R, t = _true_relative_pose()
    E = np.cross(np.eye(3), t / np.linalg.norm(t)) @ R
    x1 = np.column_stack([n1.reshape(-1, 2), np.ones(len(n1))])
    x2 = np.column_stack([n2.reshape(-1, 2), np.ones(len(n2))])
    e1, e2 = x1 @ E.T, x2 @ E
    return np.abs(np.sum(x2 * e1, axis=1)) / np.sqrt(e1[:, 0] ** 2 + e1[:, 1] ** 2 + e2[:, 0] ** 2
                                                     + e2[:, 1] ** 2) * paper_camera().fx


def test_orb_matches_give_the_true_relative_pose():
    """The solver relies on this: ORB between two nearby renders → correct essential matrix."""
    n1, n2 = _matches(cv2.ORB_create(3000), cv2.NORM_HAMMING)
    assert len(n1) > 200
    sampson = _sampson_px(n1, n2)
    assert np.median(sampson) < 0.6
    assert np.mean(sampson < 2.0) > 0.9
    # And a robust estimator recovers the pose. (Plain RANSAC keeps its unrefined minimal-sample
    # model: with ORB's ≈1 px keypoints it lands within about 1°, so it is not the oracle here.)
    R_true, t_true = _true_relative_pose()
    for method in (cv2.LMEDS, cv2.USAC_MAGSAC):
        cv2.setRNGSeed(0)
        E, mask = cv2.findEssentialMat(n1, n2, np.eye(3), method=method, prob=0.999, threshold=1e-3)
        _, R, t, _ = cv2.recoverPose(E, n1, n2, np.eye(3), mask=mask)
        assert mask.sum() > 150
        angle = math.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1)))
        t_angle = math.degrees(np.arccos(np.clip(t.ravel() @ t_true / np.linalg.norm(t_true), -1, 1)))
        assert angle < 0.5, method
        assert t_angle < 3.0, method


def test_sift_matches_are_subpixel_consistent_between_views():
    """Sub-pixel keypoints: matches sit within a fraction of a pixel of their true epipolar lines
    (geometry, lens and texture mapping agree between views; mip alignment has its own test)."""
    n1, n2 = _matches(cv2.SIFT_create(3000), cv2.NORM_L2)
    assert len(n1) > 200
    assert np.median(_sampson_px(n1, n2)) < 0.2


def _high_frequency(image):
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    return float(np.abs(cv2.Laplacian(grey, cv2.CV_32F)).mean())


def test_mip_mapping_prevents_aliasing(monkeypatch):
    """Far textures neither sparkle nor blur: the plain render has the high-frequency energy of a
    3×3 supersampled (alias-free) render, and rendering without mip levels would not."""
    import surveyor.sim.render as render

    R, C = look_rotation(0.0, math.radians(-8)), np.array([1.5, 0.6, 1.5])  # down the corridor
    b = building()
    big = SMALL.scaled(SMALL.width * 3, SMALL.height * 3)
    reference = cv2.resize(b.render(R, C, big), SMALL.size, interpolation=cv2.INTER_AREA)
    ratio = _high_frequency(b.render(R, C, SMALL)) / _high_frequency(reference)
    assert 0.75 < ratio < 1.25
    monkeypatch.setattr(render, "MIP_BIAS", -20.0)  # always level 0: point-sampled far texels
    assert _high_frequency(b.render(R, C, SMALL)) / _high_frequency(reference) > 1.4


def test_cast_ray_matches_the_plan():
    b = building()
    assert b.cast_ray([10.0, 0.0, 1.5], [0, 1, 0]) == pytest.approx(1.5, abs=1e-12)
    assert b.cast_ray([10.0, 0.0, 1.5], [-1, 0, 0]) == pytest.approx(10.0, abs=1e-12)
    assert b.cast_ray([10.0, 0.0, 1.5], [0, 0, -2]) == pytest.approx(1.5, abs=1e-12)
    assert b.cast_ray([10.0, 0.0, 1.0], [1, 1, 1]) == pytest.approx(1.5 * math.sqrt(3), abs=1e-12)
    # Along the corridor the ray passes the pilasters and meets the hall's east wall.
    assert b.cast_ray([1.0, 0.0, 1.5], [1, 0, 0]) == pytest.approx(39.8, abs=1e-12)
    # A pilaster face (south wall pilaster at x = 7.2 protrudes 0.25 m).
    assert b.cast_ray([7.2, 0.0, 1.5], [0, -1, 0]) == pytest.approx(1.25, abs=1e-12)
    assert b.cast_ray([1.0, 0.0, 1.5], [1, 0, 0], max_range_m=30.0) == math.inf
    with pytest.raises(ValueError):
        b.cast_ray([1.0, 0.0, 1.5], [0, 0, 0])


def test_plan_layout_matches_the_paper():
    b = building()
    corridor, dense = b.corridor_grid(), b.dense_block()
    assert [p.label for p in corridor] == [f"C{i:02d}" for i in range(1, 9)]
    assert np.allclose(np.diff([p.x for p in corridor]), 3.6)
    assert [p.label for p in dense] == [chr(ord("a") + i) for i in range(24)]
    assert all(p.z == 1.5 for p in corridor + dense)
    pos = {p.label: np.array([p.x, p.y]) for p in dense}
    k = pos["k"]
    dists = np.sort([np.linalg.norm(pos[name] - k) for name in pos if name != "k"])
    # Table 2's neighbourhoods of Pos_k: 4 at 0.6 m, 8 within 0.85, 10 within 1.2, 14 within 1.34.
    for xi, radius in ((4, 0.60), (8, 0.85), (10, 1.20), (14, 1.342)):
        assert (dists <= radius + 1e-6).sum() == xi
    assert {n for n in pos if np.isclose(np.linalg.norm(pos[n] - k), 0.6)} == {"h", "j", "l", "n"}
    for name in TEST_POINTS:
        near = [n for n in pos if n != name and np.linalg.norm(pos[n] - pos[name]) <= 0.85 + 1e-6]
        assert len(near) == 8, name
    for p in corridor + dense:
        assert b.contains(p.position, margin_m=1.0), p.label
        for a in np.radians(np.arange(0, 360, 45)):
            assert b.cast_ray(p.position, [math.cos(a), math.sin(a), 0.0]) >= 1.0, p.label


def test_bad_poses_are_rejected():
    b = building()
    with pytest.raises(ValueError, match="free space"):
        b.render(np.eye(3), [31.2, -3.6, 1.5], SMALL)  # inside a column
    with pytest.raises(ValueError, match="free space"):
        b.render(np.eye(3), [10.0, 5.0, 1.5], SMALL)  # outside
    with pytest.raises(ValueError, match="rng"):
        b.render(look_rotation(0.0), [10.0, 0.0, 1.5], SMALL, noise_sigma=2.0)
    with pytest.raises(ValueError):
        b.render(np.full((3, 3), np.nan), [10.0, 0.0, 1.5], SMALL)


def test_full_size_render_time_budget():
    """912×684 well under a second. CPU time is the budget (≈ 0.25 s here): wall time on the
    shared 2-core machine depends on everyone else's load, so it only gets a loose bound."""
    camera = paper_camera()
    b = building()
    R, C = look_rotation(math.radians(45)), np.array([34.5, 0.0, 1.5])
    b.render(R, C, camera)  # warm the per-camera ray cache
    cpu, wall = math.inf, math.inf
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        b.render(R, C, camera, exposure=0.9, noise_sigma=2.0, blur_sigma=0.5, rng=np.random.default_rng(0))
        cpu = min(cpu, time.process_time() - c0)
        wall = min(wall, time.perf_counter() - t0)
    assert cpu < 0.6
    assert wall < 2.0


def test_supersampling_keeps_pixel_centres():
    b = building()
    R, C = look_rotation(math.radians(200)), np.array([34.0, -1.0, 1.5])
    plain = b.render(R, C, SMALL).astype(np.float32)
    smooth = b.render(R, C, SMALL, supersample=3).astype(np.float32)
    assert 0.5 < np.abs(plain - smooth).mean() < 6.0
    assert _marker_offset(paper_camera().scaled(456, 342), supersample=2) < 0.35
    with pytest.raises(ValueError, match="supersample"):
        b.render(R, C, SMALL, supersample=0)


def test_lighting_changes_brightness_where_it_is_anchored():
    from surveyor.sim.render import Lighting

    b = building()
    R, C = look_rotation(0.0), np.array([34.5, 0.0, 1.5])  # looking at the hall's east wall
    lamp_off = Lighting(np.array([[40.8, 0.0, 1.5]]), np.array([1.0]), np.array([-0.5]))
    dark = b.render(R, C, SMALL, lighting=lamp_off).astype(np.float32)
    plain = b.render(R, C, SMALL).astype(np.float32)
    ratio = dark.sum(axis=2) / np.maximum(plain.sum(axis=2), 1.0)
    u, v = _project(SMALL, R, C, [40.8, 0.0, 1.5])[0]
    assert ratio[round(v), round(u)] == pytest.approx(0.5, abs=0.05)
    assert np.median(ratio[:, :20]) > 0.9  # 3+ m away from the blob centre: nearly unchanged


def test_every_mip_level_samples_the_same_surface_point():
    """Coarse levels are aligned with level 0 (cv2.pyrDown keeps even texels): a linear ramp
    reads the same at a surface point whatever the level, so features do not move with distance."""
    from surveyor.sim.render import _sample
    from surveyor.sim.textures import Texture

    # 16-bit so that rounding the samples is negligible (1/100 texel).
    ramp = np.tile(np.arange(256, dtype=np.uint16) * 100, (128, 1))
    texture = Texture.from_image(np.dstack([ramp] * 3), texel_m=0.01)
    s = np.linspace(0.6, 1.9, 50).astype(np.float32)  # metres, away from the borders
    r = np.full_like(s, 0.64)
    expected = s / 0.01 - 0.5  # level-0 texel coordinate = the ramp's value
    for level in range(5):
        got = _sample(texture.levels[level], s, r, 0.01, level)[:, 0] / 100
        assert np.abs(got - expected).max() < 0.1, level
