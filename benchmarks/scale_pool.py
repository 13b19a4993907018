"""The distractor pool of ``benchmarks.scale``: views of other floors, rendered once and cached.

``python -m benchmarks.scale_pool [--workers 2]`` renders (or ``benchmarks.scale`` calls
:func:`load_pool`, which renders what is missing):

* **floors**: :class:`~surveyor.sim.VirtualBuilding` seeds 1…``FLOORS`` (8) — the benchmark survey's
  plan (corridor + hall, the same doors and columns) with each floor's own procedural textures
  (posters, signs, doors, tiles), i.e. the other storeys of a building whose floors share a
  layout but not their decor. Seed 0 is the survey under test and is never in the pool.
* **views**: on each floor, the survey grid (corridor line every 0.9 m, hall grid every 1.8 m)
  moved by a uniform ±0.45 m per point, 8 headings each, rendered by
  :func:`surveyor.sim.capture_references` (reference noise: yaw jitter, tilt, exposure, sensor
  noise) at **half resolution** (456×342, the paper camera scaled: same field of view), because a
  full-size render plus SIFT costs ~0.5 s CPU and a half-size one ~0.1 s;
* **features**: SIFT (the pipeline's retrieval detector), budget 1000 (a half-size view gives
  ~400), stored as uint8 (OpenCV's SIFT values are integers 0…255, so this is lossless) with
  keypoints and responses in one ``.npz`` per floor under the cache folder, named by
  :data:`POOL_VERSION` and :func:`extraction_key`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surveyor.geometry.features import FORMAT_VERSION, feature_key

FLOORS = 8
HALF = (456, 342)
POOL_VERSION = 1
JITTER_M = 0.45
MAX_FEATURES = 1000


@dataclass
class Pool:
    """Features of the pool views, flat: view ``v`` owns rows ``ptr[v]:ptr[v + 1]``."""

    descriptors: np.ndarray  # (T, 128) uint8
    keypoints: np.ndarray  # (T, 2) float32, half-size pixels
    response: np.ndarray  # (T,) float32
    ptr: np.ndarray  # (V + 1,) int64
    floor: np.ndarray  # (V,) int32 seed of the view's floor
    key: str  # the floors and their files' key (benchmarks.scale's index cache is keyed by it)

    def __len__(self) -> int:
        return len(self.ptr) - 1


def extraction_key(max_features: int) -> str:
    """SIFT's extraction settings and the feature format, for file names (``sift-1000-1600px-fmt2``):
    in the feature caches' keys, so features of a changed extractor are extracted again, not served."""
    return f"{feature_key('sift', max_features)}-fmt{FORMAT_VERSION}".replace(":", "-")


def _floor_path(cache: Path, seed: int) -> Path:
    return cache / f"pool-v{POOL_VERSION}-{extraction_key(MAX_FEATURES)}-floor{seed:02d}.npz"


def render_floor(seed: int, cache: Path) -> Path:
    """Render and extract one floor's views into its ``.npz`` (atomic; skipped when present)."""
    path = _floor_path(cache, seed)
    if path.exists():
        return path
    cv2.setNumThreads(1)
    from benchmarks.speed import survey_points
    from surveyor.geometry.camera import paper_camera
    from surveyor.geometry.features import extract_features
    from surveyor.sim import VirtualBuilding, capture_references
    from surveyor.survey.plan import GridPoint

    building = VirtualBuilding(seed)
    rng = np.random.default_rng(1000 + seed)
    base = survey_points(building, 8 * 69)  # every candidate point of the survey grid
    points = []
    for p in base:
        for _ in range(20):  # a jittered position inside the free space
            x, y = p.x + rng.uniform(-JITTER_M, JITTER_M), p.y + rng.uniform(-JITTER_M, JITTER_M)
            if building.contains(np.array([x, y, p.z]), margin_m=0.35):
                points.append(GridPoint(f"F{seed}-{p.label}", x, y, p.z, "manual"))
                break
    camera = paper_camera().scaled(*HALF)
    caps = capture_references(building, points, rng=rng, camera=camera)
    desc, kps, resp, counts = [], [], [], []
    for c in caps:
        f = extract_features(cv2.cvtColor(c.image, cv2.COLOR_BGR2GRAY), "sift", MAX_FEATURES)
        desc.append(np.clip(np.rint(f.descriptors), 0, 255).astype(np.uint8))
        kps.append(f.keypoints.astype(np.float32))
        resp.append(f.response.astype(np.float32))
        counts.append(len(f))
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, descriptors=np.concatenate(desc), keypoints=np.concatenate(kps),
             response=np.concatenate(resp), counts=np.array(counts, np.int64))
    os.replace(tmp, path)
    return path


def load_pool(cache: Path, workers: int = 2, floors: int = FLOORS) -> Pool:
    """The pool, rendering the floors that are not cached yet (``workers`` processes)."""
    seeds = list(range(1, floors + 1))
    missing = [s for s in seeds if not _floor_path(cache, s).exists()]
    if missing:
        t0 = time.perf_counter()
        print(f"rendering the distractor pool: {len(missing)} floors, {workers} process(es)",
              file=sys.stderr)
        with ProcessPoolExecutor(max_workers=workers) as ex:
            for path in ex.map(render_floor, missing, [cache] * len(missing)):
                print(f"  {path.name} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    parts = [np.load(_floor_path(cache, s)) for s in seeds]
    counts = np.concatenate([p["counts"] for p in parts])
    return Pool(
        np.concatenate([p["descriptors"] for p in parts]),
        np.concatenate([p["keypoints"] for p in parts]),
        np.concatenate([p["response"] for p in parts]),
        np.concatenate(([0], np.cumsum(counts))).astype(np.int64),
        np.concatenate([np.full(len(p["counts"]), s, np.int32) for s, p in zip(seeds, parts, strict=True)]),
        f"floors{floors}-v{POOL_VERSION}-{extraction_key(MAX_FEATURES)}",  # the floors and _floor_path's key
    )


def main(argv: list[str] | None = None) -> int:
    import tempfile

    ap = argparse.ArgumentParser(prog="python -m benchmarks.scale_pool", description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "surveyor-scale-cache")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    pool = load_pool(args.cache, args.workers)
    n = np.diff(pool.ptr)
    print(f"{len(pool)} views, {len(pool.descriptors)} SIFT descriptors (per view median "
          f"{np.median(n):.0f}, p10 {np.percentile(n, 10):.0f}, p90 {np.percentile(n, 90):.0f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
