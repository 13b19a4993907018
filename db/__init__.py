"""The project file: one SQLite ``*.survey`` file per survey (schema, migrations, repository API).

The public API (everything the GUI, CLI, demo and benchmarks need; no SQL outside this package):

- :func:`create_survey`, :func:`open_survey` → :class:`Survey`
- :class:`NewCapture` + :meth:`Survey.add_capture` (one capture = one transaction)
- :meth:`Survey.add_calibration`, :meth:`Survey.add_camera`, :meth:`Survey.add_grid_point`, …
- :mod:`db.check` (consistency check), :mod:`db.colmap` / :mod:`db.csvio` (import/export),
  :mod:`db.merge`.
"""

from db.models import (
    CalibrationRecord,
    CameraRecord,
    Capture,
    GridPointRecord,
    NewCapture,
    ResultRow,
    SensorSample,
)
from db.repository import Survey, create_survey, open_survey
from db.schema import APPLICATION_ID, SCHEMA_VERSION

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
