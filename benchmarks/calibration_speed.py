"""How long a calibration of 25 images of 912×684 takes (requirement: under 10 s), and whether the
GUI event loop stays responsive while it runs on the wizard's worker.

Renders the paper's 25-view pattern (5 board positions × 5 directions, §2.2) of the paper's board
(13×9 squares of 15 mm = 12×8 inner corners) with the paper's Table 1 camera, writes the images
as PNG, then times exactly what ``surveyor calibrate DIR`` does: detection in worker processes
with the per-image time limit, then calibration with model selection, outlier rejection and
cross-validation. Prints a table; nothing is asserted.

    .venv/bin/python benchmarks/calibration_speed.py [--seed 1] [--no-gui]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from calib_wizard.board import Board
from calib_wizard.calibrate import calibrate
from calib_wizard.detect import detect_images, list_images
from calib_wizard.synthetic import Renderer, paper_poses
from surveyor.geometry.camera import paper_camera


def render_set(folder: Path, seed: int) -> tuple[Board, list[str]]:
    camera, board = paper_camera(), Board(12, 8, 15.0)
    rng = np.random.default_rng(seed)
    renderer = Renderer(camera, board)
    names = []
    for name, rvec, tvec in paper_poses(camera, board, rng=rng):
        cv2.imwrite(str(folder / f"{name}.png"), renderer.render(rvec, tvec, rng=rng))
        names.append(name)
    return board, names


def gui_latency(files, board) -> tuple[float, float]:
    """Calibrate on the wizard's TaskRunner while a 10 ms QTimer ticks; return (seconds, worst gap ms)."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtCore import QCoreApplication, QElapsedTimer, QTimer

    from calib_wizard.session import detect_files
    from surveyor.qt.worker import TaskRunner

    app = QCoreApplication.instance() or QCoreApplication([])
    runner = TaskRunner()
    clock, gaps, last = QElapsedTimer(), [], [0]
    clock.start()

    def tick() -> None:
        now = clock.elapsed()
        gaps.append(now - last[0])
        last[0] = now

    timer = QTimer()
    timer.setInterval(10)
    timer.timeout.connect(tick)
    result: dict = {}

    def detected(detections) -> None:
        runner.succeeded.disconnect(detected)
        runner.succeeded.connect(calibrated)
        runner.submit(calibrate, detections, board)

    def calibrated(value) -> None:
        result["value"] = value
        app.quit()

    runner.succeeded.connect(detected)
    runner.failed.connect(lambda error: (result.setdefault("error", error), app.quit()))
    timer.start()
    start = time.perf_counter()
    runner.submit(detect_files, files, board)
    app.exec()
    elapsed = time.perf_counter() - start
    timer.stop()
    runner.shutdown()
    if "error" in result:
        raise SystemExit(f"failed: {result['error']}")
    return elapsed, float(max(gaps[1:], default=0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-gui", action="store_true", help="skip the event-loop latency run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        start = time.perf_counter()
        board, _ = render_set(folder, args.seed)
        render_s = time.perf_counter() - start
        files = list_images([folder])

        start = time.perf_counter()
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        detections = detect_images(files, board)
        detect_s = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        detect_cpu = (after.ru_utime + after.ru_stime) - (children.ru_utime + children.ru_stime)
        start, cpu = time.perf_counter(), time.process_time()
        result = calibrate(detections, board)
        calibrate_s, calibrate_cpu = time.perf_counter() - start, time.process_time() - cpu
        truth = paper_camera()

        print("calibration speed: 25 images 912×684, paper board 12×8 inner corners (15 mm), "
              f"paper Table 1 camera, {os.cpu_count()} CPUs, seed {args.seed}")
        print(f"load average now {os.getloadavg()[0]:.1f} (wall times grow with other users' load)")
        print(f"{'stage':<34}{'wall s':>10}{'CPU s':>10}")
        print(f"{'render (not timed by the bar)':<34}{render_s:>10.2f}")
        print(f"{'detect (worker processes)':<34}{detect_s:>10.2f}{detect_cpu:>10.2f}")
        print(f"{'calibrate (+ selection, CV)':<34}{calibrate_s:>10.2f}{calibrate_cpu:>10.2f}")
        total = detect_s + calibrate_s
        print(f"{'TOTAL (detect + calibrate)':<34}{total:>10.2f}{detect_cpu + calibrate_cpu:>10.2f}"
              f"   bar 10 s (wall): {'PASS' if total < 10 else 'FAIL'}")
        print(f"views used {len(result.used)}/25, model {result.model}, RMS {result.rms:.3f} px")
        for key in ("fx", "fy", "cx", "cy"):
            got, want = getattr(result, key), getattr(truth, key)
            print(f"  {key} {got:9.3f} (truth {want:9.3f}, {100 * (got - want) / want:+.3f} %)")
        if not args.no_gui:
            elapsed, worst_gap = gui_latency(files, board)
            print(f"on the GUI worker: {elapsed:.2f} s; worst gap of a 10 ms timer {worst_gap:.0f} ms "
                  "(the event loop keeps running)")


if __name__ == "__main__":
    main()
