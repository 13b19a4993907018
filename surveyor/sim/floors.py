"""A virtual building of several stacked floors, each a scene-II floor, some of them identical.

World frame: one for the whole building (Z up, metres); floor ``i`` has its floor slab at
``z = level · floor_height_m`` and is the single-floor :class:`VirtualBuilding` shifted up by
that elevation (its ceiling 3 m above its floor, the slab between floors ``floor_height_m − 3``
thick, so a camera on one floor sees that floor only). Floors with the same ``texture_seed`` are
**the same floor**: same walls, posters, doors and magnetic field — the hard case of a tower
whose corridor repeats on every level, where no image can tell the floors apart.

:func:`survey_floors` walks the survey floor by floor on a clock (a capture every
``capture_interval_s``, ``floor_change_s`` on the stairs) and records the survey phone's
barometer per capture; :func:`floor_queries` takes queries on every floor later, with another
phone (its own compass and its own barometer offset). Both return the ordinary
:class:`~surveyor.sim.world.VirtualCapture` / :class:`~surveyor.sim.world.VirtualQuery` in world
coordinates, with ``floor``, ``pressure_t`` and ``pressure_hpa`` filled in.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from surveyor.geometry.camera import CameraModel
from surveyor.progress import Progress, report
from surveyor.sim.barometer import SURVEY_EPOCH_S, VirtualBarometer
from surveyor.sim.building import CEILING_M, HALL, VirtualBuilding
from surveyor.sim.world import (
    BENCHMARK_NOISE,
    VirtualCapture,
    VirtualQuery,
    WorldNoise,
    capture_references,
    make_phone,
    make_queries,
    off_grid_points,
)
from surveyor.survey.plan import HEADINGS, GridPoint

DEFAULT_FLOOR_HEIGHT_M = 3.8
"""Floor-to-floor height (slab to slab) of the virtual tower, metres."""


@dataclass(frozen=True)
class FloorSpec:
    """One storey: its name (``"L2"``), level (0 = ground) and the seed of its textures."""

    name: str
    level: int
    texture_seed: int


class MultiFloorBuilding:
    """Stacked scene-II floors; floors sharing a ``texture_seed`` share one :class:`VirtualBuilding`.

    Parameters
    ----------
    floors:
        The storeys, any order; levels must be distinct.
    floor_height_m:
        Slab-to-slab height (> the 3 m room height).
    wall_texel_m, floor_texel_m:
        Passed to every :class:`VirtualBuilding` (coarser builds faster, for tests).
    """

    def __init__(self, floors: Sequence[FloorSpec], floor_height_m: float = DEFAULT_FLOOR_HEIGHT_M,
                 **texels: float) -> None:
        if not floors:
            raise ValueError("a building needs at least one floor")
        if len({f.level for f in floors}) != len(floors) or len({f.name for f in floors}) != len(floors):
            raise ValueError("floor levels and names must be distinct")
        if not floor_height_m > CEILING_M:
            raise ValueError(f"floor height must exceed the {CEILING_M} m room height, got {floor_height_m}")
        self.floors = sorted(floors, key=lambda f: f.level)
        self.floor_height_m = float(floor_height_m)
        self._buildings: dict[int, VirtualBuilding] = {}
        for f in self.floors:
            if f.texture_seed not in self._buildings:
                self._buildings[f.texture_seed] = VirtualBuilding(f.texture_seed, **texels)

    def __len__(self) -> int:
        return len(self.floors)

    def building(self, index: int) -> VirtualBuilding:
        """The single-floor building (floor-local coordinates) of floor ``index``."""
        return self._buildings[self.floors[index].texture_seed]

    def elevation_m(self, index: int) -> float:
        """World height of floor ``index``'s floor slab (metres)."""
        return self.floors[index].level * self.floor_height_m

    def floor_of_z(self, z: float) -> int:
        """Index of the floor whose room contains world height ``z`` (nearest floor when in a slab)."""
        levels = np.array([f.level for f in self.floors], np.float64) * self.floor_height_m
        return int(np.argmin(np.abs(z - (levels + CEILING_M / 2))))

    def repeated_groups(self) -> list[list[int]]:
        """Indices of floors that look the same, one list per texture seed (singletons included)."""
        groups: dict[int, list[int]] = {}
        for i, f in enumerate(self.floors):
            groups.setdefault(f.texture_seed, []).append(i)
        return list(groups.values())

    def plan(self, index: int) -> list[GridPoint]:
        """Floor ``index``'s reference plan in world coordinates: the corridor grid ``C01…C08``
        (3.6 m) and a 3 × 3 hall grid ``H1…H9`` (2.4 m), labels prefixed ``"<floor name>-"``."""
        building = self.building(index)
        local = building.corridor_grid() + [
            GridPoint(f"H{3 * i + j + 1}", x, y, 1.5, "grid")
            for i, x in enumerate((HALL[0] + 3.6, HALL[0] + 6.0, HALL[0] + 8.4))
            for j, y in enumerate((-2.4, 0.0, 2.4))]
        return [self._to_world(p, index) for p in local]

    def _to_world(self, point: GridPoint, index: int) -> GridPoint:
        return dataclasses.replace(point, label=f"{self.floors[index].name}-{point.label}",
                                   z=point.z + self.elevation_m(index))

    def to_local(self, point: GridPoint, index: int) -> GridPoint:
        """A world grid point of floor ``index`` in that floor's own coordinates (label kept)."""
        return dataclasses.replace(point, z=point.z - self.elevation_m(index))


def repeated_tower(n_floors: int = 4, distinct: Sequence[int] = (0,),
                   floor_height_m: float = DEFAULT_FLOOR_HEIGHT_M, seed: int = 0,
                   **texels: float) -> MultiFloorBuilding:
    """``n_floors`` storeys ``L0…``: the levels in ``distinct`` have their own textures (a lobby),
    every other level is the same repeated floor."""
    specs = [FloorSpec(f"L{level}", level, seed + 1000 * (level + 1) if level in distinct else seed)
             for level in range(n_floors)]
    return MultiFloorBuilding(specs, floor_height_m, **texels)


def _shift(item, dz: float, floor: int, barometer: VirtualBarometer | None, t: float,
           rng: np.random.Generator):
    up = np.array([0.0, 0.0, dz])
    changes: dict = {"true_C_w": item.true_C_w + up, "floor": floor}
    if isinstance(item, VirtualCapture):
        changes["label_C_w"] = item.label_C_w + up
    if barometer is not None:
        changes["pressure_t"], changes["pressure_hpa"] = barometer.read(float(changes["true_C_w"][2]), t, rng)
    return dataclasses.replace(item, **changes)


def survey_floors(building: MultiFloorBuilding, rng: np.random.Generator, *,
                  barometer: VirtualBarometer | None, noise: WorldNoise = BENCHMARK_NOISE,
                  headings: Sequence[int] = HEADINGS, camera: CameraModel | None = None,
                  start_s: float = SURVEY_EPOCH_S, capture_interval_s: float = 30.0,
                  floor_change_s: float = 300.0, floors: Sequence[int] | None = None,
                  labels: Sequence[str] | None = None,
                  progress: Progress | None = None) -> list[VirtualCapture]:
    """The reference survey of every floor (its :meth:`~MultiFloorBuilding.plan`), in world coordinates.

    One survey phone (drawn from ``rng``) labels every capture; capture ``i`` of the walk is at
    ``start_s + i · capture_interval_s`` plus ``floor_change_s`` per floor already done, and its
    barometer window starts then. ``floors``: which floor indices, in walking order (default all,
    bottom up); ``labels``: only these points of each plan (``"C01"``, ``"H5"``; default all).
    Returns the captures in walking order.
    """
    order = list(range(len(building))) if floors is None else list(floors)
    phone = make_phone(building.building(order[0]), rng, noise)
    out: list[VirtualCapture] = []
    t = start_s
    for n, index in enumerate(order):
        local = [building.to_local(p, index) for p in building.plan(index)
                 if labels is None or p.label.split("-", 1)[1] in labels]
        sub = progress.sub(n / len(order), (n + 1) / len(order)) if progress else None
        # The phone's compass is in the field of this floor (floors with one seed share one field).
        phone.disturbance = make_phone(building.building(index), np.random.default_rng(0), noise).disturbance
        captures = capture_references(building.building(index), local, noise, rng, headings, camera, phone,
                                      sub)
        for capture in captures:
            out.append(_shift(capture, building.elevation_m(index), index, barometer, t, rng))
            t += capture_interval_s
        t += floor_change_s
    return out


def floor_queries(building: MultiFloorBuilding, per_floor: int, rng: np.random.Generator, *,
                  barometer: VirtualBarometer | None, start_s: float, noise: WorldNoise = BENCHMARK_NOISE,
                  headings_per_point: int = 2, camera: CameraModel | None = None,
                  interval_s: float = 20.0, progress: Progress | None = None) -> list[VirtualQuery]:
    """``per_floor`` off-grid places on every floor, ``headings_per_point`` random headings each.

    One query phone (another device than the survey's, drawn from ``rng``) with ``barometer``
    (its own offset); the walk visits the floors in a random order, a query every ``interval_s``
    from ``start_s``. Labels are ``"<floor>-Q01"`` …
    """
    out: list[VirtualQuery] = []
    t = start_s
    order = rng.permutation(len(building))
    phone = make_phone(building.building(int(order[0])), rng, noise)
    for n, index in enumerate(int(i) for i in order):
        local_building = building.building(index)
        phone.disturbance = make_phone(local_building, np.random.default_rng(0), noise).disturbance
        points = off_grid_points(local_building, per_floor, rng, prefix=f"{building.floors[index].name}-Q")
        sub = progress.sub(n / len(order), (n + 1) / len(order)) if progress else None
        for k, point in enumerate(points):
            chosen = sorted(int(h) for h in rng.choice(HEADINGS, headings_per_point, replace=False))
            for query in make_queries(local_building, [point], rng, noise, chosen, camera, phone):
                out.append(_shift(query, building.elevation_m(index), index, barometer, t, rng))
                t += interval_s
            report(sub, (k + 1) / len(points), f"queries on {building.floors[index].name}")
    return out
