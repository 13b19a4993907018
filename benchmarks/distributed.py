"""The leave-one-out check serially and on a local Dask cluster of 2 workers, side by side.

``python -m benchmarks.distributed`` renders a virtual survey (the first ``--points`` grid points
of the hall's dense block × 8 headings, labels from the virtual devices, :mod:`surveyor.sim`),
stores it in a project file (cached under the temp folder), runs the check once to fill the
file's caches (features, retrieval index, uncertainty calibration), then, in the same process
and alternating, ``surveyor evaluate --leave-one-out`` through the same workflow function
(:func:`surveyor.workflows.evaluate.evaluate_leave_one_out`) serially and with
``cluster=ClusterOptions(2)`` (what ``--workers 2`` gives). For each run: wall time, the CPU time of
this process and of the worker processes (``RUSAGE_CHILDREN``, counted once they exit), the load
average, and whether every method's position is bit-identical to the serial run's. Starting and
stopping the 2-worker cluster alone is measured too (it is part of every cluster run).

The machine this was written on has 2 cores shared by several agents: the speed-up here is
bounded by the CPU the other jobs leave (see the load average), not by the code. Results go to
``benchmarks/results/distributed.md`` (and ``.json``).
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
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from db import create_survey, open_survey  # noqa: E402
from surveyor.geometry.camera import paper_camera  # noqa: E402
from surveyor.sim.building import VirtualBuilding  # noqa: E402
from surveyor.sim.world import capture_references  # noqa: E402
from surveyor.workflows.distributed import ClusterOptions, open_cluster  # noqa: E402
from surveyor.workflows.evaluate import EvaluationRun, evaluate_leave_one_out  # noqa: E402
from surveyor.workflows.virtual import add_virtual_captures  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def _cpu() -> tuple[float, float]:
    """(this process, its exited children) user + system CPU seconds."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def survey_file(points: int, scale: float) -> Path:
    """The benchmark survey (rendered once, kept in the temp folder)."""
    camera = paper_camera().scaled(round(912 * scale), round(684 * scale))
    path = Path(tempfile.gettempdir()) / f"surveyor-distributed-{points}p-{camera.width}.survey"
    if path.exists():
        return path
    building = VirtualBuilding(0)
    block = VirtualBuilding.dense_block()[:points]
    refs = capture_references(building, block, rng=np.random.default_rng(0), camera=camera)
    partial = path.with_suffix(".partial")
    partial.unlink(missing_ok=True)
    with create_survey(partial, site="virtual hall", floor="ground") as survey:
        add_virtual_captures(survey, refs)
    partial.rename(path)
    return path


def measure(path: Path, cluster: ClusterOptions | None) -> tuple[dict[str, Any], EvaluationRun]:
    load = os.getloadavg()[0]
    cpu0, t0 = _cpu(), time.perf_counter()
    with open_survey(path) as survey:
        run = evaluate_leave_one_out(survey, cluster=cluster)
    wall, cpu1 = time.perf_counter() - t0, _cpu()
    return {"workers": 1 if cluster is None else cluster.workers, "wall_s": wall,
            "client_cpu_s": cpu1[0] - cpu0[0], "worker_cpu_s": cpu1[1] - cpu0[1],
            "load_before": load, "load_after": os.getloadavg()[0]}, run


def cluster_overhead(workers: int) -> dict[str, float]:
    """Start and stop a local cluster with nothing to do."""
    cpu0, t0 = _cpu(), time.perf_counter()
    with open_cluster(ClusterOptions(workers)) as cluster:
        assert cluster is not None and cluster.n_workers == workers
    cpu1 = _cpu()
    return {"wall_s": time.perf_counter() - t0, "client_cpu_s": cpu1[0] - cpu0[0],
            "worker_cpu_s": cpu1[1] - cpu0[1]}


def identical(a: EvaluationRun, b: EvaluationRun) -> bool:
    """Every method's position (and failure) of every reference the same, bit for bit."""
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
    lines = ["| run | workers | wall (s) | CPU this process (s) | CPU workers (s) | load before → after "
             "| identical to serial |", "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        lines.append(f"| {i} | {r['workers']} | {r['wall_s']:.1f} | {r['client_cpu_s']:.1f} | "
                     f"{r['worker_cpu_s']:.1f} | {r['load_before']:.1f} → {r['load_after']:.1f} | "
                     f"{r.get('identical', '—')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=6, help="grid points × 8 headings (default 6: 48)")
    parser.add_argument("--scale", type=float, default=1.0, help="image size × this (default 912×684)")
    parser.add_argument("--repeat", type=int, default=2, help="serial / 2-worker pairs (default 2)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "distributed.md")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)  # the serial path on one OpenCV thread, as every worker is
    path = survey_file(args.points, args.scale)
    t0 = time.perf_counter()
    with open_survey(path) as survey:
        warm = evaluate_leave_one_out(survey)  # fills the caches (features, index, calibration)
    warm_s = time.perf_counter() - t0
    overhead = cluster_overhead(args.workers)
    rows: list[dict[str, Any]] = []
    serial: EvaluationRun | None = None
    for _ in range(args.repeat):
        for cluster in (None, ClusterOptions(args.workers)):
            row, run = measure(path, cluster)
            if cluster is None:
                serial = serial or run
            assert serial is not None
            row["identical"] = identical(serial, run)
            rows.append(row)
            print(row, flush=True)
    one = [r["wall_s"] for r in rows if r["workers"] == 1]
    two = [r["wall_s"] for r in rows if r["workers"] == args.workers]
    s = warm.summaries()["fused"]
    serial_cpu = float(np.median([r["client_cpu_s"] for r in rows if r["workers"] == 1]))
    cluster_cpu = float(np.median([r["worker_cpu_s"] + r["client_cpu_s"] for r in rows
                                   if r["workers"] == args.workers]))
    startup_cpu = overhead["worker_cpu_s"] + overhead["client_cpu_s"]
    text = f"""# Leave-one-out on a local Dask cluster

`python -m benchmarks.distributed --points {args.points} --scale {args.scale} --repeat {args.repeat}`
({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, {os.cpu_count()} cores,
Python {platform.python_version()}, OpenCV {cv2.__version__}; one OpenCV and one BLAS thread per
process, serial and workers alike).

Survey: {warm.n_references} references ({args.points} grid points × 8 headings of the virtual hall,
{path.name}), the solver's defaults ({warm.params.features} features, k {warm.params.k}, pose
{warm.params.pose}), every method; `surveyor evaluate --leave-one-out` through
`evaluate_leave_one_out`, serially and with `--workers {args.workers}` (a LocalCluster of
{args.workers} one-thread worker processes; the reference set broadcast once, queries in chunks).
The first check (cold file: feature extraction, index, uncertainty calibration) took
{warm_s:.1f} s and is not in the table; fused: mean 3D {s.mean_3d:.3f} m, p90 {s.p90_3d:.3f} m.

{table(rows)}

Starting and stopping the {args.workers}-worker cluster alone: {overhead['wall_s']:.1f} s wall,
{overhead['client_cpu_s']:.1f} s CPU here, {overhead['worker_cpu_s']:.1f} s CPU in the workers
(their imports); it is included in every {args.workers}-worker row.

Median wall: serial {np.median(one):.1f} s, {args.workers} workers {np.median(two):.1f} s:
speed-up {np.median(one) / np.median(two):.2f}×. CPU (this process + workers): serial
{serial_cpu:.1f} s, {args.workers} workers {cluster_cpu:.1f} s, of which {startup_cpu:.1f} s is the
cluster's start-up: the localizations themselves cost {cluster_cpu - startup_cpu:.1f} s of CPU on
the cluster against {serial_cpu:.1f} s serially.

**Read with care**: this machine has {os.cpu_count()} cores shared by up to 8 agents; the load
average above says how many processes competed for them. With a load above the core count
every process of ours gets a fraction of a core whether there is one or two of them, so the
speed-up measured here is bounded by the machine, not by the code; the CPU figures say how
much work each way did (the same localizations; each worker computes its own reference-pair
structures, so a little more in total). On an idle machine with {args.workers} free cores the
expected {args.workers}-worker wall time is about the serial time / {args.workers} plus the
start-up above.
"""
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    data = {"rows": rows, "overhead": overhead, "warm_s": warm_s, "references": warm.n_references}
    args.out.with_suffix(".json").write_text(json.dumps(data, indent=1) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
