"""The project file: one SQLite ``*.survey`` file per survey (schema, migrations, repository API).

The public API (everything the GUI, CLI, demo and benchmarks need; no SQL outside this package):

- :func:`create_survey`, :func:`open_survey` → :class:`Survey`
- :class:`NewCapture` + :meth:`Survey.add_capture` (one capture = one transaction)
- :meth:`Survey.add_calibration`, :meth:`Survey.add_camera`, :meth:`Survey.add_grid_point`, …
- :mod:`db.check` (integrity + consistency), :mod:`db.colmap` / :mod:`db.csvio` (import/export),
  :mod:`db.intrinsics` (calibration JSON / OpenCV / ROS YAML), :mod:`db.merge` (several teams),
  :mod:`db.localization` (cached reference features and retrieval index for the solver),
  :mod:`db.virtual` (virtual-building captures, for the demo, tests and benchmarks).

See ``docs/project-file.md`` for the tables, the command line and the measured numbers.
"""

from db.models import (
    CalibrationRecord,
    CameraRecord,
    Capture,
    GridPointRecord,
    NewCapture,
    ResultRow,
)
from db.opening import create_survey, open_survey
from db.schema import APPLICATION_ID, SCHEMA_VERSION
from db.survey import Survey
from surveyor.devices.base import SensorSample

__all__ = [
    "APPLICATION_ID",
    "SCHEMA_VERSION",
    "CalibrationRecord",
    "CameraRecord",
    "Capture",
    "GridPointRecord",
    "NewCapture",
    "ResultRow",
    "SensorSample",
    "Survey",
    "create_survey",
    "open_survey",
]
