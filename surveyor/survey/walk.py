"""The walking order of a survey: which (grid point, heading) to shoot next.

The order is built once from a :class:`~surveyor.survey.plan.GridPlan`:

- points are grouped into blocks by ``kind`` (in the order each kind first appears in the plan);
- inside a block the walk is a serpentine (boustrophedon): rows run along the block's longer
  side, every other row is walked backwards, so the surveyor never walks back across the block;
- the next block starts from whichever of its ends is nearer to where the previous one ended;
- at each point all 8 headings are shot (1…8, a full turn on the spot) before moving on.

:meth:`WalkOrder.next_target` skips what is done, starting from the current target so a
jump (:meth:`WalkOrder.jump_to`) continues from there rather than from the start.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from surveyor.errors import UserInputError
from surveyor.survey.plan import HEADINGS, GridPlan, GridPoint


@dataclass(frozen=True, order=True)
class Target:
    """One shot to take: a grid point label and a heading 1…8."""

    label: str
    heading: int

    def __post_init__(self) -> None:
        if self.heading not in HEADINGS:
            raise UserInputError(f"heading must be 1…8, got {self.heading}")


def _nearest_neighbour_distances(xy: np.ndarray, chunk: int = 512) -> np.ndarray:
    """Distance from each of the (N, 2) points to its nearest other point, in row chunks (memory)."""
    out = np.empty(len(xy))
    for start in range(0, len(xy), chunk):
        block = xy[start:start + chunk]
        d = np.hypot(block[:, None, 0] - xy[None, :, 0], block[:, None, 1] - xy[None, :, 1])
        d[np.arange(len(block)), np.arange(start, start + len(block))] = np.inf
        out[start:start + len(block)] = d.min(axis=1)
    return out


def serpentine(points: Sequence[GridPoint], row_tolerance_m: float | None = None) -> list[GridPoint]:
    """``points`` in serpentine order.

    Rows run along the longer side of the points' bounding box; points whose across-row
    coordinate differs by less than ``row_tolerance_m`` share a row (default: a third of the
    median nearest-neighbour distance, i.e. of the grid spacing, so slightly misplaced points
    still group).
    """
    if len(points) < 2:
        return list(points)
    xy = np.array([[p.x, p.y] for p in points])
    extent = xy.max(axis=0) - xy.min(axis=0)
    along = 0 if extent[0] >= extent[1] else 1
    across = 1 - along
    if row_tolerance_m is None:
        row_tolerance_m = float(np.median(_nearest_neighbour_distances(xy))) / 3
    order = np.argsort(xy[:, across], kind="stable")
    rows: list[list[int]] = []
    for i in order:
        if rows and xy[i, across] - xy[rows[-1][0], across] <= row_tolerance_m:
            rows[-1].append(int(i))
        else:
            rows.append([int(i)])
    walked: list[GridPoint] = []
    for r, row in enumerate(rows):
        row.sort(key=lambda i: xy[i, along], reverse=bool(r % 2))
        walked.extend(points[i] for i in row)
    return walked


def walk_points(plan: GridPlan | Iterable[GridPoint]) -> list[GridPoint]:
    """The plan's points in walking order (blocks by kind, serpentine inside, nearest end next)."""
    points = list(plan)
    blocks: dict[str, list[GridPoint]] = {}
    for p in points:
        blocks.setdefault(p.kind, []).append(p)
    walked: list[GridPoint] = []
    for block in blocks.values():
        route = serpentine(block)
        if walked:
            here = walked[-1]
            start, end = route[0], route[-1]
            if math.hypot(end.x - here.x, end.y - here.y) < math.hypot(start.x - here.x, start.y - here.y):
                route.reverse()
        walked.extend(route)
    return walked


class WalkOrder:
    """The ordered list of targets of a plan, and the current position in it.

    Parameters
    ----------
    plan:
        The grid plan (or its points); labels must be unique.
    headings:
        Headings to shoot at each point, in the order shot (default 1…8).
    """

    def __init__(self, plan: GridPlan | Iterable[GridPoint], headings: Sequence[int] = HEADINGS) -> None:
        self.points = walk_points(plan)
        labels = [p.label for p in self.points]
        if len(set(labels)) != len(labels):
            raise UserInputError("walk order needs unique grid point labels")
        if not headings or len(set(headings)) != len(headings) or any(h not in HEADINGS for h in headings):
            raise UserInputError(f"headings must be distinct values in 1…8, got {list(headings)}")
        self.headings = tuple(headings)
        self.targets: tuple[Target, ...] = tuple(
            Target(p.label, h) for p in self.points for h in self.headings)
        self._index = {t: i for i, t in enumerate(self.targets)}
        self.current: Target | None = self.targets[0] if self.targets else None

    def __len__(self) -> int:
        return len(self.targets)

    def position(self, target: Target) -> int:
        """Index of ``target`` in the order; :class:`UserInputError` if it is not planned."""
        try:
            return self._index[target]
        except KeyError:
            raise UserInputError(f"{target.label!r} heading {target.heading} is not in the plan") from None

    def next_target(self, done: Collection[Target], after: Target | None = None,
                    include_after: bool = True) -> Target | None:
        """The first target not in ``done``, searching forward from ``after`` and wrapping around.

        ``after`` defaults to the current target; with ``include_after`` the search starts at it,
        otherwise just past it. Returns ``None`` when everything is done. Sets :attr:`current`.
        """
        if not self.targets:
            self.current = None
            return None
        start_from = after if after is not None else self.current
        start = 0 if start_from is None else self.position(start_from) + (0 if include_after else 1)
        n = len(self.targets)
        for k in range(n):
            target = self.targets[(start + k) % n]
            if target not in done:
                self.current = target
                return target
        self.current = None
        return None

    def advance(self, done: Collection[Target]) -> Target | None:
        """After shooting the current target: the next one not done (past the current)."""
        return self.next_target(done, include_after=False) if self.current else self.next_target(done)

    def jump_to(self, label: str, heading: int | None = None,
                done: Collection[Target] = ()) -> Target:
        """Make ``label`` (at ``heading``, or its first heading not done, else its first) current."""
        if heading is not None:
            target = Target(label, heading)
            self.position(target)
        else:
            candidates = [Target(label, h) for h in self.headings]
            self.position(candidates[0])
            target = next((t for t in candidates if t not in done), candidates[0])
        self.current = target
        return target

    def remaining(self, done: Collection[Target]) -> list[Target]:
        """Targets not done, in walking order."""
        return [t for t in self.targets if t not in done]

    def point(self, label: str) -> GridPoint:
        for p in self.points:
            if p.label == label:
                return p
        raise UserInputError(f"no grid point called {label!r}")
