"""argparse types for the SITL commands' numbers: a finite value in a range, refused with the fix."""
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
