"""``python -m surveyor.sim``: the benchmark world's settings, its measured label noise, render
timing, and optionally a contact sheet of the 8 headings at a few plan points.

Exit code 0; ``--out DIR`` writes ``contact_sheet.png`` there.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import cv2
import numpy as np

from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.sim.building import VirtualBuilding
from surveyor.sim.world import BENCHMARK_NOISE, measure_label_noise
from surveyor.survey.plan import heading_yaw


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m surveyor.sim", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="building seed (default 0)")
    parser.add_argument("--out", type=Path, help="folder for contact_sheet.png")
    parser.add_argument("--renders", type=int, default=16, help="timed 912x684 renders (default 16)")
    args = parser.parse_args(argv)

    print(BENCHMARK_NOISE.describe())
    c0, t0 = time.process_time(), time.perf_counter()
    building = VirtualBuilding(args.seed)
    texture_mb = sum(level.nbytes for s in building.surfaces for level in s.texture.levels) / 1e6
    print(f"\nbuilding seed {args.seed}: built in {time.perf_counter() - t0:.1f} s "
          f"({time.process_time() - c0:.1f} s CPU), {texture_mb:.0f} MB of textures")

    stats = measure_label_noise(building, np.random.default_rng(args.seed), n_points=500, n_phones=4)
    print("measured label noise (500 places × 4 phones): "
          f"heading σ {stats['heading_sigma_deg']:.2f}° (95 % {stats['heading_p95_deg']:.1f}°, "
          f"max {stats['heading_max_deg']:.1f}°), tilt σ {stats['tilt_sigma_deg']:.2f}° per axis, "
          f"position σ {stats['position_sigma_m'] * 1000:.1f} mm per axis, "
          f"height σ {stats['height_sigma_m'] * 1000:.1f} mm")

    camera = paper_camera()
    building.render(look_rotation(0.0), np.array([34.5, 0.0, 1.5]), camera)  # per-camera ray cache
    rng = np.random.default_rng(args.seed)
    cpu, wall = [], []
    for i in range(args.renders):
        R = look_rotation(math.radians(22.5 * i), math.radians(rng.uniform(-5, 5)))
        C = np.array([34.5 if i % 2 else 9.0, 0.3, 1.5])
        c0, t0 = time.process_time(), time.perf_counter()
        building.render(R, C, camera, exposure=1.1, noise_sigma=2.0, blur_sigma=0.6, rng=rng)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    if cpu:
        print(f"render 912x684 (paper camera, noise + blur): median {np.median(cpu) * 1000:.0f} ms CPU, "
              f"{np.median(wall) * 1000:.0f} ms wall (min {min(wall) * 1000:.0f} ms)")

    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        small = camera.scaled(304, 228)
        rows = []
        for label in ("C01", "C05", "b", "k", "w"):
            point = next(p for p in building.survey_plan() if p.label == label)
            tiles = [building.render(look_rotation(heading_yaw(h)), point.position, small)
                     for h in range(1, 9)]
            for h, tile in enumerate(tiles, start=1):
                cv2.putText(tile, f"{label} h{h}", (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 2)
            rows.append(np.hstack(tiles))
        path = args.out / "contact_sheet.png"
        cv2.imwrite(str(path), np.vstack(rows))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
