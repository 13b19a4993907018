"""Checkerboard camera calibration: pure core (detect, calibrate, quality) and QWizard pages."""
