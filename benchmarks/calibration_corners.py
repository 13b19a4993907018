"""Corner accuracy against ground truth on oblique, blurred views: OpenCV's SB, classic +
cornerSubPix, and ours (``calib_wizard.detect.detect_board``), side by side in one run.

Renders the paper's board (13×9 squares of 15 mm = 12×8 inner corners) through the paper's
Table 1 lens at 912×684 (``calib_wizard.synthetic``: exact inverse distortion, 2× supersampled)
at tilts 0–70° (bins of 10°, random tilt axis, spin and position), then blurs each view with a
Gaussian of σ uniform in 0.5–1.5 px and adds grey-level noise σ 2. Every method starts from the
same image; the error of a corner is its distance from the true projection.

- ``opencv-sb``: ``findChessboardCornersSB(NORMALIZE_IMAGE)`` at full size, its own refinement.
- ``classic+subpix5`` / ``classic+subpix11``: ``findChessboardCorners`` then ``cornerSubPix``
  with OpenCV's regression-test half-window (5, 5) and the tutorials' (11, 11), EPS+COUNT 30/0.1.
- ``sb+subpix20%``: Surveyor's previous refinement: SB, then ``cornerSubPix`` with a half-window
  of 20 % of the view's smallest corner spacing.
- ``ours``: SB (or classic) search, then the refinement of ``calib_wizard.corners``.

Then each method's views of all tilts are calibrated with ``calib_wizard.calibrate`` (outlier
rejection on) and every rejected view is checked against the truth: a view is *good* when its
worst true corner error is below 0.5 px.

    .venv/bin/python benchmarks/calibration_corners.py [--views-per-bin 8] [--seed 3]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from calib_wizard.board import Board
from calib_wizard.calibrate import CalibrationOptions, calibrate
from calib_wizard.detect import Detection, detect_board
from calib_wizard.synthetic import Renderer, tilted_pose
from surveyor.errors import UserInputError
from surveyor.geometry.camera import paper_camera

TILT_BINS = (0, 10, 20, 30, 40, 50, 60, 70)
METHODS = ("opencv-sb", "classic+subpix5", "classic+subpix11", "sb+subpix20%", "ours")
GOOD_VIEW_PX = 0.5
RESULTS = Path(__file__).resolve().parent / "results"
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)


def matched_error(corners: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, bool]:
    """Per-corner error and whether the order was reversed (the 13×9-square board reads the
    same turned by 180°, so a detector may start from either end). NaN rows (corners a method
    dropped) stay NaN."""
    forward = np.linalg.norm(corners - truth, axis=1)
    backward = np.linalg.norm(corners[::-1] - truth, axis=1)
    return (forward, False) if np.nanmean(forward) <= np.nanmean(backward) else (backward, True)


def detect_all(image: np.ndarray, board: Board) -> dict[str, np.ndarray | None]:
    """Corners ``(N, 2)`` of each method (``None`` if it found no board)."""
    out: dict[str, np.ndarray | None] = dict.fromkeys(METHODS)
    found, sb = cv2.findChessboardCornersSB(image, board.pattern_size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if found:
        out["opencv-sb"] = sb.reshape(-1, 2)
        grid = sb.reshape(board.rows, board.cols, 2)
        spacing = min(np.linalg.norm(np.diff(grid, axis=1), axis=2).min(),
                      np.linalg.norm(np.diff(grid, axis=0), axis=2).min())
        half = max(2, round(0.2 * float(spacing)))
        previous = cv2.cornerSubPix(image, sb.copy(), (half, half), (-1, -1),
                                    (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        out["sb+subpix20%"] = previous.reshape(-1, 2)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, classic = cv2.findChessboardCorners(image, board.pattern_size, flags=flags)
    if found:
        for half in (5, 11):
            refined = cv2.cornerSubPix(image, classic.copy(), (half, half), (-1, -1), _SUBPIX_CRITERIA)
            out[f"classic+subpix{half}"] = refined.reshape(-1, 2)
    ours = detect_board(image, board, probe=False)
    if ours.found:
        out["ours"] = ours.corners if ours.ids is None else _full(ours, board)
    return out


def _full(detection: Detection, board: Board) -> np.ndarray:
    """A partial detection as ``(N, 2)`` with NaN where a corner was dropped."""
    full = np.full((board.n_corners, 2), np.nan, np.float32)
    full[detection.ids] = detection.corners
    return full


def render_views(views_per_bin: int, seed: int):
    camera, board = paper_camera(), Board(12, 8, 15.0)
    renderer = Renderer(camera, board)
    rng = np.random.default_rng(seed)
    for tilt_bin in TILT_BINS:
        for k in range(views_per_bin):
            tilt = float(np.clip(tilt_bin + rng.uniform(-4, 4), 0, 72))
            rvec, tvec = tilted_pose(camera, board, tilt, rng=rng)
            sigma = rng.uniform(0.5, 1.5)
            image = renderer.render(rvec, tvec, noise=0.0).astype(np.float32)
            image = cv2.GaussianBlur(image, (0, 0), sigma) + rng.normal(0.0, 2.0, image.shape)
            image = np.clip(image, 0, 255).astype(np.uint8)
            yield f"t{tilt_bin:02d}_{k:02d}", tilt_bin, tilt, sigma, image, renderer.project(rvec, tvec)


def summarise(errors: list[np.ndarray]) -> dict:
    if not errors:
        return {"views": 0}
    values = np.concatenate(errors)
    kept = values[np.isfinite(values)]
    return {"views": len(errors), "mean_px": float(kept.mean()), "p95_px": float(np.percentile(kept, 95)),
            "max_px": float(kept.max()), "corners_dropped": int((~np.isfinite(values)).sum())}


def calibration_check(per_method: dict[str, list[tuple[str, np.ndarray, np.ndarray]]], board: Board,
                      image_size: tuple[int, int]) -> dict:
    """Calibrate each method's views; which views it rejects and whether they were good."""
    camera = paper_camera()
    out = {}
    for method, views in per_method.items():
        detections, truth_error = [], {}
        for name, corners, errors in views:
            finite = np.isfinite(corners).all(axis=1)
            ids = None if finite.all() else np.flatnonzero(finite)
            detections.append(Detection(name, corners[finite].astype(np.float32), image_size, ids=ids))
            truth_error[name] = float(np.nanmax(errors))
        try:
            result = calibrate(detections, board, CalibrationOptions(cross_validate=False))
        except UserInputError as error:
            out[method] = {"error": str(error)}
            continue
        rejected = {n: truth_error[n] for n in result.rejected}
        out[method] = {
            "views": len(detections), "used": len(result.used), "rms_px": result.rms,
            "rejected_good": sorted(n for n, e in rejected.items() if e < GOOD_VIEW_PX),
            "rejected_bad": sorted(n for n, e in rejected.items() if e >= GOOD_VIEW_PX),
            "corners_dropped": sum(len(v) for v in result.rejected_corners.values()),
            "fx_error_pct": 100 * (result.fx - camera.fx) / camera.fx,
            "cx_error_px": result.cx - camera.cx, "cy_error_px": result.cy - camera.cy,
        }
    return out


def run(views_per_bin: int, seed: int) -> dict:
    board = Board(12, 8, 15.0)
    errors = {m: {b: [] for b in TILT_BINS} for m in METHODS}
    per_method: dict[str, list] = {m: [] for m in METHODS}
    rendered = 0
    for name, tilt_bin, _tilt, _sigma, image, truth in render_views(views_per_bin, seed):
        rendered += 1
        for method, corners in detect_all(image, board).items():
            if corners is None:
                continue
            error, reversed_ = matched_error(corners, truth)
            errors[method][tilt_bin].append(error)
            ordered = corners[::-1] if reversed_ else corners
            per_method[method].append((name, ordered, error[::-1] if reversed_ else error))
    table = {m: {str(b): summarise(errors[m][b]) for b in TILT_BINS} for m in METHODS}
    steep = {m: summarise([e for b in TILT_BINS if b >= 50 for e in errors[m][b]]) for m in METHODS}
    return {"views_per_bin": views_per_bin, "seed": seed, "rendered": rendered, "per_tilt": table,
            "tilt_50_and_more": steep,
            "calibration": calibration_check(per_method, board, paper_camera().size)}


def markdown(data: dict, command: str, seconds: float) -> str:
    lines = [
        "# Corner accuracy on oblique, blurred views (ground truth)",
        "",
        f"`{command}` — {data['rendered']} renders of the paper's 12×8 board through the paper's lens "
        f"at 912×684, blur σ 0.5–1.5 px, noise σ 2, seed {data['seed']}; {seconds:.0f} s, "
        f"load average {os.getloadavg()[0]:.1f}.",
        "",
        "Mean / p95 corner error (px) against the true projections; views found of "
        f"{data['views_per_bin']} per bin.",
        "",
        "| tilt | " + " | ".join(METHODS) + " |",
        "|---|" + "---|" * len(METHODS),
    ]
    for b in TILT_BINS:
        cells = []
        for m in METHODS:
            s = data["per_tilt"][m][str(b)]
            cells.append(f"{s['mean_px']:.3f} / {s['p95_px']:.3f} ({s['views']})" if s["views"] else "— (0)")
        lines.append(f"| {b}° | " + " | ".join(cells) + " |")
    steep = data["tilt_50_and_more"]
    cells = [f"**{steep[m]['mean_px']:.3f}** / {steep[m]['p95_px']:.3f}" if steep[m]["views"] else "—"
             for m in METHODS]
    lines.append("| ≥ 50° | " + " | ".join(cells) + " |")
    ratio = steep["ours"]["mean_px"] / steep["opencv-sb"]["mean_px"]
    lines += ["", f"At tilts ≥ 50°: ours / OpenCV SB mean error = **{ratio:.2f}** (bar ≤ 0.5); "
              f"ours / classic+cornerSubPix(5) = "
              f"{steep['ours']['mean_px'] / steep['classic+subpix5']['mean_px']:.2f}. "
              f"Corners ours dropped as not a clean saddle: {steep['ours']['corners_dropped']} at ≥ 50°.",
              "", "Calibration of each method's views of all tilts (`calib_wizard.calibrate`, rejection on); "
              f"a view is good when its worst true corner error is below {GOOD_VIEW_PX} px:", "",
              "| method | views | used | good views rejected | bad views rejected | corners dropped | RMS px "
              "| fx error % | cx, cy error px |",
              "|---|---|---|---|---|---|---|---|---|"]
    for m in METHODS:
        c = data["calibration"][m]
        if "error" in c:
            lines.append(f"| {m} | {c['error']} |")
            continue
        lines.append(f"| {m} | {c['views']} | {c['used']} | {len(c['rejected_good'])} | "
                     f"{len(c['rejected_bad'])} | {c['corners_dropped']} | {c['rms_px']:.3f} | "
                     f"{c['fx_error_pct']:+.3f} | {c['cx_error_px']:+.2f}, {c['cy_error_px']:+.2f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views-per-bin", type=int, default=8)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder for calibration_corners.md/.json")
    args = parser.parse_args()
    start = time.perf_counter()
    data = run(args.views_per_bin, args.seed)
    seconds = time.perf_counter() - start
    command = f".venv/bin/python benchmarks/calibration_corners.py --views-per-bin {args.views_per_bin} " \
              f"--seed {args.seed}"
    text = markdown(data, command, seconds)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "calibration_corners.md").write_text(text)
    (args.out / "calibration_corners.json").write_text(json.dumps(data, indent=1) + "\n")
    print(text)


if __name__ == "__main__":
    main()
