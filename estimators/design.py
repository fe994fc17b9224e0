"""The complementary-filter design of chapters 3, 4 and 6, as polynomial transfer functions.

Sensor models (chapter 3, identified by sine sweeps on a rotary table; each maps the true angle I to the angle
computed from one sensor):

- (3.1) ``G_A(s) = (0.1s + 1)(0.05s + 1)``  accelerometer attitude (2.10), (2.11)
- (3.2) ``G_M(s) = 50.265 / (s + 50.265)``  magnetometer heading (2.5)
- (3.3) ``G_G(s) = (s + 0.0185) / s``       gyro-integrated attitude (2.18)

Filters (chapter 4, Fig. 4.1: ``O = G_L·A + G_H·G``):

- (4.1) ``G_LA(s) = 1/(0.3979s + 1)³``  (printed expanded, 0.063s³ + 0.475s² + 1.1937s + 1; corner 2.513 rad/s)
- (4.2) ``G_H(s) = s²/(s + 0.3)²``      (corner 0.3 rad/s; the text's "3.3 rad/s" is a typo)
- (4.4) ``G_LM(s) = 1/(0.3979s + 1)``
- (4.3) ``P_AG = G_LA·G_A + G_H·G_G`` and (4.5) ``P_MG = G_LM·G_M + G_H·G_G``, computed here from the parts.
  The printed (4.3) denominator reads 1.859 for the s² coefficient; the product of the printed parts gives
  1.759 (every other coefficient agrees to the printed digits), so 1.859 is a typo. (4.6) repeats it in the
  numerator of C_AG.
- (4.6), (4.7) ``C_AG = 1/P_AG``, ``C_MG = 1/P_MG``: the compensated chain ``O' = C·O`` has 0 dB and 0°.
- (6.1) ``D_AG`` (a further correction fitted on the rotary table) and ``C'_AG = C_AG·D_AG``.

By default the sensors are ideal (``G_A = G_M = G_G = 1``), so ``C = 1/(G_L + G_H)``; the thesis's identified
MTi models are the preset ``"thesis-mti"`` (no D_AG), and ``"thesis-mti-rig"`` adds D_AG (6.1) for a sensor that
carries the rig's residual 1/D_AG on its attitude path (what the thesis's rig showed, seed ~815–825); a user's
own models come from a sensor-models file (below), written by ``acf-bridge identify`` and read by
``acf-bridge design`` and the daemon (without a ``[correction]`` table: no D).

Which path C inverts: the thesis's (4.3) assumes the filter is fed the raw sensor angles (``cf``). ``acf`` and
``acf-euler`` feed it the PCF's attitude and bias-corrected gyro instead; :meth:`Design.path_models` gives those
paths from the PCF's gains (``observer_kp_1_s``, ``observer_ki_1_s2``), P and C are built from them, and
:meth:`Design.chain_response` computes what the running filter does to the true angle (continuous, or as the
kernels run at a sample interval) — the one definition ``acf-bridge design`` prints and plots.

Kernel-ready filters. Whatever the models, the compensated chain for one angle can be rewritten exactly as
``O' = C'·G_L·A + C'·G_H·G = G + F·(A − G) + H·Ġ`` with

- ``F = C'·G_L``               (the low-frequency path; DC gain 1),
- ``M = C'·(G_L + G_H)``, ``H = (M − 1)/s`` (proper, because ``M(0) = 1``; ``H = 0`` for ideal models without D),

and ``Ġ`` the angular rate. The Euler chain (``cf``, ``acf-euler``) runs the printed form with the two filters
``F_low = C'·G_L`` on A and ``F_high = C'·G_H`` on G; the error form on the rotation group (``acf``) runs F on
the small rotation error and H on the earth-frame rate. :func:`Design.chain_filters` returns all four for the
attitude (tilt) and heading paths.

Discretisation (:func:`discretise`): the trapezoidal rule (Tustin/bilinear) applied to a state-space
realisation whose state *is* the continuous state, ``(I − ½T·A) x⁺ = (I + ½T·A) x + ½T·B (u + u⁺)``. Why:

- it is A-stable and maps the DC gain exactly (the filters must pass constant angles unchanged);
- its frequency warping ``ω_d = (2/T)·tan(ωT/2)`` is 0.08 % at 10 rad/s and 100 Hz (0.9 % at 30 Hz), far
  below the 0.1 dB budget, because every corner (≤ 2.6 rad/s) sits far below Nyquist; prewarping would fix
  one frequency only and buys nothing here;
- because the state keeps its continuous meaning, a change of sample interval only recomputes the matrices
  (a small linear solve in the kernel, :mod:`estimators.filters`) and the state carries over unchanged; and
  the steady state for a constant input, ``x = −A⁻¹B·u``, does not depend on T (used to start every filter
  at the first sample's steady state).

Sensor-models file (TOML or JSON, same structure; polynomial coefficients highest power first, as in
``scipy.signal``; ``correction`` is optional, ``preset`` alone selects a named preset)::

    format = "acf-bridge-sensor-models"
    version = 1
    # preset = "thesis-mti"          # alternative to the tables below
    [acc]                            # G_A(s): accelerometer attitude / true attitude
    num = [0.005, 0.15, 1.0]
    den = [1.0]
    [mag]                            # G_M(s): magnetometer heading / true heading
    num = [50.265]
    den = [1.0, 50.265]
    [gyro]                           # G_G(s): gyro-integrated attitude / true attitude
    num = [1.0, 0.0185]
    den = [1.0, 0.0]
    [correction]                     # D_AG(s) of (6.1), applied to the attitude path only
    num = [0.05447, 0.451, 1.4, 1.932, 1.0]
    den = [0.05142, 0.4679, 1.518, 2.063, 1.0]

The models must have unit DC gain in the sense the design needs (``G_A(0) = G_M(0) = D(0) = 1``, and
``G_H·G_G → 0`` at s = 0); :func:`Design` raises ``ValueError`` naming the model otherwise.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from . import _cache

log = logging.getLogger(__name__)

FILE_FORMAT = "acf-bridge-sensor-models"
FILE_VERSION = 1

#: (4.1)'s time constant 0.3979 s: corner 2.513 rad/s.
THESIS_LOWPASS_CORNER_RAD_S = 1.0 / 0.3979
#: (4.2)'s corner.
THESIS_HIGHPASS_CORNER_RAD_S = 0.3


def _poly(c: Sequence[float] | np.ndarray) -> np.ndarray:
    p = np.atleast_1d(np.asarray(c, dtype=np.float64))
    if p.ndim != 1 or p.size == 0 or not np.all(np.isfinite(p)):
        raise ValueError(f"polynomial {c!r}: give a non-empty list of finite coefficients, highest power first")
    nz = np.flatnonzero(p)
    return p[nz[0]:] if nz.size else np.zeros(1)


def _strip_common_s(num: np.ndarray, den: np.ndarray, rtol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Cancel common factors of s (exact zero trailing coefficients, e.g. G_G's integrator against G_H's zeros)."""
    while num.size > 1 and den.size > 1:
        if abs(num[-1]) <= rtol * np.max(np.abs(num)) and abs(den[-1]) <= rtol * np.max(np.abs(den)):
            num, den = num[:-1], den[:-1]
        else:
            break
    return num, den


def _cancel_common_roots(num: np.ndarray, den: np.ndarray, rtol: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Remove pole/zero pairs that coincide (to ``rtol``): a minimal realisation for the kernel."""
    num, den = _strip_common_s(num, den)
    if num.size < 2 or den.size < 2:
        return num, den
    zeros, poles = list(np.roots(num)), list(np.roots(den))
    kept_z = []
    for z in zeros:
        match = [i for i, p in enumerate(poles) if abs(p - z) <= rtol * max(1.0, abs(z))]
        if match:
            poles.pop(match[0])
        else:
            kept_z.append(z)
    if len(kept_z) == len(zeros):
        return num, den
    new_num = np.real(np.poly(kept_z)) * num[0] if kept_z else np.array([num[0]])
    new_den = np.real(np.poly(poles)) * den[0] if poles else np.array([den[0]])
    return new_num, new_den


@dataclass(frozen=True)
class TF:
    """A continuous transfer function ``num(s)/den(s)`` (coefficients highest power first, as scipy.signal)."""

    num: np.ndarray
    den: np.ndarray

    def __post_init__(self):
        num, den = _poly(self.num), _poly(self.den)
        if not np.any(den):
            raise ValueError("transfer function with a zero denominator: give a non-zero den polynomial")
        object.__setattr__(self, "num", num)
        object.__setattr__(self, "den", den)

    @classmethod
    def one(cls) -> "TF":
        return cls([1.0], [1.0])

    # algebra ---------------------------------------------------------------------------------------------------
    def __mul__(self, other: "TF") -> "TF":
        return TF(*_strip_common_s(np.polymul(self.num, other.num), np.polymul(self.den, other.den)))

    def __add__(self, other: "TF") -> "TF":
        num = np.polyadd(np.polymul(self.num, other.den), np.polymul(other.num, self.den))
        return TF(*_strip_common_s(_poly(num), np.polymul(self.den, other.den)))

    def inv(self) -> "TF":
        return TF(self.den, self.num)

    def minreal(self, rtol: float = 1e-7) -> "TF":
        return TF(*_cancel_common_roots(self.num, self.den, rtol))

    # evaluation ------------------------------------------------------------------------------------------------
    def __call__(self, s: complex | np.ndarray) -> np.ndarray:
        return np.polyval(self.num, s) / np.polyval(self.den, s)

    def freqresp(self, w_rad_s: np.ndarray) -> np.ndarray:
        """Complex response at ``s = jω``."""
        return self(1j * np.asarray(w_rad_s, dtype=np.float64))

    def dcgain(self) -> float:
        num, den = _strip_common_s(self.num, self.den)
        if abs(den[-1]) == 0.0:
            return float("inf")
        return float(num[-1] / den[-1])

    def poles(self) -> np.ndarray:
        return np.roots(self.den)

    def zeros(self) -> np.ndarray:
        return np.roots(self.num)

    @property
    def is_proper(self) -> bool:
        return self.num.size <= self.den.size

    def normalised(self, coefficient: int = -1, value: float = 1.0) -> "TF":
        """The same TF scaled so that ``den[coefficient] == value`` (to compare with printed forms)."""
        k = value / self.den[coefficient]
        return TF(self.num * k, self.den * k)

    def to_scipy(self) -> signal.TransferFunction:
        """As a ``scipy.signal.TransferFunction`` (proper transfer functions only)."""
        from scipy import signal  # imported on use: the daemon runs without scipy (issue 12)

        if not self.is_proper:
            raise ValueError("improper transfer function (e.g. the sensor model G_A alone): scipy.signal needs "
                             "deg num ≤ deg den; use it in a product such as G_LA·G_A")
        return signal.TransferFunction(self.num, self.den)

    def as_dict(self) -> dict:
        return {"num": [float(c) for c in self.num], "den": [float(c) for c in self.den]}


def lowpass(corner_rad_s: float, order: int) -> TF:
    """``1/(s/ω_c + 1)^n``: (4.1) with n = 3, (4.4) with n = 1."""
    _check_corner(corner_rad_s, "low-pass corner")
    if order < 1:
        raise ValueError(f"low-pass order {order}: give an order ≥ 1")
    return TF([1.0], np.poly(np.full(order, -corner_rad_s)) / corner_rad_s ** order)


def highpass(corner_rad_s: float, order: int) -> TF:
    """``s^n/(s + ω_c)^n``: (4.2) with n = 2."""
    _check_corner(corner_rad_s, "high-pass corner")
    if order < 1:
        raise ValueError(f"high-pass order {order}: give an order ≥ 1")
    return TF(np.r_[1.0, np.zeros(order)], np.poly(np.full(order, -corner_rad_s)))


def _check_corner(w: float, what: str) -> None:
    if not (np.isfinite(w) and 0.0 < w < 1e4):
        raise ValueError(f"{what} {w!r} rad/s: give a finite value in (0, 1e4) rad/s")


# The printed equations, verbatim, for comparison (tests, `acf-bridge design`).
PRINTED = {
    "G_LA": TF([1.0], [0.063, 0.475, 1.1937, 1.0]),                                         # (4.1)
    "G_H": TF([1.0, 0.0, 0.0], [1.0, 0.6, 0.09]),                                           # (4.2)
    "G_LM": TF([1.0], [0.3979, 1.0]),                                                        # (4.4)
    "P_AG": TF([0.06299, 0.4811, 1.355, 2.113, 0.632, 0.09],
               [0.06299, 0.5127, 1.484, 1.859, 0.7074, 0.09]),                               # (4.3) as printed
    "P_MG": TF([0.007916, 0.4179, 2.008, 0.6185, 0.09], [0.007916, 0.4225, 1.251, 0.6376, 0.09]),  # (4.5)
    "C_AG": TF([0.06299, 0.5127, 1.484, 1.859, 0.7074, 0.09],
               [0.06299, 0.4811, 1.355, 2.113, 0.632, 0.09]),                                # (4.6) as printed
    "C_MG": TF([0.007916, 0.4225, 1.251, 0.6376, 0.09], [0.007916, 0.4179, 2.008, 0.6185, 0.09]),  # (4.7)
    "D_AG": TF([0.05447, 0.451, 1.4, 1.932, 1.0], [0.05142, 0.4679, 1.518, 2.063, 1.0]),    # (6.1)
}
#: The typo: (4.3)'s denominator (and (4.6)'s numerator) s² coefficient, printed vs computed from the parts.
P_AG_TYPO = {"printed": 1.859, "computed": 1.759}


@dataclass(frozen=True)
class SensorModels:
    """Chapter 3's sensor models and the optional rig correction D_AG (6.1). Defaults: ideal sensors."""

    acc: TF = field(default_factory=TF.one)          # G_A (3.1)
    mag: TF = field(default_factory=TF.one)          # G_M (3.2)
    gyro: TF = field(default_factory=TF.one)         # G_G (3.3)
    correction: TF = field(default_factory=TF.one)   # D_AG (6.1), attitude path only
    name: str = "ideal"

    @classmethod
    def preset(cls, name: str) -> "SensorModels":
        if name == "ideal":
            return cls()
        if name in ("thesis-mti", "thesis-mti-rig"):
            # thesis-mti: the identified models (3.1)–(3.3), nothing else. thesis-mti-rig: the same sensor on
            # the thesis's rig, whose residual (the part of the measured chain that (3.1)–(3.3) leave out,
            # seed ~815–825) is 1/D_AG on the attitude path; the design applies D_AG (6.1) against it.
            return cls(acc=TF(np.polymul([0.1, 1.0], [0.05, 1.0]), [1.0]),   # (3.1)
                       mag=TF([50.265], [1.0, 50.265]),                       # (3.2)
                       gyro=TF([1.0, 0.0185], [1.0, 0.0]),                    # (3.3)
                       correction=PRINTED["D_AG"] if name == "thesis-mti-rig" else TF.one(),  # (6.1)
                       name=name)
        raise ValueError(f"sensor models {name!r}: give one of {PRESETS} or a path to a sensor-models file "
                         f"(.toml/.json, see estimators.design)")

    @property
    def has_correction(self) -> bool:
        """True when the models carry a rig residual 1/D on the attitude path (and the design applies D)."""
        c = self.correction
        return not (c.num.size == 1 and c.den.size == 1 and c.num[0] == c.den[0])

    def attitude_residual(self) -> "TF":
        """1/D: what a sensor described by these models carries on its attitude (tilt) path besides G_A and
        G_G (the simulated IMU applies it; the design's D cancels it)."""
        return self.correction.inv()

    @classmethod
    def from_dict(cls, d: dict, name: str = "file") -> "SensorModels":
        if "preset" in d:
            return cls.preset(str(d["preset"]))
        if d.get("format", FILE_FORMAT) != FILE_FORMAT:
            raise ValueError(f"sensor-models file: format {d.get('format')!r} is not {FILE_FORMAT!r}")
        if int(d.get("version", FILE_VERSION)) > FILE_VERSION:
            raise ValueError(f"sensor-models file version {d['version']}: this acf-bridge reads version "
                             f"{FILE_VERSION}; upgrade acf-bridge")
        parts = {}
        for key in ("acc", "mag", "gyro", "correction"):
            if key in d:
                try:
                    parts[key] = TF(d[key]["num"], d[key]["den"])
                except (KeyError, TypeError) as exc:
                    raise ValueError(f"sensor-models file: [{key}] needs num = [...] and den = [...]") from exc
        return cls(name=str(d.get("name", name)), **parts)

    def as_dict(self) -> dict:
        """The file's content; ``correction`` only when there is one (a file without it means no D_AG)."""
        d = {"format": FILE_FORMAT, "version": FILE_VERSION, "name": self.name,
             "acc": self.acc.as_dict(), "mag": self.mag.as_dict(), "gyro": self.gyro.as_dict()}
        if self.has_correction:
            d["correction"] = self.correction.as_dict()
        return d


PRESETS = ("ideal", "thesis-mti", "thesis-mti-rig")


def load_sensor_models(spec: str | Path) -> SensorModels:
    """A preset name (``"ideal"``, ``"thesis-mti"``, ``"thesis-mti-rig"``) or a path to a ``.toml`` / ``.json`` sensor-models file."""
    text = str(spec)
    if text in PRESETS:
        return SensorModels.preset(text)
    path = Path(text)
    if not path.is_file():
        raise ValueError(f"sensor models {text!r}: not a preset {PRESETS} and no such file; give a preset name "
                         f"or the path of a file written by `acf-bridge identify`")
    if path.suffix.lower() == ".json":
        data = json.loads(path.read_text())
    else:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib
        data = tomllib.loads(path.read_text())
    return SensorModels.from_dict(data, name=path.stem)


def save_sensor_models(models: SensorModels, path: str | Path) -> None:
    """Write ``models`` as TOML (``.toml``) or JSON (any other suffix), in the format documented above."""
    path = Path(path)
    d = models.as_dict()
    if path.suffix.lower() == ".toml":
        lines = [f'format = "{FILE_FORMAT}"', f"version = {FILE_VERSION}", f'name = "{models.name}"']
        for key in ("acc", "mag", "gyro", "correction"):
            if key in d:
                lines += ["", f"[{key}]", f"num = {d[key]['num']!r}", f"den = {d[key]['den']!r}"]
        path.write_text("\n".join(lines) + "\n")
    else:
        path.write_text(json.dumps(d, indent=2) + "\n")


@dataclass(frozen=True)
class ChainFilters:
    """One path's kernel-ready filters (see the module docstring): ``O' = F_low·A + F_high·G = G + F·(A−G) + H·Ġ``."""

    f_low: TF    # C'·G_L  (= F)
    f_high: TF   # C'·G_H
    h_rate: TF | None   # (C'·(G_L + G_H) − 1)/s, None when identically zero (ideal models, no correction)


@dataclass(frozen=True)
class Design:
    """Chapter 4's design for given sensor models and corner frequencies (defaults: the thesis's corners).

    ``observer_kp_1_s`` / ``observer_ki_1_s2``: the gains of the PCF whose attitude is the low-frequency input
    (``acf``, ``acf-euler``); None for ``cf``, whose low-frequency input is the raw sensor angle. They set the
    paths the compensator inverts (:meth:`path_models`); ``C = 1/P`` is then exact for the filter that runs."""

    models: SensorModels = field(default_factory=SensorModels)
    lowpass_corner_rad_s: float = THESIS_LOWPASS_CORNER_RAD_S          # (4.1)
    lowpass_order: int = 3                                             # (4.1)
    lowpass_corner_mag_rad_s: float = THESIS_LOWPASS_CORNER_RAD_S      # (4.4)
    lowpass_order_mag: int = 1                                         # (4.4)
    highpass_corner_rad_s: float = THESIS_HIGHPASS_CORNER_RAD_S        # (4.2)
    highpass_order: int = 2                                            # (4.2)
    observer_kp_1_s: float | None = None                               # (5.1) k_P of the PCF feeding A
    observer_ki_1_s2: float = 0.0                                      # (5.1) k_I of its bias integrator

    def __post_init__(self):
        for w, what in ((self.lowpass_corner_rad_s, "low-pass corner"),
                        (self.lowpass_corner_mag_rad_s, "magnetometer low-pass corner"),
                        (self.highpass_corner_rad_s, "high-pass corner")):
            _check_corner(w, what)
        if self.observer_kp_1_s is not None and not (self.observer_kp_1_s >= 0 and self.observer_ki_1_s2 >= 0):
            raise ValueError(f"observer gains k_P {self.observer_kp_1_s!r}, k_I {self.observer_ki_1_s2!r}: give "
                             f"non-negative gains")
        m = self.models
        for tf, what in ((m.acc, "G_A (accelerometer)"), (m.mag, "G_M (magnetometer)"),
                         (m.correction, "D_AG (correction)")):
            g = tf.dcgain()
            if not abs(g - 1.0) < 1e-6:
                raise ValueError(f"sensor model {what} has DC gain {g:.6g}; the design needs 1 (scale the "
                                 f"numerator so that num(0)/den(0) = 1)")
        hg = self.g_h * m.gyro
        if not abs(hg.dcgain()) < 1e-9:
            raise ValueError(f"G_H·G_G does not vanish at s = 0 (G_G has more integrators than G_H has zeros): "
                             f"raise the high-pass order above {self.highpass_order}")
        for name in ("p_ag", "p_mg"):
            z = getattr(self, name).zeros()
            if np.any(z.real >= 0):
                raise ValueError(f"{name.upper()} has zeros {z[z.real >= 0]} in the right half plane: its "
                                 f"compensator 1/P would be unstable; change the corner frequencies")

    # chapter 4 parts -----------------------------------------------------------------------------------------
    @property
    def g_la(self) -> TF:
        return lowpass(self.lowpass_corner_rad_s, self.lowpass_order)                 # (4.1)

    @property
    def g_lm(self) -> TF:
        return lowpass(self.lowpass_corner_mag_rad_s, self.lowpass_order_mag)         # (4.4)

    @property
    def g_h(self) -> TF:
        return highpass(self.highpass_corner_rad_s, self.highpass_order)              # (4.2)

    def path_models(self, g_sensor: TF) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The low- and high-frequency inputs the filter is fed, as ``(nA, nG, d)``: ``A/θ = nA/d``, ``G/θ = nG/d``.

        Without an observer (``cf``): ``A = G_sensor·θ`` and ``G = G_G·θ``. With the PCF (5.1) in front
        (``acf``, ``acf-euler``), per axis and for small errors its attitude and its bias-corrected gyro integral
        are, with ``a = G_sensor``, ``g = G_G`` and ``Δ = s² + k_P s + k_I``,

            A = [s²·g + (k_P s + k_I)·a] / Δ · θ,      G = [(s² + k_P s)·g + k_I·a] / Δ · θ

        (from ``sθ_P = s·gθ − b + k_P(aθ − θ_P)``, ``s·b = −k_I(aθ − θ_P)``). When ``a ≡ g`` (ideal models) both
        are ``g·θ`` and the observer changes nothing, so the plain form is used (the same filters to the bit)."""
        pm = np.polymul
        nS, dS, nG, dG = g_sensor.num, g_sensor.den, self.models.gyro.num, self.models.gyro.den
        same = nS.size == nG.size and dS.size == dG.size and np.allclose(nS * dG[0], nG * dS[0], rtol=0, atol=0) \
            and np.allclose(dS * dG[0], dG * dS[0], rtol=0, atol=0)
        if self.observer_kp_1_s is None or same:
            return pm(nS, dG), pm(nG, dS), pm(dS, dG)
        kp, ki = float(self.observer_kp_1_s), float(self.observer_ki_1_s2)
        delta = np.array([1.0, kp, ki])
        n_a = np.polyadd(pm([1.0, 0.0, 0.0], pm(nG, dS)), pm([kp, ki], pm(nS, dG)))
        n_g = np.polyadd(pm([1.0, kp, 0.0], pm(nG, dS)), pm([ki], pm(nS, dG)))
        return _poly(n_a), _poly(n_g), pm(delta, pm(dS, dG))

    def _plant(self, g_l: TF, g_sensor: TF) -> TF:
        n_a, n_g, d_e = self.path_models(g_sensor)
        pm = np.polymul
        nL, dL, nH, dH = g_l.num, g_l.den, self.g_h.num, self.g_h.den
        q = np.polyadd(pm(pm(nL, n_a), dH), pm(pm(nH, n_g), dL))
        return TF(*_strip_common_s(_poly(q), pm(pm(dL, dH), d_e))).minreal()

    @property
    def p_ag(self) -> TF:
        """(4.3) ``P_AG = G_LA·A/θ + G_H·G/θ``: ``G_LA·G_A + G_H·G_G`` without an observer."""
        return self._plant(self.g_la, self.models.acc)

    @property
    def p_mg(self) -> TF:
        """(4.5) ``P_MG``, the same for the heading path (``G_LM·G_M + G_H·G_G`` without an observer)."""
        return self._plant(self.g_lm, self.models.mag)

    @property
    def c_ag(self) -> TF:
        return self.p_ag.inv()                                                        # (4.6)

    @property
    def c_mg(self) -> TF:
        return self.p_mg.inv()                                                        # (4.7)

    @property
    def d_ag(self) -> TF:
        return self.models.correction                                                 # (6.1)

    @property
    def c_ag_final(self) -> TF:
        return self.c_ag * self.d_ag                                                  # (6.1) C'_AG = C_AG·D_AG

    # kernel-ready filters -------------------------------------------------------------------------------------
    def _chain(self, g_l: TF, g_sensor: TF, correction: TF) -> ChainFilters:
        # With G_L = nL/dL, G_H = nH/dH, D = nD/dD, the inputs A/θ = nA/d and G/θ = nG/d (path_models) and
        # Q = nL·nA·dH + nH·nG·dL (the numerator of P, whose denominator is dL·dH·d):
        #   F_low  = C'·G_L        = nD·nL·dH·d / (dD·Q)
        #   F_high = C'·G_H        = nD·nH·dL·d / (dD·Q)
        #   M      = C'·(G_L+G_H)  = nD·d·(nL·dH + nH·dL) / (dD·Q)
        # written out so that dL (a repeated root, which numeric cancellation handles badly) cancels exactly.
        pm = np.polymul
        nL, dL, nH, dH = g_l.num, g_l.den, self.g_h.num, self.g_h.den
        n_a, n_g, d_e = self.path_models(g_sensor)
        nD, dD = correction.num, correction.den
        q = np.polyadd(pm(pm(nL, n_a), dH), pm(pm(nH, n_g), dL))
        den = pm(dD, q)
        f_low = TF(*_strip_common_s(pm(pm(nD, nL), pm(dH, d_e)), den)).minreal()
        f_high = TF(*_strip_common_s(pm(pm(nD, nH), pm(dL, d_e)), den)).minreal()
        m_num = pm(pm(nD, d_e), np.polyadd(pm(nL, dH), pm(nH, dL)))
        m_num, m_den = _strip_common_s(_poly(m_num), den)
        diff = _poly(np.polysub(m_num, m_den))
        scale = max(np.max(np.abs(m_num)), np.max(np.abs(m_den)))
        if np.max(np.abs(diff)) <= 1e-12 * scale:
            h = None
        else:
            if abs(diff[-1]) > 1e-9 * scale:
                raise ValueError("C'·(G_L + G_H) does not have unit DC gain: check the sensor models")
            h = TF(diff[:-1] if diff.size > 1 else [0.0], m_den).minreal()
        for tf in (f_low, f_high) + ((h,) if h is not None else ()):
            if not tf.is_proper:
                raise ValueError("a chain filter is improper: the sensor models' relative degree is too low for "
                                 "these filter orders; raise the low-pass order")
        return ChainFilters(f_low, f_high, h)

    def chain_filters(self) -> tuple[ChainFilters, ChainFilters]:
        """(attitude path with C'_AG, heading path with C_MG)."""
        return (self._chain(self.g_la, self.models.acc, self.models.correction),
                self._chain(self.g_lm, self.models.mag, TF.one()))

    # the chain's response ------------------------------------------------------------------------------------
    def chain_response(self, w_rad_s: np.ndarray, path: str = "attitude", dt_s: float | None = None,
                       sensor: SensorModels | None = None, form: str = "error") -> np.ndarray:
        """The estimate over the true angle, ``O'/θ``, of the running filter at ``ω`` (0 dB and 0° is exact).

        ``sensor``: the sensor the filter is fed (default: the one these models describe, including the rig
        residual 1/D on the attitude path, so that a design matched to its sensor gives 1). ``dt_s``: None for
        the continuous design, else the filter as the kernels run it at that interval: sensor angles sampled at
        t_k, gyro samples the mean rate over (t_{k−1}, t_k], the PCF's propagate-then-correct step (Lie
        splitting of (5.1)) with its bias used by the next propagation and (``acf``) by G's, and the chain
        filters in their Tustin form. ``form``: ``"error"`` (``acf``: ``G + F·(A − G) + H·Ġ``) or ``"euler"``
        (``cf``, ``acf-euler``: ``F_low·A + F_high·G``). The one definition behind ``acf-bridge design``'s
        printed chain error and its plots, and what tests/estimators/test_chain_response.py measures."""
        w = np.asarray(w_rad_s, dtype=np.float64)
        sensor = self.models if sensor is None else sensor
        if path == "attitude":
            chain = self.chain_filters()[0]
            residual = sensor.attitude_residual().freqresp(w)
            a, g = sensor.acc.freqresp(w) * residual, sensor.gyro.freqresp(w) * residual
        elif path == "heading":
            chain = self.chain_filters()[1]
            a, g = sensor.mag.freqresp(w), sensor.gyro.freqresp(w)
        else:
            raise ValueError(f"path {path!r}: give 'attitude' or 'heading'")
        if form not in ("error", "euler"):
            raise ValueError(f"form {form!r}: give 'error' (acf) or 'euler' (cf, acf-euler)")
        kp = self.observer_kp_1_s
        ki = self.observer_ki_1_s2
        if dt_s is None:
            s = 1j * w
            if kp is None:
                x, gp = a, g
            else:
                delta = s * s + kp * s + ki
                x = (s * s * g + (kp * s + ki) * a) / delta
                gp = ((s * s + kp * s) * g + ki * a) / delta
            f_low, f_high = chain.f_low.freqresp(w), chain.f_high.freqresp(w)
            h = chain.h_rate.freqresp(w) * s if chain.h_rate is not None else 0.0
            if form == "euler":
                return f_low * x + f_high * gp
            return gp + f_low * (x - gp) + h * gp
        t = float(dt_s)
        u = np.exp(-1j * w * t)            # z⁻¹
        inc = g * (1.0 - u)                # the gyro sample × T: (gθ)(t_k) − (gθ)(t_{k−1})
        if kp is None:
            x, gp = a, g
        else:
            c = min(kp * t, 1.0)
            # Per axis, k-th sample: x⁻ = x_{k−1} + inc − T·b_{k−1}; x = (1 − c)·x⁻ + c·A; b = b_{k−1} − k_I·T·(A − x⁻).
            # As phasors with unknowns X, B (x⁻ = uX + inc − uTB):
            #   X·(1 − (1 − c)u) + (1 − c)uT·B = (1 − c)·inc + c·A
            #   −k_I T u·X + (1 − u + k_I T² u)·B = −k_I T·(A − inc)
            m11, m12 = 1.0 - (1.0 - c) * u, (1.0 - c) * u * t
            m21, m22 = -ki * t * u, 1.0 - u + ki * t * t * u
            r1, r2 = (1.0 - c) * inc + c * a, -ki * t * (a - inc)
            det = m11 * m22 - m12 * m21
            x = (r1 * m22 - m12 * r2) / det
            b = (m11 * r2 - m21 * r1) / det
            gp = (inc - t * b) / (1.0 - u)  # G integrates ω − b̂ with this sample's updated b̂
        f_low = discrete_freqresp(chain.f_low, t, w)
        if form == "euler":
            return f_low * x + discrete_freqresp(chain.f_high, t, w) * gp
        h = discrete_freqresp(chain.h_rate, t, w) * (1.0 - u) / t if chain.h_rate is not None else 0.0
        return gp + f_low * (x - gp) + h * gp


def _tf2ss(num, den):
    from scipy import signal

    return signal.tf2ss(num, den)


def realise(tf: TF) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A continuous state-space realisation ``(A (n,n), B (n,), C (n,), D)`` of a proper TF (controllable form)."""
    if not tf.is_proper:
        raise ValueError("cannot realise an improper transfer function")
    if tf.den.size == 1:
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(tf.num[-1] / tf.den[0])
    # scipy's tf2ss, its result kept beside the kernel cache: the daemon then starts without importing scipy
    a, b, c, d = _cache.memo_arrays("tf2ss", (tf.num, tf.den), lambda: _tf2ss(tf.num, tf.den))
    return a, b[:, 0].copy(), c[0].copy(), float(d[0, 0])


def discretise(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Trapezoidal (Tustin) step matrices ``Φ, Γ``: ``x⁺ = Φx + Γ(u + u⁺)`` (reference for the numba kernel)."""
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"sample interval {dt_s!r} s: give a positive finite dt")
    n = a.shape[0]
    lhs = np.eye(n) - 0.5 * dt_s * a
    phi = np.linalg.solve(lhs, np.eye(n) + 0.5 * dt_s * a)
    gam = np.linalg.solve(lhs, 0.5 * dt_s * b)
    return phi, gam


def discrete_freqresp(tf: TF, dt_s: float, w_rad_s: np.ndarray) -> np.ndarray:
    """The response of the discretised filter (as the kernel runs it) at ``z = e^{jωT}``."""
    a, b, c, d = realise(tf)
    w = np.asarray(w_rad_s, dtype=np.float64)
    if a.shape[0] == 0:
        return np.full(w.shape, d, dtype=complex)
    phi, gam = discretise(a, b, dt_s)
    n = a.shape[0]
    out = np.empty(w.shape, dtype=complex)
    for i, wi in enumerate(w.ravel()):
        z = np.exp(1j * wi * dt_s)
        out.flat[i] = c @ np.linalg.solve(z * np.eye(n) - phi, gam * (1.0 + z)) + d
    return out


def design_from_params(sensor_models: str, lowpass_corner_rad_s: float, lowpass_corner_mag_rad_s: float,
                       highpass_corner_rad_s: float, observer_kp_1_s: float | None = None,
                       observer_ki_1_s2: float = 0.0) -> Design:
    """The Design an estimator's parameters describe (a preset name or sensor-models file, the corners, and
    for ``acf``/``acf-euler`` the gains of the PCF that feeds the low-frequency path)."""
    return Design(models=load_sensor_models(sensor_models), lowpass_corner_rad_s=lowpass_corner_rad_s,
                  lowpass_corner_mag_rad_s=lowpass_corner_mag_rad_s, highpass_corner_rad_s=highpass_corner_rad_s,
                  observer_kp_1_s=observer_kp_1_s, observer_ki_1_s2=observer_ki_1_s2)
