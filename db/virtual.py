"""Store captures of the virtual building (:mod:`surveyor.survey.demo`) in a survey file.

Used by ``surveyor demo`` (``OUT/demo.survey``), the tests and the benchmarks, so all of them
write virtual surveys the same way the GUI writes real ones: through :meth:`Survey.add_capture`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from db.models import NewCapture, SensorSample
from db.repository import Survey
from surveyor.survey.session import encode_jpeg


def add_virtual_captures(survey: Survey, captures: Sequence, *, role: str = "reference",
                         camera_name: str = "virtual", features: dict[str, list] | None = None,
                         jpeg_quality: int = 95) -> list[int]:
    """Add :class:`surveyor.survey.demo.Capture` objects in one transaction; returns capture ids.

    References are stored with their device labels (``position``, ``R_wc``) and their grid point
    (created at the point's planned position, the capture's ``true_position``, if missing) and
    heading. Queries (``role="query"``) have no device position, so their ground truth is stored
    as the position and their phone attitude as ``R_wc`` (what ``evaluate`` compares against).
    ``features`` optionally maps detector → one ``Features`` per capture, cached with it.
    """
    with survey.transaction():
        camera_id = next((c.id for c in survey.cameras() if c.name == camera_name), None)
        if camera_id is None:
            camera_id = survey.add_camera(captures[0].camera, name=camera_name, device_url="virtual:")
        labels = {p.label for p in survey.grid_points(survey.default_floor_id())}
        ids = []
        for i, capture in enumerate(captures):
            reference = role == "reference"
            if reference and capture.point not in labels:
                survey.add_grid_point(capture.point, *capture.true_position, kind="virtual")
                labels.add(capture.point)
            readings = capture.readings or {}
            samples = [SensorSample(sensor, j * 0.01, *map(float, row), source="virtual:")
                       for sensor, key in (("accelerometer", "acc"), ("magnetometer", "mag"))
                       for j, row in enumerate(np.atleast_2d(readings.get(key, np.zeros((0, 3)))))]
            rangefinder = {"noise_m": np.asarray(readings["range_noise_m"]).tolist()} \
                if "range_noise_m" in readings else {}
            ids.append(survey.add_capture(NewCapture(
                name=f"{capture.name}.jpg", image=encode_jpeg(capture.image, jpeg_quality),
                camera_id=camera_id,
                position=capture.position if reference else capture.true_position,
                rotation_wc=capture.R_wc, role=role,
                point_label=capture.point if reference else None,
                heading=capture.heading if reference and capture.heading else None,
                rangefinder=rangefinder, sensor_samples=samples, source="virtual:",
                features={d: f[i].to_bytes() for d, f in (features or {}).items()})))
    return ids
