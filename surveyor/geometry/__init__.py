"""Pure geometry: attitude, camera models, features, relative pose, line solver, methods.

Conventions (tested in ``tests/``):

* Units: metres and radians inside the code; degrees only at the user interface and in files.
* World frame W: right-handed, Z up, X and Y on the floor plan.
* Camera frame C: OpenCV (x right, y down, z along the optical axis).
* Stored attitude ``R_wc`` takes camera coordinates to world coordinates:
  ``x_w = R_wc @ x_c + C_w`` with ``C_w`` the camera centre. COLMAP: ``R_cw = R_wc.T``,
  ``t = -R_cw @ C_w``.
"""
