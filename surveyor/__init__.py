"""Surveyor: build and check visual indoor-positioning reference databases.

Pure core: :mod:`surveyor.geometry`, :mod:`surveyor.survey`, :mod:`surveyor.sim`,
:mod:`surveyor.devices`, the top-level :mod:`db` package and the calibration core in
:mod:`calib_wizard`. Qt lives in :mod:`surveyor.ui` and the wizard pages only.
"""

__version__ = "0.1.0"
