"""Running one query's independent fits on several cores, with the results of a serial run.

A query's shortlist verification, pair poses and reference-pair structures are independent fits
whose time is spent in OpenCV and BLAS, which release the GIL, so threads run them in parallel.
Each fit seeds OpenCV's random generator itself, and OpenCV keeps one generator per thread, so
results do not depend on the thread a fit runs on nor on the number of threads.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import cv2

T = TypeVar("T")
R = TypeVar("R")

#: ``map_in_order(fn, items)`` → ``[fn(item) for item in items]``, possibly on several threads.
OrderedMap = Callable[[Callable[[T], R], Sequence[T]], list[R]]


def serial_map(fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
    """:data:`OrderedMap` on the calling thread."""
    return [fn(item) for item in items]


def thread_count(threads: int) -> int:
    """Threads for ``threads`` (0: OpenCV's own count, so ``cv2.setNumThreads(1)`` in a cluster
    worker or a benchmark also keeps these fits on one thread)."""
    return max(1, int(threads) if threads > 0 else cv2.getNumThreads())


@functools.lru_cache(maxsize=8)
def _pool(threads: int) -> ThreadPoolExecutor:
    # One pool per thread count for the process: localizers come and go (one per evaluation,
    # per test), their pools must not pile up idle threads.
    return ThreadPoolExecutor(threads, thread_name_prefix=f"surveyor-fits-{threads}")


def ordered_map(threads: int) -> OrderedMap:
    """An :data:`OrderedMap` over ``threads`` threads (:func:`thread_count`); serial for one.

    Tasks must not submit to the same map (a full pool would wait on itself).
    """
    n = thread_count(threads)
    if n == 1:
        return serial_map

    def run(fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
        if len(items) <= 1:
            return [fn(item) for item in items]
        return list(_pool(n).map(fn, items))

    return run
