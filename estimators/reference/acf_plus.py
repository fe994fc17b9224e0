"""``acf-plus``'s step in plain numpy: rotation matrices instead of quaternions, no caches, no layout.

The same mathematics as ``estimators.acf_plus`` (read its module docstring for the reasons), written to be
read: ``AcfPlusReference(params).step(gyr, acc, mag, dt)`` advances one sample and returns the attitude as a
rotation matrix (NED from FRD body). tests/estimators/test_acf_plus_reference.py holds the compiled kernel
to this, sample by sample, to 1e-12.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from estimators.acf_plus import ACFPlusParams
from estimators.angles import wrap_pi  # the code base's one angle wrap

__all__ = ["AcfPlusReference", "RefState"]

E_Z = np.array([0.0, 0.0, 1.0])
GYRO_MAX_RAD_S = 1e3
TINY = 1e-12


def exp_so3(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``v`` (Rodrigues)."""
    a = float(np.linalg.norm(v))
    if a < 1e-300:
        return np.eye(3)
    k = v / a
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * kx + (1.0 - math.cos(a)) * kx @ kx


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def usable_norm(v: np.ndarray) -> float:
    """‖v‖ if finite and above TINY, else 0 (a bad sample)."""
    n = float(np.sqrt(np.sum(np.asarray(v, dtype=float) ** 2)))
    return n if (n > TINY and math.isfinite(n)) else 0.0


def align_matrix(acc: np.ndarray, mag: np.ndarray, mn: float, declination: float) -> tuple[np.ndarray, bool]:
    """(2.10), (2.11), (2.5): NED-from-body from gravity and the horizontal field (rows: north, east, down
    in body components); without a usable field heading 0 (roll and pitch from gravity)."""
    g = -acc / np.linalg.norm(acc)
    if mn > 0.0:
        m = mag / mn
        h = m - np.dot(m, g) * g
        hn = usable_norm(h)
        if hn > 1e-6:
            x = h / hn
            y = np.cross(g, x)
            yn = usable_norm(y)
            if yn > 1e-6:
                return rot_z(declination) @ np.vstack([x, y / yn, g]), True
    pitch = math.atan2(-g[0], math.hypot(g[1], g[2]))
    roll = math.atan2(g[1], g[2])
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    r_y = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    r_x = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return r_y @ r_x, False


@dataclass
class RefState:
    """Everything the filter remembers between samples (module docstring of ``estimators.acf_plus``)."""

    initialised: bool = False
    R_out: np.ndarray = field(default_factory=lambda: np.eye(3))   # output attitude, NED from body
    R_g: np.ndarray = field(default_factory=lambda: np.eye(3))     # q_G: body → I
    R_inc: np.ndarray = field(default_factory=lambda: np.eye(3))   # δ_inc: I → 6D earth
    psi_c: float = 0.0
    bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rates: np.ndarray = field(default_factory=lambda: np.zeros(3))
    P: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    acc_lp: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))   # ā_I and its rate
    obs_r: float = 1.0
    obs_dist: bool = False
    rho: np.ndarray = field(default_factory=lambda: np.zeros(2))
    H_lp: np.ndarray = field(default_factory=lambda: np.zeros((2, 6)))    # rows through the Butterworth
    H: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    w2_lp: float = 0.0
    rest_gyr: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rest_acc: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rest_t: float = 0.0
    at_rest: bool = False
    mag_ref: tuple | None = None        # (norm, dip)
    cand: list = field(default_factory=lambda: [0.0, 0.0, 0.0])   # time consistent, norm, dip
    mag_dist: bool = False
    mag_dist_t: float = 0.0
    mag_ok_t: float = 0.0
    head_ok: bool = False
    head_elp: float = 0.0
    head_fast: bool = False
    var: np.ndarray = field(default_factory=lambda: np.zeros(2))
    free_acc: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    ext: float = math.nan
    resets: int = 0
    age: float = 0.0                    # time since the alignment, s


class AcfPlusReference:
    """The reference filter; ``step`` returns the NED-from-body rotation matrix after the sample."""

    def __init__(self, params: ACFPlusParams | None = None, **overrides):
        import dataclasses

        self.p = dataclasses.replace(params or ACFPlusParams(), **overrides)
        self.s = RefState()

    # --- one sample ----------------------------------------------------------------------------------
    def step(self, gyr, acc, mag, dt) -> np.ndarray:
        p, s = self.p, self.s
        gyr, acc = np.asarray(gyr, float), np.asarray(acc, float)
        mag = np.full(3, np.nan) if mag is None else np.asarray(mag, float)
        an, mn = usable_norm(acc), usable_norm(mag)
        gyr_finite = bool(np.all(np.abs(gyr) < GYRO_MAX_RAD_S))
        if not s.initialised:
            if an > 0.0:
                self._initialise(gyr, gyr_finite, acc, mag, mn)
            if gyr_finite:
                s.rates = gyr - s.bias
            return s.R_out
        if not (dt > 0.0 and math.isfinite(dt)):
            return s.R_out
        s.age += dt
        gok = gyr_finite
        if gok:                                            # 1. gyro
            w = gyr - s.bias
            s.rates = w
            s.R_g = s.R_g @ exp_so3(w * dt)
            s.w2_lp = self._lp(s.w2_lp, float(w @ w), p.tau_acc_s, dt)
        self._rest(gyr, gok, acc, an, dt)                  # 5. rest detection and rest update
        k_tilt = 0.0
        if an > 0.0:
            k_tilt = self._inclination(acc, gok, dt)      # 2.–4., 5. in motion
        k_head = self._magnetometer(mag, mn, dt) if mn > 0.0 else 0.0   # 6.–7.
        # 3a. the tilt led over the low-pass's delay τ by the correction's mean rate ρ, as far as ρ is the
        #     gyro's rate-proportional drift
        lead = p.tau_acc_s * s.w2_lp / (s.w2_lp + p.tilt_lead_rate_rad_s ** 2)
        s.R_out = rot_z(s.psi_c) @ exp_so3(np.array([lead * s.rho[0], lead * s.rho[1], 0.0])) @ s.R_inc @ s.R_g
        if an > 0.0:                                      # 8. free acceleration
            s.free_acc = s.R_out @ acc + p.gravity_m_s2 * E_Z
            s.ext = float(np.linalg.norm(s.free_acc))
        else:
            s.free_acc, s.ext = np.full(3, np.nan), math.nan
        self._variances(k_tilt, k_head, dt)               # 9.
        return s.R_out

    # --- the parts -----------------------------------------------------------------------------------
    @staticmethod
    def _lp(x, u, tau, dt):
        a = math.exp(-dt / tau)
        return a * x + (1.0 - a) * u

    def _butterworth(self, x, u, dt):
        """One zero-order-hold step of ÿ = ω²(u − y) − 2ζω ẏ, ω = √2/τ, ζ = 1/√2; x = [y, ẏ] (rows)."""
        w = math.sqrt(2.0) / self.p.tau_acc_s
        A = np.array([[0.0, 1.0], [-w * w, -math.sqrt(2.0) * w]])
        phi = scipy.linalg.expm(A * dt)
        gamma = (np.eye(2) - phi) @ np.array([1.0, 0.0])   # unit DC gain: x = [u, 0] is a fixed point
        return phi @ x + np.outer(gamma, u)

    def _initialise(self, gyr, gyr_ok, acc, mag, mn):
        p, s = self.p, self.s
        R0, ok_mag = align_matrix(acc, mag, mn, p.declination_rad)
        s.initialised = True
        s.R_out, s.R_g, s.R_inc, s.psi_c = R0, R0.copy(), np.eye(3), 0.0
        s.acc_lp = np.vstack([R0 @ acc, np.zeros(3)])
        s.rest_gyr = gyr.copy() if gyr_ok else np.zeros(3)
        s.rest_acc = acc.copy()
        s.P = np.eye(3) * p.bias_sd_init_rad_s ** 2
        s.H_lp = np.vstack([R0[0:2].reshape(-1), np.zeros(6)])
        s.H = R0[0:2].copy()
        s.head_ok = ok_mag
        s.var = np.array([p.incl_sd_rad ** 2, p.head_sd_rad ** 2 if ok_mag else math.pi ** 2])
        s.free_acc = R0 @ acc + p.gravity_m_s2 * E_Z
        s.ext = float(np.linalg.norm(s.free_acc))

    def _bias_update(self, h, z, r_base, r_hph, r_scale):
        """A scalar Kalman update of the bias with the measurement z = h·b."""
        s, bmax = self.s, self.p.bias_max_rad_s
        ph = s.P @ h
        hph = float(h @ ph)
        var = hph + (r_base + r_hph * hph) * r_scale
        if not (var > 0.0 and math.isfinite(var) and math.isfinite(z)):
            return
        k = ph / var
        s.bias = np.clip(s.bias + k * (z - float(h @ s.bias)), -bmax, bmax)
        s.P = s.P - np.outer(k, ph)

    def _rest(self, gyr, gok, acc, an, dt):
        p, s = self.p, self.s
        s.P = s.P + np.eye(3) * (p.bias_sd_init_rad_s ** 2 / p.bias_forget_s) * dt
        if gok and an > 0.0:
            s.rest_gyr = self._lp(s.rest_gyr, gyr, p.rest_filter_s, dt)
            s.rest_acc = self._lp(s.rest_acc, acc, p.rest_filter_s, dt)
            still = (np.linalg.norm(gyr - s.rest_gyr) < p.rest_gyr_rad_s
                     and np.linalg.norm(s.rest_gyr - s.bias) < p.rest_gyr_rad_s
                     and np.linalg.norm(acc - s.rest_acc) < p.rest_acc_m_s2)
            s.rest_t = s.rest_t + dt if still else 0.0
            s.at_rest = s.rest_t >= p.rest_time_s
        else:
            s.rest_t, s.at_rest = 0.0, False
        if s.at_rest:
            for i in range(3):
                self._bias_update(np.eye(3)[i], s.rest_gyr[i], p.bias_sd_rest_rad_s ** 2 * p.rest_filter_s,
                                  0.0, 1.0 / dt)

    def _inclination(self, acc, gok, dt) -> float:
        p, s = self.p, self.s
        s.acc_lp = self._butterworth(s.acc_lp, s.R_g @ acc, dt)
        a_e = s.R_inc @ s.acc_lp[0]
        na = float(np.linalg.norm(a_e))
        if not (na > TINY and math.isfinite(na)):
            return 0.0
        g = p.gravity_m_s2
        ext = float(np.linalg.norm(a_e + g * E_Z))
        a1 = math.exp(-dt / p.observer_decay_s)
        s.obs_dist = abs(na * na / (g * g) - 1.0) > p.acc_norm_threshold          # (5.3)
        if s.obs_dist:
            s.obs_r = max(a1 * s.obs_r + p.observer_growth_1_s * dt * ext / g, 1.0)   # (5.4)
        else:
            s.obs_r = 1.0 + a1 * (s.obs_r - 1.0)                                  # (5.5)
        w_acc = 1.0 / s.obs_r
        u = a_e / na
        sn = math.hypot(u[0], u[1])
        ang = math.atan2(sn, -u[2])
        if sn > 1e-12:
            c = np.array([-u[1] / sn * ang, u[0] / sn * ang])
        else:
            c = np.array([math.pi, 0.0]) if u[2] > 0.0 else np.zeros(2)
        c = w_acc * c
        s.R_inc = exp_so3(np.array([c[0], c[1], 0.0])) @ s.R_inc
        s.rho = self._lp(s.rho, c / dt, p.tau_acc_s, dt)
        R6 = s.R_inc @ s.R_g
        s.H_lp = self._butterworth(s.H_lp, R6[0:2].reshape(-1), dt)
        s.H = self._lp(s.H, s.H_lp[0].reshape(2, 3), p.tau_acc_s, dt)
        if not s.at_rest and not s.obs_dist and gok and s.age >= 3.0 * p.tau_acc_s:
            z = s.H @ s.bias - s.rho
            r_m = (p.bias_sd_motion_rad_s ** 2 + p.gyro_scale_sd ** 2 * s.w2_lp + (ext / (g * p.tau_acc_s)) ** 2)
            for j in range(2):
                self._bias_update(s.H[j], z[j], r_m, 4.0, p.tau_acc_s / dt)
        return w_acc * dt / p.tau_acc_s

    def _magnetometer(self, mag, mn, dt) -> float:
        p, s = self.p, self.s
        m_e = s.R_inc @ s.R_g @ mag
        he = math.hypot(m_e[0], m_e[1])
        dip = math.atan2(m_e[2], he)
        if s.mag_ref is None or s.age < 2.0 * p.tau_acc_s:
            s.mag_ref, s.cand, s.mag_ok_t = (mn, dip), [0.0, mn, dip], max(s.mag_ok_t, p.mag_min_ok_s)
        thr = -2.0 * math.log(p.mag_false_alarm)
        kr = 1.0 - math.exp(-dt / p.mag_ref_tau_s)

        def chi2(norm, d):
            return ((mn / norm - 1.0) / p.mag_norm_sd) ** 2 + ((dip - d) / p.mag_dip_sd_rad) ** 2

        chi2_ref = chi2(*s.mag_ref)
        undisturbed = chi2_ref <= thr
        if chi2(s.cand[1], s.cand[2]) <= thr:
            s.cand = [s.cand[0] + (0.0 if s.at_rest else dt), s.cand[1] + kr * (mn - s.cand[1]),
                      s.cand[2] + kr * (dip - s.cand[2])]
        else:
            s.cand = [0.0, mn, dip]
        if undisturbed:
            s.mag_ok_t += dt
            s.mag_ref = (s.mag_ref[0] + kr * (mn - s.mag_ref[0]), s.mag_ref[1] + kr * (dip - s.mag_ref[1]))
            s.mag_dist, s.mag_dist_t = False, 0.0
        else:
            s.mag_ok_t, s.head_elp, s.head_fast = 0.0, 0.0, False
            s.mag_dist_t += dt
            if s.cand[0] >= p.mag_new_s or s.mag_dist_t >= p.mag_reject_max_s:
                s.mag_ref = (s.cand[1], s.cand[2])
                s.mag_dist, s.mag_dist_t, undisturbed = False, 0.0, True
                s.mag_ok_t = p.mag_min_ok_s
                s.resets += 1
            else:
                s.mag_dist = True
        k_head = 0.0
        if undisturbed:
            w_mag = 1.0 if s.mag_ok_t >= p.mag_min_ok_s else 0.0
        else:
            w_mag = (thr / chi2_ref) ** 2 if s.head_ok else 0.0
        if w_mag > 0.0 and he > 0.05 * mn:
            m_o = rot_z(s.psi_c) @ m_e
            e = wrap_pi(math.atan2(m_o[1], m_o[0]) - p.declination_rad)
            if not undisturbed:
                k_head = w_mag * (1.0 - math.exp(-dt / p.tau_mag_s))
                s.psi_c = wrap_pi(s.psi_c - k_head * e)
            elif not s.head_ok:
                s.psi_c = wrap_pi(s.psi_c - e)
                s.head_ok, s.head_elp, s.resets = True, 0.0, s.resets + 1
                s.var[1] = p.head_sd_rad ** 2
            else:
                s.head_elp = self._lp(s.head_elp, e, p.heading_fast_tau_s, dt)
                lim = p.heading_fast_rad * (0.25 if s.head_fast else 1.0)
                s.head_fast = abs(s.head_elp) > lim and s.mag_ok_t >= p.heading_fast_wait_s
                tau = p.heading_fast_tau_s if s.head_fast else p.tau_mag_s
                k_head = 1.0 - math.exp(-dt / tau)
                s.psi_c = wrap_pi(s.psi_c - k_head * e)
        return k_head

    def _variances(self, k_tilt, k_head, dt):
        p, s = self.p, self.s
        pb = float(np.trace(s.P)) / 3.0
        grow = lambda v: v + (p.gyro_noise_rad_s ** 2 + 2.0 * math.sqrt(max(v * pb, 0.0))) * dt  # noqa: E731
        vt, vh = grow(s.var[0]), grow(s.var[1])
        s.var = np.array([vt + min(k_tilt, 1.0) * (p.incl_sd_rad ** 2 - vt),
                          vh + k_head * (p.head_sd_rad ** 2 - vh)])
