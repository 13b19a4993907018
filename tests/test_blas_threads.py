"""The entry point keeps NumPy's BLAS on one thread unless the user chose otherwise (see
``surveyor/__init__.py``: spinning OpenBLAS threads doubled a query's CPU time)."""

import os
import subprocess
import sys

PROBE = "import surveyor.cli, os; print(os.environ.get('OPENBLAS_NUM_THREADS'))"


def _probe(**env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**clean, **env}, capture_output=True,
                         text=True, check=True, timeout=60)
    return out.stdout.strip()


def test_one_blas_thread_by_default_and_the_users_choice_wins():
    assert _probe() == "1"
    assert _probe(OPENBLAS_NUM_THREADS="4") == "4"
