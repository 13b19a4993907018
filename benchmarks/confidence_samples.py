"""Raw material for designing the ``uncertainty_m`` calibration: leave-one-out samples and query rows.

``python -m benchmarks.confidence_samples --sets a,b,virtual [--refs N] [--every N] --out FILE``:
per set, a seeded sample of ``N`` references is localized leave-one-out with the **raw** radii
(no calibration), at three neighbourhood exclusions (its own group only; also its nearest 10 % /
25 % of the other references), each without and with its labelled attitude as the prior; every
query of the set is localized (raw radii) without and with the benchmark's noisy prior. Every
method's error, raw radius and ``method_used`` are written, with the distance of each sample to
the nearest reference left in. For the virtual world (the demo's survey) the samples' errors are
also measured against the true tripod position (the grid point as planned), not only against the
noisy label. Nothing here is used by the product; it lets calibration strategies be compared
offline without re-running the solver.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from db.colmap import import_colmap
from db.localization import build_localizer
from db.repository import open_survey
from surveyor.geometry.methods import METHODS
from surveyor.workflows.confidence import sample_indices
from surveyor.workflows.references import ReferenceSet
from surveyor.workflows.settings import solver_params

LEVELS = (0.0, 0.1, 0.25)


def _results(localizer, image, camera, prior, name, exclude, truth, label_truth=None) -> list[dict]:
    res = localizer.localize_all(image, camera, prior, name, METHODS, exclude=exclude or None)
    out = []
    for m, r in res.items():
        if r.position is None:
            out.append({"method": m, "method_used": None})
            continue
        p = np.asarray(r.position)
        row = {"method": m, "method_used": r.method_used, "error": float(np.linalg.norm(p - truth)),
               "raw_m": r.uncertainty_m if math.isfinite(r.uncertainty_m) else None, "quality": r.quality}
        if label_truth is not None:
            row["error_true"] = float(np.linalg.norm(p - label_truth))
        out.append(row)
    return out


def collect(survey, queries, n_refs: int, true_of=None, levels=LEVELS) -> dict:
    params = solver_params(survey)
    refs = ReferenceSet.load(survey, params)
    views, captures = refs.views, refs.captures
    localizer = build_localizer(survey, views, params)  # raw radii: no calibration
    C = np.array([v.C_w for v in views])
    groups = [c.point_label if c.point_label is not None else f"#{c.id}" for c in captures]
    chosen = sample_indices(len(views), n_refs, params.seed)
    samples = []
    t0 = time.process_time()
    for j, i in enumerate(chosen):
        view = views[i]
        image = survey.image(captures[i].id)
        own = {views[k].id for k in range(len(views)) if groups[k] == groups[i]}
        others = [k for k in range(len(views)) if groups[k] != groups[i]]
        order = sorted(others, key=lambda k: float(np.linalg.norm(C[k] - C[i])))
        truth_i = None if true_of is None else true_of(captures[i])
        for f in levels:
            drop = order[: int(f * len(order))]
            keep = order[len(drop):]
            if len(keep) < 3:
                continue
            exclude = own | {views[k].id for k in drop}
            d_min = float(np.linalg.norm(C[keep[0]] - C[i]))
            for prior in (None, view.R_wc):
                rows = _results(localizer, image, view.camera, prior, view.name, exclude, view.C_w, truth_i)
                samples.append({"ref": view.name, "group": groups[i], "level": f, "d_min": d_min,
                                "prior": prior is not None, "results": rows})
        print(f"  sample {j + 1}/{len(chosen)} ({time.process_time() - t0:.0f} s CPU)", file=sys.stderr,
              flush=True)
    rows = []
    for name, image, camera, truth, prior, exclude in queries(views):
        d = float(np.min(np.linalg.norm(C - truth, axis=1)))
        for p in (None, prior):
            rows.append({"query": name, "prior": p is not None, "d_min": d,
                         "results": _results(localizer, image, camera, p, name, exclude, truth)})
    return {"references": len(views), "sampled": len(chosen), "samples": samples, "queries": rows,
            "cpu_s": time.process_time() - t0}


def real(name: str, work: Path, n_refs: int, every: int, seed: int, levels=LEVELS) -> dict:
    from benchmarks.real import DATA, SETS, load_set, query_priors

    spec = {s.name: s for s in SETS}[name]
    db_path = work / f"{name}.survey"
    import_colmap(DATA / name / "model", DATA / name / "images", db_path)
    with open_survey(db_path) as survey:
        def queries(views):
            qs = load_set(spec, survey, views)[:: max(1, every)]
            priors = query_priors(spec, views, qs, seed)
            return [(q.name, q.image, q.camera, q.C_w, prior, q.exclude)
                    for q, prior in zip(qs, priors, strict=True)]
        return collect(survey, queries, n_refs, levels=levels)


def virtual(work: Path, n_refs: int, seed: int, quick: bool) -> dict:
    from surveyor.workflows.demo import run as demo_run
    from surveyor.workflows.localize import stored_queries

    demo = demo_run(work / "virtual", seed=seed, quick=quick)
    with open_survey(demo.files["survey"]) as survey:
        planned = {p.label: np.asarray(p.planned, float) for p in survey.grid_points()}

        def queries(views):
            return [(q.name, q.image, q.camera, np.asarray(q.truth), q.prior_R_wc, None)
                    for q in stored_queries(survey)]
        return collect(survey, queries, n_refs, lambda c: planned[c.point_label])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sets", default="tum_fr3_teddy")
    parser.add_argument("--refs", type=int, default=32)
    parser.add_argument("--every", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--full-demo", action="store_true")
    parser.add_argument("--levels", default=",".join(str(f) for f in LEVELS))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    out = {"command": "python -m benchmarks.confidence_samples " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load": os.getloadavg()[0], "sets": {}}
    levels = tuple(float(x) for x in args.levels.split(","))
    with tempfile.TemporaryDirectory(prefix="surveyor-conf-samples-") as tmp:
        work = Path(tmp)
        for name in [s.strip() for s in args.sets.split(",") if s.strip()]:
            print(f"{name} …", file=sys.stderr, flush=True)
            if name == "virtual":
                out["sets"][name] = virtual(work, args.refs, args.seed, not args.full_demo)
            else:
                out["sets"][name] = real(name, work, args.refs, args.every, args.seed, levels)
            args.out.write_text(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
