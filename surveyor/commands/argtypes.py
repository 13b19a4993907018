"""Argument types that refuse implausible numbers at the command line (one line, exit 2).

``type=float`` alone accepts ``nan``, ``inf`` and ``-1`` where only a positive, finite value makes
sense, and ``type=int`` accepts ``2**70``, which then fails deep inside OpenCV.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def bounded_int(low: int, high: int) -> Callable[[str], int]:
    """An argparse ``type`` for a whole number within ``low…high``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is outside {low}…{high}")
        return value

    return parse


def bounded_float(low: float, high: float, *, low_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type`` for a finite number within ``low…high`` (``low`` excluded if ``low_open``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        too_low = value <= low if low_open else value < low
        if not math.isfinite(value) or too_low or value > high:
            bound = f"more than {low:g}" if low_open else f"at least {low:g}"
            raise argparse.ArgumentTypeError(f"{text} must be finite, {bound} and at most {high:g}")
        return value

    return parse


def scheduler_address(text: str) -> str:
    """An argparse ``type`` for a Dask scheduler address, e.g. ``tcp://10.0.0.5:8786``."""
    from surveyor.workflows.distributed import SCHEDULER_SCHEMES

    address = text.strip()
    if not address.startswith(SCHEDULER_SCHEMES) or not address.split("://", 1)[1]:
        raise argparse.ArgumentTypeError(f"{text!r} is not a scheduler address like tcp://HOST:8786")
    return address
