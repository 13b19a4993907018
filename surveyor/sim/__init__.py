"""The virtual building: scene, ray-casting renderer and virtual sensors (no Qt).

Typical use::

    from surveyor.sim import VirtualBuilding, capture_references, make_queries, BENCHMARK_NOISE
    building = VirtualBuilding(seed=0)
    refs = capture_references(building, building.dense_block(), rng=np.random.default_rng(0))
    queries = make_queries(building, [(34.2, 0.3)], np.random.default_rng(1))

See ``docs/sim.md``.
"""

from surveyor.sim.building import TEST_POINTS, VirtualBuilding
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

__all__ = [
    "BENCHMARK_NOISE",
    "TEST_POINTS",
    "VirtualBuilding",
    "VirtualCapture",
    "VirtualQuery",
    "WorldNoise",
    "capture_references",
    "make_phone",
    "make_queries",
    "off_grid_points",
]
