"""CameraModel: validation and resolution changes that match cv2.resize."""

import cv2
import numpy as np
import pytest

from surveyor.geometry.camera import CameraModel, paper_camera


def test_paper_camera_is_table_1():
    camera = paper_camera()
    assert camera.size == (912, 684)
    np.testing.assert_allclose(camera.K[0], [563.1549, 0, 457.5447])
    assert camera.dist == (0.2042, -0.9537, 2.6321e-4, -4.0797e-4, 1.0331)


def test_scaled_principal_point_follows_cv2_resize():
    # A smooth blob centred on the principal point stays centred on the scaled one after resizing.
    camera = CameraModel(64, 48, 50.0, 50.0, 20.0, 30.0)
    ys, xs = np.mgrid[0:48, 0:64]
    image = np.exp(-((xs - camera.cx) ** 2 + (ys - camera.cy) ** 2) / (2 * 3.0**2)).astype(np.float32)
    small = cv2.resize(image, (32, 24), interpolation=cv2.INTER_AREA)
    half = camera.scaled(32, 24)
    ys, xs = np.mgrid[0:24, 0:32]
    assert (xs * small).sum() / small.sum() == pytest.approx(half.cx, abs=1e-3)
    assert (ys * small).sum() / small.sum() == pytest.approx(half.cy, abs=1e-3)
    assert half.fx == 25.0 and half.dist == camera.dist


def test_round_trip_dict_and_validation():
    camera = paper_camera()
    assert CameraModel.from_dict(camera.to_dict()) == camera
    with pytest.raises(ValueError):
        CameraModel(0, 10, 1, 1, 0, 0)
    with pytest.raises(ValueError):
        CameraModel(10, 10, float("nan"), 1, 0, 0)
    with pytest.raises(ValueError):
        CameraModel(10, 10, 1, 1, 0, 0, dist=(0.1, 0.2, 0.3))
