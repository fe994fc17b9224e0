"""The interface every estimator shares, and the machinery that keeps one kernel per estimator.

An estimator is three things (docs/architecture.md, style.md):

- ``Params``: a dataclass whose every field has a unit in its name, a default and one sentence, declared
  with ``param(default, doc, lo=..., hi=...)`` so that ``param_items()`` / ``set_param()`` can list,
  validate and change it by name (the daemon's MAVLink parameters, ``replay --param``);
- a state: one float64 array. Its first ``S_HEADER`` entries are a common header (``estimators._layout.HEADER``:
  ``S_Q`` attitude quaternion, ``S_INIT`` aligned flag, ``S_BIAS`` gyro bias, ``S_RATES`` held output rates),
  the estimator's own state follows, declared once as a ``Layout`` of named slots (``STATE``) that generates
  its offsets and the plain values ``diagnostics()`` reports; per-sample scratch (what one step writes and
  the next does not read) comes after the state, a layout of its own (``SCRATCH``, its ``diag`` slots
  reported too), so that the state holds only what the filter carries;
- one compiled step kernel ``step(state, coeffs, gyr, acc, mag, dt, out)`` (``coeffs``: a float64 array
  derived from the parameters by ``_coefficients``; ``out``: ``O_SIZE`` floats, quaternion, Euler angles,
  rates) and a batch kernel that loops over the samples calling that same step. Numba cannot cache a
  kernel that takes another kernel as an argument or closes over one, so each estimator module spells the
  four-line loop out beside its step::

      @kernel
      def _batch(state, coeffs, gyr, acc, mag, dt, out):
          for i in range(gyr.shape[0]):
              _step(state, coeffs, gyr[i], acc[i], mag[i], dt[i], out[i])

  and sets ``step_kernel = staticmethod(_step)``, ``batch_kernel = staticmethod(_batch)`` on its class.
  The ACF, the hot path, turns this inside out: its per-sample body is written once inside ``_batch``
  and ``_step`` runs ``_batch`` on one-row views, because numba's reference counting of per-sample
  array views cost a fifth of its step. Either way one body serves both paths.

``update()`` copies the sample into preallocated arrays and calls the step kernel directly; ``batch()``
calls the batch kernel. Both run the same compiled step, so they agree to the last bit.
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple

import numpy as np

from . import _jit
from . import _kernels as K
from ._layout import HEADER, Layout

log = logging.getLogger(__name__)

__all__ = ["Attitude", "AttitudeSeries", "Estimator", "ParamInfo", "param", "validate_params"]


@dataclass(frozen=True, slots=True)
class Attitude:
    """One attitude: NED from FRD body."""

    quat_wxyz: np.ndarray      # (4,) unit quaternion, w ≥ 0 not guaranteed
    euler_rpy_rad: np.ndarray  # (3,) ZYX roll, pitch, yaw in rad
    rates_rad_s: np.ndarray    # (3,) bias-corrected body rates in rad/s


# The streaming hot path builds Attitudes through the slot descriptors directly: the frozen dataclass's
# generated __init__ (object.__setattr__ per field) costs about a microsecond more per sample.
_new = object.__new__
_set_q = Attitude.quat_wxyz.__set__
_set_e = Attitude.euler_rpy_rad.__set__
_set_r = Attitude.rates_rad_s.__set__
_empty = np.empty
_NAN = math.nan
_O_SIZE = K.O_SIZE
_Q_SLICE, _E_SLICE, _R_SLICE = slice(K.O_Q, K.O_Q + 4), slice(K.O_EUL, K.O_EUL + 3), slice(K.O_RATES, K.O_RATES + 3)


@dataclass(frozen=True, slots=True)
class AttitudeSeries:
    """Attitudes of N samples: NED from FRD body."""

    quat_wxyz: np.ndarray      # (N, 4)
    euler_rpy_rad: np.ndarray  # (N, 3)
    rates_rad_s: np.ndarray    # (N, 3)

    def __len__(self) -> int:
        return int(self.quat_wxyz.shape[0])


# --- parameters ---------------------------------------------------------------------------------------

def param(default: Any, doc: str, *, lo: float | None = None, hi: float | None = None,
          lo_open: bool = False, choices: tuple | None = None):
    """A ``Params`` field: its default, its one-sentence doc (with the unit) and its valid range.

    ``lo``/``hi`` bound numbers (``lo_open`` makes the lower bound exclusive, e.g. a gain that must be > 0);
    ``choices`` lists the valid values of a text field.
    """
    return field(default=default, metadata={"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open,
                                            "choices": choices})


class ParamInfo(NamedTuple):
    """One parameter as ``param_items()`` lists it (unpacks as ``name, value, ...``)."""

    name: str
    value: Any
    default: Any
    doc: str
    lo: float | None
    hi: float | None
    kind: str  # "float", "int", "bool" or "str"


def _kind(f: dataclasses.Field) -> str:
    d = f.default
    if isinstance(d, bool):
        return "bool"
    if isinstance(d, int):
        return "int"
    if isinstance(d, str):
        return "str"
    return "float"


def _range_text(m: dict) -> str:
    if m.get("choices"):
        return "one of " + ", ".join(repr(c) for c in m["choices"])
    lo, hi = m.get("lo"), m.get("hi")
    left = "(" if m.get("lo_open") else "["
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"


def _coerce(cls_name: str, f: dataclasses.Field, value: Any) -> Any:
    """``value`` converted to the field's kind and checked against its range; ValueError names the fix."""
    m = f.metadata
    kind = _kind(f)
    where = f"{cls_name}.{f.name}"
    if kind == "str":
        v = str(value)
        if m.get("choices") and v not in m["choices"]:
            raise ValueError(f"{where}={value!r}: must be {_range_text(m)}")
        return v
    if kind == "bool":
        if isinstance(value, str):
            s = value.strip().lower()
            if s in ("1", "true", "yes", "on"):
                return True
            if s in ("0", "false", "no", "off"):
                return False
        elif isinstance(value, (bool, np.bool_)) or (isinstance(value, (int, float, np.number))
                                                     and float(value) in (0.0, 1.0)):
            return bool(value)
        raise ValueError(f"{where}={value!r}: must be a boolean (0/1, true/false)")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}={value!r}: must be a number in {_range_text(m)}") from None
    if not math.isfinite(x):
        raise ValueError(f"{where}={value!r}: must be a finite number in {_range_text(m)}")
    if kind == "int":
        if x != round(x):
            raise ValueError(f"{where}={value!r}: must be an integer in {_range_text(m)}")
        x = int(round(x))
    lo, hi = m.get("lo"), m.get("hi")
    if (lo is not None and (x < lo or (m.get("lo_open") and x == lo))) or (hi is not None and x > hi):
        raise ValueError(f"{where}={value!r}: out of range, must be in {_range_text(m)} ({m.get('doc', '')})")
    return x


def validate_params(p: Any) -> Any:
    """A copy of the ``Params`` instance ``p`` with every field coerced and range-checked."""
    name = type(p).__qualname__
    values = {f.name: _coerce(name, f, getattr(p, f.name)) for f in dataclasses.fields(p)}
    return dataclasses.replace(p, **values)


# --- the estimator base class -------------------------------------------------------------------------

class Estimator:
    """Base of every estimator: parameters, state, the streaming ``update`` and the ``batch`` call.

    Subclasses set ``name``, ``Params``, ``STATE`` (the ``Layout`` of their state after the header; or a bare
    ``STATE_SIZE``), optionally ``SCRATCH`` (the layout after it), ``step_kernel``, ``batch_kernel`` and implement
    ``_coefficients(params) -> float64 array``;
    they may extend ``_initial_state`` and ``_diagnostics`` (for values computed from the state rather than
    read off a slot).
    """

    name: ClassVar[str] = ""
    Params: ClassVar[type]
    STATE: ClassVar[Layout | None] = None
    SCRATCH: ClassVar[Layout | None] = None
    STATE_SIZE: ClassVar[int] = K.S_HEADER
    #: Columns of a batch's output row (quaternion, Euler angles, rates): ``batch_into``'s ``out`` is (N, this).
    OUTPUT_COLUMNS: ClassVar[int] = K.O_SIZE
    step_kernel: ClassVar[Any]
    batch_kernel: ClassVar[Any]
    #: Optionally, the batch kernel without the Euler columns (``K.write_attitude_row``: the same step, the same
    #: loop, the ZYX angles left to ``fill_euler``); None: ``batch_into(euler=False)`` runs ``batch_kernel``.
    attitude_kernel: ClassVar[Any] = None

    def __init__(self, params: Any = None, **overrides: Any) -> None:
        if params is None:
            params = self.Params()
        elif not isinstance(params, self.Params):
            raise TypeError(f"{type(self).__name__}: params must be a {type(self).__name__}.Params, "
                            f"got {type(params).__name__}; pass overrides as keywords instead")
        unknown = set(overrides) - {f.name for f in dataclasses.fields(params)}
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown parameter(s) {sorted(unknown)}; "
                             f"valid: {[f.name for f in dataclasses.fields(params)]}")
        self._params = validate_params(dataclasses.replace(params, **overrides))
        self._coeffs = np.ascontiguousarray(self._coefficients(self._params), dtype=np.float64)
        self._state = self._initial_state()
        # ``_step`` and ``_batch``, the kernels as instance attributes (no method binding in the hot path), are
        # set at their first use (``__getattr__``): numba is imported then, not when an estimator is made
        self._gyr = np.zeros(3)
        self._acc = np.zeros(3)
        self._mag = np.zeros(3)

    def __getattr__(self, name: str):
        # Only for attributes not set yet: the kernels' numba dispatchers, made (numba imported) at first use.
        if name == "_step":
            self._step = self._typed_step()
            return self._step
        if name == "_batch":
            self._batch = _jit.dispatcher(type(self).batch_kernel)
            return self._batch
        if name == "_batch_attitude":
            kernel = type(self).attitude_kernel
            self._batch_attitude = None if kernel is None else _jit.dispatcher(kernel)
            return self._batch_attitude
        if name == "_euler_rows":
            self._euler_rows = _jit.dispatcher(K.euler_rows)
            return self._euler_rows
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _typed_step(self):
        """The step kernel's compiled entry for the argument types ``update`` passes, called without numba's
        dispatch (which finds the overload from the types of all seven arguments on every call: 0.6–1.1 µs of
        an ``update`` here, benchmarks/bench_estimators.py). ``update`` passes exactly these types every time:
        the state and the coefficients (float64 vectors, replaced only by arrays of the same kind), its own
        three input vectors, a float and a fresh float64 vector."""
        disp = _jit.dispatcher(type(self).step_kernel)
        args = (self._state, self._coeffs, self._gyr, self._acc, self._mag, 0.01, np.empty(K.O_SIZE))
        return disp.compile(tuple(disp.typeof_pyval(a) for a in args))  # compiled, or loaded from the cache

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "STATE" in cls.__dict__ and cls.STATE is not None and "STATE_SIZE" not in cls.__dict__:
            # the layouts are the declaration of the array's size (unless scratch not declared as a layout
            # follows: then the class gives STATE_SIZE itself)
            cls.STATE_SIZE = cls.SCRATCH.end if cls.SCRATCH is not None else cls.STATE.end

    # --- subclass hooks ---
    def _coefficients(self, params: Any) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} must implement _coefficients(params)")

    def _initial_state(self) -> np.ndarray:
        """A fresh state: identity attitude, not aligned, zero bias and rates, zeros after the header."""
        s = np.zeros(self.STATE_SIZE)
        s[K.S_Q] = 1.0
        return s

    def _diagnostics(self, state: np.ndarray) -> dict:
        return {}

    # --- parameters ---
    @property
    def params(self) -> Any:
        """The current (validated) parameters; change them with ``set_param``."""
        return self._params

    def param_items(self) -> list[ParamInfo]:
        """Every parameter: name, current value, default, one-sentence doc with unit, range, kind."""
        out = []
        for f in dataclasses.fields(self._params):
            m = f.metadata
            out.append(ParamInfo(f.name, getattr(self._params, f.name), f.default, m.get("doc", ""),
                                 m.get("lo"), m.get("hi"), _kind(f)))
        return out

    def set_param(self, name: str, value: Any) -> None:
        """Change one parameter by name, validated; the state is kept (takes effect at the next sample)."""
        fields = {f.name: f for f in dataclasses.fields(self._params)}
        if name not in fields:
            raise ValueError(f"{type(self).__name__}: no parameter {name!r}; valid: {sorted(fields)}")
        v = _coerce(type(self._params).__qualname__, fields[name], value)
        new = dataclasses.replace(self._params, **{name: v})
        self._coeffs = np.ascontiguousarray(self._coefficients(new), dtype=np.float64)
        self._params = new
        log.debug("%s: %s = %r", type(self).__name__, name, v)

    # --- running ---
    def update(self, gyr_rad_s, acc_m_s2, mag, dt_s) -> Attitude:
        """One sample (body frame FRD): gyro rad/s, specific force m/s², field (any unit; None or NaN: 6D)
        and the interval since the previous sample in s. Returns the attitude after this sample."""
        # The hot path of the daemon: every line here is paid per sample (about half of a call's time is this
        # wrapper; benchmarks/bench_estimators.py). The sample is copied into the estimator's own arrays, so that
        # the kernel's entry typed for them (``_typed_step``) takes it without numba's dispatch, and the Attitude
        # is built on the slot descriptors, without the dataclass's __init__. ``x[...] = v``, not ``x[:] = v``:
        # the same copy (and the same error for a wrong shape), without the view numpy makes of ``x`` for a
        # slice — 0.2–0.4 µs less each.
        g = self._gyr
        g[...] = gyr_rad_s
        a = self._acc
        a[...] = acc_m_s2
        m = self._mag
        m[...] = _NAN if mag is None else mag
        out = _empty(_O_SIZE)  # fresh each sample: a returned Attitude never changes afterwards
        self._step(self._state, self._coeffs, g, a, m, float(dt_s), out)
        att = _new(Attitude)
        _set_q(att, out[_Q_SLICE])
        _set_e(att, out[_E_SLICE])
        _set_r(att, out[_R_SLICE])
        return att

    def batch(self, gyr_rad_s, acc_m_s2, mag, dt_s) -> AttitudeSeries:
        """N samples at once ((N, 3) arrays; ``mag`` None for 6D; ``dt_s`` a float or (N,)), continuing
        from the current state, exactly as N calls of ``update`` would."""
        gyr, acc, mag, dt = self._batch_inputs("batch", gyr_rad_s, acc_m_s2, mag, dt_s)
        return self._run_batch(gyr, acc, mag, dt, np.empty((gyr.shape[0], K.O_SIZE)), self._batch)

    def batch_into(self, gyr_rad_s, acc_m_s2, mag, dt_s, out: np.ndarray, euler: bool = True) -> AttitudeSeries:
        """``batch`` with its output rows written into ``out``, an (N, ``OUTPUT_COLUMNS``) C-contiguous float64 array the
        caller owns (the series returned are views of it). For a long recording run chunk by chunk through a few
        reused buffers (``acf-bridge replay``): no fresh (N, ``OUTPUT_COLUMNS``) block, whose first touch cost about 0.1 s
        per million samples on this virtual machine. Chunks in order continue the state exactly as one ``batch``
        over their concatenation (the same kernel, the same state).

        ``euler=False``: the Euler columns may be left unwritten (with an ``attitude_kernel``; they are then filled
        by ``fill_euler(out)``, which may run in another thread while the next chunk runs); the quaternion and
        rates are the same either way."""
        gyr, acc, mag, dt = self._batch_inputs("batch_into", gyr_rad_s, acc_m_s2, mag, dt_s)
        if not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.flags.c_contiguous
                and out.shape == (gyr.shape[0], K.O_SIZE)):
            raise ValueError(f"{type(self).__name__}.batch_into: out must be a C-contiguous float64 array of shape "
                             f"({gyr.shape[0]}, {K.O_SIZE}), got {getattr(out, 'shape', type(out).__name__)} "
                             f"{getattr(out, 'dtype', '')}; make it with np.empty((N, {K.O_SIZE}))")
        kernel = None if euler else self._batch_attitude
        return self._run_batch(gyr, acc, mag, dt, out, self._batch if kernel is None else kernel)

    def fill_euler(self, out: np.ndarray) -> np.ndarray:
        """The Euler columns of a ``batch_into(euler=False)`` output, from its quaternion columns: what ``batch``
        writes there (the same ``quat_to_euler``). Touches no estimator state: safe beside the next chunk."""
        if not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.flags.c_contiguous
                and out.ndim == 2 and out.shape[1] == K.O_SIZE):
            raise ValueError(f"{type(self).__name__}.fill_euler: out must be a batch_into output, a C-contiguous "
                             f"float64 (N, {K.O_SIZE}) array, got {getattr(out, 'shape', type(out).__name__)}")
        if out.shape[0]:
            self._euler_rows(out)
        return out

    def _batch_inputs(self, what: str, gyr_rad_s, acc_m_s2, mag, dt_s) -> tuple[np.ndarray, ...]:
        """The batch's inputs as the kernel takes them (C-contiguous float64; NaN field for 6D; dt per sample),
        their shapes checked."""
        gyr = np.ascontiguousarray(gyr_rad_s, dtype=np.float64)
        acc = np.ascontiguousarray(acc_m_s2, dtype=np.float64)
        if gyr.ndim != 2 or gyr.shape[1] != 3 or acc.shape != gyr.shape:
            raise ValueError(f"{type(self).__name__}.{what}: gyr and acc must both be (N, 3) arrays, "
                             f"got {gyr.shape} and {acc.shape}")
        n = gyr.shape[0]
        if mag is None:
            mag = np.full((n, 3), np.nan)
        mag = np.ascontiguousarray(mag, dtype=np.float64)
        if mag.shape != gyr.shape:
            raise ValueError(f"{type(self).__name__}.{what}: mag must be (N, 3) like gyr (or None for 6D), "
                             f"got {mag.shape}")
        dt = np.asarray(dt_s, dtype=np.float64)
        if dt.ndim == 0:
            dt = np.full(n, float(dt))
        dt = np.ascontiguousarray(dt)
        if dt.shape != (n,):
            raise ValueError(f"{type(self).__name__}.{what}: dt_s must be a float or an (N,) array, got {dt.shape}")
        return gyr, acc, mag, dt

    def _run_batch(self, gyr, acc, mag, dt, out, kernel) -> AttitudeSeries:
        if gyr.shape[0]:
            kernel(self._state, self._coeffs, gyr, acc, mag, dt, out)
        return AttitudeSeries(out[:, _Q_SLICE], out[:, _E_SLICE], out[:, _R_SLICE])

    def load_kernels(self, ahead_of_time: bool = False) -> str:
        """Load (or compile) the batch kernels now (``batch``'s, and ``batch_into(euler=False)``'s where it has its
        own), on a scratch copy of the state: the estimator is unchanged.
        Returns which kernel ``batch`` runs: ``"ahead-of-time"`` or ``"numba"``.

        ``ahead_of_time``: the batch kernel built ahead of time for these sources (``estimators._aot``, by
        ``acf-bridge warm-up``) if there is one, loaded without numba; else (said in one log line) numba's. numba
        loads a cached kernel at its first call (about half a second of CPU for the ACF, and ``import numba``
        before it); a caller can overlap that with other work, as ``acf-bridge replay`` does with reading the
        recording."""
        if ahead_of_time:
            from . import _aot

            module = _aot.load(type(self))
            if module is not None:
                self._batch = module.batch
                if type(self).attitude_kernel is not None:
                    self._batch_attitude = module.batch_attitude
                    self._euler_rows = module.euler_rows
                return "ahead-of-time"
        z = np.zeros((1, 3))
        c = self._coeffs.copy()  # a kernel may keep a Δt cache in its coefficients: the scratch one's stays apart
        out = np.empty((1, K.O_SIZE))
        self._batch(self._state.copy(), c, z, z, z, np.full(1, 0.01), out)
        if self._batch_attitude is not None:  # and those of batch_into(euler=False), which replay runs
            self._batch_attitude(self._state.copy(), c, z, z, z, np.full(1, 0.01), out)
            self._euler_rows(out)
        return "numba"

    def reset(self) -> None:
        """Back to the state before the first sample (parameters kept); the next valid sample re-aligns."""
        self._state = self._initial_state()

    def set_attitude(self, quat_wxyz) -> None:
        """Force the attitude (NED from body) and mark the estimator aligned, e.g. to start from a known or a
        deliberately wrong orientation; the rest of the state is kept."""
        q = np.asarray(quat_wxyz, dtype=np.float64).reshape(-1)
        n = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
        if not (n > 0 and math.isfinite(n)):
            raise ValueError(f"{type(self).__name__}.set_attitude: need a finite non-zero (w, x, y, z), got {quat_wxyz!r}")
        self._state[K.S_Q:K.S_Q + 4] = q / n
        self._state[K.S_INIT] = 1.0
        self._on_set_attitude(self._state)

    def _on_set_attitude(self, state: np.ndarray) -> None:
        """Hook for estimators with state derived from the attitude (e.g. Euler angles)."""

    def diagnostics(self) -> dict:
        """Plain numbers about the estimator's inner state (``initialised``, ``gyro_bias_rad_s`` and the
        estimator's own)."""
        s = self._state
        d = HEADER.diagnostics(s)  # initialised, gyro_bias_rad_s
        for layout in (self.STATE, self.SCRATCH):
            if layout is not None:
                d.update(layout.diagnostics(s))
        d.update(self._diagnostics(s))
        return d

    @property
    def state(self) -> np.ndarray:
        """A copy of the raw state array (for tests and debugging)."""
        return self._state.copy()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._params!r})"
