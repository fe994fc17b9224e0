"""State layouts declared once, by name: the slots of an estimator's flat float64 state array.

An estimator's state is one float64 array (``estimators.base``) so that the numba kernels address it with plain
index arithmetic. What each entry means is declared here once, as a :class:`Layout` of named :class:`Slot`\\ s
(name, size, one sentence with the unit, and whether ``diagnostics()`` reports it). The layout generates

- the offsets: ``LAYOUT.name`` is the index of the slot's first entry; a module assigns the ones its kernels
  read to module-level integers (numba compiles a module-level ``int`` as a constant, not a lookup);
- the size of the block (``LAYOUT.size``, ``LAYOUT.end``: the index after it, where the next block starts);
- the diagnostics: ``LAYOUT.diagnostics(state)`` turns every slot marked with a ``diag`` kind into a plain
  Python value under the slot's name (or its ``key``).

A coefficient block (``kind="coefficients"``) is declared the same way and filled by name with
``LAYOUT.pack(name=value, ...)``.

Layouts chain: ``Layout(..., start=HEADER.end)`` puts a block after the common header. Every slot says what it
is (``role``): state carried from sample to sample, a ``derived`` value (computed from the coefficients and the
interval, cached), or ``scratch`` written and read within one step; scratch that needs many entries is best
declared as a layout of its own after the state (``kind="scratch"``), so that a reader sees at once what is
state and what is not.

The common header every estimator starts with (``HEADER``, the ``S_*`` offsets) and the kernels' output row
(``OUT``, the ``O_*`` offsets) are declared at the end of this module.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import math

import numpy as np

from ._attitude import accmag_quat
from ._jit import kernel, uncounted_kernel
from ._vecquat import quat_to_euler

__all__ = ["Slot", "Layout", "HEADER", "OUT", "S_Q", "S_INIT", "S_BIAS", "S_RATES", "S_HEADER", "O_Q", "O_EUL",
           "O_RATES", "O_SIZE", "GYRO_MAX_RAD_S", "state_quat", "set_state_quat", "write_output", "write_output_row",
           "write_attitude_row", "euler_rows", "gyro_ok", "corrected_rates", "align"]

_DIAG_KINDS = (None, "bool", "float", "int", "floats")
_KINDS = ("state", "scratch", "coefficients", "output")
_ROLES = ("state", "derived", "scratch")


@dataclass(frozen=True)
class Slot:
    """One named entry (or run of ``size`` entries) of a state array.

    ``diag``: how ``diagnostics()`` reports it — ``"bool"`` (non-zero), ``"float"``, ``"int"`` or ``"floats"``
    (a tuple of ``size`` floats); None: not reported. ``key``: the diagnostics key if not the slot's name.
    ``role``: ``"state"`` (carried from sample to sample: what the estimator knows), ``"derived"`` (a value
    computed from the coefficients and the sample interval, cached: recomputable at any time) or ``"scratch"``
    (written and read within one step).
    """

    name: str
    size: int
    doc: str
    diag: str | None = None
    key: str | None = None
    role: str = "state"

    def __post_init__(self):
        if self.size < 1:
            raise ValueError(f"slot {self.name!r}: size must be at least 1, got {self.size}")
        if self.diag not in _DIAG_KINDS:
            raise ValueError(f"slot {self.name!r}: diag must be one of {_DIAG_KINDS}, got {self.diag!r}")
        if self.role not in _ROLES:
            raise ValueError(f"slot {self.name!r}: role must be one of {_ROLES}, got {self.role!r}")
        if self.diag in ("bool", "float", "int") and self.size != 1:
            raise ValueError(f"slot {self.name!r}: a {self.diag} diagnostic needs size 1 (use 'floats')")


class Layout:
    """Named slots packed one after another from ``start``; ``layout.<slot name>`` is the slot's offset."""

    def __init__(self, title: str, slots: Iterable[Slot], *, start: int = 0, kind: str = "state"):
        if kind not in _KINDS:
            raise ValueError(f"layout {title!r}: kind must be one of {_KINDS}, got {kind!r}")
        self.title = title
        self.kind = kind
        self.start = int(start)
        self.slots: tuple[Slot, ...] = tuple(slots)
        self._offsets: dict[str, int] = {}
        at = self.start
        for s in self.slots:
            if s.name in self._offsets or s.name in ("title", "kind", "start", "slots", "size", "end"):
                raise ValueError(f"layout {title!r}: slot name {s.name!r} is repeated or reserved")
            self._offsets[s.name] = at
            at += s.size
        self.end = at
        self.size = at - self.start

    def __getattr__(self, name: str) -> int:
        try:
            return self.__dict__["_offsets"][name]
        except KeyError:
            raise AttributeError(f"layout {self.__dict__.get('title')!r} has no slot {name!r}") from None

    def offset(self, name: str) -> int:
        return self._offsets[name]

    def slot(self, name: str) -> Slot:
        return next(s for s in self.slots if s.name == name)

    def view(self, state: np.ndarray, name: str) -> np.ndarray:
        """The entries of slot ``name`` in ``state`` (a view)."""
        at = self._offsets[name]
        return state[at:at + self.slot(name).size]

    def pack(self, **values) -> np.ndarray:
        """A coefficient (or state) block from values by slot name: every slot must be given, nothing else."""
        missing = [s.name for s in self.slots if s.name not in values]
        extra = sorted(set(values) - set(self._offsets))
        if missing or extra:
            raise ValueError(f"layout {self.title!r}: missing {missing}, unknown {extra}")
        out = np.empty(self.size)
        for s in self.slots:
            at = self._offsets[s.name] - self.start
            out[at:at + s.size] = values[s.name]
        return out

    def diagnostics(self, state: np.ndarray) -> dict:
        """Every slot with a ``diag`` kind as a plain value, under its name (or ``key``)."""
        out = {}
        for s in self.slots:
            if s.diag is None:
                continue
            at = self._offsets[s.name]
            key = s.key or s.name
            if s.diag == "bool":
                out[key] = bool(state[at] != 0.0)
            elif s.diag == "float":
                out[key] = float(state[at])
            elif s.diag == "int":
                out[key] = int(state[at])
            else:
                out[key] = tuple(float(x) for x in state[at:at + s.size])
        return out

    def state_mask(self, size: int | None = None) -> np.ndarray:
        """True at the entries (absolute indices, up to ``size`` or ``end``) of slots whose role is "state"."""
        mask = np.zeros(size if size is not None else self.end, dtype=bool)
        for s in self.slots:
            if s.role == "state":
                at = self._offsets[s.name]
                mask[at:at + s.size] = True
        return mask

    def describe(self) -> str:
        """One line per slot: offset, size, role, name, doc (for docs and debugging)."""
        lines = [f"{self.title} ({self.kind}, entries {self.start}..{self.end - 1})"]
        for s in self.slots:
            lines.append(f"  [{self._offsets[s.name]:>3}] {s.name:<22} ×{s.size:<3} {s.role:<8} {s.doc}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Layout({self.title!r}, {len(self.slots)} slots, {self.start}..{self.end})"


#: The common header of every estimator's state (estimators.base).
HEADER = Layout("common header", [
    Slot("quat_wxyz", 4, "attitude quaternion, NED from FRD body"),
    Slot("initialised", 1, "1.0 once aligned", diag="bool"),
    Slot("gyro_bias_rad_s", 3, "gyro bias estimate, rad/s", diag="floats"),
    Slot("rates_rad_s", 3, "last bias-corrected body rates, rad/s (held over a bad gyro sample)"),
])

#: One row of a kernel's output.
OUT = Layout("kernel output row", [
    Slot("quat_wxyz", 4, "attitude quaternion, NED from FRD body"),
    Slot("euler_rpy_rad", 3, "ZYX roll, pitch, yaw, rad"),
    Slot("rates_rad_s", 3, "bias-corrected body rates, rad/s"),
], kind="output")

# The offsets the kernels read (module-level ints: numba compiles them as constants).
S_Q = HEADER.quat_wxyz
S_INIT = HEADER.initialised
S_BIAS = HEADER.gyro_bias_rad_s
S_RATES = HEADER.rates_rad_s
S_HEADER = HEADER.end  # an estimator's own state starts here

O_Q = OUT.quat_wxyz
O_EUL = OUT.euler_rpy_rad
O_RATES = OUT.rates_rad_s
O_SIZE = OUT.size


# --- kernels reading and writing the header and the output row -------------------------------------------

@kernel
def state_quat(state):
    return (state[S_Q], state[S_Q + 1], state[S_Q + 2], state[S_Q + 3])


@kernel
def set_state_quat(state, q):
    state[S_Q] = q[0]
    state[S_Q + 1] = q[1]
    state[S_Q + 2] = q[2]
    state[S_Q + 3] = q[3]


@kernel
def write_output(state, out):
    """The header's attitude, its ZYX Euler angles and the held rates into ``out`` (O_SIZE,)."""
    q = state_quat(state)
    out[O_Q] = q[0]
    out[O_Q + 1] = q[1]
    out[O_Q + 2] = q[2]
    out[O_Q + 3] = q[3]
    e = quat_to_euler(q)
    out[O_EUL] = e[0]
    out[O_EUL + 1] = e[1]
    out[O_EUL + 2] = e[2]
    out[O_RATES] = state[S_RATES]
    out[O_RATES + 1] = state[S_RATES + 1]
    out[O_RATES + 2] = state[S_RATES + 2]


@kernel
def write_output_row(state, e, out, i):
    """``write_output`` with the Euler angles ``e`` of the header's attitude already computed, into row ``i`` of an
    (N, O_SIZE) output (no row view: no reference counting)."""
    write_attitude_row(state, out, i)
    out[i, O_EUL] = e[0]
    out[i, O_EUL + 1] = e[1]
    out[i, O_EUL + 2] = e[2]


@kernel
def write_attitude_row(state, out, i):
    """``write_output_row`` without the Euler angles: the attitude and the rates into row ``i``; the Euler columns
    are left as they are (``euler_rows`` fills them from the quaternion columns, in another thread)."""
    for j in range(4):
        out[i, O_Q + j] = state[S_Q + j]
    for j in range(3):
        out[i, O_RATES + j] = state[S_RATES + j]


@uncounted_kernel
def euler_rows(out):
    """The Euler columns of an (N, O_SIZE) output from its quaternion columns: what ``write_output_row`` writes
    (``quat_to_euler`` of the same quaternion), for rows ``write_attitude_row`` wrote."""
    for i in range(out.shape[0]):
        e = quat_to_euler((out[i, O_Q], out[i, O_Q + 1], out[i, O_Q + 2], out[i, O_Q + 3]))
        out[i, O_EUL] = e[0]
        out[i, O_EUL + 1] = e[1]
        out[i, O_EUL + 2] = e[2]


GYRO_MAX_RAD_S = 1e3  # no gyro reads more (≈ 57 000 °/s): anything beyond is a corrupt sample


@kernel
def gyro_ok(gyr, dt):
    """True when the gyro sample and the interval allow a propagation (finite and below GYRO_MAX_RAD_S
    on every axis, dt > 0 and finite)."""
    return (abs(gyr[0]) < GYRO_MAX_RAD_S and abs(gyr[1]) < GYRO_MAX_RAD_S and abs(gyr[2]) < GYRO_MAX_RAD_S
            and dt > 0.0 and math.isfinite(dt))


@kernel
def corrected_rates(state, gyr):
    """Bias-corrected body rates ``ω − b̂``, stored as the held output rates."""
    w = (gyr[0] - state[S_BIAS], gyr[1] - state[S_BIAS + 1], gyr[2] - state[S_BIAS + 2])
    state[S_RATES] = w[0]
    state[S_RATES + 1] = w[1]
    state[S_RATES + 2] = w[2]
    return w


@kernel
def align(state, acc, mag, declination_rad):
    """Initial alignment ((2.10), (2.11), (2.5) through ``accmag_quat``) if the accelerometer is valid.

    Returns True when aligned (the header's S_INIT set).
    """
    q, ok_acc, ok_mag = accmag_quat(acc, mag, declination_rad)
    if not ok_acc:
        return False
    set_state_quat(state, q)
    state[S_INIT] = 1.0
    return True
