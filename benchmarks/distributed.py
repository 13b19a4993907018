"""The leave-one-out check serially and on a local Dask cluster of 2 workers, side by side.

``python -m benchmarks.distributed`` renders a virtual survey (``--points`` grid points 0.6 m
apart across the virtual hall, :func:`hall_grid`, × 8 headings, labels from the virtual devices,
:mod:`surveyor.sim`), stores it in a project file (cached under the temp folder), runs the check
once to fill the file's caches (features, retrieval index, uncertainty calibration), then, in the
same process and alternating, ``surveyor evaluate --leave-one-out`` through the same workflow
function (:func:`surveyor.workflows.evaluate.evaluate_leave_one_out`) serially and with
``cluster=ClusterOptions(2)`` (what ``--workers 2`` gives; the cluster's start and stop are part
of every cluster run). For each run: wall time, the CPU time of this process (the client and, on
a local cluster, its scheduler) and of the worker processes (``RUSAGE_CHILDREN``, counted once
they exit), the load average before and after, and whether every method's position is
bit-identical to the serial run's. Starting and stopping the 2-worker cluster alone is measured
too.

The default survey, 64 points (512 references), took 54.5–64.9 s serially on the nearly idle
2-core development machine, and 2 workers were 1.81× and 1.95× faster there (at 96 references:
0.90×; docs/cluster.md, "Measured"); larger surveys were not measured. The first, cold check
(feature extraction, index, calibration) runs on the cluster too; it is not in the table.

The machine this was written on has 2 cores shared by several agents: the speed-up here is
bounded by the CPU the other jobs leave (see the load average), not by the code; the CPU times
say how much work each side did. Results go to ``benchmarks/results/distributed.md`` (and
``.json``).

Only the standard library is imported at the top: the local cluster's workers start by importing
this module again (multiprocessing's *spawn* re-imports the main module), and
``surveyor evaluate``'s own entry point imports nothing heavy, so the benchmark's workers start
as the CLI's do.
"""

from __future__ import annotations

import os

# One BLAS thread, as Dask gives each worker process (its pre-spawn environment): the serial run
# is then one worker's worth of threads, and the comparison is 1 vs 2 such workers.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402  (after the thread settings, before NumPy loads)
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TARGET = 1.7


def _cpu() -> tuple[float, float]:
    """(this process, its exited children) user + system CPU seconds."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def hall_grid(building: Any, n: int) -> list[Any]:
    """The first ``n`` points of a grid at the dense block's spacing (0.6 m) across the virtual
    hall at camera height (clear of the walls and columns by 0.4 m), column after column, each
    column walked the other way from the last: the order a surveyor walks it, so neighbouring
    references are neighbours in the file."""
    import numpy as np

    from surveyor.sim.building import HALL
    from surveyor.survey.plan import DEFAULT_CAMERA_HEIGHT_M, DENSE_SPACING_M, GridPoint

    step, z = DENSE_SPACING_M, DEFAULT_CAMERA_HEIGHT_M
    xs = np.arange(HALL[0] + step, HALL[1] - step / 2, step)
    ys = np.arange(HALL[2] + step, HALL[3] - step / 2, step)
    points: list[GridPoint] = []
    for i, x in enumerate(xs):
        for y in ys if i % 2 == 0 else ys[::-1]:
            if building.contains((x, y, z), margin_m=0.4):
                points.append(GridPoint(f"g{len(points):03d}", float(x), float(y), z, kind="dense"))
    if n > len(points):
        raise SystemExit(f"--points: the hall has {len(points)} grid points, not {n}")
    return points[:n]


def survey_file(points: int, scale: float) -> Path:
    """The benchmark survey (rendered once, kept in the temp folder)."""
    import numpy as np

    from db import create_survey
    from surveyor.geometry.camera import paper_camera
    from surveyor.sim.building import VirtualBuilding
    from surveyor.sim.world import capture_references
    from surveyor.workflows.virtual import add_virtual_captures

    camera = paper_camera().scaled(round(912 * scale), round(684 * scale))
    path = Path(tempfile.gettempdir()) / f"surveyor-distributed-hall-{points}p-{camera.width}.survey"
    if path.exists():
        return path
    building = VirtualBuilding(0)
    refs = capture_references(building, hall_grid(building, points), rng=np.random.default_rng(0),
                              camera=camera)
    partial = path.with_suffix(".partial")
    partial.unlink(missing_ok=True)
    with create_survey(partial, site="virtual hall", floor="ground") as survey:
        add_virtual_captures(survey, refs)
    partial.rename(path)
    return path


def measure(path: Path, workers: int) -> tuple[dict[str, Any], Any]:
    """One leave-one-out check (``workers`` 1: serial), timed."""
    from db import open_survey
    from surveyor.workflows.distributed import ClusterOptions
    from surveyor.workflows.evaluate import evaluate_leave_one_out

    cluster = ClusterOptions(workers) if workers > 1 else None
    load = os.getloadavg()[0]
    cpu0, t0 = _cpu(), time.perf_counter()
    with open_survey(path) as survey:
        run = evaluate_leave_one_out(survey, cluster=cluster)
    wall, cpu1 = time.perf_counter() - t0, _cpu()
    return {"workers": workers, "wall_s": wall, "client_cpu_s": cpu1[0] - cpu0[0],
            "worker_cpu_s": cpu1[1] - cpu0[1], "load_before": load, "load_after": os.getloadavg()[0]}, run


def cluster_overhead(workers: int) -> dict[str, float]:
    """Start and stop a local cluster with nothing to do (but wait for its workers)."""
    from surveyor.workflows.distributed import ClusterOptions, open_cluster

    cpu0, t0 = _cpu(), time.perf_counter()
    with open_cluster(ClusterOptions(workers)) as cluster:
        assert cluster is not None and cluster.n_workers == workers
    cpu1 = _cpu()
    return {"wall_s": time.perf_counter() - t0, "client_cpu_s": cpu1[0] - cpu0[0],
            "worker_cpu_s": cpu1[1] - cpu0[1]}


def identical(a: Any, b: Any) -> bool:
    """Every method's position (and failure) of every reference the same, bit for bit."""
    import numpy as np

    assert a.leave_one_out is not None and b.leave_one_out is not None
    for x, y in zip(a.leave_one_out.entries, b.leave_one_out.entries, strict=True):
        if x.name != y.name or set(x.results) != set(y.results):
            return False
        for m, r in x.results.items():
            p, q = r.position, y.results[m].position
            if (p is None) != (q is None) or (p is not None and not np.array_equal(p, q)):
                return False
            if r.error != y.results[m].error:
                return False
    return True


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| run | workers | wall (s) | CPU this process (s) | CPU workers (s) | CPU total (s) "
             "| load before → after | identical to serial |", "|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        lines.append(f"| {i} | {r['workers']} | {r['wall_s']:.1f} | {r['client_cpu_s']:.1f} | "
                     f"{r['worker_cpu_s']:.1f} | {r['client_cpu_s'] + r['worker_cpu_s']:.1f} | "
                     f"{r['load_before']:.1f} → {r['load_after']:.1f} | {r.get('identical', '—')} |")
    return "\n".join(lines)


def summary(rows: list[dict[str, Any]], workers: int, overhead: dict[str, float],
            n_references: int) -> dict[str, float]:
    """Medians per side; ``cpu_ratio``: the cluster's CPU (start-up aside) per serial CPU."""
    one = [r for r in rows if r["workers"] == 1]
    two = [r for r in rows if r["workers"] == workers]
    serial_wall = statistics.median(r["wall_s"] for r in one)
    cluster_wall = statistics.median(r["wall_s"] for r in two)
    serial_cpu = statistics.median(r["client_cpu_s"] for r in one)
    cluster_cpu = statistics.median(r["client_cpu_s"] + r["worker_cpu_s"] for r in two)
    startup_cpu = overhead["worker_cpu_s"] + overhead["client_cpu_s"]
    ratio = max(cluster_cpu - startup_cpu, 0.0) / serial_cpu
    return {"serial_wall_s": serial_wall, "cluster_wall_s": cluster_wall,
            "speedup": serial_wall / cluster_wall, "serial_cpu_s": serial_cpu,
            "cluster_cpu_s": cluster_cpu, "startup_cpu_s": startup_cpu, "cpu_ratio": ratio,
            "serial_cpu_per_reference_s": serial_cpu / n_references}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=64,
                        help="grid points × 8 headings (default 64: 512 references)")
    parser.add_argument("--scale", type=float, default=0.5, help="image size × this (default 456×342)")
    parser.add_argument("--repeat", type=int, default=2, help="serial / cluster pairs (default 2)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "distributed.md")
    args = parser.parse_args(argv)
    import cv2

    from db import open_survey
    from surveyor.workflows.distributed import ClusterOptions
    from surveyor.workflows.evaluate import evaluate_leave_one_out

    cv2.setNumThreads(1)  # the serial path on one OpenCV thread, as every worker is
    load_start = os.getloadavg()
    print(f"load average at the start: {load_start[0]:.1f} {load_start[1]:.1f} {load_start[2]:.1f}",
          flush=True)
    path = survey_file(args.points, args.scale)
    t0 = time.perf_counter()
    with open_survey(path) as survey:
        # fills the caches (features, index, calibration)
        warm = evaluate_leave_one_out(survey, cluster=ClusterOptions(args.workers))
    warm_s = time.perf_counter() - t0
    overhead = cluster_overhead(args.workers)
    print(f"cluster start + stop: {overhead}", flush=True)
    rows: list[dict[str, Any]] = []
    serial: Any = None
    for _ in range(args.repeat):
        for workers in (1, args.workers):
            row, run = measure(path, workers)
            serial = serial or run
            row["identical"] = identical(serial, run)
            rows.append(row)
            print(row, flush=True)
    load_end = os.getloadavg()
    got = summary(rows, args.workers, overhead, warm.n_references)
    text = report(args, rows, got, overhead, warm, warm_s, path, load_start, load_end)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    data = {"rows": rows, "overhead": overhead, "warm_s": warm_s, "references": warm.n_references,
            "summary": got, "load_start": load_start, "load_end": load_end}
    args.out.with_suffix(".json").write_text(json.dumps(data, indent=1) + "\n")
    print(text)
    return 0


def report(args: argparse.Namespace, rows: list[dict[str, Any]], got: dict[str, float],
           overhead: dict[str, float], warm: Any, warm_s: float, path: Path,
           load_start: tuple[float, float, float], load_end: tuple[float, float, float]) -> str:
    import cv2

    s = warm.summaries()["fused"]
    w = args.workers
    met = "met" if got["speedup"] >= TARGET else "NOT met here"
    return f"""# Leave-one-out on a local Dask cluster

`python -m benchmarks.distributed --points {args.points} --scale {args.scale} --repeat {args.repeat}`
({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, {os.cpu_count()} cores,
Python {platform.python_version()}, OpenCV {cv2.__version__}; one OpenCV and one BLAS thread per
process, serial and workers alike). Load average (1, 5, 15 min) at the start
{load_start[0]:.1f} / {load_start[1]:.1f} / {load_start[2]:.1f}, at the end
{load_end[0]:.1f} / {load_end[1]:.1f} / {load_end[2]:.1f}.

Survey: {warm.n_references} references ({args.points} grid points 0.6 m apart across the virtual
hall × 8 headings, {path.name}), the solver's defaults ({warm.params.features} features, k
{warm.params.k}, pose {warm.params.pose}), every method; `surveyor evaluate --leave-one-out`
through `evaluate_leave_one_out`, serially and with `--workers {w}` (a LocalCluster of {w}
one-thread worker processes, started while the client reads the references; the reference set
broadcast once, queries in chunks). The first check (cold file: feature extraction, index,
uncertainty calibration) took {warm_s:.1f} s and is not in the table; fused: mean 3D
{s.mean_3d:.3f} m, p90 {s.p90_3d:.3f} m.

{table(rows)}

Starting and stopping the {w}-worker cluster alone: {overhead['wall_s']:.1f} s wall,
{overhead['client_cpu_s']:.1f} s CPU here, {overhead['worker_cpu_s']:.1f} s CPU in the workers
(their imports); it is included in every {w}-worker row (the start overlaps the client's reading
of the references).

**Median wall: serial {got['serial_wall_s']:.1f} s, {w} workers {got['cluster_wall_s']:.1f} s:
speed-up {got['speedup']:.2f}×** (target {TARGET}×: {met}). CPU per side (this process +
workers): serial {got['serial_cpu_s']:.1f} s, {w} workers {got['cluster_cpu_s']:.1f} s, of which
{got['startup_cpu_s']:.1f} s is the cluster's start-up: the check itself costs
{got['cpu_ratio']:.2f}× the serial CPU on the cluster.

This run does not say from which survey size the target holds: a fresh worker's CPU beyond its
share is not only the start-up above (docs/cluster.md, "Measured").

**Read with care**: this machine has {os.cpu_count()} cores shared by several agents; the load
average above says how many processes competed for them. With a load above the core count
every process of ours gets a fraction of a core whether there is one or two of them, so the
speed-up measured here is bounded by the machine, not by the code; the CPU figures say how
much work each side did.
"""


if __name__ == "__main__":
    raise SystemExit(main())
