"""Real image sets: the shipped defaults against the paper's pipeline in plain OpenCV, same run.

``python -m benchmarks.real [--sets a,b] [--out DIR]`` evaluates every set under
``../shared/data/loc/`` (``tum_fr3_teddy`` and ``tum_fr1_rpy`` with their query images;
``castle-P30`` and ``entry-P10`` leave-one-out) through the production path: the COLMAP model is
imported into a temporary survey (:func:`db.colmap.import_colmap`), the references are loaded with
:func:`db.localization.load_references`, the localizer is built by
:func:`db.localization.build_localizer` with :func:`db.localization.survey_params` (what
``surveyor evaluate`` does), and every method runs on every query, once without and once with a
query attitude prior. The prior is the true attitude plus e-compass-like noise (seeded; heading
σ 2° about the vertical, tilt σ 0.3°), never the exact truth.

Beside it, in the same run, the paper-style pipeline written in plain OpenCV (nothing from
``surveyor.geometry``): ORB-2000 brute-force ratio-test match counting over every reference,
SIFT-4000 pose features, ``cv2.findEssentialMat`` (RANSAC, 1 px) + ``cv2.recoverPose``, k = 3, the
paper's ``rlm`` (least-squares point of the lines) and ``tds`` (``rlm``, or the centroid when
they are more than 0.3 m apart). A pair whose essential-matrix fit raises (OpenCV's ``solvePoly``)
gives no line, as in a plain OpenCV pipeline; a query with no line at all is a failure of ``rlm``.

Per set and method: median / p90 3D error (over the localized queries), failures, median ms per
query, retrieval recall@k against the brute-force top-k, and the calibration of ``uncertainty_m``
(share of errors below it). Results: ``benchmarks/results/real.md`` and ``real.json``.
"""

from __future__ import annotations

import os

# One BLAS thread, like the one OpenCV thread: OpenBLAS's own threads spin on a shared 2-core
# machine (one 671 × 606 SIFT matching product took 7.8 ms CPU with them, 2.0 ms without;
# a tum_fr3_teddy query 834 → 431 ms CPU). Set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import csv
import json
import math
import platform
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from db.colmap import import_colmap
from db.localization import query_camera
from db.repository import open_survey
from surveyor.geometry.attitude import quaternion_to_matrix
from surveyor.geometry.camera import CameraModel
from surveyor.geometry.methods import METHODS
from surveyor.memory import keep_freed_memory

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "loc"
RESULTS = Path(__file__).resolve().parent / "results"
K = 3
TAU_M = 0.3
HEADING_SIGMA_DEG, TILT_SIGMA_DEG = 2.0, 0.3


@dataclass(frozen=True)
class RealSet:
    """One data set: ``queries`` (a query folder + truth CSV) or leave-one-out; ``z_up``: the
    world frame is gravity-aligned (else the vertical of the prior's heading noise is the mean
    image-up axis of the references)."""

    name: str
    leave_one_out: bool
    z_up: bool


SETS = (
    RealSet("tum_fr3_teddy", False, True),
    RealSet("tum_fr1_rpy", False, True),
    RealSet("castle-P30", True, False),
    RealSet("entry-P10", True, False),
)
#: The sets where the default must beat the better paper-style method by this factor.
TARGET_FACTOR = {"tum_fr3_teddy": 0.7, "castle-P30": 0.7, "entry-P10": 0.7, "tum_fr1_rpy": 1.0}


@dataclass
class Query:
    name: str
    image: np.ndarray
    camera: CameraModel
    C_w: np.ndarray
    R_wc: np.ndarray
    exclude: set = field(default_factory=set)
    ref_index: int = -1  # leave-one-out: the query's own index among the references


def read_truth(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            C = np.array([float(row[k]) for k in "xyz"])
            R = quaternion_to_matrix([float(row[k]) for k in ("qw", "qx", "qy", "qz")])
            out[row["image"]] = (C, R)
    return out


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    R, _ = cv2.Rodrigues((np.asarray(axis, float) / np.linalg.norm(axis) * angle).reshape(3, 1))
    return R


def noisy_prior(R_wc: np.ndarray, up: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The true attitude with e-compass-like noise: heading about ``up``, tilt about two horizontals."""
    up = up / np.linalg.norm(up)
    h1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    h1 /= np.linalg.norm(h1)
    h2 = np.cross(up, h1)
    heading, t1, t2 = np.radians(rng.normal(0.0, [HEADING_SIGMA_DEG, TILT_SIGMA_DEG, TILT_SIGMA_DEG]))
    return _axis_angle(up, heading) @ _axis_angle(h1, t1) @ _axis_angle(h2, t2) @ R_wc


# ------------------------------------------------------------------ the paper-style pipeline


class PaperStyle:
    """The paper's pipeline in plain OpenCV (ORB-2000 retrieval, SIFT-4000 pose, RANSAC, k = 3)."""

    def __init__(self, images: list[np.ndarray], cameras: list[CameraModel], C_w, R_wc) -> None:
        self.orb = cv2.ORB_create(2000)
        self.sift = cv2.SIFT_create(4000)
        self.bf_h = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.bf_l2 = cv2.BFMatcher(cv2.NORM_L2)
        self.cameras, self.C_w, self.R_wc = cameras, np.asarray(C_w), np.asarray(R_wc)
        self.refs = [self.features(im) for im in images]

    def features(self, image: np.ndarray):
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        _, orb_d = self.orb.detectAndCompute(gray, None)
        sift_k, sift_d = self.sift.detectAndCompute(gray, None)
        return orb_d, np.array([k.pt for k in sift_k], np.float32).reshape(-1, 2), sift_d

    def _good(self, matcher, a, b) -> list:
        if a is None or b is None or len(a) < 2 or len(b) < 2:
            return []
        return [
            m[0] for m in matcher.knnMatch(a, b, k=2) if len(m) == 2 and m[0].distance < 0.8 * m[1].distance
        ]

    def retrieve(self, orb_d, exclude: set[int]) -> list[int]:
        counts = np.array(
            [-1 if i in exclude else len(self._good(self.bf_h, orb_d, r[0])) for i, r in enumerate(self.refs)]
        )
        return [int(i) for i in np.argsort(-counts, kind="stable")[:K]]

    def line(self, q, camera: CameraModel, i: int):
        _, q_pts, q_d = q
        _, r_pts, r_d = self.refs[i]
        good = self._good(self.bf_l2, r_d, q_d)
        if len(good) < 5:
            return None
        p_ref = cv2.undistortPoints(
            r_pts[[m.queryIdx for m in good]].reshape(-1, 1, 2), self.cameras[i].K, self.cameras[i].dist_array
        ).reshape(-1, 2)
        p_q = cv2.undistortPoints(
            q_pts[[m.trainIdx for m in good]].reshape(-1, 1, 2), camera.K, camera.dist_array
        ).reshape(-1, 2)
        f = 0.5 * (camera.fx + camera.fy)
        cv2.setRNGSeed(0)
        try:
            E, mask = cv2.findEssentialMat(p_ref, p_q, np.eye(3), cv2.RANSAC, 0.999, 1.0 / f)
            if E is None or E.shape != (3, 3):
                return None
            _, R, t, _ = cv2.recoverPose(E, p_ref, p_q, np.eye(3), mask=mask)
        except cv2.error:
            return None
        d = self.R_wc[i] @ (-R.T @ t.reshape(3))
        return self.C_w[i], d / np.linalg.norm(d)

    def localize(self, image: np.ndarray, camera: CameraModel, exclude: set[int]) -> dict:
        t0, c0 = time.perf_counter(), time.process_time()
        q = self.features(image)
        top = self.retrieve(q[0], exclude)
        lines = [ln for ln in (self.line(q, camera, i) for i in top) if ln is not None]
        centroid = self.C_w[top].mean(axis=0)
        rlm = None
        if lines:
            # Eq. 24–42: the stacked [I | -d_k] system, pseudo-inverse (coordinates centred on the
            # references so the minimum-norm solution of a rank-deficient system is near them).
            n = len(lines)
            A = np.zeros((3 * n, 3 + n))
            b = np.zeros(3 * n)
            for j, (o, d) in enumerate(lines):
                A[3 * j : 3 * j + 3, :3] = np.eye(3)
                A[3 * j : 3 * j + 3, 3 + j] = -d
                b[3 * j : 3 * j + 3] = o - centroid
            rlm = np.linalg.pinv(A) @ b
            rlm = rlm[:3] + centroid
        tds = centroid if rlm is None or np.linalg.norm(rlm - centroid) > TAU_M else rlm
        ms, cpu = 1000 * (time.perf_counter() - t0), 1000 * (time.process_time() - c0)
        return {"rlm": rlm, "tds": tds, "centroid": centroid, "top": top, "ms": ms, "cpu_ms": cpu}


# ------------------------------------------------------------------ one set


def load_set(spec: RealSet, survey, views) -> list[Query]:
    root = DATA / spec.name
    by_name = {v.name: (i, v) for i, v in enumerate(views)}
    queries = []
    if spec.leave_one_out:
        truth = read_truth(root / "truth.csv")
        for name in sorted(truth):
            i, v = by_name[name]
            image = cv2.imread(str(root / "images" / name), cv2.IMREAD_COLOR)
            queries.append(Query(name, image, v.camera, *truth[name], exclude={v.id}, ref_index=i))
    else:
        for name, (C, R) in sorted(read_truth(root / "queries_truth.csv").items()):
            image = cv2.imread(str(root / "queries" / name), cv2.IMREAD_COLOR)
            camera = query_camera(survey, image.shape[1], image.shape[0])
            queries.append(Query(name, image, camera, C, R))
    return queries


def _stats(errors: list[float], ms: list[float], unc: list[float] | None = None) -> dict:
    e = np.array([x for x in errors if x is not None and math.isfinite(x)])
    out = {
        "n": len(errors),
        "failures": len(errors) - len(e),
        "median_3d": float(np.median(e)) if e.size else None,
        "p90_3d": float(np.percentile(e, 90)) if e.size else None,
        "mean_3d": float(np.mean(e)) if e.size else None,
        "ms_median": float(np.median(ms)) if ms else None,
    }
    if unc is not None:
        pairs = [(x, u) for x, u in zip(errors, unc, strict=True) if x is not None and math.isfinite(x)]
        finite = [(x, u) for x, u in pairs if u is not None and math.isfinite(u)]
        out["uncertainty_missing"] = len(pairs) - len(finite)
        out["calibration"] = (sum(x <= u for x, u in finite) / len(pairs)) if pairs else None
    return out


def production_localizer(survey, overrides: dict | None = None, prepare: bool = True):
    """``(params, views, localizer, structures)`` exactly as ``surveyor evaluate`` builds them
    (the survey's stored settings over the defaults, through the workflows layer) after
    ``surveyor prepare`` (``prepare``): the structures made then, and in how long."""
    from surveyor.workflows.localize import SurveyLocalizer
    from surveyor.workflows.settings import solver_params

    surveyed = SurveyLocalizer(survey, solver_params(survey, **(overrides or {})))
    t, c = time.perf_counter(), time.process_time()
    computed = surveyed.prepare(survey) if prepare else 0
    structures = {"prepared": prepare, "pairs": computed, "wall_s": time.perf_counter() - t,
                  "cpu_s": time.process_time() - c}
    return surveyed.params, surveyed.references.views, surveyed.localizer, structures


@dataclass
class PreparedSet:
    """A real set imported into a survey file, its production localizer and its queries, each
    with a seeded noisy phone prior (what both this benchmark and ``benchmarks.confidence`` run)."""

    params: object
    views: list
    localizer: object
    queries: list[Query]
    priors: list[np.ndarray]
    build_s: float
    structures: dict


def prepare_set(spec: RealSet, work: Path, seed: int, params_override: dict | None = None,
                every: int = 1, prepare: bool = True) -> PreparedSet:
    root = DATA / spec.name
    db_path = work / f"{spec.name}.survey"
    import_colmap(root / "model", root / "images", db_path)
    survey = open_survey(db_path)
    try:
        t_build = time.perf_counter()
        params, views, localizer, structures = production_localizer(survey, params_override, prepare)
        build_s = time.perf_counter() - t_build - structures["wall_s"]
        queries = load_set(spec, survey, views)[:: max(1, every)]
    finally:
        survey.close()
    return PreparedSet(params, views, localizer, queries, query_priors(spec, views, queries, seed), build_s,
                       structures)


def query_priors(spec: RealSet, views, queries: list[Query], seed: int) -> list[np.ndarray]:
    """One seeded noisy phone prior per query (:func:`noisy_prior`), the heading noise about world
    z or, where the set's world is not gravity-aligned, the references' mean image-up axis."""
    up = np.array([0.0, 0.0, 1.0]) if spec.z_up else -np.mean([v.R_wc[:, 1] for v in views], axis=0)
    rng = np.random.default_rng(seed)
    return [noisy_prior(q.R_wc, up, rng) for q in queries]


def run_set(
    spec: RealSet, work: Path, seed: int, params_override: dict | None = None, every: int = 1,
    prepare: bool = True,
) -> dict:
    root = DATA / spec.name
    prepared = prepare_set(spec, work, seed, params_override, every, prepare)
    params, views, localizer = prepared.params, prepared.views, prepared.localizer
    queries, priors, build_s = prepared.queries, prepared.priors, prepared.build_s
    known_before = len(localizer.structures)
    ref_images = [cv2.imread(str(root / "images" / v.name), cv2.IMREAD_COLOR) for v in views]
    paper = PaperStyle(ref_images, [v.camera for v in views], [v.C_w for v in views], [v.R_wc for v in views])
    del ref_images

    per_query = []
    for q, prior in zip(queries, priors, strict=True):
        exclude_idx = {q.ref_index} if q.ref_index >= 0 else set()
        row: dict = {
            "query": q.name,
            "truth": q.C_w.tolist(),
            "image_size": f"{q.image.shape[1]}×{q.image.shape[0]}",
        }
        pp = paper.localize(q.image, q.camera, exclude_idx)
        row["paper"] = {
            m: (None if pp[m] is None else float(np.linalg.norm(pp[m] - q.C_w)))
            for m in ("rlm", "tds", "centroid")
        }
        row["paper_ms"] = pp["ms"]
        row["paper_cpu_ms"] = pp["cpu_ms"]
        row["bf_top"] = pp["top"]
        for label, p in (("no_prior", None), ("prior", prior)):
            # The default alone, as `surveyor localize` runs it (fused may skip the pair poses),
            # then every method on one retrieval and pose set (what the other columns report).
            cpu0 = time.process_time()
            alone = localizer.localize(q.image, q.camera, p, q.name, exclude=q.exclude or None)
            row[label + "_cpu_ms"] = 1000 * (time.process_time() - cpu0)
            row[label + "_ms"] = alone.timings_ms["total"]
            cpu0 = time.process_time()
            res = localizer.localize_all(q.image, q.camera, p, q.name, METHODS, exclude=q.exclude or None)
            row[label + "_all_cpu_ms"] = 1000 * (time.process_time() - cpu0)
            row[label + "_alone_same"] = _same_position(alone, res[params.method])
            row[label] = {
                m: {
                    "error": None if r.position is None else float(np.linalg.norm(r.position - q.C_w)),
                    "method_used": r.method_used,
                    "uncertainty_m": r.uncertainty_m if math.isfinite(r.uncertainty_m) else None,
                    "quality": r.quality,
                    "ms": r.timings_ms.get("total"),
                    "retrieved": [x.index for x in r.retrieved],
                }
                for m, r in res.items()
            }
        per_query.append(row)
        d = row["no_prior"][params.method]
        print(
            f"  {spec.name} {q.name}: default {d['error']} ({d['method_used']}), "
            f"paper rlm {row['paper']['rlm']}",
            file=sys.stderr,
            flush=True,
        )
    made = len(localizer.structures) - known_before
    return summarize_set(spec, params, per_query, len(views), build_s,
                         dict(prepared.structures, made_by_queries=made))


def _same_position(a, b) -> bool:
    return (a.position is None and b.position is None) or (
        a.position is not None and b.position is not None and bool(np.array_equal(a.position, b.position))
    )


def summarize_set(spec: RealSet, params, per_query: list[dict], n_refs: int, build_s: float,
                  structures: dict | None = None) -> dict:
    out: dict = {
        "set": spec.name,
        "references": n_refs,
        "queries": len(per_query),
        "image_size": per_query[0]["image_size"] if per_query else "",
        "mode": "leave-one-out" if spec.leave_one_out else "queries",
        "default_method": params.method,
        "params": {
            k: getattr(params, k)
            for k in ("k", "method", "features", "retrieval_features", "max_features", "shortlist", "pose")
        },
        "index_build_s": build_s,
        "structures": structures,
    }
    out["paper"] = {
        m: _stats([r["paper"][m] for r in per_query], [r["paper_ms"] for r in per_query])
        for m in ("rlm", "tds", "centroid")
    }
    for label in ("no_prior", "prior"):
        block = {}
        for m in METHODS:
            ms = [r[label][m]["ms"] for r in per_query]
            block[m] = _stats(
                [r[label][m]["error"] for r in per_query],
                ms,
                [r[label][m]["uncertainty_m"] for r in per_query],
            )
            used: dict[str, int] = {}
            for r in per_query:
                key = str(r[label][m]["method_used"])
                used[key] = used.get(key, 0) + 1
            block[m]["method_used"] = used
        recall = [len(set(r[label][params.method]["retrieved"]) & set(r["bf_top"])) / K for r in per_query]
        top1 = [r["bf_top"][0] in r[label][params.method]["retrieved"] for r in per_query]
        block["cpu_ms_median"] = float(np.median([r[label + "_cpu_ms"] for r in per_query]))
        block["ms_median"] = float(np.median([r[label + "_ms"] for r in per_query]))
        block["all_methods_cpu_ms_median"] = float(np.median([r[label + "_all_cpu_ms"] for r in per_query]))
        block["default_alone_same_position"] = sum(bool(r[label + "_alone_same"]) for r in per_query)
        block["recall_at_k_vs_brute_force"] = float(np.mean(recall))
        block["brute_force_top1_retrieved"] = float(np.mean(top1))
        out[label] = block
    best = {
        s: min(out["paper"]["rlm"][s] or math.inf, out["paper"]["tds"][s] or math.inf)
        for s in ("median_3d", "p90_3d")
    }
    factor = TARGET_FACTOR[spec.name]
    ref = (
        {"median_3d": out["paper"]["rlm"]["median_3d"], "p90_3d": out["paper"]["rlm"]["p90_3d"]}
        if (factor == 1.0)
        else best
    )
    out["paper_cpu_ms_median"] = float(np.median([r["paper_cpu_ms"] for r in per_query]))
    out["target"] = {
        "factor": factor,
        "against": "paper rlm" if factor == 1.0 else "better of paper rlm/tds",
        "reference": ref,
    }
    for label in ("no_prior", "prior"):
        d = out[label][params.method]
        out["target"][label] = bool(
            d["failures"] == 0
            and d["median_3d"] is not None
            and d["median_3d"] <= factor * ref["median_3d"]
            and d["p90_3d"] is not None
            and d["p90_3d"] <= factor * ref["p90_3d"]
        )
    out["per_query"] = per_query
    return out


# ------------------------------------------------------------------ report


def _f(v, digits=3) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def write_markdown(results: list[dict], meta: dict, path: Path) -> None:
    lines = [
        "# Real image sets: the shipped defaults against the paper-style pipeline",
        "",
        f"`{meta['command']}` — {meta['date']}, {meta['machine']}, load before/after "
        f"{meta['load_before']} / {meta['load_after']}, {meta['wall_s']:.0f} s.",
        "",
        "Default = `LocalizerParams()` as `surveyor evaluate` builds it (survey imported with "
        "`db.colmap.import_colmap`, references by `load_references`, localizer by `build_localizer`). "
        "Paper-style = plain OpenCV: ORB-2000 brute-force retrieval over every reference, SIFT-4000, "
        "RANSAC essential matrix + recoverPose, k = 3. Prior = true attitude + noise (heading σ 2°, "
        "tilt σ 0.3°, seeded). Errors are 3D, metres, over the localized queries.",
        "",
        "## Default against the paper-style pipeline",
        "",
        "| set | refs / queries | default, no prior: median / p90 (fail) | default, with prior | "
        "paper-style rlm | paper-style tds | target | met (no prior / prior) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        dm = r["default_method"]
        a, b = r["no_prior"][dm], r["prior"][dm]
        pr, pt = r["paper"]["rlm"], r["paper"]["tds"]
        tgt = r["target"]
        lines.append(
            f"| {r['set']} | {r['references']} / {r['queries']} | {_f(a['median_3d'])} / {_f(a['p90_3d'])} "
            f"({a['failures']}) | {_f(b['median_3d'])} / {_f(b['p90_3d'])} ({b['failures']}) | "
            f"{_f(pr['median_3d'])} / {_f(pr['p90_3d'])} ({pr['failures']}) | "
            f"{_f(pt['median_3d'])} / {_f(pt['p90_3d'])} ({pt['failures']}) | "
            f"≤ {tgt['factor']} × {_f(tgt['reference']['median_3d'])} / {_f(tgt['reference']['p90_3d'])} | "
            f"{'yes' if tgt['no_prior'] else 'NO'} / {'yes' if tgt['prior'] else 'NO'} |"
        )
    lines += ["", "## Every method (median / p90 3D m, failures, median ms per query)", ""]
    for r in results:
        lines += [
            f"### {r['set']} ({r['mode']}, {r['references']} references, {r['queries']} queries)",
            "",
            "| method | no prior | with prior | method_used (no prior) |",
            "|---|---|---|---|",
        ]
        for m in METHODS:
            a, b = r["no_prior"][m], r["prior"][m]
            used = ", ".join(f"{k} {v}" for k, v in sorted(a["method_used"].items()))
            lines.append(
                f"| {m}{' (default)' if m == r['default_method'] else ''} | "
                f"{_f(a['median_3d'])} / {_f(a['p90_3d'])} ({a['failures']}), {_f(a['ms_median'], 0)} ms | "
                f"{_f(b['median_3d'])} / {_f(b['p90_3d'])} ({b['failures']}), {_f(b['ms_median'], 0)} ms | "
                f"{used} |"
            )
        for m in ("rlm", "tds", "centroid"):
            p = r["paper"][m]
            lines.append(
                f"| paper-style {m} | {_f(p['median_3d'])} / {_f(p['p90_3d'])} ({p['failures']}), "
                f"{_f(p['ms_median'], 0)} ms | (no prior used) | |"
            )
        lines += [
            "",
            f"Retrieval of the default against the brute-force ORB-2000 top-{K}: recall@{K} "
            f"{_f(r['no_prior']['recall_at_k_vs_brute_force'], 2)} without prior, "
            f"{_f(r['prior']['recall_at_k_vs_brute_force'], 2)} with; brute-force top-1 among the "
            f"retrieved {_f(r['no_prior']['brute_force_top1_retrieved'], 2)} / "
            f"{_f(r['prior']['brute_force_top1_retrieved'], 2)}. Index build "
            f"{r['index_build_s']:.1f} s. {_structures_text(r.get('structures'))}",
            "",
        ]
    lines += [
        "## Time per query (median; the machine is shared, so CPU time too)",
        "",
        "| set | image size | default wall / CPU ms (no prior) | with prior | every method, CPU ms "
        "(no prior / prior) | paper-style wall / CPU ms | CPU ratio | same answer alone |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        a, b = r["no_prior"], r["prior"]
        ratio = r["paper_cpu_ms_median"] / a["cpu_ms_median"] if a["cpu_ms_median"] else float("nan")
        same = a["default_alone_same_position"] + b["default_alone_same_position"]
        lines.append(
            f"| {r['set']} | {r['image_size']} | {_f(a['ms_median'], 0)} / {_f(a['cpu_ms_median'], 0)} | "
            f"{_f(b['ms_median'], 0)} / {_f(b['cpu_ms_median'], 0)} | "
            f"{_f(a['all_methods_cpu_ms_median'], 0)} / {_f(b['all_methods_cpu_ms_median'], 0)} | "
            f"{_f(r['paper']['rlm']['ms_median'], 0)} / {_f(r['paper_cpu_ms_median'], 0)} | "
            f"{_f(ratio, 1)}× | {same} of {2 * r['queries']} |"
        )
    lines += [
        "",
        "Default: `Localizer.localize` of the default method alone, as `surveyor localize` runs it "
        "(`fused` skips the pair poses when its PnP structures agree, `LocalizerParams.pnp_first`); "
        "every method: one `localize_all` of all of them on one retrieval and pose set, whose errors "
        "the tables above report. Same answer alone: queries whose default position alone is "
        "bit-identical to its position among every method.",
        "",
    ]
    lines += calibration_section(results, path.parent / "confidence.json")
    path.write_text("\n".join(lines) + "\n")


def _family_coverage(per_query: list[dict], label: str, method: str) -> str:
    """``method_used n: share`` of one method's results in this run, by evidence family."""
    fams: dict[str, list[bool]] = {}
    for r in per_query:
        d = r[label][method]
        if d["error"] is None:
            continue
        u = d["uncertainty_m"]
        fams.setdefault(str(d["method_used"]), []).append(u is not None and d["error"] <= u)
    return ", ".join(f"{k} {sum(v)}/{len(v)}" for k, v in sorted(fams.items()))


def calibration_section(results: list[dict], confidence_json: Path | None = None) -> list[str]:
    """The calibration tables: this run's default (share of errors below ``uncertainty_m``, by
    evidence family), then the latest ``python -m benchmarks.confidence`` run (calibrated against
    raw radii, every set and the virtual world), if its JSON is there."""
    lines = [
        "## Calibration of `uncertainty_m` (share of errors below it; target 0.80–0.95)",
        "",
        "`uncertainty_m` is scaled per survey by split-conformal calibration on a leave-one-out sample "
        "of the survey's own references (`surveyor.workflows.confidence`, cached in the project file); "
        "see `docs/solver.md`, Uncertainty.",
        "",
        "| set | default, no prior | default, with prior | results without uncertainty | "
        "covered by family (no prior) |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        dm = r["default_method"]
        a, b = r["no_prior"][dm], r["prior"][dm]
        lines.append(
            f"| {r['set']} | {_f(a['calibration'], 2)} | {_f(b['calibration'], 2)} | "
            f"{a['uncertainty_missing']} / {b['uncertainty_missing']} | "
            f"{_family_coverage(r.get('per_query', []), 'no_prior', dm)} |"
        )
    if confidence_json is None or not confidence_json.exists():
        return [*lines, ""]
    run = json.loads(confidence_json.read_text())
    meta = run["meta"]
    lines += [
        "",
        f"Calibrated against raw radii (`{meta['command'].strip()}`, {meta['date']}, load "
        f"{meta['load_before']} / {meta['load_after']}, {meta['cpu_s']:.0f} s CPU; raw = the solver's "
        "radius before the survey's scale, i.e. the fixed factors of before):",
        "",
        "| set | refs / queries | fused, no prior: calibrated (raw) | fused, with prior | "
        "rlm, no prior | tds, no prior | scales (fused families) |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in run["sets"]:
        a, b = s["no_prior"], s["prior"]
        scales = ", ".join(
            f"{k.split('/')[-1]} {v:.2f}" for k, v in sorted(s["scales"].items()) if k.startswith("fused/")
        )
        lines.append(
            f"| {s['set']} | {s['references']} / {s['queries']} | {_f(a['fused']['after'], 2)} "
            f"({_f(a['fused']['before'], 2)}) | {_f(b['fused']['after'], 2)} "
            f"({_f(b['fused']['before'], 2)}) | "
            f"{_f(a['rlm']['after'], 2)} ({_f(a['rlm']['before'], 2)}) | "
            f"{_f(a['tds']['after'], 2)} ({_f(a['tds']['before'], 2)}) | {scales or 'none (raw)'} |"
        )
    return [*lines, ""]


def _structures_text(s: dict | None) -> str:
    if not s:
        return ""
    if not s["prepared"]:
        return "No reference structures made in advance (`--no-prepare`)."
    return (f"`surveyor prepare` made {s['pairs']} reference structures in {s['cpu_s']:.1f} s CPU before the "
            f"queries; the queries made {s['made_by_queries']} more.")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--sets", default=",".join(s.name for s in SETS), help="comma-separated set names (default: all)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the prior noise")
    parser.add_argument(
        "--every", type=int, default=1, help="use every N-th query only (a quicker, coarser run)"
    )
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder for real.md / real.json")
    parser.add_argument("--no-prepare", action="store_true",
                        help="no `surveyor prepare`: reference structures made on a query's first use")
    parser.add_argument(
        "--merge",
        nargs="+",
        type=Path,
        metavar="JSON",
        help="only combine the real.json files of runs of single sets (e.g. run in parallel) into one report",
    )
    args = parser.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.out)
    wanted = [s.strip() for s in args.sets.split(",") if s.strip()]
    known = {s.name: s for s in SETS}
    unknown = [w for w in wanted if w not in known]
    if unknown:
        parser.error(f"unknown set(s) {', '.join(unknown)}; choose from {', '.join(known)}")
    cv2.setNumThreads(1)
    keep_freed_memory()  # as the command line does
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="surveyor-real-") as tmp:
        for name in wanted:
            print(f"{name} …", file=sys.stderr, flush=True)
            results.append(run_set(known[name], Path(tmp), args.seed, every=args.every,
                                   prepare=not args.no_prepare))
    meta = {
        "command": "python -m benchmarks.real"
        + (f" --sets {args.sets}" if args.sets != parser.get_default("sets") else "")
        + (f" --every {args.every}" if args.every > 1 else "")
        + (" --no-prepare" if args.no_prepare else ""),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, OpenCV {cv2.__version__}, "
        "one OpenCV thread",
        "load_before": round(load_before, 2),
        "load_after": round(os.getloadavg()[0], 2),
        "wall_s": time.perf_counter() - t0,
        "seed": args.seed,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "real.json").write_text(json.dumps({"meta": meta, "sets": results}, indent=1) + "\n")
    write_markdown(results, meta, args.out / "real.md")
    print((args.out / "real.md").read_text())
    return 0


def merge(paths: list[Path], out: Path) -> int:
    """One report from the ``real.json`` of several single-set runs (their commands and loads kept)."""
    runs = [json.loads(p.read_text()) for p in paths]
    results = [r for run in runs for r in run["sets"]]
    metas = [run["meta"] for run in runs]
    meta = {
        "command": "; ".join(m["command"] for m in metas) + " (in parallel), merged with --merge",
        "date": max(m["date"] for m in metas),
        "machine": metas[0]["machine"],
        "load_before": max(m["load_before"] for m in metas),
        "load_after": max(m["load_after"] for m in metas),
        "wall_s": max(m["wall_s"] for m in metas),
        "seed": metas[0]["seed"],
        "runs": metas,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "real.json").write_text(json.dumps({"meta": meta, "sets": results}, indent=1) + "\n")
    write_markdown(results, meta, out / "real.md")
    print((out / "real.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
