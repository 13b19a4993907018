"""Guidance, the session model, the printable board and the command line."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib_wizard import quality
from calib_wizard.board import Board
from calib_wizard.detect import Detection, detect_board
from calib_wizard.printable import page_size_mm, to_pdf, to_png, to_svg
from calib_wizard.session import CalibrationSession, preliminary_calibration
from calib_wizard.synthetic import PAPER_POSITIONS, PAPER_VIEWS, paper_poses, project_corners
from surveyor.cli import main
from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel

CALIB = Path(__file__).resolve().parents[2] / "shared" / "data" / "calib"
CAMERA = CameraModel(640, 480, 520.0, 520.0, 320.0, 240.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
BOARD = Board(9, 6, 25.0)


@pytest.fixture(scope="module")
def paper_detections():
    """Exact (projected) corners for the paper's 25 poses: guidance needs no rendering."""
    poses = paper_poses(CAMERA, BOARD, rng=np.random.default_rng(0))
    return [Detection(name, project_corners(CAMERA, BOARD, r, t).astype(np.float32), CAMERA.size, "sb")
            for name, r, t in poses]


def test_view_classification_matches_the_paper_pattern(paper_detections):
    for detection in paper_detections:
        position, direction = detection.name.split("_")
        q = quality.view_quality(detection.corners, BOARD, CAMERA.size)
        assert (q.position, q.direction) == (position, direction), detection.name
        assert q.tilt_deg < 45
    assert set(PAPER_POSITIONS) == set(quality.POSITIONS) and set(PAPER_VIEWS) == set(quality.DIRECTIONS)


def test_checklist_bars_hint_and_redundancy(paper_detections):
    views = [quality.view_quality(d.corners, BOARD, CAMERA.size) for d in paper_detections]
    assert all(item.done for item in quality.checklist(views))
    assert not quality.checklist(views[:1])[1].done  # only the top-left so far
    assert quality.next_hint(views[:1]) == "Put the board at the top-right of the image, facing the camera."
    assert quality.next_hint(views).startswith("The paper's 25-view pattern is complete")
    full = quality.bars(views)
    assert full["X"] > 0.6 and full["Y"] > 0.6 and 0 < full["Size"] <= 1
    assert quality.is_redundant(views[0], views[:1])  # the same view again adds nothing
    assert not quality.is_redundant(views[5], views[:1])  # top-right vs top-left
    grid = quality.coverage_grid([d.corners for d in paper_detections], CAMERA.size)
    assert quality.coverage_fraction(grid) > 0.7


def test_session_ready_rule_and_reasons(paper_detections):
    session = CalibrationSession(BOARD)
    assert session.readiness().reasons == ["no views yet"]
    for detection in paper_detections[:4]:
        session.add_detection(detection)
    state = session.readiness()
    assert not state.ready
    assert "need at least 10 views with the board found, have 4" in state.reasons
    for detection in paper_detections[4:]:
        session.add_detection(detection)
    assert "no preliminary calibration yet" in session.readiness().reasons
    generation = session.generation
    prelim = preliminary_calibration(session.detections(), BOARD)
    assert session.set_preliminary(prelim, generation)
    assert session.readiness().ready, session.readiness().reasons
    # A result for an older state of the session is dropped.
    session.set_excluded(paper_detections[0].name)
    assert not session.set_preliminary(prelim, generation) and session.preliminary is None
    assert session.calibration_options().exclude == {paper_detections[0].name}
    with pytest.raises(UserInputError, match="already a view"):
        session.add_detection(paper_detections[1])
    with pytest.raises(UserInputError, match="remove the views"):
        session.set_board(Board(7, 5, 25.0))
    session.set_model("fisheye")
    assert session.calibration_options().model == "fisheye"
    with pytest.raises(UserInputError, match="unknown distortion model"):
        session.set_model("polynomial")


def test_session_with_no_board_found_says_so():
    session = CalibrationSession(BOARD)
    session.add_detection(Detection("a.png", None, (640, 480), reason="board not found"))
    assert session.readiness().reasons == ["the board was not found in any image"]
    assert session.problems() == {"a.png": "board not found"}


def test_session_refuses_mixed_image_sizes(paper_detections):
    session = CalibrationSession(BOARD)
    session.add_detection(paper_detections[0])
    other = Detection("big.png", paper_detections[1].corners, (1280, 960), "sb")
    session.add_detections([other])
    assert "1280×960" in session.problems()["big.png"]


def test_printable_board_is_at_exact_scale(tmp_path):
    board = Board(12, 8, 15.0)  # the paper's 13×9-square, 15 mm board
    assert board.size_mm == (195.0, 135.0) and page_size_mm(board) == (297.0, 210.0)
    pdf = to_pdf(board)
    assert pdf.startswith(b"%PDF-1.4") and pdf.rstrip().endswith(b"%%EOF")
    assert b"/MediaBox [0 0 841.890 595.276]" in pdf  # A4 landscape in points
    # One square is 15 mm = 42.520 pt; 59 black squares (13×9, the first one black).
    assert pdf.count(b" 42.520 42.520 re f") == 59
    assert rb"12x8 inner corners \(13x9 squares\), 15 mm squares" in pdf
    startxref = int(pdf.rsplit(b"startxref", 1)[1].split()[0])
    assert pdf[startxref:].startswith(b"xref")
    offsets = [int(line.split()[0]) for line in pdf[startxref:].split(b"\n")[3:8]]
    assert [pdf[o:].split(b"\n", 1)[0] for o in offsets] == [b"%d 0 obj" % n for n in range(1, 6)]
    svg = to_svg(board)
    assert 'width="297mm" height="210mm"' in svg and svg.count('width="15.0000"') == 59
    png = to_png(board, dpi=100)
    assert png[12 + 4 + 13 + 4 + 4: 12 + 4 + 13 + 4 + 8] == b"pHYs"
    ppm = struct.unpack(">I", png[41:45])[0]
    assert ppm == round(100 / 25.4 * 1000)
    # The printed board is the board: the detector finds 12×8 corners 15 mm apart (at 100 dpi).
    page = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    found = detect_board(page, board, probe=False)
    assert found.found
    grid = found.corners.reshape(board.rows, board.cols, 2)
    spacing_mm = np.linalg.norm(np.diff(grid, axis=1), axis=2) / (100 / 25.4)
    assert spacing_mm.min() == pytest.approx(15.0, abs=0.2)
    assert spacing_mm.max() == pytest.approx(15.0, abs=0.2)
    assert page_size_mm(Board(30, 20, 15.0))[0] > 420  # too big for A3: a custom page


def test_board_command(tmp_path, capsys):
    assert main(["board", "--corners", "12x8", "--square", "15", "--out", str(tmp_path / "b.pdf")]) == 0
    assert "12×8 inner corners (13×9 squares), 15 mm" in capsys.readouterr().out
    assert main(["board", "--squares", "13x9", "--square", "15", "--out", str(tmp_path / "b.svg")]) == 0
    assert (tmp_path / "b.svg").read_text().count("<rect") == 61
    assert main(["board", "--corners", "12x8", "--square", "15", "--out", str(tmp_path / "b.gif")]) == 2
    assert "choose a .pdf, .svg or .png" in capsys.readouterr().err


@pytest.mark.skipif(not CALIB.is_dir(), reason=f"shared calibration images not at {CALIB}")
def test_calibrate_command(tmp_path, capsys):
    out = tmp_path / "left.json"
    code = main(["calibrate", str(CALIB / "opencv_left"), "--corners", "9x6", "--square", "30", "--quiet",
                 "--json", str(out), "--yaml", str(tmp_path / "left.yaml"),
                 "--db", str(tmp_path / "p.survey")])
    printed = capsys.readouterr().out
    assert code == 0
    assert "views used 13 of 13" in printed and "ACCEPTED" in printed and "saved as calibration 1" in printed
    data = json.loads(out.read_text())
    assert data["fx"] == pytest.approx(533.1, abs=1.0) and len(data["used"]) == 13
    assert (tmp_path / "left.yaml").read_text().startswith("%YAML")
    from db import open_survey

    with open_survey(tmp_path / "p.survey", readonly=True) as survey:
        assert len(survey.calibration_images(1)) == 13

    # Wrong size: the suggestion, exit code 2, one line.
    empty = tmp_path / "none"
    empty.mkdir()
    assert main(["calibrate", str(empty), "--corners", "9x6", "--square", "30", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no images found" in err
    assert main(["calibrate", str(CALIB / "opencv_left" / "left01.jpg"), "--corners", "9x6", "--square",
                 "30", "--quiet"]) == 2
    assert "need at least 3 views" in capsys.readouterr().err


def test_where_next_comes_from_the_uncertainty_once_the_positions_are_covered(paper_detections):
    session = CalibrationSession(BOARD)
    # The five positions, seen from the front and the left only: nothing from the right/below.
    chosen = [d for d in paper_detections if d.name.endswith(("_front", "_left"))]
    for detection in chosen:
        session.add_detection(detection)
    assert session.hint().startswith("Put the board at the")  # no calibration yet: the pattern
    session.set_preliminary(preliminary_calibration(session.detections(), BOARD), session.generation)
    hint = session.hint()
    region, sigma = session.preliminary.uncertainty.least_certain()
    assert hint == session.preliminary.uncertainty.hint() and f"the {region} of the image" in hint
    assert f"±{sigma:.2f} px" in hint
