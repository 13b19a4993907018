"""`surveyor calibrate` and `surveyor board`: the wrong-size probe, ChArUco, bad values (issue 13),
the --json extras."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib_wizard.board import Board
from calib_wizard.detect import detect_board
from surveyor.cli import main

CALIB = Path(__file__).resolve().parents[2] / "shared" / "data" / "calib"
needs_data = pytest.mark.skipif(not CALIB.is_dir(), reason=f"shared calibration images not at {CALIB}")


@needs_data
def test_a_sub_board_of_the_real_board_is_refused_with_the_real_size(capsys, tmp_path):
    # OpenCV's tutorial passes 7×6 for this 9×6 board: SB finds a 7×6 part in most images.
    code = main(["calibrate", str(CALIB / "opencv_left"), "--corners", "7x6", "--square", "30", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "these images show 9×6 inner corners (10×7 squares) (in " in err
    assert "you entered 7×6" in err and "--corners 9x6" in err and "--allow-sub-board" in err
    for image in sorted((CALIB / "opencv_left").glob("*.jpg"))[:6]:  # six keep it quick
        shutil.copy(image, tmp_path / image.name)
    code = main(["calibrate", str(tmp_path), "--corners", "7x6", "--square", "30", "--quiet",
                 "--allow-sub-board"])
    captured = capsys.readouterr()
    assert code == 0 and "views used" in captured.out and "9×6" in captured.err


@needs_data
def test_json_has_the_projection_uncertainty(tmp_path, capsys):
    out = tmp_path / "left.json"
    assert main(["calibrate", str(CALIB / "opencv_left"), "--corners", "9x6", "--square", "30", "--quiet",
                 "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "projection uncertainty median" in printed and "put the board there next" in printed
    data = json.loads(out.read_text())
    uncertainty = data["projection_uncertainty"]
    assert len(uncertainty["sigma_px"]) == len(uncertainty["grid_y"]) == 18
    assert 0 < uncertainty["median_px"] < uncertainty["max_px"] < 5
    assert set(uncertainty["regions_px"]) >= {"top-left", "centre", "bottom-right"}
    assert data["rejected_corners"] == {} and len(data["used"]) == 13


@pytest.mark.parametrize(("argv", "expected"), [
    (["board", "--corners", "1000x1000", "--square", "15"], "not a usable board"),
    (["board", "--corners", "9x6", "--square", "1e6"], "not plausible"),
    (["board", "--corners", "9x6", "--square", "nan"], "positive number of mm"),
    (["board", "--corners", "99x99", "--square", "900"], "at most 2 m a side"),
    (["board", "--corners", "9x6", "--square", "15", "--dpi", "nan"], "--dpi must be between"),
    (["board", "--corners", "9x6", "--square", "15", "--marker", "10"], "add --charuco"),
    (["board", "--corners", "20x20", "--square", "15", "--charuco", "DICT_4X4_50"], "has 50"),
    (["calibrate", "x", "--corners", "9x6", "--square", "30", "--time-limit", "nan"], "--time-limit"),
    (["calibrate", "x", "--corners", "9x6", "--square", "30", "--acceptance", "nan"], "--acceptance"),
    (["calibrate", "x", "--corners", "9x6", "--square", "30", "--acceptance", "-1"], "--acceptance"),
])
def test_bad_values_are_one_line_and_exit_2(argv, expected, tmp_path, capsys):
    if argv[0] == "board":
        argv = [*argv, "--out", str(tmp_path / "b.pdf")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err and "Traceback" not in err
    assert not (tmp_path / "b.pdf").exists()


def test_charuco_board_prints_and_is_found_again(tmp_path, capsys):
    out = tmp_path / "charuco.png"
    assert main(["board", "--corners", "9x6", "--square", "20", "--charuco", "--out", str(out),
                 "--dpi", "150"]) == 0
    printed = capsys.readouterr().out
    assert "ChArUco 9×6 inner corners (10×7 squares), 20 mm, markers 15 mm DICT_5X5_100" in printed
    page = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    board = Board(9, 6, 20.0, kind="charuco")
    found = detect_board(page, board)
    assert found.found and found.method == "charuco" and len(found.corners) == board.n_corners
    grid = found.corners[np.argsort(found.ids)].reshape(6, 9, 2)
    spacing_mm = np.linalg.norm(np.diff(grid, axis=1), axis=2) / (150 / 25.4)
    assert spacing_mm.min() == pytest.approx(20.0, abs=0.2)
    assert spacing_mm.max() == pytest.approx(20.0, abs=0.2)
    # Half the page hidden: the other half's corners still count, each with its own id.
    page[:, : page.shape[1] // 2] = 255
    half = detect_board(page, board)
    assert half.found and 15 <= len(half.corners) < board.n_corners
    assert set(half.ids) < set(range(board.n_corners))
