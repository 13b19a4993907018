"""The paper's §4 protocol on the virtual hall (``python -m benchmarks.paper_protocol``).

Test points Pos_e, h, k, n, q, t of the 24-point dense block; for each test point and each of the
8 headings one query (benchmark-world jitter and noise, DESIGN.md); the "retrieved" triples are
all C(ξ, 3) triples of the ξ surrounding points at the query's heading (Table 2: ξ = 4, 8, 10, 14
for Pos_k; ξ = 8 for all six points: 6 × 56 × 8 = 2688 trials). Every method × every pose
estimator is evaluated (Table 4 rows). Pair poses, reference-pair structures and PnP results are
cached, so the combinatorics cost only solves.

Writes ``benchmarks/results/paper_protocol[_quick].md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import itertools
import json
import pickle
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from surveyor.geometry.confidence import coverage_of, scale_for
from surveyor.geometry.features import extract_features, match_features
from surveyor.geometry.methods import METHODS, solve_all
from surveyor.geometry.pipeline import Localizer, LocalizerParams, ReferenceView
from surveyor.sim.building import TEST_POINTS, VirtualBuilding
from surveyor.sim.world import BENCHMARK_NOISE, capture_references, make_queries
from surveyor.survey.evaluation import format_table, position_errors, summarize
from surveyor.survey.plan import HEADINGS
from surveyor.workflows.confidence import calibrate_views
from surveyor.workflows.demo import capture_name, label_errors

RESULTS = Path(__file__).resolve().parent / "results"
ESTIMATORS = ("ransac", "lmeds", "magsac", "usac")  # usac: the solver default
#: The paper's Table 4 mean 3D errors (m) by (method, estimator); top-1 is ORB retrieval.
PAPER_TABLE4 = {
    ("top1", None): 1.887,
    ("ndis", "lmeds"): 1.431,
    ("ndis", "ransac"): 1.335,
    ("dis", "lmeds"): 1.062,
    ("dis", "ransac"): 0.878,
    ("rlm", "lmeds"): 0.540,
    ("rlm", "ransac"): 0.488,
    ("tds", "lmeds"): 0.319,
    ("tds", "ransac"): 0.315,
}
#: The paper's Table 2 (Pos_k): ξ → (90 % 2D, 90 % 3D) errors of 3D RLM-TDS.
PAPER_TABLE2 = {4: (0.27, 0.32), 8: (0.54, 0.54), 10: (0.62, 0.63), 14: (0.79, 0.79)}
#: Line methods also run on the refined pair poses (rows marked *).
REFINED = ("dis", "ndis", "rlm", "tds")
ROWS = (*METHODS, *(f"{m}*" for m in REFINED))
XI_RADIUS = {4: 0.61, 8: 0.86, 10: 1.21, 14: 1.35}


def coverage_section(trials, truths, calibrations, report) -> list[str]:
    """Share of the trials' 3D errors below ``uncertainty_m`` (calibrated) and below the raw radius."""
    md = [
        "## Calibration of `uncertainty_m` (share of 3D errors below it; target 0.80–0.95)",
        "",
        "Scales from a leave-one-point-out sample of the references (`surveyor.workflows.confidence`,"
        " as a survey's); raw = the solver's radius before scaling.",
        "",
        "| ξ, estimator | method | trials | calibrated | raw | scales used |",
        "|---|---|---|---|---|---|",
    ]
    report["calibration"] = {}
    for (xi, est), rows in sorted(trials.items()):
        cal = calibrations.get(est)
        scales = cal.scales if cal is not None else ()
        for m in ("fused", "rlm", "tds", "rlm*"):
            base = m.rstrip("*")
            errs, after, before, used = [], [], [], {}
            for qi, r in rows:
                pos, method_used, u = r[m]
                errs.append(None if pos is None else float(np.linalg.norm(pos - truths[qi])))
                scale, source = scale_for(scales, base, method_used)
                after.append(u)
                before.append(u / scale)
                used[source] = used.get(source, 0) + 1
            a, b = coverage_of(errs, after), coverage_of(errs, before)
            report["calibration"][f"xi{xi}_{est}_{m}"] = {"calibrated": a, "raw": b, "sources": used}
            src = ", ".join(f"{k} {v}" for k, v in sorted(used.items()))
            md.append(f"| {xi}, {est} | {m} | {len(rows)} | {a:.2f} | {b:.2f} | {src} |")
    if any(c is not None for c in calibrations.values()):
        report["scales"] = {e: dict(c.scales) for e, c in calibrations.items() if c is not None}
    return [*md, ""]


def neighbours(points, label: str, xi: int) -> list[int]:
    """Indices of the ξ block points surrounding ``label`` (by distance, as in Fig. 19)."""
    centre = next(p for p in points if p.label == label).position
    d = [np.linalg.norm(p.position[:2] - centre[:2]) for p in points]
    idx = [i for i, di in enumerate(d) if 1e-6 < di <= XI_RADIUS[xi]]
    if len(idx) != xi:
        raise RuntimeError(f"{label}: {len(idx)} points within {XI_RADIUS[xi]} m, expected {xi}")
    return idx


def _render_cache_path(seed, noise, ref_labels, test_points, headings) -> Path | None:
    """Where the rendered captures of this exact configuration are kept between runs.

    The key covers the configuration and the source of the virtual world, so a change of the
    renderer or the noise model never reuses stale images. Rendering is most of a run's time.
    """
    import surveyor.sim as sim

    h = hashlib.sha256(
        repr((seed, sorted(noise.as_dict().items()), ref_labels, test_points, headings)).encode()
    )
    for src in sorted(Path(sim.__file__).parent.glob("*.py")):
        h.update(src.read_bytes())
    folder = Path(tempfile.gettempdir()) / "surveyor-paper-protocol"  # shared /tmp: key by content
    folder.mkdir(exist_ok=True)
    return folder / f"{h.hexdigest()[:16]}.pickle"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="Pos_k only, 4 headings, ξ = 8, RANSAC")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--features",
        default="orb",
        choices=("orb", "sift"),
        help="pose features (default ORB, as the paper's Table 4)",
    )
    ap.add_argument(
        "--estimators",
        default=None,
        help=f"comma-separated (default {','.join(ESTIMATORS)}; ransac with --quick)",
    )
    ap.add_argument(
        "--structure-pose",
        default=LocalizerParams().structure_pose,
        help="estimator of fused's reference–reference structure (default: the solver's default)",
    )
    ap.add_argument(
        "--max-features",
        type=int,
        default=LocalizerParams().max_features,
        help="keypoints per reference and query image (default: the solver's default)",
    )
    ap.add_argument(
        "--no-spread",
        action="store_true",
        help="ORB's own strongest-first keypoints instead of the spread selection (the paper's "
        "pipeline; with --max-features 2000 the configuration before 2026-12-14)",
    )
    ap.add_argument("--no-cache", action="store_true", help="render again even if cached renders exist")
    ap.add_argument(
        "--no-calibration",
        action="store_true",
        help="raw uncertainty radii (skip the leave-one-point-out calibration of uncertainty_m)",
    )
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    estimators = (
        tuple(args.estimators.split(",")) if args.estimators else ("ransac",) if args.quick else ESTIMATORS
    )
    test_points = ("k",) if args.quick else TEST_POINTS
    headings = (1, 3, 5, 7) if args.quick else HEADINGS
    xis = (8,) if args.quick else (4, 8, 10, 14)
    noise = BENCHMARK_NOISE
    print(noise.describe())

    building = VirtualBuilding(args.seed)
    rng = np.random.default_rng(args.seed)
    points = VirtualBuilding.dense_block()
    label_index = {p.label: i for i, p in enumerate(points)}
    need = set()
    for tp in test_points:
        need |= set(neighbours(points, tp, 8 if tp != "k" else max(xis)))
    ref_points = [points[i] for i in sorted(need)]
    query_points = [points[label_index[tp]] for tp in test_points]
    cache = _render_cache_path(args.seed, noise, [p.label for p in ref_points], test_points, headings)
    if cache is not None and cache.exists() and not args.no_cache:
        print(f"reusing the renders in {cache}", flush=True)
        refs, queries = pickle.loads(cache.read_bytes())
    else:
        print(f"rendering {len(ref_points) * len(headings)} reference captures ...", flush=True)
        refs = capture_references(building, ref_points, noise, rng, headings)
        queries = make_queries(building, query_points, rng, noise, headings)
        if cache is not None:
            cache.write_bytes(pickle.dumps((refs, queries)))
    print(f"labels vs truth: {label_errors(refs)}", flush=True)
    detectors = tuple(dict.fromkeys(("orb", args.features)))
    views = [
        ReferenceView(
            i,
            capture_name(c),
            c.camera,
            c.label_R_wc,
            c.label_C_w,
            {
                d: extract_features(c.image, d, args.max_features, spread=not args.no_spread)
                for d in detectors
            },
        )
        for i, c in enumerate(refs)
    ]
    ref_of = {(c.label, c.heading): i for i, c in enumerate(refs)}
    t_data = time.perf_counter() - t_start
    print(f"{len(refs)} references, {len(queries)} queries in {t_data:.0f} s", flush=True)

    shared: dict = {}  # reference–reference matches, the same for every estimator
    localizers = {
        e: Localizer(
            views,
            LocalizerParams(
                features=args.features,
                retrieval_features="orb",  # unused here (the triples are given), extracted above
                pose=e,
                seed=args.seed,
                max_features=args.max_features,
                spread=not args.no_spread,
                structure_pose=args.structure_pose,
            ),
            match_cache=shared,
        )
        for e in estimators
    }
    # uncertainty_m calibrated as a survey's would be (surveyor.workflows.confidence): a seeded
    # sample of the references localized leave-one-point-out, conformal scales per family.
    calibrations = {
        e: None
        if args.no_calibration
        else calibrate_views(localizers[e], views, lambda i: refs[i].image, [c.label for c in refs])
        for e in estimators
    }
    print(f"uncertainty calibrated ({time.perf_counter() - t_start:.0f} s)", flush=True)
    qfeats = []
    for q in queries:
        feats = localizers[estimators[0]].query_features(q.image)  # same detector for every estimator
        qfeats.append(feats[args.features])

    # trials[(xi, estimator)] = list of (query index, {method: position})
    trials: dict[tuple[int, str], list] = {}
    pose_cache: dict = {}
    match_cache: dict = {}
    pnp_cache: dict = {}
    solve_ms: dict[str, list] = {m: [] for m in ROWS}
    pose_ms = []
    retries = failures_pose = n_poses = 0
    for est in estimators:
        loc = localizers[est]
        scales = calibrations[est].scales if calibrations[est] is not None else ()
        paper_params = dataclasses.replace(
            loc.params.solver_params(), paper_poses=True, uncertainty_scales=scales
        )
        refined = dataclasses.replace(
            loc.params.solver_params(), paper_poses=False, uncertainty_scales=scales
        )
        for qi, q in enumerate(queries):
            tp, h = q.label, q.heading
            for xi in xis:
                if tp != "k" and xi != 8:
                    continue
                nb = [ref_of[(points[i].label, h)] for i in neighbours(points, tp, xi)]
                for ri in nb:
                    if (est, qi, ri) not in pose_cache:
                        t0 = time.perf_counter()
                        if (qi, ri) not in match_cache:
                            match_cache[(qi, ri)] = match_features(
                                qfeats[qi], views[ri].features[args.features]
                            )
                        pose_cache[(est, qi, ri)] = loc.pair_pose(
                            qfeats[qi], q.camera, ri, match_cache[(qi, ri)]
                        )
                        pose_ms.append(1000 * (time.perf_counter() - t0))
                        n_poses += 1
                        retries += pose_cache[(est, qi, ri)].solvepoly_retries
                        failures_pose += not pose_cache[(est, qi, ri)].usable
                out = trials.setdefault((xi, est), [])
                for triple in itertools.combinations(nb, 3):
                    # Retrieval order as match counting would rank them (most matches first).
                    order = sorted(triple, key=lambda r: -pose_cache[(est, qi, r)].n_matches)
                    pairs = loc.evidence(
                        order,
                        [pose_cache[(est, qi, r)] for r in order],
                        [pose_cache[(est, qi, r)].n_matches for r in order],
                    )
                    pnp = []
                    for a, b in itertools.combinations(range(3), 2):
                        key = (est, qi, min(order[a], order[b]), max(order[a], order[b]))
                        if key not in pnp_cache:
                            pnp_cache[key] = loc.pnp_for_pair(qfeats[qi], q.camera, pairs[a], pairs[b])
                        if pnp_cache[key] is not None:
                            pnp.append(pnp_cache[key])
                    res = solve_all(pairs, q.phone_R_wc, paper_params, pnp)
                    # The paper's line methods once more on the refined poses (marked *).
                    res.update(
                        {
                            f"{m}*": r
                            for m, r in solve_all(pairs, q.phone_R_wc, refined, methods=REFINED).items()
                        }
                    )
                    for m, r in res.items():
                        solve_ms[m].append(r.solve_ms)
                    out.append(
                        (qi, {m: (r.position, r.method_used, r.uncertainty_m) for m, r in res.items()})
                    )
        print(f"{est}: done ({time.perf_counter() - t_start:.0f} s)", flush=True)

    truths = np.array([q.true_C_w for q in queries])
    report = {
        "noise": noise.as_dict(),
        "features": args.features,
        "max_features": args.max_features,
        "spread": not args.no_spread,
        "structure_pose": args.structure_pose,
        "seed": args.seed,
        "render_key": cache.stem,
        "quick": args.quick,
        "labels": label_errors(refs),
        "pair_poses": n_poses,
        "pose_failures": failures_pose,
        "solvepoly_retries": retries,
        "pose_ms_median": float(np.median(pose_ms)),
        "solve_ms_mean": {m: float(np.mean(v)) for m, v in solve_ms.items()},
        "results": {},
    }
    command = " ".join(["python -m benchmarks.paper_protocol", *(sys.argv[1:] if argv is None else argv)])
    md = [
        f"# Paper protocol (§4) on the virtual hall{' — quick' if args.quick else ''}",
        "",
        f"Command: `{command}`  ",
        "```",
        noise.describe(),
        "```",
        f"Pose features: {args.features}, {args.max_features} keypoints per image "
        f"({'strongest first' if args.no_spread else 'spread over the image'}); `fused`' "
        f"reference–reference poses: {args.structure_pose}; labels vs truth: "
        + ", ".join(f"{k} {v:.3f}" for k, v in report["labels"].items())
        + "  ",
        f"Pair poses: {n_poses} (median {report['pose_ms_median']:.0f} ms), failures {failures_pose}, "
        f"solvePoly retries {retries}",
        "",
        "Rows top1 … tds are the paper's methods on the paper's pipeline (OpenCV essential matrix +",
        "recoverPose, no refinement); rows marked * are the same line methods on the Gauss-Newton",
        "refined pair poses that `fused` uses. `paper` = the paper's Table 4 mean 3D error.",
        "",
    ]
    for (xi, est), rows in sorted(trials.items()):
        tp_set = sorted({queries[qi].label for qi, _ in rows})
        summ = {}
        used = {}
        for m in ROWS:
            est_pos = np.array([np.full(3, np.nan) if r[m][0] is None else r[m][0] for _, r in rows])
            e3, e2 = position_errors(est_pos, truths[[qi for qi, _ in rows]])
            summ[m] = summarize(e3, e2)
            used[m] = dict(zip(*np.unique([r[m][1] for _, r in rows], return_counts=True), strict=True))
        paper = {m: PAPER_TABLE4[(m, est)] for m in METHODS if (m, est) in PAPER_TABLE4}
        if est == "ransac":
            paper["top1"] = PAPER_TABLE4[("top1", None)]
        title = f"## ξ = {xi}, {est.upper()}, test points {','.join(tp_set)}: {len(rows)} trials"
        table = format_table(summ, "", paper)
        print(title + "\n" + table + "\n", flush=True)
        md += [title, "", "```", table, "```", ""]
        report["results"][f"xi{xi}_{est}"] = {
            "trials": len(rows),
            "test_points": tp_set,
            "methods": {m: s.to_json() for m, s in summ.items()},
            "method_used": {m: {str(k): int(v) for k, v in used[m].items()} for m in ROWS},
            "paper_mean_3d": paper,
        }
    md += coverage_section(trials, truths, calibrations, report)
    # Table 2: Pos_k only, per ξ (RANSAC).
    if "ransac" in estimators:
        md += [
            "## Table 2 (Pos_k, RANSAC): 90 % errors by source range ξ",
            "",
            "| ξ | trials | tds p90 2D | tds p90 3D | fused p90 2D | fused p90 3D "
            "| paper tds p90 2D | paper tds p90 3D |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for xi in xis:
            rows = [(qi, r) for qi, r in trials[(xi, "ransac")] if queries[qi].label == "k"]
            line = [str(xi), str(len(rows))]
            for m in ("tds", "fused"):
                est_pos = np.array([np.full(3, np.nan) if r[m][0] is None else r[m][0] for _, r in rows])
                e3, e2 = position_errors(est_pos, truths[[qi for qi, _ in rows]])
                s = summarize(e3, e2)
                line += [f"{s.p90_2d:.3f}", f"{s.p90_3d:.3f}"]
            line += [f"{PAPER_TABLE2[xi][0]:.2f}", f"{PAPER_TABLE2[xi][1]:.2f}"]
            md.append("| " + " | ".join(line) + " |")
        md.append("")
    report["seconds"] = time.perf_counter() - t_start
    md.append(f"Total time {report['seconds']:.0f} s on this machine.")
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = (
        "paper_protocol"
        + ("_quick" if args.quick else "")
        + ("" if args.features == "orb" else f"_{args.features}")
        + (f"_strongest{args.max_features}" if args.no_spread else "")
        + (f"_{args.estimators.replace(',', '_')}" if args.estimators else "")  # one file per configuration
    )
    (RESULTS / f"{stem}.md").write_text("\n".join(md) + "\n")
    (RESULTS / f"{stem}.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {RESULTS / stem}.md/.json in {report['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
