"""The Markdown report of ``benchmarks.scale`` (``benchmarks/results/scale.md``)."""

from __future__ import annotations

import os


def _f(d: dict, key: str, fmt: str = "{:.1f}") -> str:
    return fmt.format(d[key]) if d and key in d else "–"


def _pipe(p: dict | None) -> str:
    if not p:
        return "–"
    e = p["error_m"]
    return (f"{_f(e, 'median', '{:.3f}')} / {_f(e, 'p90', '{:.3f}')} m, recall@3 {p['recall']:.3f}, "
            f"{p['over_1m']} > 1 m ({p['queries']} q)")


def markdown(r: dict) -> str:
    sizes = r["sizes"]
    lines = [
        "# Retrieval at building scale (`python -m benchmarks.scale`)",
        "",
        f"Command: `{r['command']}`. One OpenCV thread, {os.cpu_count()} cores shared with other jobs: "
        f"1-min load average {', '.join(f'{v:.1f}' for v in r['load'])} (before, then after each size). "
        f"Whole run {r['total_wall_s'] / 60:.1f} min wall, {r['total_cpu_s'] / 60:.1f} min CPU"
        + (f" (the brute-force runs at {', '.join(map(str, r['reused']))} references are from the previous "
           "run, 15 min earlier, same brute-force code: `--reuse`)." if r.get("reused") else "."),
        "",
        f"Survey under test: `benchmarks.speed`'s 500 references (SIFT, median "
        f"{r['survey_descriptors_median']:.0f} descriptors) and 40 queries; distractors: tilings of "
        f"{r['pool_views']} rendered views of {r['floors']} other floors ({r['pool_descriptors']} SIFT "
        "descriptors; how and why: the module docstring of `benchmarks/scale.py`).",
        "",
        "| references | words | index query CPU ms, median (p90) | wall ms, median (p90) | recall@3 (index) "
        "| postings visited, median | index MB (B/ref) | build CPU s (train + quantise) "
        "| pipeline `fused` error median / p90 | brute-force pipeline |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, row in sizes.items():
        ix, b = row["index"], row["build"]
        lines.append(
            f"| {int(n):,} | {b['vocabulary_size']:,} | {_f(ix['cpu_ms'], 'median', '{:.2f}')} "
            f"({_f(ix['cpu_ms'], 'p90', '{:.2f}')}) | {_f(ix['wall_ms'], 'median', '{:.2f}')} "
            f"({_f(ix['wall_ms'], 'p90', '{:.2f}')}) | {ix['recall']:.3f} | "
            f"{ix['postings_visited']['median']:,.0f} | {row['index_bytes'] / 1e6:.1f} "
            f"({row['index_bytes'] / int(n):,.0f}) | {b['build_cpu_s']:.0f} ({b['train_cpu_s']:.0f} + "
            f"{b['build_cpu_s'] - b['train_cpu_s']:.0f}) | {_pipe(row.get('pipeline'))} "
            f"| {_pipe(row.get('brute_force'))} |")
    stops = sorted({k for row in sizes.values() for k in row.get("index_stop", {})}, key=float)
    if stops:
        lines += ["", "Stop words (query words whose postings exceed *s* × the mean postings per word are "
                  "skipped), same indexes and queries: index query CPU ms median (p90), recall@3, postings "
                  "visited (median):", "",
                  "| references | " + " | ".join(f"s = {s}" for s in stops) + " |",
                  "|---|" + "---|" * len(stops)]
        for n, row in sizes.items():
            cells = []
            for st in stops:
                ix = row.get("index_stop", {}).get(st)
                cells.append(f"{ix['cpu_ms']['median']:.2f} ({ix['cpu_ms']['p90']:.2f}), {ix['recall']:.3f}, "
                             f"{ix['postings_visited']['median']:,.0f}" if ix else "–")
            lines.append(f"| {int(n):,} | " + " | ".join(cells) + " |")
    base = sizes.get("500")
    lines.append("")
    if base:
        for n, row in sizes.items():
            if n == "500":
                continue
            t = row["index"]["cpu_ms"]["median"] / base["index"]["cpu_ms"]["median"]
            rec = row["index"]["recall"] / max(base["index"]["recall"], 1e-9)
            pe = row.get("pipeline", {}).get("error_m", {}).get("median")
            pb = base.get("pipeline", {}).get("error_m", {}).get("median")
            err = f", pipeline median error {pe / pb:.2f}× the 500 figure" if pe and pb else ""
            lines.append(f"- {int(n):,} vs 500: index query CPU {t:.2f}× (target ≤ 3× at 20,000), "
                         f"recall@3 {rec:.2f}× (target ≥ 0.90×){err}")
    a = r.get("add_100")
    if a:
        lines += [
            "",
            f"Incremental, at {a['references']:,} references: the stored index of "
            f"{a['references'] - 100:,} read back in {a['load_cpu_s']:.2f} s CPU, 100 references added "
            f"(quantised with the stored vocabulary, postings in the delta segment) in "
            f"{a['add_cpu_s']:.2f} s, first query after it (IDF and norms of all references) "
            f"{a['first_query_cpu_s']:.2f} s, stored again ({a['blob_bytes'] / 1e6:.0f} MB) in "
            f"{a['store_cpu_s']:.2f} s — against {a['full_build_cpu_s']:.0f} s CPU for a full build "
            f"(training + quantising every reference). Scores identical to the index built on all: "
            f"{a['same_scores_as_full']}.",
        ]
    lines += [
        "",
        "Columns: *index query* = `RetrievalIndex.query(descriptors, 3)` (tree descent of the query's "
        "descriptors + postings of its words + top-3), least disturbed of 3 runs per query; *recall@3* = a "
        "returned survey reference within 1.5 m and 45° of the query; *index MB* = `RetrievalIndex.nbytes` "
        "(vocabulary, postings, per-descriptor words); *build* = training CPU + the database's "
        "descriptors at the measured quantisation rate; *pipeline* = `Localizer` with that index and "
        "`LocalizerParams` defaults (`fused`, SIFT, 16 verified, 5 posed, heading filter from the "
        "query phone), recall@3 of its first three posed references; *brute force* = the same "
        "pipeline retrieving by SIFT match counting over every (facing) reference.",
    ]
    return "\n".join(lines) + "\n"
