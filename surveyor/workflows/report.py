"""The HTML survey report: plan with roses and error arrows, coverage and localizability tables.

One self-contained file (images embedded as base64 PNG) written atomically next to the project.
"""

from __future__ import annotations

import base64
import html
import math
import os
import tempfile
import time
from pathlib import Path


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
    coverage,
    localizability=None,
    plan_png: bytes | None = None,
    cdf_png: bytes | None = None,
) -> Path:
    """Write the report for ``coverage`` (a CoverageReport) and an optional LocalizabilityReport."""
    parts = [
        f"<h1>Survey report — {html.escape(project)}</h1>",
        f"<p>Written {time.strftime('%Y-%m-%d %H:%M')} by Surveyor.</p>",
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
        rows = [
            f"<tr><td>{html.escape(t.label)}</td><td>{t.heading}</td><td>missing</td><td></td></tr>"
            for t in coverage.missing
        ]
        rows += [
            f"<tr><td>{html.escape(c.target.label)}</td><td>{c.target.heading}</td><td>poor</td>"
            f"<td>{html.escape(', '.join(c.reasons))}</td></tr>"
            for c in coverage.poor
        ]
        if rows:
            parts.append(
                "<h3>Gaps</h3><table><tr><th>point</th><th>heading</th><th>state</th>"
                "<th>reasons</th></tr>" + "".join(rows) + "</table>"
            )
        else:
            parts.append("<p>No gaps: every point has a good capture at every heading.</p>")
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
        "td,th{border:1px solid #bbb;padding:3px 8px}img{max-width:100%}"
    )
    text = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(project)} report</title>"
        f"<style>{style}</style></head><body>{''.join(parts)}</body></html>"
    )
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
