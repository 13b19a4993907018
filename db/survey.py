"""The repository API over one ``*.survey`` file: the only place with SQL.

Usage::

    from db import create_survey, open_survey, NewCapture

    with create_survey("site.survey", site="HQ", floor="F2") as survey:
        cam = survey.add_camera(paper_camera(), name="pocket2")
        survey.add_grid_point("P01", 1.2, 3.6, 1.5, kind="corridor")
        survey.add_capture(NewCapture(name="P01_h1.jpg", image=jpeg, camera_id=cam,
                                      position=C_w, rotation_wc=R_wc, point_label="P01", heading=1))

Concurrency model: WAL journal, a busy timeout, every write inside :meth:`Survey.transaction`
(``BEGIN IMMEDIATE``, so a writer takes the write lock up front instead of failing on a read→write
upgrade) and kept short. One :class:`Survey` per thread: a background worker opens its own.

The methods live with their aggregate: :mod:`db.sites` (sites, floors, plans, images),
:mod:`db.cameras`, :mod:`db.calibrations`, :mod:`db.grid`, :mod:`db.captures`, :mod:`db.samples`,
:mod:`db.caches` (features), :mod:`db.runs`, :mod:`db.images` (image store, thumbnails),
:mod:`db.settings`; :mod:`db.core` holds the connection and transactions.
"""

from __future__ import annotations

from db.calibrations import CalibrationsMixin
from db.captures import CapturesMixin
from db.grid import GridMixin
from db.runs import RunsMixin
from db.settings import SettingsMixin


class Survey(CapturesMixin, CalibrationsMixin, GridMixin, RunsMixin, SettingsMixin):
    """An open survey file. Create with :func:`db.create_survey`, open with :func:`db.open_survey`."""
