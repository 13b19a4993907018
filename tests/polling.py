"""Waiting for background device threads in tests, without fixed sleeps."""

from __future__ import annotations

import time
from collections.abc import Callable


def poll(condition: Callable[[], object], timeout_s: float = 3.0) -> bool:
    """Whether ``condition()`` becomes true within ``timeout_s`` seconds (checked every 5 ms)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return bool(condition())
