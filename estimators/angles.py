"""The code base's one angle wrap, in plain Python: kernels compile this very function (``estimators._vecquat``),
Python code (the daemon's MAVLink messages, tools) calls it directly without numba's dispatch."""
from __future__ import annotations

import math

__all__ = ["wrap_pi"]

_TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """The angle ``a`` (rad) wrapped to [−π, π)."""
    x = a + math.pi
    if 0.0 <= x < _TWO_PI:
        return x - math.pi  # the same as below (x % 2π is x exactly here), without the modulo's call
    return x % _TWO_PI - math.pi
