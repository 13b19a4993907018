"""Keeping freed image buffers in the process, so each query does not page them in again.

SIFT builds a pyramid of float images per query (about 100 MB for a 1600 px image). glibc's
malloc hands buffers over 128 KB (at most 32 MB, adjusted as they are freed) straight back to
the kernel and trims the heap top beyond twice that, so, depending on what the process allocated
before, a query may fault its pyramid's pages in again: in a fresh process SIFT on a
tum_fr3_teddy query image took 109–112 ms CPU, 57–75 ms with the buffers kept (docs/solver.md,
Speed). :func:`keep_freed_memory` is called once at start-up by the command line and so the GUI
(and by the benchmarks, which measure what they run).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

# mallopt parameters (glibc malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: Buffers up to this size come from the heap (glibc's largest mmap threshold on 64 bit).
MMAP_THRESHOLD = 32 << 20
#: Freed memory at the heap top kept for reuse before it is given back.
TRIM_THRESHOLD = 256 << 20


def keep_freed_memory() -> bool:
    """Ask glibc's malloc to keep freed buffers up to :data:`TRIM_THRESHOLD` for reuse.

    Returns ``False`` (and changes nothing) where there is no glibc ``mallopt`` (Windows, macOS,
    musl) or it refuses the values.
    """
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt if name else None
    except (OSError, AttributeError):
        return False
    if mallopt is None:
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    # Both or the default stays: a fixed mmap threshold alone makes every buffer over 128 KB an
    # mmap again, a trim threshold alone stops the threshold's own adjustment.
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
