"""The localizability check as the Coverage tab shows it: fresh from the solver or stored in the file.

A :class:`CheckResult` holds what the tab draws and judges (per reference: its name, point, true
position and leave-one-out estimate) and round-trips through the project's ``runs`` table, so the
last check is on screen again after a restart.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from db.models import ResultRow
from surveyor.workflows.acceptance import p90_with_failures

#: The ``runs.kind`` of a stored localizability check.
CHECK_RUN_KIND = "localizability"


@dataclass(frozen=True)
class CheckResult:
    """One localizability check.

    Attributes
    ----------
    method:
        The solver method judged.
    names, points:
        Per reference: capture name and grid-point label.
    truths, estimates:
        ``(N, 3)`` metres; a reference that was not localized has a NaN estimate.
    params:
        The solver parameters used (JSON-able), stored with the run.
    created_at:
        When it was stored (empty while fresh).
    """

    method: str
    names: tuple[str, ...]
    points: tuple[str, ...]
    truths: np.ndarray
    estimates: np.ndarray
    params: Mapping = field(default_factory=dict)
    created_at: str = ""

    @classmethod
    def from_report(cls, report, params: Mapping | None = None) -> CheckResult:
        """From a :class:`~surveyor.survey.localizability.LocalizabilityReport` (its main method)."""
        truths = np.array([e.truth for e in report.entries], dtype=np.float64).reshape(-1, 3)
        vectors = np.asarray(report.error_vectors(), dtype=np.float64).reshape(-1, 3)
        return cls(
            report.method,
            tuple(e.name for e in report.entries),
            tuple(e.point or "" for e in report.entries),
            truths,
            truths + vectors,
            dict(params or {}),
        )

    @classmethod
    def from_run(cls, run: Mapping, rows: Sequence[Mapping]) -> CheckResult:
        """From a stored run (``Survey.runs``) and its result rows (``Survey.results``)."""

        def xyz(row: Mapping, prefix: str) -> list[float]:
            values = [row.get(f"{prefix}{axis}") for axis in "xyz"]
            return [math.nan if v is None else float(v) for v in values]

        return cls(
            str(run["summary"].get("method", run["params"].get("method", ""))),
            tuple(str(r["query"]) for r in rows),
            tuple(str(r["data"].get("point", "")) for r in rows),
            np.array([xyz(r, "truth_") for r in rows], dtype=np.float64).reshape(-1, 3),
            np.array([xyz(r, "") for r in rows], dtype=np.float64).reshape(-1, 3),
            dict(run["params"]),
            str(run.get("created_at", "")),
        )

    # -- numbers -------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.names)

    @property
    def localized(self) -> np.ndarray:
        return np.isfinite(self.estimates).all(axis=1)

    def errors(self) -> tuple[np.ndarray, np.ndarray]:
        """3D and 2D errors (metres, NaN where not localized)."""
        delta = self.estimates - self.truths
        return np.linalg.norm(delta, axis=1), np.linalg.norm(delta[:, :2], axis=1)

    def p90_3d_m(self) -> float:
        """The 90th percentile of the 3D error, a failure counting as infinitely wrong."""
        return p90_with_failures(self.errors()[0])

    def text(self) -> str:
        e3, _ = self.errors()
        ok = np.isfinite(e3)
        if not ok.any():
            return f"{self.method}: none of {self.n} references localized"
        mean, median = float(np.mean(e3[ok])), float(np.median(e3[ok]))
        p90 = self.p90_3d_m()
        p90_text = f"{p90:.3f} m" if math.isfinite(p90) else "∞ (over 10 % not localized)"
        return (
            f"{self.method}: mean {mean:.3f} m, median {median:.3f} m, 90 % {p90_text} (3D) "
            f"over {self.n} references, {int((~ok).sum())} not localized"
        )

    # -- storing -------------------------------------------------------------------------------
    def result_rows(self) -> list[ResultRow]:
        rows = []
        for name, point, truth, estimate in zip(
            self.names, self.points, self.truths, self.estimates, strict=True
        ):
            finite = bool(np.isfinite(estimate).all())
            rows.append(
                ResultRow(
                    query=name,
                    method=self.method,
                    estimate=estimate.tolist() if finite else None,
                    truth=truth.tolist(),
                    error=None if finite else "not localized",
                    data={"point": point},
                )
            )
        return rows

    def summary_dict(self) -> dict:
        p90 = self.p90_3d_m()
        return {"method": self.method, "n": self.n, "p90_3d_m": p90 if math.isfinite(p90) else None}
