"""The code base's one angle wrap, in plain Python: kernels compile this very function (``estimators._vecquat``),
Python code (the daemon's MAVLink messages, tools) calls it directly without numba's dispatch. ``wrap_array`` is
the same rule elementwise over numpy arrays and for any half period (180 for degrees), for the evaluation code."""
from __future__ import annotations

import math

__all__ = ["wrap_pi", "wrap_array"]

_TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """The angle ``a`` (rad) wrapped to [−π, π)."""
    x = a + math.pi
    if 0.0 <= x < _TWO_PI:
        return x - math.pi  # the same as below (x % 2π is x exactly here), without the modulo's call
    return x % _TWO_PI - math.pi


def wrap_array(a, half_period: float = math.pi):
    """``a`` wrapped elementwise to [−half_period, half_period): ``wrap_pi``'s rule over a numpy array (or a
    scalar), e.g. ``wrap_array(err_deg, 180.0)`` for angles in degrees."""
    return (a + half_period) % (2.0 * half_period) - half_period
