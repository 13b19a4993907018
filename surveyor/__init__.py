"""Surveyor: build and check visual indoor-positioning reference databases.

Pure core: :mod:`surveyor.geometry`, :mod:`surveyor.survey`, :mod:`surveyor.sim`,
:mod:`surveyor.devices`, the top-level :mod:`db` package and the calibration core in
:mod:`calib_wizard`. Qt lives in :mod:`surveyor.ui` and the wizard pages only.
"""

__version__ = "0.1.0"

import os as _os

# One BLAS thread unless the user says otherwise (set before NumPy loads, which the entry point's
# imports do next): the solver's matrix products are small, and OpenBLAS's extra threads spin —
# on a 2-core machine they doubled a query's CPU time (834 → 431 ms on tum_fr3_teddy, see
# docs/solver.md "Speed") without making it faster.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
