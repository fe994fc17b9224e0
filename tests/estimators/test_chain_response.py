"""The design and the running filter agree: ``Design.chain_response`` against the estimators on a pitch sine.

The sensor signals are generated here, independently of sitl/ and of estimators.design: the thesis's models
(3.1)–(3.3) and (6.1) are evaluated from their printed coefficients with ``np.polyval``, each sensor path's
angle is the model's steady-state sinusoid, the accelerometer and magnetometer vectors are gravity and the
field rotated by that angle (sampled at t_k), and each gyro sample is the mean rate of its path over
(t_{k−1}, t_k] (the angle difference over the interval). About one fixed body axis the rotations commute, so the
filters see exactly the per-angle chain the design describes: the measured gain and phase must agree with the
prediction to 0.05 dB and 0.5° (issue 9), and a filter designed for its sensor must be within ±0.5 dB and ±3°
of the truth at 0.1, 0.3 and 1 Hz, at 30 and 100 Hz.
"""
from __future__ import annotations

import numpy as np
import pytest

import estimators
from estimators.design import SensorModels

G_M_S2 = 9.81
FIELD_NED_UT = 50.0 * np.array([np.cos(np.radians(35.0)), 0.0, np.sin(np.radians(35.0))])
AMP_RAD = np.radians(10.0)
THESIS_CORNERS = {"highpass_corner_rad_s": 0.3, "lowpass_corner_rad_s": 2.513, "lowpass_corner_mag_rad_s": 2.513}

# The printed models, highest power first: (3.1) G_A = (0.1s + 1)(0.05s + 1), (3.3) G_G = (s + 0.0185)/s,
# (6.1) D_AG. The rig's sensor carries 1/D_AG on both attitude paths.
PRINTED = {
    "acc": ([0.005, 0.15, 1.0], [1.0]),
    "gyro": ([1.0, 0.0185], [1.0, 0.0]),
    "d_ag": ([0.05447, 0.451, 1.4, 1.932, 1.0], [0.05142, 0.4679, 1.518, 2.063, 1.0]),
}


def _gain(model: str, sensor: str, w: float) -> complex:
    """The sensor path's response at ω (``sensor``: ideal, thesis-mti or thesis-mti-rig)."""
    if sensor == "ideal":
        return 1.0 + 0j
    num, den = PRINTED[model]
    s = 1j * w
    h = np.polyval(num, s) / np.polyval(den, s)
    if sensor == "thesis-mti-rig":
        h *= np.polyval(PRINTED["d_ag"][1], s) / np.polyval(PRINTED["d_ag"][0], s)
    return h


def pitch_sine(freq_hz: float, rate_hz: float, duration_s: float, sensor: str):
    """(gyr, acc, mag, dt, t, truth pitch) for θ = 10°·sin(ωt) about body y (FRD; NED earth)."""
    w = 2 * np.pi * freq_hz
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    ga, gg = _gain("acc", sensor, w), _gain("gyro", sensor, w)
    th_acc = AMP_RAD * np.imag(ga * np.exp(1j * w * t))
    tg = np.arange(-1, n) / rate_hz
    th_gyr = AMP_RAD * np.imag(gg * np.exp(1j * w * tg))
    gyr = np.zeros((n, 3))
    gyr[:, 1] = np.diff(th_gyr) * rate_hz          # mean rate over (t_{k−1}, t_k]
    c, s = np.cos(th_acc), np.sin(th_acc)
    acc = np.column_stack([G_M_S2 * s, np.zeros(n), -G_M_S2 * c])   # R_y(θ)ᵀ (0, 0, −g)
    mag = np.column_stack([c * FIELD_NED_UT[0] - s * FIELD_NED_UT[2], np.zeros(n),
                           s * FIELD_NED_UT[0] + c * FIELD_NED_UT[2]])  # R_y(θ)ᵀ m_ned (pitch moves no heading)
    return gyr, acc, mag, np.full(n, 1.0 / rate_hz), t, AMP_RAD * np.sin(w * t)


def fitted_response(t, est, ref, freq_hz, last_cycles=4):
    """est/ref at the known frequency over the last whole cycles (offset and trend fitted away)."""
    w = 2 * np.pi * freq_hz
    sel = t >= t[-1] - last_cycles / freq_hz
    basis = np.column_stack([np.sin(w * t[sel]), np.cos(w * t[sel]), np.ones(sel.sum()), t[sel] - t[sel].mean()])
    ce, *_ = np.linalg.lstsq(basis, est[sel], rcond=None)
    cr, *_ = np.linalg.lstsq(basis, ref[sel], rcond=None)
    return complex(ce[0], ce[1]) / complex(cr[0], cr[1])


def _db_deg(h: complex) -> tuple[float, float]:
    return 20 * np.log10(abs(h)), float(np.degrees(np.angle(h)))


def _run(name, params, freq_hz, rate_hz, sensor):
    # long enough for the slowest mode (the PCF's bias integrator, ~70 s) to have died out
    duration = 200.0 + 4 / freq_hz
    gyr, acc, mag, dt, t, truth = pitch_sine(freq_hz, rate_hz, duration, sensor)
    est = estimators.make(name, **params)
    out = est.batch(gyr, acc, mag, dt)
    return est, fitted_response(t, out.euler_rpy_rad[:, 1], truth, freq_hz)


CASES = [
    # (estimator, its sensor_models, the simulated sensor, form of its chain)
    ("acf", "thesis-mti", "thesis-mti", "error"),
    ("acf", "thesis-mti-rig", "thesis-mti-rig", "error"),
    ("acf", "thesis-mti", "ideal", "error"),        # a mismatched design: the prediction is not 1
    ("acf", "ideal", "thesis-mti", "error"),
    ("acf-euler", "thesis-mti", "thesis-mti", "euler"),
    ("cf", "thesis-mti", "ideal", "euler"),
]


@pytest.mark.parametrize("rate_hz", [30.0, 100.0])
@pytest.mark.parametrize("name,models,sensor,form", CASES)
def test_running_filter_matches_the_designed_chain(name, models, sensor, form, rate_hz):
    worst = []
    for f in (0.1, 0.3, 1.0):
        est, measured = _run(name, {"sensor_models": models, **THESIS_CORNERS}, f, rate_hz, sensor)
        design = est.design(est.params) if hasattr(est, "design") else None
        if design is None:
            from estimators.design import design_from_params
            p = est.params
            design = design_from_params(p.sensor_models, p.lowpass_corner_rad_s, p.lowpass_corner_mag_rad_s,
                                        p.highpass_corner_rad_s)
        predicted = design.chain_response(np.array([2 * np.pi * f]), dt_s=1.0 / rate_hz,
                                          sensor=SensorModels.preset(sensor), form=form)[0]
        g_db, p_deg = _db_deg(measured / predicted)
        worst.append((f, g_db, p_deg))
        assert abs(g_db) <= 0.05 and abs(p_deg) <= 0.5, (f, _db_deg(measured), _db_deg(predicted))


@pytest.mark.parametrize("rate_hz", [30.0, 100.0])
@pytest.mark.parametrize("models", ["thesis-mti", "thesis-mti-rig"])
@pytest.mark.parametrize("corners", ["thesis", "defaults"])
def test_acf_designed_for_its_sensor_tracks_a_pitch_sine(models, corners, rate_hz):
    params = {"sensor_models": models, **(THESIS_CORNERS if corners == "thesis" else {})}
    for f in (0.1, 0.3, 1.0):
        _, measured = _run("acf", params, f, rate_hz, models)
        g_db, p_deg = _db_deg(measured)
        assert abs(g_db) <= 0.5 and abs(p_deg) <= 3.0, (f, g_db, p_deg)
