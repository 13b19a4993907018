"""Accuracy evaluation of localization methods: errors, summaries, tables, CDF plots.

One family of functions serves ``surveyor demo``, the benchmarks, ``surveyor evaluate`` and the
GUI. Pure numpy/OpenCV (the plot is drawn with OpenCV, so no display or Qt is needed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from surveyor.errors import UserInputError


@dataclass(frozen=True)
class MethodSummary:
    """Error statistics of one method over ``n`` queries (metres, milliseconds).

    ``failures`` counts queries without a position; the error statistics are over the others.
    ``fallbacks`` counts positions the method did not produce itself (``method_used`` differs,
    e.g. ``tds`` falling back to the centroid).
    """

    n: int
    failures: int
    mean_3d: float
    median_3d: float
    p90_3d: float
    mean_2d: float
    median_2d: float
    p90_2d: float
    mean_ms: float
    fallbacks: int = 0

    def to_json(self) -> dict:
        def num(v):
            return None if not math.isfinite(v) else round(float(v), 6)

        return {
            "mean_3d": num(self.mean_3d),
            "median_3d": num(self.median_3d),
            "p90_3d": num(self.p90_3d),
            "mean_2d": num(self.mean_2d),
            "median_2d": num(self.median_2d),
            "p90_2d": num(self.p90_2d),
            "failures": int(self.failures),
            "fallbacks": int(self.fallbacks),
            "mean_ms": num(self.mean_ms),
            "n": int(self.n),
        }


def position_errors(estimates: np.ndarray, truths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3D and 2D (floor-plane) errors, ``(n,)`` each; NaN where an estimate is missing (NaN).

    Parameters
    ----------
    estimates, truths:
        ``(n, 3)`` positions in metres; a failed estimate is a row of NaN.
    """
    est = np.asarray(estimates, float).reshape(-1, 3)
    tru = np.asarray(truths, float).reshape(-1, 3)
    if est.shape != tru.shape:
        raise UserInputError(f"{len(est)} estimates for {len(tru)} ground-truth positions")
    diff = est - tru
    return np.linalg.norm(diff, axis=1), np.linalg.norm(diff[:, :2], axis=1)


def summarize(
    errors_3d: Sequence[float] | np.ndarray,
    errors_2d: Sequence[float] | np.ndarray,
    times_ms: Sequence[float] | np.ndarray = (),
) -> MethodSummary:
    """Summary of one method's errors (NaN entries are failures)."""
    e3 = np.asarray(errors_3d, float)
    e2 = np.asarray(errors_2d, float)
    ok = np.isfinite(e3)
    t = np.asarray(times_ms, float)

    def stat(fn, x):
        return float(fn(x)) if x.size else float("nan")

    return MethodSummary(
        n=int(e3.size),
        failures=int((~ok).sum()),
        mean_3d=stat(np.mean, e3[ok]),
        median_3d=stat(np.median, e3[ok]),
        p90_3d=stat(lambda x: np.percentile(x, 90), e3[ok]),
        mean_2d=stat(np.mean, e2[ok]),
        median_2d=stat(np.median, e2[ok]),
        p90_2d=stat(lambda x: np.percentile(x, 90), e2[ok]),
        mean_ms=stat(np.mean, t[np.isfinite(t)]) if t.size else float("nan"),
    )


@dataclass
class Evaluation:
    """Results of several methods on the same queries.

    Attributes
    ----------
    queries:
        Query names, ``(n,)``.
    truths:
        ``(n, 3)`` true positions.
    estimates:
        Method → ``(n, 3)`` estimates (NaN rows for failures).
    times_ms:
        Method → ``(n,)`` per-query total times.
    default_method:
        The method ``surveyor localize`` uses by default.
    fallbacks:
        Method → how many of its positions came from another method (``method_used``).
    """

    queries: list[str]
    truths: np.ndarray
    estimates: dict[str, np.ndarray]
    times_ms: dict[str, np.ndarray] = field(default_factory=dict)
    default_method: str = "fused"
    fallbacks: dict[str, int] = field(default_factory=dict)

    def errors(self, method: str) -> tuple[np.ndarray, np.ndarray]:
        return position_errors(self.estimates[method], self.truths)

    def summaries(self) -> dict[str, MethodSummary]:
        out = {}
        for m in self.estimates:
            e3, e2 = self.errors(m)
            out[m] = replace(summarize(e3, e2, self.times_ms.get(m, ())), fallbacks=self.fallbacks.get(m, 0))
        return out

    def to_json(self) -> dict:
        """The ``surveyor evaluate --json`` object (protocols/cli-json.md)."""

        def vec(v):
            return None if not np.isfinite(v).all() else [float(x) for x in v]

        return {
            "n": len(self.queries),
            "default_method": self.default_method,
            "methods": {m: s.to_json() for m, s in self.summaries().items()},
            "per_query": [
                {
                    "query": q,
                    "truth": vec(self.truths[i]),
                    "estimates": {m: vec(e[i]) for m, e in self.estimates.items()},
                }
                for i, q in enumerate(self.queries)
            ],
        }


# Answers that are a method's own design, not a fallback: the paper's ``tds`` *is* ``rlm`` until
# its switch fires (then ``centroid``, a fallback).
_OWN_ANSWERS = {"tds": ("rlm",)}


def is_fallback(method: str, method_used: str | None) -> bool:
    """Whether a position of ``method`` came from another method (``fused:pnp`` is ``fused``'s own,
    ``rlm`` is ``tds``'s own)."""
    if method_used is None:
        return False
    used = method_used.split(":")[0]
    return used != method and used not in _OWN_ANSWERS.get(method, ())


def collect(
    queries: Sequence[str],
    truths: Sequence[Sequence[float] | np.ndarray],
    results: Sequence[Mapping[str, Any]],
    default_method: str = "fused",
) -> Evaluation:
    """Build an :class:`Evaluation` from per-query ``{method: LocalizationResult}`` dicts.

    Each result needs ``position`` (``None`` for a failure), ``timings_ms["total"]`` and may have
    ``method_used`` (a fallback is counted when it differs from the method).
    """
    methods = list(dict.fromkeys(m for r in results for m in r))
    n = len(queries)
    est = {m: np.full((n, 3), np.nan) for m in methods}
    times = {m: np.full(n, np.nan) for m in methods}
    fallbacks = dict.fromkeys(methods, 0)
    for i, per_method in enumerate(results):
        for m, res in per_method.items():
            if res.position is not None:
                est[m][i] = res.position
                fallbacks[m] += is_fallback(m, getattr(res, "method_used", None))
            times[m][i] = res.timings_ms.get("total", np.nan)
    return Evaluation(list(queries), np.asarray(truths, float).reshape(-1, 3), est, times, default_method,
                      fallbacks)


def format_table(
    summaries: Mapping[str, MethodSummary], title: str = "", paper: Mapping[str, float] | None = None
) -> str:
    """A fixed-width text table of summaries (metres, ms), one row per method.

    ``paper`` optionally maps method → the paper's mean 3D error, shown in an extra column.
    """
    head = (
        f"{'method':<10} {'n':>5} {'fail':>5} {'mean3D':>8} {'med3D':>8} {'p90 3D':>8} "
        f"{'mean2D':>8} {'med2D':>8} {'p90 2D':>8} {'ms/q':>8} {'fallbk':>6}"
    )
    if paper:
        head += f" {'paper':>8}"
    lines = [title] if title else []
    lines += [head, "-" * len(head)]

    def f(v):
        return f"{v:8.3f}" if math.isfinite(v) else f"{'-':>8}"

    for m, s in summaries.items():
        ms = f"{s.mean_ms:8.1f}" if math.isfinite(s.mean_ms) else f"{'-':>8}"
        row = (
            f"{m:<10} {s.n:>5} {s.failures:>5} {f(s.mean_3d)} {f(s.median_3d)} {f(s.p90_3d)} "
            f"{f(s.mean_2d)} {f(s.median_2d)} {f(s.p90_2d)} {ms} {s.fallbacks:>6}"
        )
        if paper:
            row += f" {f(paper[m])}" if m in paper else f" {'-':>8}"
        lines.append(row)
    return "\n".join(lines)


_COLOURS = [
    (180, 119, 31),
    (14, 127, 255),
    (44, 160, 44),
    (40, 39, 214),
    (189, 103, 148),
    (75, 86, 140),
    (194, 119, 227),
    (127, 127, 127),
    (34, 189, 188),
    (207, 190, 23),
]


def _nice_step(span: float) -> float:
    raw = span / 5.0
    mag = 10 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)


def plot_cdf(
    errors: Mapping[str, Sequence[float] | np.ndarray],
    path: str | Path,
    title: str = "Positioning error CDF",
    xlabel: str = "error (m)",
    max_error: float | None = None,
    size: tuple[int, int] = (900, 600),
) -> Path:
    """Draw cumulative distribution curves of errors (metres) (:func:`draw_cdf`) and write them
    as an image (``.png``, or any type OpenCV writes); returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_plot(path, draw_cdf(errors, title, xlabel, max_error, size))


def save_plot(path: Path, image: np.ndarray) -> Path:
    """Write a drawn plot (BGR uint8) as the image type of ``path``'s extension."""
    try:
        ok = cv2.imwrite(str(path), image)
    except cv2.error:  # an extension OpenCV has no writer for
        ok = False
    if not ok:
        raise UserInputError(f"cannot write the plot to {path}")
    return path


def draw_cdf(
    errors: Mapping[str, Sequence[float] | np.ndarray],
    title: str = "Positioning error CDF",
    xlabel: str = "error (m)",
    max_error: float | None = None,
    size: tuple[int, int] = (900, 600),
) -> np.ndarray:
    """Cumulative distribution curves of errors (metres) as a BGR uint8 image.

    Parameters
    ----------
    errors:
        Method → errors; NaN (failures) count as never reached, so a curve ends below 1.
    max_error:
        Right end of the x axis; default the 95th percentile over all methods (at least 0.1 m).
    size:
        Image ``(width, height)`` in pixels.
    """
    width, height = size
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 80, 200, 50, 70
    pw, ph = width - left - right, height - top - bottom
    finite = np.concatenate([np.asarray(e, float)[np.isfinite(e)] for e in errors.values()] or [np.zeros(0)])
    if max_error is None:
        max_error = max(float(np.percentile(finite, 95)) if finite.size else 1.0, 0.1)
    step = _nice_step(max_error)
    max_error = math.ceil(max_error / step - 1e-9) * step
    font = cv2.FONT_HERSHEY_SIMPLEX

    def px(x, y):
        return int(left + pw * min(x / max_error, 1.0)), int(top + ph * (1.0 - y))

    for i in range(round(max_error / step) + 1):
        x = i * step
        u, _ = px(x, 0)
        cv2.line(img, (u, top), (u, top + ph), (225, 225, 225), 1)
        label = f"{x:g}"
        cv2.putText(
            img, label, (u - 6 * len(label) // 2 - 4, top + ph + 22), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA
        )
    for i in range(6):
        y = i / 5
        _, v = px(0, y)
        cv2.line(img, (left, v), (left + pw, v), (225, 225, 225), 1)
        cv2.putText(img, f"{y:.1f}", (left - 40, v + 5), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (left + pw, top + ph), (0, 0, 0), 1)
    cv2.putText(img, xlabel, (left + pw // 2 - 40, height - 20), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "fraction of queries", (10, top - 8), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (left + 120, 24), font, 0.7, (0, 0, 0), 2, cv2.LINE_AA)
    for k, (name, e) in enumerate(errors.items()):
        e = np.asarray(e, float)
        colour = _COLOURS[k % len(_COLOURS)]
        ok = np.sort(e[np.isfinite(e)])
        if e.size and ok.size:
            ys = np.arange(1, ok.size + 1) / e.size
            xs = np.r_[0.0, np.repeat(ok, 2)]
            yv = np.r_[0.0, 0.0, np.repeat(ys, 2)[:-1]]
            pts = np.array(
                [px(x, y) for x, y in zip(xs, yv, strict=True)] + [px(max_error, ys[-1])], np.int32
            )
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        ly = top + 20 + 24 * k
        cv2.line(img, (left + pw + 15, ly - 5), (left + pw + 45, ly - 5), colour, 3)
        cv2.putText(img, name, (left + pw + 52, ly), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img
