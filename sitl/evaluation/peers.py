"""The peers of the benchmark behind the project's batch interface.

``make_peer(name, **params).batch(gyr_rad_s, acc_m_s2, mag, dt_s) -> AttitudeSeries`` takes the same FRD
body-frame samples as the project's estimators and returns NED-from-body quaternions, so the benchmark
treats every method alike. The peers are an optional extra (``pip install acf-bridge[bench]``), imported
only when asked for:

- ``vqf``: VQF, 9D, sample by sample (Laidig & Seel 2023), the ``vqf`` package.
- ``vqf-offline``: offlineVQF, the same filter run forward and backward over the whole recording.
- ``imufusion``: the Fusion AHRS of x-io Technologies, the ``imufusion`` package.
- ``madgwick``, ``mahony``: the ``ahrs`` package's implementations.

Each library keeps its own earth frame: VQF's and ``ahrs``'s Mahony are ENU (z up, mag along y), Fusion in
its NWU convention and ``ahrs``'s Madgwick are NWU (z up, mag along x). All of them read the accelerometer as
specific force (+g on the up axis at rest), which is what an FRD body frame gives, so the body frame needs no
change; only the earth frame of the output is converted to NED, here, in ``_to_ned``. A missing sample
(NaN in gyr or acc, NaN magnetometer) is passed as zeros, which every one of these libraries skips.
"""
from __future__ import annotations

import dataclasses
import importlib
import importlib.util
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from estimators import rotations
from estimators.base import AttitudeSeries

PEER_NAMES = ("vqf", "vqf-offline", "imufusion", "madgwick", "mahony")
# the package behind each peer (the ``bench`` extra brings them)
MODULES = {"vqf": "vqf", "vqf-offline": "vqf", "imufusion": "imufusion", "madgwick": "ahrs", "mahony": "ahrs"}

_INSTALL = "pip install 'acf-bridge[bench]'"

# 180° about x maps NWU (north, west, up) onto NED (north, east, down).
Q_NED_FROM_NWU = np.array([0.0, 1.0, 0.0, 0.0])


def _import(module: str, peer: str):
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise RuntimeError(f"peer {peer!r} needs the {module!r} package: {_INSTALL}") from exc


def _to_ned(q_earth_from_body: np.ndarray, earth: str) -> np.ndarray:
    """The one place where a peer's earth frame becomes NED."""
    q = np.asarray(q_earth_from_body, dtype=float)
    if earth == "ENU":
        q = rotations.enu_to_ned_quat(q)
    elif earth == "NWU":
        q = rotations.quat_mul(Q_NED_FROM_NWU, q)
    elif earth != "NED":
        raise ValueError(f"unknown earth frame {earth!r}")
    return rotations.quat_normalize(q)


def _from_ned(q_ned_from_body: np.ndarray, earth: str) -> np.ndarray:
    if earth == "ENU":
        return rotations.ned_to_enu_quat(q_ned_from_body)
    if earth == "NWU":
        return rotations.quat_mul(rotations.quat_conj(Q_NED_FROM_NWU), q_ned_from_body)
    return np.asarray(q_ned_from_body, dtype=float)


def initial_attitude_ned(acc_m_s2: np.ndarray, mag: np.ndarray) -> np.ndarray:
    """NED-from-body quaternion from one accelerometer and magnetometer sample (TRIAD); heading 0 when the
    magnetometer is missing."""
    down = -np.asarray(acc_m_s2, dtype=float)
    down = down / np.linalg.norm(down)
    m = np.asarray(mag, dtype=float)
    if not np.all(np.isfinite(m)) or np.linalg.norm(np.cross(down, m)) < 1e-9:
        m = np.array([1.0, 0.0, 0.0]) if abs(down[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    east = np.cross(down, m)
    east /= np.linalg.norm(east)
    north = np.cross(east, down)
    # the rows are the earth axes in body coordinates: v_ned = R v_body
    return rotations.matrix_to_quat(np.vstack([north, east, down]))


def _clean(gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray | None):
    gyr = np.array(gyr, dtype=float)
    acc = np.array(acc, dtype=float)
    gyr[~np.all(np.isfinite(gyr), axis=1)] = 0.0
    bad_acc = ~np.all(np.isfinite(acc), axis=1) | (np.linalg.norm(np.nan_to_num(acc), axis=1) == 0.0)
    acc[bad_acc] = 0.0
    if mag is None:
        return gyr, acc, None
    mag = np.array(mag, dtype=float)
    bad_mag = ~np.all(np.isfinite(mag), axis=1)
    if bad_mag.all():
        return gyr, acc, None  # 6D
    mag[bad_mag] = 0.0
    return gyr, acc, mag


def _fixed_dt(dt_s: Any, n: int) -> float:
    """These libraries take one sample interval; use the median of the recording's."""
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), (n,))
    good = dt[np.isfinite(dt) & (dt > 0)]
    if good.size == 0:
        raise ValueError("no valid sample interval (dt_s > 0) in the recording")
    return float(np.median(good))


class Peer:
    """A peer with the Estimator's batch interface: ``Params``, ``param_items()``, ``set_param()``,
    ``batch()``."""

    name: ClassVar[str]
    earth: ClassVar[str]

    @dataclass
    class Params:
        pass

    def __init__(self, params: Any = None, **overrides: Any):
        self.params = dataclasses.replace(params) if params is not None else self.Params()
        for key, value in overrides.items():
            self.set_param(key, value)

    def param_items(self) -> list[tuple[str, Any]]:
        return [(f.name, getattr(self.params, f.name)) for f in fields(self.params)]

    def set_param(self, name: str, value: Any) -> None:
        known = {f.name: f for f in fields(self.params)}
        if name not in known:
            raise ValueError(f"{self.name}: unknown parameter {name!r}; known: {', '.join(known)}")
        current = getattr(self.params, name)
        if isinstance(current, bool) and isinstance(value, str):
            if value.lower() not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
                raise ValueError(f"{self.name}.{name}: {value!r} is not a boolean (true/false)")
            value = value.lower() in ("true", "1", "yes", "on")
        try:
            value = type(current)(value)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.name}.{name}: {value!r} is not a {type(current).__name__}") from exc
        if isinstance(value, float) and not (np.isfinite(value) and value >= 0.0):
            raise ValueError(f"{self.name}.{name}: {value!r} must be finite and >= 0")
        setattr(self.params, name, value)

    def batch(self, gyr_rad_s, acc_m_s2, mag, dt_s) -> AttitudeSeries:
        gyr, acc, mag = _clean(gyr_rad_s, acc_m_s2, mag)
        n = len(gyr)
        if n == 0:
            raise ValueError(f"{self.name}: empty recording")
        dt = _fixed_dt(dt_s, n)
        q_earth, bias = self._run(gyr, acc, mag, dt)
        q = _to_ned(q_earth, self.earth)
        rates = np.asarray(gyr_rad_s, dtype=float) - bias
        return AttitudeSeries(
            quat_wxyz=q, euler_rpy_rad=rotations.quat_to_euler(q), rates_rad_s=rates
        )

    def _run(self, gyr, acc, mag, dt) -> tuple[np.ndarray, np.ndarray]:
        """(N, 4) quaternions in the peer's earth frame and the gyro bias (N, 3) or (3,), rad/s."""
        raise NotImplementedError

    def _first_attitude(self, acc, mag) -> np.ndarray:
        """The peer's start in its own earth frame, from the first sample with an accelerometer reading."""
        i = int(np.argmax(np.linalg.norm(acc, axis=1) > 0))
        m = mag[i] if mag is not None and np.linalg.norm(mag[i]) > 0 else np.full(3, np.nan)
        return _from_ned(initial_attitude_ned(acc[i], m), self.earth)


class VQFPeer(Peer):
    """VQF (Laidig & Seel, "VQF: Highly accurate IMU orientation estimation with bias estimation and
    magnetic disturbance rejection", Information Fusion 2023), real-time, 9D when a magnetometer is there."""

    name = "vqf"
    earth = "ENU"

    @dataclass
    class Params:
        tau_acc_s: float = 3.0
        """Time constant of the accelerometer low-pass correction, s (VQF's tauAcc)."""
        tau_mag_s: float = 9.0
        """Time constant of the magnetometer heading correction, s (VQF's tauMag)."""
        motion_bias_est: bool = True
        """Estimate the gyro bias during motion."""
        rest_bias_est: bool = True
        """Estimate the gyro bias at rest."""
        mag_dist_rejection: bool = True
        """Reject magnetic disturbances (norm and dip tests)."""

    def _vqf_params(self) -> dict[str, Any]:
        p = self.params
        return dict(
            tauAcc=p.tau_acc_s,
            tauMag=p.tau_mag_s,
            motionBiasEstEnabled=p.motion_bias_est,
            restBiasEstEnabled=p.rest_bias_est,
            magDistRejectionEnabled=p.mag_dist_rejection,
        )

    def _run(self, gyr, acc, mag, dt):
        vqf = _import("vqf", self.name)
        filt = vqf.VQF(dt, **self._vqf_params())
        out = filt.updateBatch(np.ascontiguousarray(gyr), np.ascontiguousarray(acc),
                               None if mag is None else np.ascontiguousarray(mag))
        return out["quat6D" if mag is None else "quat9D"], out["bias"]


class OfflineVQFPeer(VQFPeer):
    """offlineVQF: VQF's non-causal variant (forward-backward over the recording), an upper bound for what
    post-processing can reach."""

    name = "vqf-offline"

    def _run(self, gyr, acc, mag, dt):
        vqf = _import("vqf", self.name)
        out = vqf.offlineVQF(np.ascontiguousarray(gyr), np.ascontiguousarray(acc),
                             None if mag is None else np.ascontiguousarray(mag), dt, self._vqf_params())
        return out["quat6D" if mag is None else "quat9D"], out["bias"]


class FusionPeer(Peer):
    """Fusion AHRS (x-io Technologies), a Madgwick-style filter with acceleration and magnetic rejection and
    a gyroscope offset corrector; run in its NWU convention."""

    name = "imufusion"
    earth = "NWU"

    @dataclass
    class Params:
        gain: float = 0.5
        """Weight of the accelerometer and magnetometer correction, dimensionless (Fusion's gain)."""
        acceleration_rejection_deg: float = 10.0
        """Error above which the accelerometer is ignored, deg."""
        magnetic_rejection_deg: float = 10.0
        """Error above which the magnetometer is ignored, deg."""
        rejection_timeout_s: float = 5.0
        """Longest rejection before the filter re-initialises from the sensors, s."""
        gyroscope_range_deg_s: float = 2000.0
        """Gyroscope range, deg/s: near it the filter recovers from overrange."""

    def _run(self, gyr, acc, mag, dt):
        imufusion = _import("imufusion", self.name)
        p = self.params
        rate_hz = 1.0 / dt
        # imufusion 1.3 ignores AhrsSettings' constructor keywords: set the properties one by one
        settings = imufusion.AhrsSettings()
        settings.sample_rate = rate_hz
        settings.convention = imufusion.CONVENTION_NWU
        settings.gain = p.gain
        settings.gyroscope_range = p.gyroscope_range_deg_s
        settings.acceleration_rejection = p.acceleration_rejection_deg
        settings.magnetic_rejection = p.magnetic_rejection_deg
        settings.rejection_timeout = p.rejection_timeout_s  # seconds in imufusion 1.3.3
        ahrs = imufusion.Ahrs()
        ahrs.set_settings(settings)
        # start at the first sample's attitude, like the other peers: from identity, an FRD body at rest is
        # exactly upside down for Fusion's z-up earth, where its gradient correction vanishes
        ahrs.set_quaternion(self._first_attitude(acc, mag))
        gyr_deg_s = np.degrees(gyr)
        acc_g = acc / 9.80665  # Fusion reads g; only the direction matters to it
        q = np.empty((len(gyr), 4))
        for i in range(len(gyr)):
            if mag is None or not mag[i].any():
                ahrs.update_no_magnetometer(gyr_deg_s[i], acc_g[i])
            else:
                ahrs.update(gyr_deg_s[i], acc_g[i], mag[i])
            q[i] = ahrs.get_quaternion()
        return q, np.zeros(3)


class _AhrsPeer(Peer):
    """Common loop for the ``ahrs`` package's filters: one updateMARG/updateIMU call per sample."""

    def _make(self, ahrs_filters, dt):
        raise NotImplementedError

    def _run(self, gyr, acc, mag, dt):
        ahrs = _import("ahrs", self.name)
        filt = self._make(ahrs.filters, dt)
        q = np.empty((len(gyr), 4))
        q_prev = self._first_attitude(acc, mag)
        for i in range(len(gyr)):
            if mag is not None and mag[i].any():
                q_prev = filt.updateMARG(q_prev, gyr[i], acc[i], mag[i], dt)
            else:
                q_prev = filt.updateIMU(q_prev, gyr[i], acc[i], dt)
            q[i] = q_prev
        return q, np.zeros(3)  # the rates reported are the raw gyro's: ahrs keeps no bias series


class MadgwickPeer(_AhrsPeer):
    """Madgwick's gradient-descent filter (Madgwick 2011) from the ``ahrs`` package; earth frame NWU."""

    name = "madgwick"
    earth = "NWU"

    @dataclass
    class Params:
        gain: float = 0.041
        """Gradient-descent step β, rad/s (the paper's MARG value)."""

    def _make(self, filters, dt):
        return filters.Madgwick(frequency=1.0 / dt, gain=self.params.gain)


class MahonyPeer(_AhrsPeer):
    """Mahony's explicit complementary filter (Mahony, Hamel & Pflimlin 2008) from the ``ahrs`` package;
    earth frame ENU."""

    name = "mahony"
    earth = "ENU"

    @dataclass
    class Params:
        k_p: float = 1.0
        """Proportional gain of the correction, rad/s."""
        k_i: float = 0.3
        """Integral gain of the gyro bias estimate, rad/s²."""

    def _make(self, filters, dt):
        return filters.Mahony(frequency=1.0 / dt, k_P=self.params.k_p, k_I=self.params.k_i)


_PEERS: dict[str, type[Peer]] = {
    cls.name: cls for cls in (VQFPeer, OfflineVQFPeer, FusionPeer, MadgwickPeer, MahonyPeer)
}


def make_peer(name: str, **params: Any) -> Peer:
    """A peer by name (``PEER_NAMES``); its parameters as keyword arguments."""
    try:
        cls = _PEERS[name]
    except KeyError:
        raise ValueError(f"unknown peer {name!r}; peers: {', '.join(PEER_NAMES)}") from None
    return cls(**params)


def available(name: str) -> bool:
    """Whether the package behind a peer is installed."""
    return importlib.util.find_spec(MODULES[name]) is not None
