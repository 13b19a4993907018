"""Survey-file size and speed: 2,000 captures of 912×684 JPEG, and localization over a survey file.

    python -m benchmarks.db_size                 # 2,000 captures (targets: open+list < 200 ms,
                                                 #   read one image < 10 ms)
    python -m benchmarks.db_size --captures 20000 --small --out benchmarks/results/db_size_20k.md
                                                 # building scale: 20,000 captures of 228×171
                                                 #   JPEG (+ coverage of the floor < 1 s)
    python -m benchmarks.db_size --localize      # + 100 rendered references at 640×480, per-query
                                                 #   localization time (target < 200 ms)

Images are synthetic but camera-like (texture + noise, JPEG quality 92, ~100–200 kB each) so the
file has the size of a real survey; each is unique (the file deduplicates identical bytes).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from db import NewCapture, SensorSample, create_survey, open_survey
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera


def _ms(seconds: float) -> str:
    return f"{1000 * seconds:7.2f} ms"


def camera_like_jpegs(n_bases: int, rng: np.random.Generator, small: bool = False) -> list[np.ndarray]:
    """Base images with a realistic JPEG size: smooth shading, edges, texture and sensor noise
    (``small``: 228×171, a quarter of the size each way, so 20,000 captures write in minutes)."""
    h, w = (171, 228) if small else (684, 912)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    bases = []
    for _ in range(n_bases):
        img = 90 + 60 * np.sin(xx / rng.uniform(30, 90)) * np.cos(yy / rng.uniform(30, 90))
        for _ in range(40):
            x0, y0 = rng.integers(0, w - 60), rng.integers(0, h - 60)
            img[y0:y0 + rng.integers(10, 60), x0:x0 + rng.integers(10, 60)] += rng.uniform(-80, 80)
        img += rng.normal(0, 6, img.shape)
        bases.append(np.clip(np.dstack([img, img * 0.95, img * 0.9]), 0, 255).astype(np.uint8))
    return bases


def _add_capture(survey, cam: int, bases: list[np.ndarray], i: int, rng: np.random.Generator,
                 small: bool) -> int:
    """Capture ``i`` (heading ``i % 8`` at point ``i // 8``) with a uniquely stamped JPEG; its bytes."""
    image = bases[i % len(bases)].copy()
    # A unique stamp so every JPEG differs (identical bytes would be stored once).
    cv2.putText(image, f"{i:05d}", (10, 40) if small else (20, 60), cv2.FONT_HERSHEY_SIMPLEX,
                0.5 if small else 2, (255, 255, 255), 1 if small else 3)
    jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])[1].tobytes()
    p, h = divmod(i, 8)
    survey.add_capture(NewCapture(
        name=f"P{p:04d}_h{h + 1}.jpg", image=jpeg, camera_id=cam,
        position=[0.6 * (p % 40), 0.6 * (p // 40), 1.5],
        rotation_wc=look_rotation(np.radians(45 * h)), point_label=f"P{p:04d}", heading=h + 1,
        rangefinder={"x": 3.2, "y": 1.1}, quality={"verdict": "pass", "blur": 150.0},
        sensor_samples=[SensorSample(s, t * 0.02, *rng.normal(size=3))
                        for t in range(20) for s in ("accelerometer", "magnetometer")]))
    return len(jpeg)


def build(path: Path, n: int, rng: np.random.Generator, small: bool = False) -> tuple[float, int]:
    """Write ``n`` captures (image + labels + 40 sensor samples each); returns (seconds, bytes of JPEG)."""
    bases = camera_like_jpegs(16, rng, small)
    t0 = time.perf_counter()
    total = 0
    with create_survey(path, site="bench", floor="F1") as survey:
        cam = survey.add_camera(paper_camera(), name="pocket2")
        with survey.transaction():
            for p in range(n // 8 + 1):
                survey.add_grid_point(f"P{p:04d}", 0.6 * (p % 40), 0.6 * (p // 40))
        batch = 500 if small else 1  # building scale: 500 captures per transaction (an import)
        for start in range(0, n, batch):
            with survey.transaction():
                for i in range(start, min(n, start + batch)):
                    total += _add_capture(survey, cam, bases, i, rng, small)
    return time.perf_counter() - t0, total


def measure_size(n: int, seed: int, keep: Path | None = None, small: bool = False) -> list[str]:
    """Build (or reuse) the file and time open + list, floor coverage and image reads; the lines."""
    from surveyor.workflows.coverage import floor_coverage

    rng = np.random.default_rng(seed)
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        path = keep or Path(tmp) / "bench.survey"
        size_px = "228×171" if small else "912×684"
        if not path.exists():
            seconds, jpeg_bytes = build(path, n, rng, small)
            size = path.stat().st_size
            lines.append(f"{n} captures of {size_px} JPEG written in {seconds:.1f} s "
                         f"({1000 * seconds / n:.1f} ms/capture incl. JPEG encoding); file "
                         f"{size / 1e6:.1f} MB, JPEG payload {jpeg_bytes / 1e6:.1f} MB "
                         f"(overhead {100 * (size - jpeg_bytes) / jpeg_bytes:.1f} %)")
            print(lines[-1])
        open_list, opens, reads, decodes, coverage, cpu_list, cpu_cov = [], [], [], [], [], [], []
        cpu_point, cpu_all = [], []
        captures: list = []
        for _ in range(9):
            del captures  # the last run's listing is freed here, not inside the next run's timing
            t0, c0 = time.perf_counter(), time.process_time()
            with open_survey(path) as survey:
                t_open = time.perf_counter()
                captures = survey.captures()
                t1 = time.perf_counter()
                cpu_list.append(time.process_time() - c0)
                open_list.append(t1 - t0)
                opens.append(t_open - t0)
                cpu_point.append(_point_lookup_cpu(captures))
                cpu_all.append(_decode_all_cpu(survey))
                for cid in rng.choice([c.id for c in captures], 50, replace=False):
                    t2 = time.perf_counter()
                    data = survey.image_bytes(int(cid))
                    t3 = time.perf_counter()
                    cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                    reads.append(t3 - t2)
                    decodes.append(time.perf_counter() - t3)
                t4, c4 = time.perf_counter(), time.process_time()
                cov = floor_coverage(survey)
                coverage.append(time.perf_counter() - t4)
                cpu_cov.append(time.process_time() - c4)
        n = len(captures)
        lines += [
            f"open + list {n} captures: median {_ms(statistics.median(open_list))}, "
            f"max {_ms(max(open_list))}   (target < 200 ms; open alone median "
            f"{_ms(statistics.median(opens))}; process CPU median {_ms(statistics.median(cpu_list))}); "
            f"runs: {', '.join(f'{1000 * t:.0f}' for t in open_list)} ms",
            f"coverage of the floor (workflows.coverage.floor_coverage, {len(cov.plan.points)} grid points): "
            f"median {_ms(statistics.median(coverage))}, max {_ms(max(coverage))}, process CPU median "
            f"{_ms(statistics.median(cpu_cov))}   (target < 1 s)",
            f"after the listing, the 8 references of one point found in it (filter by point and heading, "
            f"read their quality): process CPU median "
            f"{_ms(statistics.median(cpu_point))}; "
            f"a second listing with every capture's pose, quality and image details read (what loading "
            f"all references reads): process CPU median {_ms(statistics.median(cpu_all))}",
            f"read one image (bytes):   median {_ms(statistics.median(reads))}, "
            f"p95 {_ms(float(np.percentile(reads, 95)))}   (target < 10 ms)",
            f"decode it (OpenCV, not the file's cost): median {_ms(statistics.median(decodes))}",
        ]
        for line in lines[-5:]:
            print(line)
    return lines


def _point_lookup_cpu(captures: list) -> float:
    """Process CPU seconds of finding one point's current reference per heading in a listing, and
    reading their quality verdicts (what the Capture tab did before it asked the file for one point,
    ``Survey.captures(point=...)``)."""
    c0 = time.process_time()
    label = captures[len(captures) // 2].point_label
    latest = {c.heading: c for c in captures if c.point_label == label and c.heading is not None}
    verdicts = [str(c.quality.get("verdict")) for c in latest.values()]
    assert verdicts, "no references at the point"
    return time.process_time() - c0


def _decode_all_cpu(survey) -> float:
    """Process CPU seconds of a listing whose every capture's lazily decoded fields are then read."""
    c0 = time.process_time()
    read = sum(c.position.size + c.rotation_wc.size + len(c.quality) + len(c.rangefinder) + c.camera_id
               + c.width + len(c.image_sha256) for c in survey.captures())
    assert read > 0
    return time.process_time() - c0


def measure_localization(n_points: int, seed: int) -> None:
    """Per-query time of `surveyor localize`'s path (the workflow, cached features) over 100
    references at 640×480."""
    from surveyor.sim.building import VirtualBuilding
    from surveyor.sim.world import capture_references, make_queries
    from surveyor.survey.plan import HEADINGS, GridPoint
    from surveyor.workflows.localize import Query, SurveyLocalizer
    from surveyor.workflows.settings import solver_params
    from surveyor.workflows.virtual import add_virtual_captures

    rng = np.random.default_rng(seed)
    building = VirtualBuilding(seed)
    camera = paper_camera().scaled(640, 480)
    points = tuple(VirtualBuilding.dense_block()[:n_points])
    t0 = time.perf_counter()
    refs = capture_references(building, points, rng=rng, headings=HEADINGS, camera=camera)[:100]
    made = [make_queries(building, [GridPoint(f"q{i}", p.x + 0.25, p.y + 0.2)], rng, headings=(h,),
                         camera=camera)[0]
            for i, (p, h) in enumerate(zip(points[:10], (1, 3, 5, 7, 2, 4, 6, 8, 1, 3), strict=True))]
    queries = [Query(q.label, q.image, q.true_C_w, q.phone_R_wc, camera=q.camera) for q in made]
    print(f"rendered {len(refs)} references + {len(queries)} queries at 640×480 "
          f"in {time.perf_counter() - t0:.0f} s")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "loc.survey"
        with create_survey(path) as survey:
            add_virtual_captures(survey, refs, points=points)
        for run in ("first (extracts)", "second (cached)"):
            t1 = time.perf_counter()
            with open_survey(path) as survey:
                localizer = SurveyLocalizer(survey)  # features and the retrieval index cached in the file
            stats = localizer.references.stats
            print(f"{run}: load references + build localizer {_ms(time.perf_counter() - t1)} "
                  f"({stats.cached} cached, {stats.extracted} extracted)")
        # benchmarks.speed's settings (the solver's speed claim) next to LocalizerParams' defaults.
        with open_survey(path) as survey:
            fast = SurveyLocalizer(survey, dataclasses.replace(solver_params(survey), max_features=1000,
                                                               shortlist=3))
        for label, loc in (("defaults", localizer), ("max_features 1000, shortlist 3", fast)):
            _time_queries(label, loc, queries)


def _time_queries(label: str, localizer, queries) -> None:
    """Localize every query (with its phone attitude) and print time per query and stage, and error."""
    times, errors, stages = [], [], {}
    for q in queries:
        t0 = time.perf_counter()
        result = localizer.localize([q])[0].result
        times.append(time.perf_counter() - t0)
        for stage, ms in result.timings_ms.items():
            stages.setdefault(stage, []).append(ms)
        if result.position is not None:
            errors.append(float(np.linalg.norm(result.position - q.truth)))
    params = localizer.params
    print(f"localize [{label}] ({params.method}, {params.features}, k {params.k}) against "
          f"{localizer.n_references} references: median {_ms(statistics.median(times))}, max "
          f"{_ms(max(times))} per query (target < 200 ms); median error {statistics.median(errors):.3f} m "
          f"over {len(errors)}/{len(queries)} localized")
    medians = ", ".join(f"{k} {statistics.median(v):.0f} ms" for k, v in stages.items())
    print(f"  median stage times: {medians}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--captures", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", type=Path, help="build the file here (or reuse it if it exists)")
    parser.add_argument("--localize", action="store_true", help="also time localization over 100 references")
    parser.add_argument("--only-localize", action="store_true")
    parser.add_argument("--small", action="store_true", help="228×171 images (building-scale counts)")
    parser.add_argument("--out", type=Path, help="also write the size figures to this Markdown file")
    args = parser.parse_args()
    if not args.only_localize:
        t0 = time.perf_counter()
        lines = measure_size(args.captures, args.seed, args.keep, args.small)
        if args.out:
            load = os.getloadavg()[0]
            args.out.write_text(f"# Survey file at {args.captures:,} captures (`python -m benchmarks.db_size "
                                f"--captures {args.captures}{' --small' if args.small else ''}`)\n\n"
                                f"1-min load average {load:.1f} on {os.cpu_count()} shared cores; "
                                f"{time.perf_counter() - t0:.0f} s in all.\n\n"
                                + "".join(f"- {line}\n" for line in lines))
    if args.localize or args.only_localize:
        measure_localization(13, args.seed)


if __name__ == "__main__":
    main()
