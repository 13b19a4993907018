"""Survey acceptance: the operator's targets, the pass/fail rules and the per-point gaps.

Shared by the Coverage tab, its settings and the HTML report (:mod:`surveyor.workflows.report`),
light enough for the CLI's argument defaults: numpy and the coverage model (which pulls in
OpenCV) are imported where used, not at ``surveyor --help``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from surveyor.errors import UserInputError

if TYPE_CHECKING:
    import numpy as np

    from surveyor.survey.coverage import CoverageReport

#: The acceptance targets' defaults (the GUI's settings and ``surveyor report`` share them).
DEFAULT_TARGET_GOOD = 0.95
DEFAULT_TARGET_P90_M = 0.3


@dataclass(frozen=True)
class Targets:
    """Survey acceptance: the fraction of targets (point × heading) with a good capture it needs,
    and the largest leave-one-out 90th-percentile 3D error (metres)."""

    good_fraction: float = DEFAULT_TARGET_GOOD
    p90_m: float = DEFAULT_TARGET_P90_M

    def __post_init__(self) -> None:
        if not 0.0 < self.good_fraction <= 1.0:
            raise UserInputError(
                f"the coverage target must be in (0, 100] %, got {100 * self.good_fraction:g} %"
            )
        if not (math.isfinite(self.p90_m) and self.p90_m > 0):
            raise UserInputError(f"the leave-one-out target must be a positive length, got {self.p90_m} m")

    def coverage_passes(self, coverage: CoverageReport) -> bool:
        return coverage.complete >= self.good_fraction - 1e-9

    def p90_passes(self, p90_m: float) -> bool:
        """A check where too many references failed (p90 infinite or NaN) does not pass."""
        return math.isfinite(p90_m) and p90_m <= self.p90_m


def p90_with_failures(errors_3d: np.ndarray) -> float:
    """The 90th percentile of 3D errors, a failure (non-finite) counting as infinitely wrong;
    NaN for no errors."""
    import numpy as np

    errors = np.asarray(errors_3d, float)
    if not len(errors):
        return math.nan
    return float(np.percentile(np.where(np.isfinite(errors), errors, np.inf), 90, method="higher"))


@dataclass(frozen=True)
class PointGaps:
    """One grid point's coverage: how many headings are good, which are missing, which poor (why)."""

    label: str
    good: int
    missing: tuple[int, ...]
    poor: tuple[tuple[int, tuple[str, ...]], ...]

    @property
    def done(self) -> bool:
        return not self.missing and not self.poor

    def text(self) -> str:
        """``missing h1, h3 · poor h2 (blurred)``, or ``complete``."""
        parts = []
        if self.missing:
            parts.append("missing " + ", ".join(f"h{h}" for h in self.missing))
        if self.poor:
            poor = (f"h{h} ({', '.join(reasons) or 'no reason stored'})" for h, reasons in self.poor)
            parts.append("poor " + "; ".join(poor))
        return " · ".join(parts) or "complete"


def point_gaps(coverage: CoverageReport) -> list[PointGaps]:
    """Per grid point, in plan order: its good count and its missing and poor headings."""
    from surveyor.survey.coverage import CellState

    result = []
    for label in coverage.points:
        cells = [coverage.cell(label, h) for h in coverage.headings]
        result.append(PointGaps(
            label,
            good=sum(c.state == CellState.GOOD for c in cells),
            missing=tuple(c.target.heading for c in cells if c.state == CellState.MISSING),
            poor=tuple((c.target.heading, c.reasons) for c in cells if c.state == CellState.POOR),
        ))
    return result
