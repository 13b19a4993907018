"""COLMAP binary models, roles/labels/headings/camera names kept through surveyor.json, hostile input.

The binary layout is COLMAP's ``src/colmap/scene/reconstruction_io.cc``; the bytes pycolmap 4.2.1
writes are checked against it in ``test_interop_colmap.py``. Here: the hand-written model of
``tests/helpers.py`` (poses worked out on paper) through binary files built field by field.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys

import numpy as np
import pytest
from helpers import EXPECTED, jpeg, run
from hypothesis import given, settings
from hypothesis import strategies as st

from db import NewCapture, create_survey, open_survey
from db.colmap import export_colmap, import_colmap, read_binary_model
from db.colmap_binary import cameras_bin, images_bin
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import CameraModel


def captures(path):
    with open_survey(path, readonly=True) as survey:
        names = {c.id: c.name for c in survey.cameras()}
        return {c.name: c for c in survey.captures()}, names, {p.label: p for p in survey.grid_points()}


def hand_written_binary(folder):
    """The five cameras and images of helpers.CAMERAS_TXT / IMAGES_TXT, as COLMAP binary files."""
    folder.mkdir()
    (folder / "cameras.bin").write_bytes(cameras_bin([
        (1, "SIMPLE_PINHOLE", 64, 48, [50, 32, 24]), (2, "PINHOLE", 64, 48, [50, 51, 32.5, 24.5]),
        (3, "SIMPLE_RADIAL", 64, 48, [50, 32, 24, 0.01]), (4, "RADIAL", 64, 48, [50, 32, 24, 0.01, -0.002]),
        (5, "OPENCV", 64, 48, [50, 51, 32, 24, 0.01, -0.002, 0.0001, -0.0002])]))
    s = 0.7071067811865476
    (folder / "images.bin").write_bytes(images_bin([
        (1, [1, 0, 0, 0], [0, 0, 0], 1, "a.jpg"), (2, [1, 0, 0, 0], [-1, 0, 0], 2, "b.jpg"),
        (3, [s, 0, 0, s], [0, 0, -2], 3, "c.jpg"), (4, [0.5, 0.5, -0.5, 0.5], [3, 1.5, -2], 4, "sub/d.jpg"),
        (5, [0.5, 0.5, -0.5, 0.5], [3, 1.5, -2], 5, "e.jpg")]))
    (folder / "points3D.bin").write_bytes(struct.pack("<Q", 0))
    return folder


def test_binary_model_gives_the_known_poses(colmap_model, tmp_path):
    _text_model, images = colmap_model
    model = hand_written_binary(tmp_path / "bin")
    summary = import_colmap(model, images, tmp_path / "a.survey")
    assert (summary.captures, summary.cameras) == (5, 5)
    got, _names, _points = captures(tmp_path / "a.survey")
    for name, (R, C) in EXPECTED.items():
        np.testing.assert_allclose(got[name].rotation_wc, R, atol=1e-12)
        np.testing.assert_allclose(got[name].position, C, atol=1e-12)
        assert got[name].role == "reference"


def test_binary_export_is_read_back_bit_for_bit(colmap_model, tmp_path):
    model, images = colmap_model
    import_colmap(model, images, tmp_path / "a.survey")
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        export_colmap(survey, tmp_path / "out", binary=True)
    assert {p.name for p in (tmp_path / "out").iterdir()} >= {"cameras.bin", "images.bin", "points3D.bin",
                                                              "surveyor.json", "images"}
    assert not (tmp_path / "out" / "cameras.txt").exists()
    import_colmap(tmp_path / "out", tmp_path / "out" / "images", tmp_path / "b.survey")
    a, b = captures(tmp_path / "a.survey")[0], captures(tmp_path / "b.survey")[0]
    for name in a:
        np.testing.assert_allclose(b[name].rotation_wc, a[name].rotation_wc, atol=1e-15, rtol=0)
        np.testing.assert_allclose(b[name].position, a[name].position, atol=1e-15, rtol=0)


def labelled_survey(path):
    with create_survey(path, site="HQ", floor="F1") as survey:
        pocket = survey.add_camera(CameraModel(64, 48, 50, 51, 32, 24, (0.01, 0, 0, 0, 0)),
                                   name="pocket2 left")
        phone = survey.add_camera(CameraModel(64, 48, 40, 40, 32, 24), name="phone", model="PINHOLE")
        survey.add_grid_point("P01", 1.2, 3.6, 1.5, kind="corridor")
        survey.add_grid_point("door", 4.0, 0.5, 1.4, kind="door")
        rows = [("reference", "P01", 1, pocket), ("reference", "P01", 5, pocket), ("query", "door", 3, phone),
                ("query", None, None, phone)]
        for i, (role, point, heading, cam) in enumerate(rows):
            survey.add_capture(NewCapture(f"c{i}.jpg", jpeg(i), cam, [1.0 + i, 3.6, 1.5],
                                          look_rotation(0.7 * i), role=role, point_label=point,
                                          heading=heading))


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_round_trip_keeps_roles_labels_headings_and_camera_names(tmp_path, binary):
    labelled_survey(tmp_path / "a.survey")
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        assert export_colmap(survey, tmp_path / "out", binary=binary) == 4
    import_colmap(tmp_path / "out", tmp_path / "out" / "images", tmp_path / "b.survey")
    a, a_cams, _ = captures(tmp_path / "a.survey")
    b, b_cams, b_points = captures(tmp_path / "b.survey")
    for name, capture in a.items():
        got = b[name]
        assert (got.role, got.point_label, got.heading) == (capture.role, capture.point_label,
                                                            capture.heading)
        assert b_cams[got.camera_id] == a_cams[capture.camera_id]
    assert {k: (p.kind, p.planned.tolist()) for k, p in b_points.items()} == {
        "P01": ("corridor", [1.2, 3.6, 1.5]), "door": ("door", [4.0, 0.5, 1.4])}
    # --role exports only the queries, and they come back as queries.
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        assert export_colmap(survey, tmp_path / "q", role="query", binary=binary) == 2
    import_colmap(tmp_path / "q", tmp_path / "q" / "images", tmp_path / "q.survey")
    assert {c.role for c in captures(tmp_path / "q.survey")[0].values()} == {"query"}
    # An explicit --role wins over the file.
    import_colmap(tmp_path / "q", tmp_path / "q" / "images", tmp_path / "r.survey", role="reference")
    assert {c.role for c in captures(tmp_path / "r.survey")[0].values()} == {"reference"}


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["captures"]["c0.jpg"].update(role="boss"), "role must be reference or query"),
    (lambda d: d["captures"]["c0.jpg"].update(heading=9), "heading must be 1…8"),
    (lambda d: d["captures"]["c0.jpg"].update(point="P\x1b[2J"), "control characters"),
    (lambda d: d["points"]["P01"].update(planned=[1, "x", 2]), "three finite numbers"),
    (lambda d: d["captures"].update({"ghost.jpg": {}}), "names images the model lacks: ghost.jpg"),
    (lambda d: d.update(format="other"), "not a surveyor-labels version 1 file"),
])
def test_bad_surveyor_json_is_refused_and_writes_nothing(tmp_path, edit, message):
    labelled_survey(tmp_path / "a.survey")
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        export_colmap(survey, tmp_path / "out")
    sidecar = tmp_path / "out" / "surveyor.json"
    data = json.loads(sidecar.read_text())
    edit(data)
    sidecar.write_text(json.dumps(data))
    with pytest.raises(UserInputError, match=message):
        import_colmap(tmp_path / "out", tmp_path / "out" / "images", tmp_path / "b.survey")
    assert not (tmp_path / "b.survey").exists()


def test_foreign_fisheye_camera_is_refused_by_name(colmap_model, tmp_path):
    _model, images = colmap_model
    folder = hand_written_binary(tmp_path / "bin")
    fisheye = (1, "OPENCV_FISHEYE", 64, 48, [50, 50, 32, 24, 0.1, 0, 0, 0])
    (folder / "cameras.bin").write_bytes(cameras_bin([fisheye]))
    with pytest.raises(UserInputError, match="camera model OPENCV_FISHEYE is not supported"):
        import_colmap(folder, images, tmp_path / "a.survey")


@pytest.mark.parametrize(("file", "damage", "message"), [
    ("cameras.bin", lambda b: b[:-3], "truncated in camera 5 parameters"),
    ("cameras.bin", lambda b: struct.pack("<Q", 2**62) + b[8:], "claims 4611686018427387904 cameras"),
    ("cameras.bin", lambda b: b[:12] + struct.pack("<i", 99) + b[16:], "unknown model id 99"),
    ("cameras.bin", lambda b: b + b"x", "1 unexpected bytes at the end"),
    ("images.bin", lambda b: b.replace(b"a.jpg\0", b"a.jpg"), "truncated|2D points"),
    ("images.bin", lambda b: b.replace(b"a.jpg\0", b"\xff.jpg\0"), "is not UTF-8"),
    ("images.bin", lambda b: b[:8] + struct.pack("<I", 1) + struct.pack("<d", float("nan")) + b[20:],
     "not finite"),
    ("images.bin", lambda b: b[:-8] + struct.pack("<Q", 10**9), "claims 1000000000 2D points"),
    ("images.bin", lambda b: b[:8] + struct.pack("<I", 1) + struct.pack("<d", 1e300) + b[20:],
     "quaternion of length 1e\\+300, not a rotation"),
])
def test_damaged_binary_models_give_one_clear_line(colmap_model, tmp_path, file, damage, message):
    _model, images = colmap_model
    folder = hand_written_binary(tmp_path / "bin")
    (folder / file).write_bytes(damage((folder / file).read_bytes()))
    with pytest.raises(UserInputError, match=message):
        import_colmap(folder, images, tmp_path / "a.survey")
    assert not (tmp_path / "a.survey").exists()


@pytest.mark.parametrize("name", ["../escape.jpg", "/etc/passwd", "sub/../../x.jpg", "a\\b.jpg",
                                  "x\x1b[2J.jpg", "c:evil.jpg", ""])
def test_hostile_image_names_never_enter_a_survey(colmap_model, tmp_path, name):
    _model, images = colmap_model
    folder = hand_written_binary(tmp_path / "bin")
    (folder / "images.bin").write_bytes(images_bin([(1, [1, 0, 0, 0], [0, 0, 0], 1, name)]))
    with pytest.raises(UserInputError, match="refused"):
        import_colmap(folder, images, tmp_path / "a.survey")
    assert not (tmp_path / "a.survey").exists()


def test_command_line_binary_and_kapture_round_trips(tmp_path, capsys):
    labelled_survey(tmp_path / "a.survey")
    code, out, err = run(capsys, "export", "colmap", "--binary", "--db", tmp_path / "a.survey",
                         tmp_path / "bin")
    assert code == 0 and "COLMAP binary model of 4 images" in out, err
    code, out, err = run(capsys, "import", "colmap", tmp_path / "bin", "--images",
                         tmp_path / "bin" / "images", "--db", tmp_path / "b.survey")
    assert code == 0 and "imported 4 images, 2 camera(s)" in out, err
    code, out, err = run(capsys, "export", "kapture", "--db", tmp_path / "b.survey", tmp_path / "k")
    assert code == 0 and "2 mapping, 2 query images" in out, err
    code, out, err = run(capsys, "import", "kapture", tmp_path / "k", "--db", tmp_path / "c.survey")
    assert code == 0 and "imported 4 images" in out, err
    before, after = captures(tmp_path / "a.survey")[0], captures(tmp_path / "c.survey")[0]
    assert {n: (c.role, c.point_label, c.heading) for n, c in after.items()} == {
        n: (c.role, c.point_label, c.heading) for n, c in before.items()}


@pytest.mark.parametrize(("argv", "message"), [
    (["export", "kapture", "--role", "query"], "--role does not apply"),
    (["export", "csv", "--binary"], "--binary is for export colmap only"),
])
def test_command_line_option_mistakes_are_one_line(tmp_path, capsys, argv, message):
    labelled_survey(tmp_path / "a.survey")
    code, _out, err = run(capsys, *argv, "--db", tmp_path / "a.survey", tmp_path / "out")
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_command_line_folder_without_a_model(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code, _out, err = run(capsys, "import", "colmap", tmp_path / "empty", "--images", tmp_path,
                          "--db", tmp_path / "a.survey")
    assert code == 2 and "no COLMAP model (needs cameras.bin and images.bin, or cameras.txt" in err, err


@pytest.mark.parametrize("fmt", ["colmap", "kapture", "csv"])
def test_export_onto_a_full_disk_is_one_line(tmp_path, fmt):
    with create_survey(tmp_path / "a.survey") as survey:
        cam = survey.add_camera(CameraModel(640, 480, 500, 500, 320, 240), name="cam")
        big = jpeg(1, (480, 640))  # noise: a JPEG of some 300 kB
        assert len(big) > 200_000
        survey.add_capture(NewCapture("big.jpg", big, cam, [0, 0, 1.5], look_rotation(0.0)))
    # The file size limit stands in for a full disk (EFBIG, as ENOSPC): no file may pass 100 kB.
    script = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
              "resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000)); from surveyor.cli import main; "
              f"sys.exit(main(['export', {fmt!r}, '--db', {str(tmp_path / 'a.survey')!r}, "
              f"{str(tmp_path / 'out')!r}]))")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stderr  # ResourceError: the machine, not the input
    assert "cannot write the export: disk full (or the file size limit reached); the survey is untouched" \
        in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_export_into_a_read_only_folder_is_refused_before_reading(tmp_path, capsys):
    labelled_survey(tmp_path / "a.survey")
    (tmp_path / "ro").mkdir(mode=0o500)
    code, _out, err = run(capsys, "export", "csv", "--db", tmp_path / "a.survey", tmp_path / "ro" / "out")
    assert code == 2 and "cannot be written (no permission" in err, err


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(["cameras.bin", "images.bin"]), st.integers(0, 10_000),
       st.binary(min_size=1, max_size=9), st.booleans())
def test_any_damage_to_a_binary_model_is_a_model_or_one_clear_line(tmp_path_factory, file, at, junk, cut):
    folder = hand_written_binary(tmp_path_factory.mktemp("m") / "bin")
    data = (folder / file).read_bytes()
    at %= len(data)
    (folder / file).write_bytes(data[:at] if cut else data[:at] + junk + data[at + len(junk):])
    try:
        cameras, images = read_binary_model(folder)
    except UserInputError as error:
        assert "\n" not in str(error)
        return
    assert all(np.isfinite(image.C_w).all() for image in images) and cameras


# A published COLMAP text model: github.com/vork/StatueOfLiberty-Photogrammetry, sparse/0/
# (cameras.txt at commit 1c9ceea8 verbatim; images.txt at 81670c99: its header and first two
# images, their POINTS2D lines cut to the first 20 observations; 40 images in the original).
STATUE_CAMERAS = """# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
# Number of cameras: 1
1 SIMPLE_RADIAL 800 1200 2468.36 400 600 -0.556541
"""
STATUE_IMAGES = """# Image list with two lines of data per image:
#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME
#   POINTS2D[] as (X, Y, POINT3D_ID)
# Number of images: 40, mean observations per image: 194
1 0.842381 0.215061 0.44459 -0.215599 -2.67344 3.07749 0.697147 1 14268549464_8c6bd2338d_o.jpg
213.271 57.3046 -1 213.271 57.3046 -1 210.994 70.689 -1 194.751 72.7336 -1 128.054 94.6467 -1 \
167.411 161.409 -1 107.504 162.458 -1 111.302 167.941 -1 116.769 171.134 -1 116.769 171.134 -1 \
130.953 176.146 -1 118.586 188.467 -1 185.319 212.542 -1 303.472 416.637 -1 357.352 438.783 -1 \
413.472 441.108 -1 388.735 444.984 -1 436.982 451.94 -1 433.222 455.737 -1 368.085 458.853 -1
2 0.833297 0.182007 0.477029 -0.211975 -3.18187 2.12129 2.96735 1 14522296402_8ba47a6b27_o.jpg
284.226 33.8004 -1 261.001 36.0497 -1 220.64 47.5401 -1 259.673 77.7286 -1 259.673 77.7286 -1 \
216.786 80.6214 -1 272.3 81.0164 -1 263.838 82.8705 -1 233.113 89.3458 -1 222.762 91.5813 -1 \
231.698 95.5924 -1 227.864 128.636 -1 259.838 128.899 -1 227.819 149.169 -1 226.307 161.663 -1 \
229.552 172.628 1655 247.734 236.2 -1 347.523 240.547 -1 269.004 260.995 -1 335.802 263.48 -1
"""


def statue_model(root):
    model, images = root / "sparse", root / "images"
    model.mkdir()
    images.mkdir()
    (model / "cameras.txt").write_text(STATUE_CAMERAS)
    (model / "images.txt").write_text(STATUE_IMAGES)
    for i, line in enumerate(STATUE_IMAGES.splitlines()[4::2]):  # stand-ins of the right size
        (images / line.split()[-1]).write_bytes(jpeg(i, (1200, 800)))
    return model, images


def test_a_published_colmap_model_with_real_points2d_lines(tmp_path):
    model, images = statue_model(tmp_path)
    summary = import_colmap(model, images, tmp_path / "s.survey")
    assert (summary.captures, summary.cameras) == (2, 1)
    with open_survey(tmp_path / "s.survey", readonly=True) as survey:
        (camera,) = survey.cameras()
        assert camera.model == "SIMPLE_RADIAL"
        assert camera.camera == CameraModel(800, 1200, 2468.36, 2468.36, 400, 600, (-0.556541, 0, 0, 0, 0))
        assert sorted(c.name for c in survey.captures()) == ["14268549464_8c6bd2338d_o.jpg",
                                                             "14522296402_8ba47a6b27_o.jpg"]


def _export_a_fisheye_survey(tmp_path):
    from calib_wizard.store import CalibrationData
    from db.csvio import export_csv

    lens = CameraModel(640, 480, 300.0, 301.0, 320.0, 240.0, (0.05, -0.01, 0.002, -0.0004))
    path = tmp_path / "f.survey"
    with create_survey(path) as survey:
        calibration_id = survey.store_calibration(CalibrationData(camera=lens, lens_model="fisheye"))
        camera_id = survey.calibration(calibration_id).camera_id
        survey.add_capture(NewCapture(name="a.jpg", image=jpeg(1), camera_id=camera_id,
                                      rotation_wc=look_rotation(0.0), position=[1.0, 2.0, 1.5]))
        export_colmap(survey, tmp_path / "colmap", write_images=False)
        export_csv(survey, tmp_path / "csv", write_images=False)


FISHEYE_PARAMS = [300.0, 301.0, 320.0, 240.0, 0.05, -0.01, 0.002, -0.0004]


def test_a_fisheye_camera_is_exported_as_opencv_fisheye_never_as_pinhole(tmp_path):
    """COLMAP's cameras.txt line is ``ID MODEL W H PARAMS…``; OPENCV would read k1..k4 as k1 k2 p1 p2."""
    _export_a_fisheye_survey(tmp_path)
    lines = [line.split() for line in (tmp_path / "colmap" / "cameras.txt").read_text().splitlines()
             if line and not line.startswith("#")]
    [[_, model, width, height, *params]] = lines
    assert (model, width, height) == ("OPENCV_FISHEYE", "640", "480")
    np.testing.assert_allclose([float(v) for v in params], FISHEYE_PARAMS)
    (intrinsics,) = (tmp_path / "csv").glob("intrinsics-*.json")
    assert json.loads(intrinsics.read_text())["model"] == "fisheye"


@pytest.mark.interop
def test_pycolmap_reads_an_exported_fisheye_camera_as_opencv_fisheye(tmp_path):
    """pycolmap 4.2.1 reads the exported model: OPENCV_FISHEYE with k1..k4 in its own order."""
    pycolmap = pytest.importorskip("pycolmap")
    _export_a_fisheye_survey(tmp_path)
    (camera,) = pycolmap.Reconstruction(str(tmp_path / "colmap")).cameras.values()
    assert camera.model.name == "OPENCV_FISHEYE"
    np.testing.assert_array_equal(camera.params, FISHEYE_PARAMS)
