"""Compatibility facade: the names callers imported from ``db.repository`` before the split.

New code imports :class:`db.Survey`, :func:`db.open_survey`, … from :mod:`db`, or the helpers from
their modules (:mod:`db.core`, :mod:`db.opening`).
"""

from db.core import probe_image, sha256_hex, utc_now, validate_pose
from db.opening import (
    BUSY_TIMEOUT_MS,
    _connect,
    create_survey,
    damage_as_user_error,
    new_survey_in_place,
    open_survey,
    writing_survey,
)
from db.survey import Survey

__all__ = [
    "BUSY_TIMEOUT_MS",
    "Survey",
    "_connect",
    "create_survey",
    "damage_as_user_error",
    "new_survey_in_place",
    "open_survey",
    "probe_image",
    "sha256_hex",
    "utc_now",
    "validate_pose",
    "writing_survey",
]
