"""argparse types for the SITL commands' numbers: a finite value in a range, or a time window, refused with the
fix."""
from __future__ import annotations

import argparse
import math
from typing import Callable


def number(hint: str, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in [lo, hi] ((lo, hi] when ``lo_open``); anything else (NaN, text, out
    of range) is refused as ``'TEXT': hint``."""

    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            x = math.nan
        if not (math.isfinite(x) and (x > lo if lo_open else x >= lo) and x <= hi):
            raise argparse.ArgumentTypeError(f"{text!r}: {hint}")
        return x

    return parse


positive = number("give a positive number", 0.0, lo_open=True)
positive_s = number("give a positive number of seconds, e.g. 20", 0.0, lo_open=True)
nonnegative_s = number("give a number of seconds, 0 or more", 0.0)
fraction = number("give a number from 0 to 1", 0.0, 1.0)
probability = number("give a probability from 0 to 1, e.g. 0.01", 0.0, 1.0)


def time_window(text: str) -> tuple[float, float]:
    """argparse type: ``AT:SECONDS`` (``AT`` alone: one second), a start ≥ 0 s and a length > 0 s (the stall and
    vanish faults of ``emulate`` and ``sitl``)."""
    at_text, _, length_text = text.partition(":")
    try:
        at, length = float(at_text), float(length_text or 1.0)
    except ValueError:
        at = length = math.nan
    if not (math.isfinite(at) and at >= 0 and math.isfinite(length) and length > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: give AT:SECONDS, a start of 0 s or later and a length above "
                                         "0 s, e.g. 2.5:1.0")
    return at, length
