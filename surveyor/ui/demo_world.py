"""The demo set-up: the virtual building, its camera and operator, and a demo project.

``surveyor gui --demo`` and the GUI tests use this so a newcomer can run a whole survey with
no hardware: every device is ``virtual:`` and shares one virtual operator pose in one building.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from surveyor.geometry.camera import CameraModel, paper_camera
from surveyor.survey.plan import FloorPlan

#: Pixels per metre of the generated plan image of the virtual building.
PLAN_PX_PER_M = 25.0


@dataclass
class VirtualWorld:
    """The shared pieces the virtual devices are opened with."""

    building: object
    operator: object
    camera: CameraModel
    rng: np.random.Generator


def virtual_building(seed: int = 0):
    """The virtual building of ``seed`` (the devices' cached instance: its textures take seconds)."""
    from surveyor.devices.virtual import default_building

    return default_building(seed)


def virtual_floor_references():
    """The virtual building's reference planes (walls of the hall and the corridor's end, the floor)."""
    from surveyor.sim.building import CORRIDOR, HALL
    from surveyor.survey.position import FloorReferences, ReferencePlane

    return FloorReferences(
        [
            ReferencePlane("corridor end wall", "x", CORRIDOR[0]),
            ReferencePlane("hall east wall", "x", HALL[1]),
            ReferencePlane("hall south wall", "y", HALL[2]),
            ReferencePlane("hall north wall", "y", HALL[3]),
            ReferencePlane("floor", "z", 0.0),
        ]
    )


def make_virtual_world(options: dict) -> VirtualWorld:
    """Building, camera (``options["camera_size"]`` to render smaller) and the operator pose."""
    seed = int(options.get("seed", 0))
    building = virtual_building(seed)
    camera = paper_camera()
    if "camera_size" in options:
        camera = camera.scaled(*options["camera_size"])
    from surveyor.devices.virtual import VirtualOperatorPose

    operator = VirtualOperatorPose()
    return VirtualWorld(building, operator, camera, np.random.default_rng(seed))


def plan_image(
    building, px_per_m: float = PLAN_PX_PER_M, margin_m: float = 1.0
) -> tuple[np.ndarray, FloorPlan]:
    """A drawn floor plan of ``building`` (BGR image) and the :class:`FloorPlan` that places it.

    This stands in for the scanned architect's plan a real site would load.
    """
    segments = np.asarray(building.wall_segments(), dtype=np.float64).reshape(-1, 2, 2)
    lo = segments.reshape(-1, 2).min(axis=0) - margin_m
    hi = segments.reshape(-1, 2).max(axis=0) + margin_m
    width = int(np.ceil((hi[0] - lo[0]) * px_per_m))
    height = int(np.ceil((hi[1] - lo[1]) * px_per_m))
    # World origin at pixel (-lo.x, hi.y) scaled: x right, y up on the image.
    plan = FloorPlan((width, height), px_per_m, (float(-lo[0] * px_per_m), float(hi[1] * px_per_m)))
    image = np.full((height, width, 3), 250, np.uint8)
    for a, b in segments:
        pa, pb = plan.world_to_pixel(a), plan.world_to_pixel(b)
        cv2.line(
            image,
            tuple(round(v) for v in pa),
            tuple(round(v) for v in pb),
            (40, 40, 40),
            3,
            cv2.LINE_AA,
        )
    return image, plan


def populate_demo_project(store) -> None:
    """Lay the paper's 24-point block (a…x, 0.6 m) of the virtual hall into a new project."""
    from surveyor.sim.building import VirtualBuilding

    store.add_grid_points(VirtualBuilding.dense_block())
