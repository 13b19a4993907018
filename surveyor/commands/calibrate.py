"""``surveyor calibrate IMAGE|DIR... --corners COLSxROWS --square MM [--json OUT] [--yaml OUT] [--db FILE]``.

Detects the board in every image (worker processes, per-image time limit), calibrates with the
calibration core's model selection and outlier rejection, prints a short summary and writes the
requested outputs. The same core functions run the wizard.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from calib_wizard import io
from calib_wizard.board import Board, parse_size
from calib_wizard.calibrate import MODELS, CalibrationOptions, CalibrationResult, calibrate
from calib_wizard.detect import (
    DEFAULT_TIME_LIMIT_S,
    Detection,
    board_size_mismatch,
    detect_images,
    list_images,
)
from calib_wizard.quality import coverage_fraction, coverage_grid
from surveyor.commands.board import add_charuco_arguments, board_from_args
from surveyor.errors import UserInputError
from surveyor.fileio import write_text_atomic
from surveyor.progress import Progress


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="calibrate a camera from checkerboard images",
        description="Calibrate a camera from photos of a checkerboard (Zhang's method). --corners counts "
        "INNER corners, OpenCV's convention: a board of 10x7 squares is 9x6.",
    )
    parser.add_argument("images", nargs="+", metavar="IMAGE|DIR", help="image files and/or folders of images")
    parser.add_argument("--corners", required=True, metavar="COLSxROWS", help="inner corners, e.g. 9x6")
    parser.add_argument("--square", required=True, type=float, metavar="MM", help="square side in mm")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the result as JSON (cli-json format)")
    parser.add_argument("--yaml", type=Path, metavar="OUT", help="write OpenCV FileStorage YAML")
    parser.add_argument("--ros-yaml", type=Path, metavar="OUT", help="write a ROS camera_info YAML")
    parser.add_argument("--db", type=Path, metavar="FILE",
                        help="save into this project file (*.survey; created if missing)")
    parser.add_argument("--camera-name", default="camera", help="camera name in the project file")
    parser.add_argument("--model", choices=MODELS, default="auto", help="distortion model (default: auto)")
    parser.add_argument("--no-reject", action="store_true", help="keep outlier views")
    parser.add_argument("--acceptance", type=float, default=0.5, metavar="PX",
                        help="mean-error bar for 'accepted' (default 0.5 px, the paper's)")
    parser.add_argument("--time-limit", type=float, default=DEFAULT_TIME_LIMIT_S, metavar="S",
                        help=f"give up on an image after S seconds (default {DEFAULT_TIME_LIMIT_S:g})")
    parser.add_argument("--allow-sub-board", action="store_true",
                        help="go on when the images show a larger board than --corners "
                        "(only that part of each view is used)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    add_charuco_arguments(parser)
    parser.set_defaults(func=handler)


def summary(result: CalibrationResult, n_images: int) -> str:
    """The short human summary printed by the command."""
    lines = [
        f"views used {len(result.used)} of {n_images}; model {result.model}",
        f"fx {result.fx:.2f}  fy {result.fy:.2f}  cx {result.cx:.2f}  cy {result.cy:.2f}  px"
        + (f"  (±{result.std['fx']:.2f} {result.std['fy']:.2f} {result.std['cx']:.2f} {result.std['cy']:.2f})"
           if result.std else ""),
        "dist " + " ".join(f"{v:+.5f}" for v in result.dist),
        f"RMS {result.rms:.4f} px, mean view error {result.mean_error:.4f} px: "
        + ("ACCEPTED" if result.accepted else f"NOT accepted (bar {result.acceptance_px:g} px)"),
    ]
    cv = result.cross_validation
    if cv is not None:
        lines.append(f"cross-validation (two halves): median {cv.median_px:.2f} px, 95 % {cv.p95_px:.2f} px")
    lines += [f"note: {note}" for note in result.notes]
    lines += [f"rejected {name}: {reason}" for name, reason in result.rejected.items()]
    return "\n".join(lines)


def _check_numbers(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.time_limit) and args.time_limit > 0):
        raise UserInputError(f"--time-limit must be a positive number of seconds, got {args.time_limit}")
    if not (math.isfinite(args.acceptance) and args.acceptance > 0):
        raise UserInputError(f"--acceptance must be a positive number of pixels, got {args.acceptance}")


def _check_board_found(detections: list[Detection], board: Board, args: argparse.Namespace) -> None:
    """Refuse (exit 2) when the images show another board than entered, unless allowed."""
    mismatch = board_size_mismatch(detections, board)
    found = sum(d.found for d in detections)
    if found == 0:
        if mismatch is not None:
            raise UserInputError(f"board not found in any of {len(detections)} images: {mismatch.message()}")
        raise UserInputError(
            f"no {board.cols}x{board.rows} {board.kind} found in any of {len(detections)} images "
            "(check --corners: it counts inner corners)"
        )
    if mismatch is None:
        return
    cols, rows = mismatch.visible
    if mismatch.sub_board and args.allow_sub_board:
        print(f"warning: {mismatch.message()} (--allow-sub-board: going on)", file=sys.stderr)
        return
    hint = f"; use --corners {cols}x{rows}"
    if mismatch.sub_board:
        hint += " (or --allow-sub-board to go on)"
    raise UserInputError(mismatch.message() + hint)


def json_document(result: CalibrationResult) -> dict:
    """The ``--json`` document: the cli-json calibration plus the projection uncertainty and the
    corners each view left out."""
    data = io.to_json_dict(result)
    if result.uncertainty is not None:
        data["projection_uncertainty"] = result.uncertainty.to_dict()
    data["rejected_corners"] = {name: list(ids) for name, ids in result.rejected_corners.items()}
    data["corner_ids"] = {name: [int(i) for i in ids] for name, ids in result.corner_ids.items()}
    return data


def _require_sound_db(path: Path) -> None:
    """Refuse a project file ``db check`` calls malformed, as ``db merge`` does: never add to it."""
    from db import open_survey
    from db.check import require_sound

    with open_survey(path, readonly=True) as survey:
        require_sound(survey)


def handler(args: argparse.Namespace) -> int:
    board = board_from_args(*parse_size(args.corners), args)
    _check_numbers(args)
    files = list_images(args.images)
    if args.db and args.db.exists():
        _require_sound_db(args.db)  # before minutes of detection, not after
    progress = Progress(None if args.quiet else _stderr_progress)
    detections = detect_images(files, board, time_limit_s=args.time_limit, progress=progress.sub(0.0, 0.8))
    if not args.quiet:
        print(file=sys.stderr)
    _check_board_found(detections, board, args)
    options = CalibrationOptions(model=args.model, reject_outliers=not args.no_reject,
                                 acceptance_px=args.acceptance)
    result = calibrate(detections, board, options, progress=progress.sub(0.8, 1.0))
    if not args.quiet:
        print(file=sys.stderr)
    print(summary(result, len(files)))
    grid = coverage_grid([result.image_points[n] for n in result.used], result.image_size)
    print(f"coverage {100 * coverage_fraction(grid):.0f} % of the image (8×6 cells)")
    if result.uncertainty is not None:
        print(f"projection uncertainty median {result.uncertainty.median_px:.2f} px, max "
              f"{result.uncertainty.max_px:.2f} px; {result.uncertainty.hint()}")
    if args.json:
        write_text_atomic(args.json, json.dumps(json_document(result), indent=2) + "\n")
    if args.yaml:
        io.write_opencv_yaml(result, args.yaml)
    if args.ros_yaml:
        io.write_ros_yaml(result, args.ros_yaml, camera_name=args.camera_name)
    if args.db:
        from calib_wizard.store import save_calibration
        from db import create_survey, open_survey

        images = [(f.name, f.read_bytes()) for f in files]
        with (open_survey(args.db) if args.db.exists() else create_survey(args.db)) as survey:
            calibration_id = save_calibration(survey, result, images, camera_name=args.camera_name)
        print(f"saved as calibration {calibration_id} in {args.db}")
    return 0


def _stderr_progress(fraction: float, message: str) -> None:
    print(f"\r{100 * fraction:5.1f} % {message[:60]:<60}", end="", file=sys.stderr, flush=True)
