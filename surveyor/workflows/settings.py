"""The survey's stored solver settings, applied in one place.

Every workflow that runs the solver gets its :class:`LocalizerParams` from
:func:`solver_params`: the solver's defaults, then the survey's ``"localizer"`` setting (what
``surveyor demo`` stores, or a team's choice), then what the user gave for this run. The CLI,
the GUI tabs, the demo and the benchmarks all call it, so the same file gives the same numbers
everywhere. The implementation lives with the stored data (:func:`db.localization.survey_params`)
so that ``db check`` validates the setting with exactly the same rules.
"""

from __future__ import annotations

from db.localization import SETTABLE, params_json, stored_settings
from db.localization import survey_params as solver_params

__all__ = ["SETTABLE", "params_json", "solver_params", "stored_settings"]
