"""``surveyor calibrate IMAGE|DIR... --corners COLSxROWS --square MM [--json OUT] [--yaml OUT] [--db FILE]``.

Detects the board in every image (worker processes, per-image time limit), calibrates with the
calibration core's model selection and outlier rejection, prints a short summary and writes the
requested outputs. The same core functions run the wizard.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from calib_wizard import io
from calib_wizard.board import Board, parse_size
from calib_wizard.calibrate import MODELS, CalibrationOptions, CalibrationResult, calibrate
from calib_wizard.detect import DEFAULT_TIME_LIMIT_S, detect_images, list_images, suggest_board_size
from calib_wizard.quality import coverage_fraction, coverage_grid
from surveyor.errors import UserInputError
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
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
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


def handler(args: argparse.Namespace) -> int:
    board = Board(*parse_size(args.corners), args.square)
    if args.time_limit <= 0:
        raise UserInputError("--time-limit must be positive")
    files = list_images(args.images)
    progress = Progress(None if args.quiet else _stderr_progress)
    detections = detect_images(files, board, time_limit_s=args.time_limit, progress=progress.sub(0.0, 0.8))
    if not args.quiet:
        print(file=sys.stderr)
    suggestion = suggest_board_size(detections, board)
    found = sum(d.found for d in detections)
    if found == 0:
        if suggestion:
            raise UserInputError(f"board not found in any of {len(files)} images: {suggestion}")
        raise UserInputError(
            f"no {board.cols}x{board.rows} checkerboard found in any of {len(files)} images "
            "(check --corners: it counts inner corners)"
        )
    if suggestion:
        print(f"warning: {suggestion}", file=sys.stderr)
    options = CalibrationOptions(model=args.model, reject_outliers=not args.no_reject,
                                 acceptance_px=args.acceptance)
    result = calibrate(detections, board, options, progress=progress.sub(0.8, 1.0))
    if not args.quiet:
        print(file=sys.stderr)
    print(summary(result, len(files)))
    grid = coverage_grid([result.image_points[n] for n in result.used], result.image_size)
    print(f"coverage {100 * coverage_fraction(grid):.0f} % of the image (8×6 cells)")
    if args.json:
        io.write_json(result, args.json)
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
