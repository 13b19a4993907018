"""The sim-to-survey adapter: store captures of the virtual building in a survey file.

Used by ``surveyor demo`` (``OUT/demo.survey``), the GUI's demo project, the tests and the
benchmarks, so all of them write virtual surveys the way the GUI writes real ones: the plan's
grid points (with their plan kinds, which :class:`~surveyor.survey.plan.GridPlan` accepts), then
one :meth:`Survey.add_capture` per capture, in one transaction.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from db import NewCapture, SensorSample, Survey
from surveyor.fileio import encode_jpeg
from surveyor.sim.world import VirtualCapture, VirtualQuery
from surveyor.survey.plan import GridPoint


def _samples(capture: VirtualCapture | VirtualQuery) -> list[SensorSample]:
    # The phone's raw window around the shot; sample times are relative (10 ms apart).
    samples = [SensorSample(sensor, j * 0.01, float(row[0]), float(row[1]), float(row[2]), source="virtual:")
               for sensor, rows in (("accelerometer", capture.acc), ("magnetometer", capture.mag))
               for j, row in enumerate(np.atleast_2d(rows))]
    if capture.pressure_hpa is not None and capture.pressure_t is not None:
        # The barometer window (hPa) on the survey's clock: the floor table needs absolute times.
        samples += [SensorSample("pressure", float(t), float(p), source="virtual:")
                    for t, p in zip(capture.pressure_t, capture.pressure_hpa, strict=True)]
    return samples


def add_virtual_captures(survey: Survey, captures: Sequence[VirtualCapture | VirtualQuery], *,
                         points: Sequence[GridPoint] = (), camera_name: str = "virtual",
                         features: Mapping[str, Sequence] | None = None, jpeg_quality: int = 95,
                         floor_id: int | None = None) -> list[int]:
    """Add virtual references and/or queries in one transaction; returns their capture ids.

    ``points`` (the surveyed plan) are stored first where missing, with their kind. A
    :class:`VirtualCapture` becomes a reference with its device labels (``label_C_w``,
    ``label_R_wc``), rangefinder readings, phone samples, grid point and heading; a capture at a
    point neither stored nor in ``points`` creates it at the tripod's true position, as a
    ``manual`` point (placed by hand). A :class:`VirtualQuery` becomes a query capture with
    its ground truth as position (what ``surveyor evaluate --stored-queries`` compares against) and
    its own phone attitude as ``R_wc``. Names are ``<point>_h<heading>.jpg``.
    ``features`` optionally maps detector → one ``Features`` per capture, cached with it.
    ``floor_id``: the floor the points and captures are on (default the first floor).
    """
    with survey.transaction():
        camera_id = next((c.id for c in survey.cameras() if c.name == camera_name), None)
        if camera_id is None:
            camera_id = survey.add_camera(captures[0].camera, name=camera_name, device_url="virtual:")
        labels = {p.label for p in survey.grid_points(floor_id or survey.default_floor_id())}
        for point in points:
            if point.label not in labels:
                survey.add_grid_point(point.label, point.x, point.y, point.z, kind=point.kind,
                                      floor_id=floor_id)
                labels.add(point.label)
        ids = []
        for i, capture in enumerate(captures):
            cached = {d: f[i].to_bytes() for d, f in (features or {}).items()}
            common: dict[str, Any] = {
                      "name": f"{capture.label}_h{capture.heading}.jpg", "camera_id": camera_id,
                      "image": encode_jpeg(capture.image, jpeg_quality), "sensor_samples": _samples(capture),
                      "source": "virtual:", "features": cached, "floor_id": floor_id}
            if isinstance(capture, VirtualCapture):
                if capture.label not in labels:
                    survey.add_grid_point(capture.label, *capture.true_C_w, kind="manual", floor_id=floor_id)
                    labels.add(capture.label)
                new = NewCapture(**common, position=capture.label_C_w, rotation_wc=capture.label_R_wc,
                                 role="reference", point_label=capture.label, heading=capture.heading,
                                 rangefinder=dict(capture.rangefinder_m))
            else:
                new = NewCapture(**common, position=capture.true_C_w, rotation_wc=capture.phone_R_wc,
                                 role="query")
            ids.append(survey.add_capture(new))
    return ids
