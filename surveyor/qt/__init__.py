"""Qt glue shared by every Qt front end (the workstation and the calibration wizard).

Below ``surveyor.ui`` and ``calib_wizard.ui`` so that neither has to import the other; above the
pure core, which never imports Qt.
"""
