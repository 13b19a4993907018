"""The calibration wizard's Qt part (the only place under calib_wizard that imports Qt).

- :class:`CalibrationWizard` ``(project=None, camera_source=None, parent=None)``: the QWizard.
- :class:`CalibrationResultsWidget`: the results view, also for a stored calibration
  (:func:`results_from_project`).
"""

from calib_wizard.ui.results import CalibrationResultsWidget, results_from_project
from calib_wizard.ui.wizard import CalibrationWizard

__all__ = ["CalibrationResultsWidget", "CalibrationWizard", "results_from_project"]
