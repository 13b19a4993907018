"""The Markdown report of ``benchmarks.scale`` (``benchmarks/results/scale.md``)."""

from __future__ import annotations

import os

#: Timed index-query settings of ``benchmarks.scale`` (the allowed references: its ``allowed_mask``).
MODES = ("all", "heading", "floor")
MODE_NAMES = {"all": "no filter", "heading": "heading filter", "floor": "heading + barometer floor"}


def _f(d: dict, key: str, fmt: str = "{:.1f}") -> str:
    return fmt.format(d[key]) if d and key in d else "–"


def _pipe(p: dict | None) -> str:
    if not p:
        return "–"
    e = p["error_m"]
    return (f"{_f(e, 'median', '{:.3f}')} / {_f(e, 'p90', '{:.3f}')} m, recall@3 {p['recall']:.3f}, "
            f"{p['over_1m']} > 1 m ({p['queries']} q)")


def _ratio(row: dict, base: dict, mode: str, key: str = "cpu_ms") -> float:
    a, b = row["index"][mode].get(key), base["index"][mode].get(key)
    return a["median"] / b["median"] if a and b else float("nan")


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
        "| references | words | groups | index MB (B/ref) | build CPU s (train + quantise) "
        "| recall@3 (index): no filter / heading / heading + floor | pipeline `fused` error median / p90 "
        "| pipeline, barometer floor | brute-force pipeline |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for n, row in sizes.items():
        ix, b = row["index"], row["build"]
        rec = " / ".join(f"{ix[m]['recall']:.3f}" for m in MODES)
        lines.append(
            f"| {int(n):,} | {b['vocabulary_size']:,} | {row.get('groups', 1)} "
            f"| {row['index_bytes'] / 1e6:.1f} "
            f"({row['index_bytes'] / int(n):,.0f}) | {b['build_cpu_s']:.0f} ({b['train_cpu_s']:.0f} + "
            f"{b['build_cpu_s'] - b['train_cpu_s']:.0f}) | {rec} | {_pipe(row.get('pipeline'))} "
            f"| {_pipe(row.get('pipeline_floor'))} | {_pipe(row.get('brute_force'))} |")
    lines += ["", "Index query `RetrievalIndex.query(descriptors, 16, allowed)` (RootSIFT, tree descent, "
              f"postings, top 16), least disturbed of {r.get('rounds', 3)} runs per query, sizes "
              "interleaved: CPU ms median (p90), wall ms median; *scoring* = CPU ms median of the same "
              "query again (its words cached: postings and top 16 only, what the former table timed); "
              "postings read (median):", "",
              "| references | " + " | ".join(MODE_NAMES[m] for m in MODES) + " |",
              "|---|" + "---|" * len(MODES)]
    for n, row in sizes.items():
        cells = [f"{_f(c['cpu_ms'], 'median', '{:.2f}')} ({_f(c['cpu_ms'], 'p90', '{:.2f}')}), "
                 f"{_f(c['wall_ms'], 'median', '{:.2f}')} wall; scoring "
                 f"{_f(c.get('score_cpu_ms', {}), 'median', '{:.2f}')}; "
                 f"{c['postings_visited']['median']:,.0f}"
                 for c in (row["index"][m] for m in MODES)]
        lines.append(f"| {int(n):,} | " + " | ".join(cells) + " |")
    base = sizes.get("500")
    lines.append("")
    if base:
        for n, row in sizes.items():
            if n == "500":
                continue
            t = ", ".join(f"{MODE_NAMES[m]} {_ratio(row, base, m):.2f}× (scoring "
                          f"{_ratio(row, base, m, 'score_cpu_ms'):.2f}×)" for m in MODES)
            rec = row["index"]["heading"]["recall"] / max(base["index"]["heading"]["recall"], 1e-9)
            err = ""
            for key, what in (("pipeline", "pipeline"), ("pipeline_floor", "with the floor")):
                pe, pb = row.get(key, {}).get("error_m", {}), base.get("pipeline", {}).get("error_m", {})
                if pe and pb:
                    err += (f"; {what} error median {pe['median'] / pb['median']:.2f}×, "
                            f"p90 {pe['p90'] / pb['p90']:.2f}× the 500 figure")
            lines.append(f"- {int(n):,} vs 500: index query CPU {t} (target ≤ 3× at 20,000); recall@3 "
                         f"(heading) {rec:.2f}× (target ≥ 0.90×){err}")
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
        "Columns: *groups* = heading sectors × height bands of the grouped postings "
        "(`surveyor/geometry/partition.py`); *heading filter* = references within 75° of the query "
        "phone's optical axis (the pipeline's filter); *heading + barometer floor* = those on the query's "
        "floor too — in this benchmark every distractor is on another floor, so that leaves the 500 survey "
        "references (the best case for a barometer); *recall@3* = a returned survey reference within 1.5 m "
        "and 45° of the query; *index MB* = `RetrievalIndex.nbytes` (vocabulary, postings, group offsets, "
        "per-descriptor words); *build* = training CPU + the database's descriptors at the measured "
        "quantisation rate (an index cached by an earlier run repeats that run's build times); *pipeline* = "
        "`Localizer` with that index and `LocalizerParams` defaults (`fused`, SIFT, 16 verified, 5 posed, "
        "heading filter from the query phone), recall@3 of its first three posed references; *barometer "
        "floor* = the same with the other floors' references excluded; *brute force* = the same pipeline "
        "retrieving by SIFT match counting over every (facing) reference.",
    ]
    return "\n".join(lines) + "\n"
