"""The HTML survey report (``surveyor report``, the Coverage tab's button) and the coverage plan.

One self-contained file: pass/fail against the acceptance targets, plan with 8-sector roses and
leave-one-out error arrows, one row per grid point (its missing and poor headings), the
localizability table and the largest errors (images embedded as base64 PNG), written atomically.
The GUI passes screenshots of its own plan and CDF widgets; the CLI draws them with OpenCV
(:func:`draw_coverage`, :func:`surveyor.survey.evaluation.draw_cdf`).
"""

from __future__ import annotations

import base64
import html
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from db import Survey
from surveyor.errors import UserInputError
from surveyor.fileio import write_text_atomic
from surveyor.progress import Progress
from surveyor.survey.coverage import CellState, CoverageReport
from surveyor.survey.evaluation import draw_cdf
from surveyor.survey.localizability import LocalizabilityReport
from surveyor.survey.plan import GridPoint
from surveyor.workflows.acceptance import Targets, p90_with_failures, point_gaps
from surveyor.workflows.coverage import coverage_check


def _verdict(passed: bool) -> str:
    return '<b class="pass">PASS</b>' if passed else '<b class="fail">FAIL</b>'


def _acceptance_html(coverage: CoverageReport | None, p90_m: float | None, targets: Targets) -> str:
    rows = []
    if coverage is not None:
        rows.append(
            f"<tr><td>coverage (good)</td><td>{100 * coverage.complete:.1f} %</td>"
            f"<td>≥ {100 * targets.good_fraction:g} %</td>"
            f"<td>{_verdict(targets.coverage_passes(coverage))}</td></tr>"
        )
    if p90_m is None:
        rows.append(f"<tr><td>leave-one-out 90 % 3D error</td><td>not run</td><td>≤ {targets.p90_m:g} m</td>"
                    f"<td>{_verdict(False)}</td></tr>")
    else:
        shown = f"{p90_m:.3f} m" if math.isfinite(p90_m) else "∞ (too many failures)"
        rows.append(f"<tr><td>leave-one-out 90 % 3D error</td><td>{html.escape(shown)}</td>"
                    f"<td>≤ {targets.p90_m:g} m</td><td>{_verdict(targets.p90_passes(p90_m))}</td></tr>")
    return ("<h2>Acceptance</h2><table id='acceptance'><tr><th>measure</th><th>survey</th><th>target</th>"
            "<th>verdict</th></tr>" + "".join(rows) + "</table>")


def _points_html(coverage: CoverageReport) -> str:
    gaps = point_gaps(coverage)
    rows = "".join(
        f"<tr class='{'done' if g.done else 'gap'}'><td>{html.escape(g.label)}</td>"
        f"<td>{g.good}/{len(coverage.headings)}</td><td>{html.escape(g.text())}</td></tr>"
        for g in gaps
    )
    done = sum(g.done for g in gaps)
    return (f"<h3>Points ({done} of {len(gaps)} complete)</h3><table id='points'><tr><th>point</th>"
            f"<th>good headings</th><th>to do</th></tr>{rows}</table>")


def _img(png: bytes | None, alt: str) -> str:
    if not png:
        return ""
    data = base64.b64encode(png).decode("ascii")
    return (
        f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"><figcaption>'
        f"{html.escape(alt)}</figcaption></figure>"
    )


def _num(value: float, digits: int = 3) -> str:
    return f"{value:.{digits}f}" if isinstance(value, float) and math.isfinite(value) else "–"


def write_html_report(
    path: Path,
    *,
    project: str,
    coverage: CoverageReport | None,
    localizability: LocalizabilityReport | None = None,
    plan_png: bytes | None = None,
    cdf_png: bytes | None = None,
    targets: Targets | None = None,
    p90_m: float | None = None,
) -> Path:
    """Write the report for ``coverage`` and an optional leave-one-out report; returns ``path``.

    Pass/fail is judged against ``targets`` (default: :class:`Targets`), the leave-one-out p90 being
    ``p90_m`` when given (a stored check's), else that of ``localizability``.
    """
    targets = targets or Targets()
    if p90_m is None and localizability is not None:
        p90_m = p90_with_failures(localizability.evaluation.errors(localizability.method)[0])
    parts = [
        f"<h1>Survey report — {html.escape(project)}</h1>",
        f"<p>Written {time.strftime('%Y-%m-%d %H:%M')} by Surveyor.</p>",
        _acceptance_html(coverage, p90_m, targets),
    ]
    if coverage is not None:
        parts.append(f"<h2>Coverage</h2><p>{html.escape(coverage.summary())}</p>")
        parts.append(
            _img(
                plan_png,
                "Plan: 8-sector roses (grey missing, orange poor, green good), "
                "red arrows = leave-one-out errors",
            )
        )
        parts.append(_points_html(coverage))
    if localizability is not None:
        parts.append("<h2>Localizability (leave one point out)</h2>")
        parts.append(_img(cdf_png, "Error CDF"))
        header = (
            "<tr><th>method</th><th>n</th><th>failures</th><th>mean 3D (m)</th><th>median 3D (m)</th>"
            "<th>90 % 3D (m)</th><th>mean 2D (m)</th><th>ms/query</th></tr>"
        )
        body = "".join(
            f"<tr><td>{html.escape(m)}</td><td>{s.n}</td><td>{s.failures}</td><td>{_num(s.mean_3d)}</td>"
            f"<td>{_num(s.median_3d)}</td><td>{_num(s.p90_3d)}</td><td>{_num(s.mean_2d)}</td>"
            f"<td>{_num(s.mean_ms, 0)}</td></tr>"
            for m, s in localizability.evaluation.summaries().items()
        )
        parts.append(f"<table>{header}{body}</table>")
        worst = "".join(
            f"<tr><td>{html.escape(e.name)}</td><td>{_num(err)}</td></tr>"
            for e, err in localizability.worst(10)
        )
        parts.append(
            f"<h3>Largest errors</h3><table><tr><th>reference</th><th>3D error (m)</th></tr>{worst}</table>"
        )
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:3px 8px}img{max-width:100%}.pass{color:#176b17}"
        ".fail{color:#b00000}tr.gap td{background:#fff3e0}"
    )
    text = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(project)} report</title>"
        f"<style>{style}</style></head><body>{''.join(parts)}</body></html>"
    )
    return write_text_atomic(Path(path), text)


_STATE_BGR = {CellState.GOOD: (80, 170, 60), CellState.POOR: (0, 160, 255), CellState.MISSING: (60, 60, 220)}


def draw_coverage(report: CoverageReport, points: Sequence[GridPoint],
                  arrows: Mapping[str, np.ndarray] | None = None, size: int = 900) -> np.ndarray:
    """A plan (world X right, Y up) with one 8-sector rose per grid point, sector h centred on
    heading h's yaw, and optional leave-one-out error arrows ``{label: (dx, dy)}`` in metres;
    BGR uint8."""
    if not points:
        raise UserInputError("no grid points to draw")
    xy = np.array([[p.x, p.y] for p in points], float)
    lo, hi = xy.min(0) - 1.0, xy.max(0) + 1.0
    scale = (size - 80) / max(float((hi - lo).max()), 1e-6)
    width, height = (int((hi - lo)[0] * scale) + 80, int((hi - lo)[1] * scale) + 80)
    canvas = np.full((height, width, 3), 255, np.uint8)

    def px(x: float, y: float) -> tuple[int, int]:
        return int(40 + (x - lo[0]) * scale), int(height - 40 - (y - lo[1]) * scale)

    radius = max(6, int(min(0.25 * scale, 30)))
    for point in points:
        centre = px(point.x, point.y)
        for h, state in enumerate(report.rose(point.label), start=1):
            yaw = 45.0 * (h - 1)
            # Image y points down, so a counter-clockwise world yaw is a negative image angle.
            cv2.ellipse(canvas, centre, (radius, radius), 0, -yaw - 22.5, -yaw + 22.5, _STATE_BGR[state], -1)
        cv2.circle(canvas, centre, radius, (90, 90, 90), 1)
        # OpenCV's Hershey font draws ASCII only; other characters would come out as '?'.
        label = point.label.encode("ascii", "replace").decode("ascii")
        cv2.putText(canvas, label, (centre[0] + radius + 2, centre[1] - radius),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (30, 30, 30), 1, cv2.LINE_AA)
        if arrows and point.label in arrows and np.isfinite(arrows[point.label]).all():
            dx, dy = arrows[point.label]
            cv2.arrowedLine(canvas, centre, px(point.x + dx, point.y + dy), (200, 0, 120), 2, cv2.LINE_AA)
    cv2.putText(canvas, f"{report.summary()}; grid {scale:.0f} px/m", (10, 20), cv2.FONT_HERSHEY_SIMPLEX,
                0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return canvas


def error_arrows(report: LocalizabilityReport) -> dict[str, np.ndarray]:
    """Grid point label → mean horizontal leave-one-out error ``(dx, dy)`` of its captures, metres."""
    per_point: dict[str, list[np.ndarray]] = {}
    for entry in report.entries:
        vector = entry.error_vector(report.method)[:2]
        if entry.point is not None and np.isfinite(vector).all():
            per_point.setdefault(entry.point, []).append(vector)
    return {label: np.mean(vectors, axis=0) for label, vectors in per_point.items()}


def png_bytes(image: np.ndarray) -> bytes:
    """PNG bytes of a BGR image."""
    ok, buffer = cv2.imencode(".png", image)
    if not ok:
        raise UserInputError("the image could not be encoded as PNG")
    return buffer.tobytes()


def survey_report(survey: Survey, path: Path, *, floor: str | int | None = None,
                  localizability: bool = True, progress: Progress | None = None,
                  targets: Targets | None = None, **overrides: Any) -> Path:
    """Write the HTML report of ``survey``'s floor (:func:`coverage_check`: coverage, and the
    leave-one-out check when asked for and the floor has enough references), judged against
    ``targets``; returns ``path``."""
    check = coverage_check(survey, floor, localizability=localizability, progress=progress, **overrides)
    loo = check.localizability
    coverage = check.coverage
    plan = draw_coverage(coverage.report, coverage.points, error_arrows(loo) if loo else None)
    cdf = None
    if loo is not None:
        e3, e2 = loo.evaluation.errors(loo.method)
        cdf = png_bytes(draw_cdf({f"{loo.method} 3D": e3, f"{loo.method} 2D": e2},
                                 "Leave-one-out error CDF"))
    return write_html_report(path, project=Path(survey.path).stem, coverage=coverage.report,
                             localizability=loo, plan_png=png_bytes(plan), cdf_png=cdf, targets=targets)
