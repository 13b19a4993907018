"""Corner refinement against ground truth (rendered boards), single-corner rejection, partial
views and the projection-uncertainty map."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib_wizard.board import Board
from calib_wizard.calibrate import CalibrationOptions, calibrate
from calib_wizard.detect import Detection, detect_board
from calib_wizard.synthetic import Renderer, paper_poses, tilted_pose
from surveyor.geometry.camera import paper_camera

BOARD = Board(12, 8, 15.0)  # the paper's board


def _matched_error(corners: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-corner error; the paper's 13×9-square board reads the same turned by 180°."""
    forward = np.linalg.norm(corners - truth, axis=1)
    backward = np.linalg.norm(corners[::-1] - truth, axis=1)
    return forward if forward.mean() <= backward.mean() else backward


def _blurred_view(renderer: Renderer, tilt: float, rng: np.random.Generator):
    rvec, tvec = tilted_pose(renderer.camera, renderer.board, tilt, rng=rng)
    image = renderer.render(rvec, tvec, noise=0.0).astype(np.float32)
    image = cv2.GaussianBlur(image, (0, 0), 1.2) + rng.normal(0.0, 2.0, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8), renderer.project(rvec, tvec)


def test_oblique_blurred_corners_beat_opencv_sb_by_half():
    renderer = Renderer(paper_camera(), BOARD)
    rng = np.random.default_rng(5)
    ours, plain = [], []
    while len(ours) < 3:
        image, truth = _blurred_view(renderer, 60.0, rng)
        found, sb = cv2.findChessboardCornersSB(image, BOARD.pattern_size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        detection = detect_board(image, BOARD, probe=False)
        if not (found and detection.found):
            continue
        assert detection.ids is None  # a clean view keeps every corner
        plain.append(_matched_error(sb.reshape(-1, 2), truth))
        ours.append(_matched_error(detection.corners, truth))
    ours_mean, plain_mean = np.concatenate(ours).mean(), np.concatenate(plain).mean()
    assert ours_mean <= 0.5 * plain_mean, (ours_mean, plain_mean)
    assert np.percentile(np.concatenate(ours), 95) < 0.15


def test_a_spoiled_corner_is_dropped_not_the_view():
    renderer = Renderer(paper_camera(), BOARD)
    rng = np.random.default_rng(2)
    rvec, tvec = tilted_pose(renderer.camera, BOARD, 20.0, rng=rng)
    image = renderer.render(rvec, tvec, rng=rng)
    truth = renderer.project(rvec, tvec)
    x, y = np.round(truth[30]).astype(int)
    image[y - 6:y + 7, x - 6:x + 7] = 255  # glare over one corner
    detection = detect_board(image, BOARD, probe=False)
    assert detection.found and detection.ids is not None
    assert 30 not in detection.ids and len(detection.ids) >= BOARD.n_corners - 3
    np.testing.assert_allclose(detection.corners, truth[detection.ids], atol=0.15)


@pytest.fixture(scope="module")
def paper_views() -> list[Detection]:
    """The paper's 25 views of its board through its lens (rendered once for the tests below)."""
    camera = paper_camera()
    renderer = Renderer(camera, BOARD)
    rng = np.random.default_rng(9)
    return [detect_board(renderer.render(rvec, tvec, rng=rng), BOARD, name=name, probe=False)
            for name, rvec, tvec in paper_poses(camera, BOARD, rng=rng)]


def test_calibration_drops_single_bad_corners_and_keeps_the_views(paper_views):
    camera = paper_camera()
    detections = list(paper_views[:12])
    spoiled = detections[3]
    corners = spoiled.corners.copy()
    corners[[5, 40]] += (2.5, -2.0)  # two corners 3 px off: the view is otherwise fine
    detections[3] = Detection(spoiled.name, corners, spoiled.image_size, spoiled.method)
    result = calibrate(detections, BOARD, CalibrationOptions(cross_validate=False))
    assert spoiled.name in result.used and not result.rejected
    assert sorted(result.rejected_corners[spoiled.name]) == [5, 40]
    assert list(result.ids(spoiled.name)) == [i for i in range(BOARD.n_corners) if i not in (5, 40)]
    assert result.residuals(spoiled.name).shape == (BOARD.n_corners - 2, 2)
    assert any("dropped 2 single corner(s) in 1 view(s)" in note for note in result.notes)
    for key in ("fx", "fy", "cx", "cy"):
        assert getattr(result, key) == pytest.approx(getattr(camera, key), rel=0.003)


def test_partial_views_count(paper_views):
    camera = paper_camera()
    detections = []
    for k, d in enumerate(paper_views[:12]):
        if k % 2:  # every other view only shows its left half
            keep = np.flatnonzero(BOARD.object_points()[:, 0] < 6 * BOARD.square_mm)
            d = Detection(d.name, d.corners[keep], d.image_size, d.method, ids=keep)
        detections.append(d)
    result = calibrate(detections, BOARD, CalibrationOptions(cross_validate=False))
    assert len(result.used) == 12
    assert len(result.image_points[detections[1].name]) == len(result.ids(detections[1].name)) == 48
    assert result.fx == pytest.approx(camera.fx, rel=0.003)


def test_uncertainty_map_follows_the_covariance(paper_views):
    corners = ("top-left", "top-right", "bottom-left", "centre")  # none at the bottom-right
    detections = [d for d in paper_views if d.name.startswith(corners)]
    result = calibrate(detections, BOARD, CalibrationOptions(model="k1k2p1p2k3", cross_validate=False))
    uncertainty = result.uncertainty
    assert uncertainty is not None and uncertainty.grid.shape == (18, 24)
    assert uncertainty.least_certain()[0] == "bottom-right"
    assert "bottom-right" in uncertainty.hint()
    regions = uncertainty.regions()
    assert regions["bottom-right"] > 2 * regions["centre"]
    data = uncertainty.to_dict()
    assert len(data["sigma_px"]) == 18 and data["max_px"] == pytest.approx(uncertainty.max_px)


def test_charuco_calibration_with_partial_views():
    camera = paper_camera()
    board = Board(11, 7, 20.0, kind="charuco")
    renderer = Renderer(camera, board)
    rng = np.random.default_rng(1)
    detections = []
    for k, (name, rvec, tvec) in enumerate(paper_poses(camera, board, rng=rng, fill=0.6)[::2]):
        image = renderer.render(rvec, tvec, rng=rng)
        if k % 3 == 0:  # a hand over a third of the board
            image[:, : image.shape[1] // 3] = 128
        detection = detect_board(image, board, name=name)
        if detection.found:
            truth = renderer.project(rvec, tvec)[detection.ids]
            assert np.abs(detection.corners - truth).max() < 0.2
        detections.append(detection)
    partial = [d for d in detections if d.found and len(d.ids) < board.n_corners]
    assert len(partial) >= 3
    result = calibrate(detections, board, CalibrationOptions(cross_validate=False))
    assert {d.name for d in partial} <= set(result.used)
    for key in ("fx", "fy", "cx", "cy"):
        assert getattr(result, key) == pytest.approx(getattr(camera, key), rel=0.003)


def test_large_squares_keep_the_window_on_the_edges():
    # Squares of ~100 px: a third of a square sampled at a few points per side steps over the
    # edges (the window is capped in pixels; without the cap: 0.37 px mean, 1.1 px worst here).
    camera = paper_camera().scaled(1600, 1200)
    board = Board(9, 6, 25.0)
    renderer = Renderer(camera, board)
    rng = np.random.default_rng(0)
    rvec, tvec = tilted_pose(camera, board, 25.0, fill=0.6, rng=rng)
    image = renderer.render(rvec, tvec, rng=rng)
    truth = renderer.project(rvec, tvec)
    detection = detect_board(image, board, probe=False)
    assert detection.found and detection.ids is None
    error = _matched_error(detection.corners, truth)
    assert np.linalg.norm(np.diff(truth.reshape(6, 9, 2), axis=1), axis=2).mean() > 90
    assert error.mean() < 0.05 and error.max() < 0.15
