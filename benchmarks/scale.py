"""Retrieval at building scale: query time, recall, memory and position error from 500 to 50,000 references.

``python -m benchmarks.scale`` (results in ``benchmarks/results/scale.md`` / ``scale.json``).

**The survey under test** is ``benchmarks.speed``'s: 500 reference captures of the virtual
building (seed 0, 912×684, labels from the virtual rangefinder and phone) and its 40 off-grid
queries, rendered once and cached by ``benchmarks.speed`` (the same files). SIFT, 1000 keypoints:
the pipeline's retrieval and pose features.

**Distractors** fill every database beyond 500: references of *other floors*
(:mod:`benchmarks.scale_pool`: 8 floors with the survey's plan and their own procedural decor,
~4,400 half-resolution renders at jittered survey positions, SIFT). One distractor is a 2×2 tiling
of four pool views of the same heading from random floors, each contributing a random 55 % of its
descriptors (keypoints moved into their quadrant of a 912×684 frame), so it carries ~900 real
SIFT descriptors of other places, like a survey reference; it gets the heading of its views and
the plan position of its first view on its floor (3.5 m per storey), so the pipeline's heading
filter treats it like a reference of that floor and a retrieved distractor is a wrong-floor
answer. Databases are nested (the 5,000 contain the 1,000). Every pool view serves ~4·N/4,400
distractors (45× at 50,000): the distractors repeat more than a real building's would, and each
mixes four places, which gives a query more chances of a partial match than one real view: if
anything harder than real distractors.

For each size: the vocabulary the index would get for that database
(:func:`~surveyor.geometry.vocabulary.scaled_vocabulary_size`, trained on a sample of
:func:`~surveyor.geometry.vocabulary.training_descriptors` of its descriptors), its references
grouped by heading sector and height band (:mod:`surveyor.geometry.partition`), then per query the
index query (process CPU and wall, one thread) in three settings — no filter; the pipeline's
heading filter (the query phone's attitude, 75°); heading + the barometer's floor (here the
survey's floor: every distractor is on another floor, so this is the best case a barometer can
give) — with the sizes **interleaved** (every query runs on every size in turn, the order
alternating, ``--rounds`` times, the least disturbed run kept: the sizes see the same load, which
the ratio needs on a shared machine), each on a fresh copy of the descriptors (the index's cache
of the last query's words is not hit, so the tree descent is timed), recall@3 (a retrieved survey
reference within 1.5 m and 45°, as ``benchmarks.speed``), the index's bytes, its build time, and the
full pipeline (:class:`~surveyor.geometry.pipeline.Localizer` with the index, ``LocalizerParams`` defaults,
``fused``) position error on the same queries; the brute-force baseline (SIFT match counting over
every reference, the paper's retrieval, then the same pipeline) where affordable. Then the
incremental path at 20,000: adding 100 references to the stored index against a full build.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

import benchmarks.scale_pool
from benchmarks.scale_pool import FLOORS, HALF, Pool, extraction_key, load_pool
from benchmarks.scale_report import MODES, markdown
from benchmarks.speed import (
    CACHE_VERSION,
    RESULTS,
    Views,
    cached_views,
    near,
    render_queries,
    render_references,
    survey_points,
    world_fingerprint,
)
from surveyor.geometry import inverted_file, retrieval, vocabulary
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.features import Features, extract_features
from surveyor.geometry.partition import group_references
from surveyor.geometry.pipeline import Localizer, LocalizerParams, ReferenceView
from surveyor.geometry.retrieval import RetrievalIndex
from surveyor.geometry.shortlist import facing_references
from surveyor.geometry.vocabulary import scaled_vocabulary_size, training_descriptors
from surveyor.sim import VirtualBuilding
from surveyor.survey.plan import heading_yaw

SIZES = (500, 1000, 5000, 20000, 50000)
STOREY_M = 3.5
KEEP = 0.55


@dataclass
class Survey:
    refs: Views
    queries: Views
    ref_feats: list[Features]
    query_feats: list[Features]
    key: str  # the renders' and the extraction's inputs (keys the feature files and the index cache)


def _features_cached(path: Path, images: list[np.ndarray], max_features: int) -> list[Features]:
    if path.exists():
        with np.load(path) as z:
            blobs = np.split(z["blob"], np.cumsum(z["lengths"])[:-1])
            return [Features.from_bytes(b.tobytes()) for b in blobs]
    feats = [extract_features(im, "sift", max_features) for im in images]
    blobs = [np.frombuffer(f.to_bytes(), np.uint8) for f in feats]
    np.savez(path, blob=np.concatenate(blobs), lengths=np.array([len(b) for b in blobs]))
    return feats


def load_survey(speed_cache: Path, cache: Path, seed: int) -> Survey:
    building = VirtualBuilding(seed)
    fp = world_fingerprint(building)
    refs = cached_views(speed_cache, {"what": "refs", "seed": seed, "n": 500, "world": fp},
                        lambda: render_references(building, 500, seed))
    queries = cached_views(speed_cache, {"what": "queries", "seed": seed, "places": 5, "world": fp},
                           lambda: render_queries(building, 5, seed + 1))
    mf = LocalizerParams().max_features
    # The renders' inputs and the extraction settings: a changed extractor's features are not served.
    key = f"{fp}-seed{seed}-v{CACHE_VERSION}-{extraction_key(mf)}"
    print("survey features (SIFT)", file=sys.stderr)
    return Survey(refs, queries, _features_cached(cache / f"survey-refs-{key}.npz", refs.images, mf),
                  _features_cached(cache / f"survey-queries-{key}.npz", queries.images, mf), key)


class Distractors:
    """Distractor ``j``: four pool views of heading ``j % 8`` (see the module docstring)."""

    def __init__(self, pool: Pool, seed: int) -> None:
        self.pool = pool
        self.seed = seed
        views = np.arange(len(pool))
        self.by_heading = [views[views % 8 == h] for h in range(8)]  # capture order: point × heading
        self.points = survey_points(VirtualBuilding(0, wall_texel_m=0.05, floor_texel_m=0.1), 8 * 69)
        self.pool_words: np.ndarray | None = None

    def parts(self, j: int) -> tuple[int, list[np.ndarray]]:
        """Heading and, per tile, the pool rows it keeps."""
        rng = np.random.default_rng([self.seed, j])
        h = j % 8
        views = rng.choice(self.by_heading[h], 4, replace=False)
        rows = []
        for v in views:
            a, b = self.pool.ptr[v], self.pool.ptr[v + 1]
            rows.append(np.arange(a, b)[rng.random(b - a) < KEEP])
        return h, rows

    def features(self, j: int) -> Features:
        _, rows = self.parts(j)
        kp = np.concatenate([self.pool.keypoints[r] + [(t % 2) * HALF[0], (t // 2) * HALF[1]]
                             for t, r in enumerate(rows)]).astype(np.float32)
        idx = np.concatenate(rows)
        n = len(idx)
        return Features(kp, np.full(n, 3.0, np.float32), np.zeros(n, np.float32),
                        self.pool.response[idx], np.zeros(n, np.int32),
                        self.pool.descriptors[idx], "sift", (2 * HALF[0], 2 * HALF[1]))  # uint8, as extracted

    def words(self, j: int) -> np.ndarray:
        assert self.pool_words is not None
        return self.pool_words[np.concatenate(self.parts(j)[1])]

    def pose(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        h, rows = self.parts(j)
        v = int(np.searchsorted(self.pool.ptr, rows[0][0], side="right") - 1) if len(rows[0]) else 0
        floor = int(self.pool.floor[v])
        local = v - int(np.searchsorted(self.pool.floor, floor))  # the floor's views: point × heading
        point = self.points[min(local // 8, len(self.points) - 1)]
        return look_rotation(heading_yaw(h + 1)), np.array([point.x, point.y, point.z + STOREY_M * floor])


class LazyFeatures:
    """A distractor's :class:`Features`, built on first attribute access (the pipeline touches
    only the shortlisted references' features)."""

    def __init__(self, distractors: Distractors, j: int) -> None:
        self._d, self._j, self._f = distractors, j, None

    def __getattr__(self, name: str):
        if self._f is None:
            self._f = self._d.features(self._j)
        return getattr(self._f, name)

    def __len__(self) -> int:
        return len(self.descriptors)


def build_index(survey: Survey, dis: Distractors, n: int, seed: int) -> tuple[RetrievalIndex, dict]:
    """The index of the first ``n`` references (500 survey + distractors), timed by parts."""
    rng = np.random.default_rng(seed)
    words_k = scaled_vocabulary_size(n)
    train_n = training_descriptors(words_k)
    sample = rng.choice(n, min(n, int(np.ceil(1.2 * train_n / 900))), replace=False)
    sets = [survey.ref_feats[i].descriptors if i < 500 else dis.features(i - 500).descriptors for i in sample]
    c0, t0 = time.process_time(), time.perf_counter()
    index = RetrievalIndex.build([], "sift", words_k, max_training_descriptors=train_n, rng=seed,
                                 training_sets=sets)
    train = (time.process_time() - c0, time.perf_counter() - t0)
    del sets
    # Quantise: the survey's descriptors, and the pool's once (a distractor's words are its
    # pool descriptors' words, exactly what quantising its descriptors would give).
    c0, t0 = time.process_time(), time.perf_counter()
    survey_words = index.words(np.concatenate([f.descriptors for f in survey.ref_feats]))
    quant_survey = time.process_time() - c0
    n_desc = len(survey_words)
    cuts = np.cumsum([len(f) for f in survey.ref_feats])[:-1]
    for w in np.split(survey_words, cuts):
        index.add_words(w)
    if n > 500:
        pool_desc = dis.pool.descriptors
        dis.pool_words = np.concatenate([index.words(pool_desc[s:s + 200_000])
                                         for s in range(0, len(pool_desc), 200_000)])
        for j in range(n - 500):
            w = dis.words(j)
            n_desc += len(w)
            index.add_words(w)
    index.query(survey.query_feats[0].descriptors, 3)  # postings merged, IDF and norms computed
    fill = (time.process_time() - c0, time.perf_counter() - t0)
    rate = len(survey_words) / max(quant_survey, 1e-9)
    est = train[0] + n_desc / rate  # CPU of training + quantising every reference's descriptors
    return index, {"vocabulary_size": index.vocabulary_size, "training_descriptors": train_n,
                   "train_cpu_s": train[0], "train_wall_s": train[1], "fill_cpu_s": fill[0],
                   "fill_wall_s": fill[1], "descriptors": n_desc, "quantise_per_s": rate,
                   "build_cpu_s": est}


def ref_views(survey: Survey, dis: Distractors, n: int) -> list[ReferenceView]:
    camera = paper_camera()
    views = [ReferenceView(i, f"ref{i:03d}", camera, survey.refs.label_R_wc[i], survey.refs.label_C_w[i],
                           {"sift": survey.ref_feats[i]}) for i in range(500)]
    for j in range(n - 500):
        R, C = dis.pose(j)
        views.append(ReferenceView(500 + j, f"dis{j:05d}", camera, R, C,
                                   {"sift": LazyFeatures(dis, j)}))  # type: ignore[dict-item]
    return views


def hit(survey: Survey, q: int, retrieved: list[int]) -> bool:
    qR, qC = survey.queries.true_R_wc[q], survey.queries.true_C_w[q]
    return any(i < 500 and near(qR, qC, survey.refs, i) for i in retrieved)


def pctl(v: list[float]) -> dict:
    a = np.asarray(v, float)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90))} if len(a) else {}


def allowed_mask(mode: str, survey: Survey, q: int, ref_R_wc: np.ndarray) -> np.ndarray | None:
    """The references query ``q`` may retrieve: all, those facing its phone's heading (the
    pipeline's filter), or those and on its floor (the barometer; the survey's 500)."""
    if mode == "all":
        return None
    allowed = facing_references(ref_R_wc, survey.queries.label_R_wc[q], LocalizerParams().max_view_angle_deg)
    if mode == "floor":
        allowed &= np.arange(len(ref_R_wc)) < 500
    return allowed


def query_index(indexes: dict[int, tuple[RetrievalIndex, np.ndarray]], survey: Survey, rounds: int,
                k: int = 16) -> dict[int, dict]:
    """Timed index queries of every size and :data:`MODES`, interleaved (module docstring)."""
    sizes = list(indexes)
    acc = {n: {m: {"cpu": [], "wall": [], "score": [], "visited": [], "hits": 0} for m in MODES}
           for n in sizes}
    for q, f in enumerate(survey.query_feats):
        masks = {n: {m: allowed_mask(m, survey, q, R) for m in MODES} for n, (_, R) in indexes.items()}
        best = {(n, m): (np.inf, np.inf, np.inf) for n in sizes for m in MODES}
        for r in range(rounds):
            for n in sizes if r % 2 == 0 else sizes[::-1]:
                index = indexes[n][0]
                for m in MODES:
                    d = f.descriptors.copy()
                    c0, t0 = time.process_time(), time.perf_counter()
                    res = index.query(d, k, masks[n][m])
                    c, w = time.process_time() - c0, time.perf_counter() - t0
                    c0 = time.process_time()
                    index.query(d, k, masks[n][m])  # the same array again: its words are cached
                    sc = time.process_time() - c0  # postings + top-k only (no tree descent)
                    b = best[n, m]
                    best[n, m] = min(b[0], c), min(b[1], w), min(b[2], sc)
                    if r == 0:
                        a = acc[n][m]
                        a["visited"].append(index.last_postings_visited)
                        a["hits"] += hit(survey, q, [c.reference_index for c in res[:3]])
        for (n, m), (c, w, sc) in best.items():
            acc[n][m]["cpu"].append(1000 * c)
            acc[n][m]["wall"].append(1000 * w)
            acc[n][m]["score"].append(1000 * sc)
    nq = len(survey.query_feats)
    return {n: {m: {"cpu_ms": pctl(a["cpu"]), "wall_ms": pctl(a["wall"]), "score_cpu_ms": pctl(a["score"]),
                    "recall": a["hits"] / nq, "postings_visited": pctl(a["visited"])} for m, a in per.items()}
            for n, per in acc.items()}


def run_pipeline(loc: Localizer, survey: Survey, label: str, every: int = 1,
                 exclude: set[int] | None = None) -> dict:
    """``fused`` on every ``every``-th query; ``exclude``: reference ids never retrieved."""
    errors, cpu, retrieval_ms, hits, n = [], [], [], 0, 0
    camera = paper_camera()
    for q in range(0, len(survey.queries.images), every):
        c0 = time.process_time()
        res = loc.localize_all(survey.queries.images[q], camera, survey.queries.label_R_wc[q], f"q{q}",
                               methods=("fused",), exclude=exclude)["fused"]
        cpu.append(1000 * (time.process_time() - c0))
        retrieval_ms.append(res.timings_ms.get("retrieval", 0.0))
        retrieved = [r.index for r in res.retrieved]
        hits += hit(survey, q, retrieved[:3])
        n += 1
        errors.append(float(np.linalg.norm(res.position - survey.queries.true_C_w[q])) if res.ok else np.inf)
        print(f"  {label} q{q}: {errors[-1]:.3f} m, {cpu[-1]:.0f} ms CPU", file=sys.stderr)
    e = np.asarray(errors)
    return {"queries": n, "error_m": pctl(list(e[np.isfinite(e)])), "failed": int((~np.isfinite(e)).sum()),
            "over_1m": int((e > 1.0).sum()), "recall": hits / n, "cpu_ms": pctl(cpu),
            "retrieval_wall_ms": pctl(retrieval_ms)}


def add_100(index: RetrievalIndex, survey: Survey, dis: Distractors, full_build_cpu_s: float) -> dict:
    """The stored index of the first ``n - 100`` references, then the last 100 added (no retraining)."""
    n = len(index)
    blob = index.subset(range(n - 100)).to_bytes()
    out: dict = {"references": n, "full_build_cpu_s": full_build_cpu_s}
    c0 = time.process_time()
    grown = RetrievalIndex.from_bytes(blob)
    out["load_cpu_s"] = time.process_time() - c0
    feats = [dis.features(j - 500).descriptors for j in range(n - 100, n)]
    c0 = time.process_time()
    for d in feats:
        grown.add(d)
    out["add_cpu_s"] = time.process_time() - c0
    c0 = time.process_time()
    grown.query(survey.query_feats[0].descriptors, 3)
    out["first_query_cpu_s"] = time.process_time() - c0  # IDF and norms of all references
    c0 = time.process_time()
    out["blob_bytes"] = len(grown.to_bytes())
    out["store_cpu_s"] = time.process_time() - c0  # serialising, with the delta merged
    q = survey.query_feats[5].descriptors
    out["same_scores_as_full"] = bool(np.allclose(grown.scores(q), index.scores(q), atol=1e-9))
    return out


def index_path(cache: Path, survey: Survey, dis: Distractors, n: int, seed: int) -> Path:
    """Where ``--index-cache`` keeps :func:`build_index` of ``(survey, dis, n, seed)``."""
    # Keyed by every input of the stored index: its size and seeds, the survey's and the pool's
    # keys (renders, floors, extraction settings), and the sources of every module whose code
    # decides it (sorted by path).
    sources = sorted(Path(str(f)) for f in (__file__, benchmarks.scale_pool.__file__, inverted_file.__file__,
                                            retrieval.__file__, vocabulary.__file__))
    inputs = f"{n}-seed{seed}-{dis.seed}-{survey.key}-{dis.pool.key}\0".encode()
    digest = hashlib.sha256(inputs + b"".join(p.read_bytes() for p in sources)).hexdigest()[:12]
    return cache / f"index-{n}-seed{seed}-{digest}.npz"


def cached_build(survey: Survey, dis: Distractors, n: int, seed: int,
                 cache: Path | None) -> tuple[RetrievalIndex, dict]:
    """:func:`build_index`, or the one stored in ``cache`` by an earlier run with the same inputs
    and building code (``--index-cache``: the build columns then repeat that run's timings)."""
    path = index_path(cache, survey, dis, n, seed) if cache else None
    if path and path.exists() and path.with_suffix(".json").exists():
        index = RetrievalIndex.from_bytes(path.read_bytes())
        build = json.loads(path.with_suffix(".json").read_text()) | {"cached": True}
        return index, build
    index, build = build_index(survey, dis, n, seed)
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(index.to_bytes())
        path.with_suffix(".json").write_text(json.dumps(build))
    return index, build


def run(args: argparse.Namespace) -> dict:
    cv2.setNumThreads(1)
    args.cache.mkdir(parents=True, exist_ok=True)
    survey = load_survey(args.speed_cache, args.cache, args.seed)
    pool = load_pool(args.cache, args.workers, args.floors)
    dis = Distractors(pool, args.seed)
    params = LocalizerParams(seed=args.seed)
    load = [os.getloadavg()[0]]
    result: dict = {"command": "python -m benchmarks.scale " + " ".join(args.argv), "sizes": {},
                    "pool_views": len(pool), "floors": args.floors, "pool_descriptors": len(pool.descriptors),
                    "survey_descriptors_median": float(np.median([len(f) for f in survey.ref_feats])),
                    "rounds": args.rounds}
    reused = json.loads(args.reuse.read_text()) if args.reuse else {}
    indexes: dict[int, tuple[RetrievalIndex, np.ndarray]] = {}
    for n in args.sizes:
        print(f"== {n} references: index", file=sys.stderr)
        index, build = cached_build(survey, dis, n, args.seed, args.index_cache)
        views = ref_views(survey, dis, n)
        c0 = time.process_time()
        R_wc = np.array([v.R_wc for v in views])
        group_references(index, R_wc, np.array([v.C_w for v in views]))
        build["group_cpu_s"] = time.process_time() - c0
        indexes[n] = index, R_wc
        result["sizes"][str(n)] = {"build": build, "index_bytes": index.nbytes, "groups": index._inv.n_groups,
                                   "postings": index._inv.total_postings}
        load.append(os.getloadavg()[0])
    print("== timed index queries (sizes interleaved)", file=sys.stderr)
    for n, timed in query_index(indexes, survey, args.rounds).items():
        result["sizes"][str(n)]["index"] = timed
    load.append(os.getloadavg()[0])
    for n in args.sizes:
        row, index = result["sizes"][str(n)], indexes[n][0]
        views = ref_views(survey, dis, n)
        if not args.no_pipeline:
            loc = Localizer(views, params, index=index)
            row["pipeline"] = run_pipeline(loc, survey, f"{n} index", args.pipeline_every)
            if n > 500 and args.floor_pipeline:  # the barometer says: the survey's floor
                row["pipeline_floor"] = run_pipeline(loc, survey, f"{n} index, floor", args.pipeline_every,
                                                     exclude=set(range(500, n)))
        if "brute_force" in reused.get(str(n), {}):  # an earlier run's (--reuse): no index involved
            row["brute_force"] = reused[str(n)]["brute_force"]
            result.setdefault("reused", []).append(n)
        elif n <= args.brute_force_max and not args.no_pipeline:
            bf = Localizer(views, replace(params, index_min_references=n + 1))
            row["brute_force"] = run_pipeline(bf, survey, f"{n} brute force",
                                              args.brute_force_every or args.pipeline_every)
        print(json.dumps(row, default=float), file=sys.stderr)
        if n == args.add_at:
            result["add_100"] = add_100(index, survey, dis, row["build"]["build_cpu_s"])
        del views
        load.append(os.getloadavg()[0])
    result["load"] = load
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.scale", description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=lambda s: [int(v) for v in s.split(",")], default=list(SIZES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="processes rendering the pool (first run)")
    ap.add_argument("--floors", type=int, default=FLOORS, help="distractor floors in the pool")
    ap.add_argument("--pipeline-every", type=int, default=2, help="full pipeline on every n-th query")
    ap.add_argument("--no-pipeline", action="store_true")
    ap.add_argument("--brute-force-max", type=int, default=500)
    ap.add_argument("--brute-force-every", type=int,
                    help="brute force on every n-th query (default: as the pipeline)")
    ap.add_argument("--add-at", type=int, default=20000)
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "surveyor-scale-cache")
    ap.add_argument("--speed-cache", type=Path, default=Path(tempfile.gettempdir()) / "surveyor-speed-cache")
    ap.add_argument("--rounds", type=int, default=5,
                    help="timed runs of every index query (the least disturbed is kept)")
    ap.add_argument("--floor-pipeline", action="store_true",
                    help="also run the pipeline with the barometer's floor (the distractors excluded)")
    ap.add_argument("--index-cache", type=Path, help="store / reuse the built indexes here")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--reuse", type=Path, help="JSON {size: row}: take the brute-force runs from there")
    args = ap.parse_args(argv)
    args.argv = sys.argv[1:] if argv is None else argv
    t0, c0 = time.perf_counter(), time.process_time()
    result = run(args)
    result["total_wall_s"], result["total_cpu_s"] = time.perf_counter() - t0, time.process_time() - c0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scale.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    text = markdown(result)
    (args.out / "scale.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
