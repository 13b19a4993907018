"""Coverage of ``uncertainty_m``: the real sets and the virtual world, before / after calibration.

``python -m benchmarks.confidence [--sets a,b,virtual] [--every N] [--out FILE]``: each real set of
``../shared/data/loc`` is imported into a temporary survey (:func:`db.colmap.import_colmap`) and
localized through the production path (:class:`surveyor.workflows.localize.SurveyLocalizer`, which
computes and caches the survey's calibration, :mod:`surveyor.workflows.confidence`), every method,
without and with a query attitude prior (truth + e-compass noise, seeded, as ``benchmarks.real``).
``virtual``: the demo's world (:func:`surveyor.workflows.demo.run`, quick, its stored off-grid queries
with their phone attitude as the prior). Per set and method: the share of errors below the
calibrated ``uncertainty_m`` and below the raw radius (scale 1, what the solver gave before), by
evidence family too. Only the solver's own path is timed; no paper-style pipeline here.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from db.repository import open_survey
from surveyor.geometry.confidence import coverage_of, family, scale_for
from surveyor.geometry.methods import DEFAULT_METHOD, METHODS

RESULTS = Path(__file__).resolve().parent / "results"


def _rows(localizer, items) -> list[dict]:
    """``items``: (name, image, camera, truth, prior or None, exclude or None)."""
    scales = localizer.params.solver.uncertainty_scales
    rows = []
    for name, image, camera, truth, prior, exclude in items:
        res = localizer.localize_all(image, camera, prior, name, METHODS, exclude=exclude)
        for m, r in res.items():
            err = None if r.position is None else float(np.linalg.norm(np.asarray(r.position) - truth))
            u = r.uncertainty_m if math.isfinite(r.uncertainty_m) else None
            scale, source = scale_for(scales, m, r.method_used)
            rows.append({"query": name, "method": m, "method_used": r.method_used, "error": err,
                         "uncertainty_m": u, "raw_m": None if u is None else u / scale, "source": source,
                         "prior": prior is not None, "quality": r.quality})
    return rows


def real_set(name: str, work: Path, every: int, seed: int) -> tuple[dict, list[dict]]:
    from benchmarks.real import SETS, prepare_set

    prepared = prepare_set({s.name: s for s in SETS}[name], work, seed, every=every)
    items = [(q.name, q.image, q.camera, q.C_w, p, q.exclude or None)
             for q, prior in zip(prepared.queries, prepared.priors, strict=True) for p in (None, prior)]
    meta = {"set": name, "references": len(prepared.views), "queries": len(prepared.queries),
            "calibrate_and_build_s": prepared.build_s,
            "scales": dict(prepared.params.solver.uncertainty_scales)}
    return meta, _rows(prepared.localizer, items)


def virtual_set(work: Path, seed: int) -> tuple[dict, list[dict]]:
    from surveyor.workflows.demo import run as demo_run
    from surveyor.workflows.localize import SurveyLocalizer, stored_queries

    t0 = time.perf_counter()
    demo = demo_run(work / "virtual", seed=seed, quick=True)
    with open_survey(demo.files["survey"]) as survey:
        surveyed = SurveyLocalizer(survey)
        queries = stored_queries(survey)
        build_s = time.perf_counter() - t0
        items = [(q.name, q.image, surveyed.camera_for(q), np.asarray(q.truth), p, None)
                 for q in queries for p in (None, q.prior_R_wc)]
        meta = {"set": "virtual (demo world, quick)", "references": surveyed.n_references,
                "queries": len(queries), "calibrate_and_build_s": build_s,
                "scales": dict(surveyed.params.solver.uncertainty_scales)}
        return meta, _rows(surveyed.localizer, items)


def summarize(meta: dict, rows: list[dict]) -> dict:
    out = dict(meta)
    # Every default-method result, for a look at which queries are not covered and why.
    out["default_rows"] = [r for r in rows if r["method"] == DEFAULT_METHOD]
    for label, with_prior in (("no_prior", False), ("prior", True)):
        block = {}
        for m in METHODS:
            sel = [r for r in rows if r["method"] == m and r["prior"] == with_prior]
            errs = [r["error"] for r in sel]
            fams: dict[str, list] = {}
            for r in sel:
                fams.setdefault(family(m, r["method_used"]), []).append(r)
            block[m] = {
                "n": len(sel),
                "localized": sum(e is not None for e in errs),
                "after": coverage_of(errs, [r["uncertainty_m"] for r in sel]),
                "before": coverage_of(errs, [r["raw_m"] for r in sel]),
                "missing": sum(1 for r in sel if r["error"] is not None and r["uncertainty_m"] is None),
                "families": {f: {"n": len(v), "after": coverage_of([r["error"] for r in v],
                                                                     [r["uncertainty_m"] for r in v]),
                                 "source": v[0]["source"]} for f, v in fams.items()},
                "median_ratio": _median([r["uncertainty_m"] / r["error"] for r in sel
                                         if r["error"] and r["uncertainty_m"] is not None]),
            }
        out[label] = block
    return out


def _median(v: list[float]) -> float | None:
    return float(np.median(v)) if v else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sets", default="tum_fr3_teddy,tum_fr1_rpy,castle-P30,entry-P10,virtual")
    parser.add_argument("--every", type=int, default=1, help="every N-th query of the real sets")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "confidence.json")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    load = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    results = []
    with tempfile.TemporaryDirectory(prefix="surveyor-confidence-") as tmp:
        for name in [s.strip() for s in args.sets.split(",") if s.strip()]:
            print(f"{name} …", file=sys.stderr, flush=True)
            meta, rows = (virtual_set(Path(tmp), args.seed) if name == "virtual"
                          else real_set(name, Path(tmp), args.every, args.seed))
            results.append(summarize(meta, rows))
            r = results[-1]
            print(f"  {name}: fused coverage no prior {r['no_prior']['fused']['after']} "
                  f"(raw {r['no_prior']['fused']['before']}), prior {r['prior']['fused']['after']} "
                  f"(raw {r['prior']['fused']['before']})", file=sys.stderr, flush=True)
    meta = {"command": "python -m benchmarks.confidence " + " ".join(argv or sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_before": round(load, 2),
            "load_after": round(os.getloadavg()[0], 2), "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "sets": results}, indent=1) + "\n")
    print(json.dumps(meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
