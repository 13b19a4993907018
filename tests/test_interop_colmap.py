"""COLMAP models through the real pycolmap (``pip install surveyor[interop]``): text and binary,
both directions.

- Surveyor → pycolmap: our text and binary exports are read by ``pycolmap.Reconstruction``; every
  image's projection centre, rotation and camera parameters are ours.
- pycolmap → Surveyor: a reconstruction built with pycolmap's API (trivial rigs and frames, as
  COLMAP 4 stores single cameras) and written by ``write_binary`` / ``write_text`` (COLMAP's own
  writers, including ``rigs``/``frames`` files we do not need) is imported with the same poses.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import jpeg

from db import NewCapture, create_survey, open_survey
from db.colmap import export_colmap, import_colmap
from db.kapture import export_kapture, import_kapture
from surveyor.geometry.attitude import quaternion_to_matrix
from surveyor.geometry.camera import CameraModel

pycolmap = pytest.importorskip("pycolmap")
pytestmark = pytest.mark.interop

CAMERAS = [("SIMPLE_RADIAL", [50.0, 32.0, 24.0, 0.01]), ("PINHOLE", [50.0, 51.0, 32.5, 24.5]),
           ("OPENCV", [50.0, 51.0, 32.0, 24.0, 0.01, -0.002, 0.0001, -0.0002]),
           ("FULL_OPENCV", [50.0, 51.0, 32.0, 24.0, 0.01, -0.002, 0.0001, -0.0002, 0.001, 0.0, 0.0, 0.0])]


def random_poses(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        R_wc = quaternion_to_matrix(rng.normal(size=4))
        yield R_wc, rng.normal(size=3) * 5


def survey_with_random_poses(path, n=8):
    with create_survey(path) as survey:
        cams = [survey.add_camera(CameraModel(64, 48, 50, 51, 32, 24, (0.01, -0.002, 0.0001, -0.0002, 0.0)),
                                  name="pocket2", model="OPENCV"),
                survey.add_camera(CameraModel(64, 48, 40, 40, 32, 24), name="phone", model="SIMPLE_PINHOLE")]
        for i, (R_wc, C) in enumerate(random_poses(n, 7)):
            survey.add_capture(NewCapture(f"c{i:02d}.jpg", jpeg(i), cams[i % 2], C, R_wc,
                                          role="query" if i % 3 == 0 else "reference"))


@pytest.mark.parametrize("binary", [False, True])
def test_pycolmap_reads_our_export(tmp_path, binary):
    survey_with_random_poses(tmp_path / "a.survey")
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        export_colmap(survey, tmp_path / "out", binary=binary)
        ours = {c.name: c for c in survey.captures()}
        cameras = {c.id: c.camera for c in survey.cameras()}
    reconstruction = pycolmap.Reconstruction(str(tmp_path / "out"))
    assert reconstruction.num_images() == len(ours)
    for image in reconstruction.images.values():
        capture = ours[image.name]
        np.testing.assert_allclose(image.projection_center(), capture.position, atol=1e-12)
        R_cw = image.cam_from_world().rotation.matrix()
        np.testing.assert_allclose(R_cw, capture.rotation_wc.T, atol=1e-12)
        camera, expected = image.camera, cameras[capture.camera_id]
        assert (camera.width, camera.height) == expected.size
        np.testing.assert_allclose(camera.calibration_matrix(), expected.K, rtol=1e-15)


def pycolmap_model(folder, n=6, *, binary: bool):
    """A reconstruction made with pycolmap's own API and written by COLMAP's writers."""
    reconstruction = pycolmap.Reconstruction()
    for camera_id, (model, params) in enumerate(CAMERAS, 1):
        camera = pycolmap.Camera(model=model, width=64, height=48, params=params, camera_id=camera_id)
        reconstruction.add_camera_with_trivial_rig(camera)
    truth = {}
    for image_id, (R_wc, C) in enumerate(random_poses(n, 11), 1):
        name = f"sub/i{image_id}.jpg"
        cam_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R_wc.T), -R_wc.T @ C)
        image = pycolmap.Image(name=name, camera_id=(image_id - 1) % len(CAMERAS) + 1, image_id=image_id)
        reconstruction.add_image_with_trivial_frame(image, cam_from_world)
        truth[name] = (R_wc, C)
    folder.mkdir()
    (reconstruction.write_binary if binary else reconstruction.write_text)(str(folder))
    images = folder / "images" / "sub"
    images.mkdir(parents=True)
    for i in range(1, n + 1):
        (images / f"i{i}.jpg").write_bytes(jpeg(i))
    return truth


@pytest.mark.parametrize("binary", [True, False])
def test_we_read_what_pycolmap_writes(tmp_path, binary):
    truth = pycolmap_model(tmp_path / "model", binary=binary)
    names = {p.name for p in (tmp_path / "model").iterdir()}
    assert names >= ({"cameras.bin", "images.bin", "rigs.bin", "frames.bin"} if binary
                     else {"cameras.txt", "images.txt", "rigs.txt", "frames.txt"})
    summary = import_colmap(tmp_path / "model", tmp_path / "model" / "images", tmp_path / "a.survey")
    assert summary.captures == len(truth)
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        for capture in survey.captures():
            R_wc, C = truth[capture.name]
            np.testing.assert_allclose(capture.position, C, atol=1e-12)
            np.testing.assert_allclose(capture.rotation_wc, R_wc, atol=1e-12)
        assert sorted(c.model for c in survey.cameras()) == sorted(m for m, _ in CAMERAS)


def test_text_and_binary_exports_agree_through_pycolmap(tmp_path):
    survey_with_random_poses(tmp_path / "a.survey")
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        export_colmap(survey, tmp_path / "txt", write_images=False)
        export_colmap(survey, tmp_path / "bin", write_images=False, binary=True)
    text, binary = (pycolmap.Reconstruction(str(tmp_path / d)) for d in ("txt", "bin"))
    by_name = {image.name: image for image in binary.images.values()}
    for image in text.images.values():
        other = by_name[image.name]
        np.testing.assert_array_equal(image.projection_center(), other.projection_center())
        np.testing.assert_array_equal(image.camera.params, other.camera.params)


def test_a_published_model_gives_pycolmaps_poses(tmp_path):
    from test_formats_colmap import statue_model

    model, images = statue_model(tmp_path)
    (model / "points3D.txt").write_text("")
    import_colmap(model, images, tmp_path / "s.survey")
    reconstruction = pycolmap.Reconstruction(str(model))
    with open_survey(tmp_path / "s.survey", readonly=True) as survey:
        ours = {c.name: c for c in survey.captures()}
    assert len(ours) == reconstruction.num_images() == 2
    for image in reconstruction.images.values():
        # The file's quaternions have 6 digits (|q| - 1 = 9e-8 for image 1): pycolmap uses them as
        # written, Surveyor normalises them to a proper rotation, hence a few micro-units apart.
        np.testing.assert_allclose(ours[image.name].position, image.projection_center(), atol=1e-5)
        R_cw = image.cam_from_world().rotation.matrix()
        np.testing.assert_allclose(ours[image.name].rotation_wc, R_cw.T, atol=1e-6)
        q = np.asarray(image.cam_from_world().rotation.quat)  # x, y, z, w
        exact = pycolmap.Rotation3d(q / np.linalg.norm(q))
        centre = -exact.matrix().T @ np.asarray(image.cam_from_world().translation)
        np.testing.assert_allclose(ours[image.name].position, centre, atol=1e-12)


TEDDY = Path(__file__).resolve().parents[2] / "shared" / "data" / "loc" / "tum_fr3_teddy"


@pytest.mark.skipif(not TEDDY.is_dir(), reason=f"shared localization set not at {TEDDY}")
def test_real_tum_set_round_trips_text_binary_kapture(tmp_path):
    """The TUM fr3/teddy references (135 real Kinect frames, metric poses; data/loc/README.md):
    text model → survey → binary and kapture exports → back, against pycolmap's reading."""
    import_colmap(TEDDY / "model", TEDDY / "images", tmp_path / "a.survey")
    truth = {image.name: image.projection_center()
             for image in pycolmap.Reconstruction(str(TEDDY / "model")).images.values()}
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        export_colmap(survey, tmp_path / "bin", binary=True)
        export_kapture(survey, tmp_path / "k")
    import_colmap(tmp_path / "bin", tmp_path / "bin" / "images", tmp_path / "b.survey")
    import_kapture(tmp_path / "k", tmp_path / "c.survey")
    binary = {image.name: image.projection_center()
              for image in pycolmap.Reconstruction(str(tmp_path / "bin")).images.values()}
    assert len(truth) == len(binary) == 135
    for path in ("a.survey", "b.survey", "c.survey"):
        with open_survey(tmp_path / path, readonly=True) as survey:
            got = {c.name: c.position for c in survey.captures()}
            assert {c.role for c in survey.captures()} == {"reference"}
        assert set(got) == set(truth)
        for name, centre in truth.items():
            np.testing.assert_allclose(got[name], centre, atol=1e-9)
            np.testing.assert_allclose(binary[name], centre, atol=1e-9)
