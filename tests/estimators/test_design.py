"""The chapter-3/4/6 design: the printed equations rebuilt from their parts, the compensated chain's flat
response, and the discretised filters (as the kernel runs them) against the continuous design."""
from __future__ import annotations

import json

import numpy as np
import pytest

from estimators import design as D
from estimators import filters as F

W = np.logspace(-2, 1, 200)  # 0.01–10 rad/s


def _normalised_like_print(tf: D.TF, printed: D.TF) -> D.TF:
    """Scale num and den so that their constant terms equal the printed ones (the thesis normalises so)."""
    k = printed.den[-1] / tf.den[-1]
    return D.TF(tf.num * k, tf.den * k)


def _db(x):
    return 20.0 * np.log10(np.abs(x))


@pytest.fixture(scope="module")
def thesis():
    return D.Design(models=D.SensorModels.preset("thesis-mti"))


def test_lowpass_and_highpass_rebuild_printed_4_1_4_2_4_4():
    d = D.Design()
    np.testing.assert_allclose(d.g_la.den, D.PRINTED["G_LA"].den, rtol=2e-3)
    np.testing.assert_allclose(d.g_h.den, D.PRINTED["G_H"].den, rtol=1e-12)
    np.testing.assert_allclose(d.g_lm.den, D.PRINTED["G_LM"].den, rtol=1e-12)


def test_p_ag_from_parts_matches_printed_4_3_bar_the_typo(thesis):
    p = _normalised_like_print(thesis.p_ag, D.PRINTED["P_AG"])
    printed = D.PRINTED["P_AG"]
    np.testing.assert_allclose(p.num, printed.num, rtol=2e-3)
    # Every denominator coefficient matches except the s² one: printed 1.859, the parts give 1.759.
    typo = printed.den.size - 3
    others = [i for i in range(printed.den.size) if i != typo]
    np.testing.assert_allclose(p.den[others], printed.den[others], rtol=2e-3)
    assert p.den[typo] == pytest.approx(D.P_AG_TYPO["computed"], abs=1e-3)
    assert printed.den[typo] == D.P_AG_TYPO["printed"]
    # And (4.6) is (4.3) inverted, typo included.
    np.testing.assert_array_equal(D.PRINTED["C_AG"].num, printed.den)


def test_p_mg_from_parts_matches_printed_4_5(thesis):
    p = _normalised_like_print(thesis.p_mg, D.PRINTED["P_MG"])
    np.testing.assert_allclose(p.num, D.PRINTED["P_MG"].num, rtol=2e-3)
    np.testing.assert_allclose(p.den, D.PRINTED["P_MG"].den, rtol=2e-3)
    np.testing.assert_allclose(_normalised_like_print(thesis.c_mg.inv(), D.PRINTED["P_MG"]).den,
                               D.PRINTED["C_MG"].num, rtol=2e-3)


@pytest.mark.parametrize("preset", ["ideal", "thesis-mti"])
def test_compensated_chain_is_flat_0db_0deg(preset):
    d = D.Design(models=D.SensorModels.preset(preset))
    for c, p in ((d.c_ag, d.p_ag), (d.c_mg, d.p_mg)):
        cp = c.freqresp(W) * p.freqresp(W)
        assert np.max(np.abs(_db(cp))) <= 0.05
        assert np.max(np.abs(np.degrees(np.angle(cp)))) <= 1.0
    # The kernel's filters realise the same chain: F_low·G_A + F_high·G_G = D_AG (attitude), = 1 (heading).
    m = d.models
    att, head = d.chain_filters()
    for cf, g_sensor, target in ((att, m.acc, m.correction), (head, m.mag, D.TF.one())):
        chain = cf.f_low.freqresp(W) * g_sensor.freqresp(W) + cf.f_high.freqresp(W) * m.gyro.freqresp(W)
        r = chain / target.freqresp(W)
        assert np.max(np.abs(_db(r))) <= 0.05
        assert np.max(np.abs(np.degrees(np.angle(r)))) <= 1.0


def test_printed_compensator_against_computed_response_shows_the_typo(thesis):
    """With the printed 1.859, C_AG·P_AG is visibly not flat; with 1.759 it is."""
    cp = D.PRINTED["C_AG"].freqresp(W) * thesis.p_ag.freqresp(W)
    assert np.max(np.abs(_db(cp))) > 0.3
    fixed = D.TF(D.PRINTED["C_AG"].num.copy(), D.PRINTED["C_AG"].den)
    fixed.num[-3] = D.P_AG_TYPO["computed"]
    cp = fixed.freqresp(W) * thesis.p_ag.freqresp(W)
    assert np.max(np.abs(_db(cp))) <= 0.05


def test_ideal_compensator_poles_near_the_slow_pair():
    """system.md: with ideal models C = 1/(G_L+G_H) has poles near −0.167 ± 0.166j rad/s."""
    c = D.Design().c_ag
    slow = sorted(c.poles(), key=abs)[0]
    assert slow.real == pytest.approx(-0.167, abs=0.003)
    assert abs(slow.imag) == pytest.approx(0.166, abs=0.003)
    assert np.all(c.poles().real < 0) and np.all(c.zeros().real < 0)


@pytest.mark.parametrize("preset", ["ideal", "thesis-mti"])
def test_discretised_chain_at_100hz_matches_continuous(preset):
    dt = 0.01
    d = D.Design(models=D.SensorModels.preset(preset))
    m = d.models
    att, head = d.chain_filters()
    for cf, g_sensor in ((att, m.acc), (head, m.mag)):
        cont = cf.f_low.freqresp(W) * g_sensor.freqresp(W) + cf.f_high.freqresp(W) * m.gyro.freqresp(W)
        disc = (D.discrete_freqresp(cf.f_low, dt, W) * g_sensor.freqresp(W)
                + D.discrete_freqresp(cf.f_high, dt, W) * m.gyro.freqresp(W))
        assert np.max(np.abs(_db(disc) - _db(cont))) <= 0.1
        for tf in (cf.f_low, cf.f_high) + ((cf.h_rate,) if cf.h_rate is not None else ()):
            err = np.abs(D.discrete_freqresp(tf, dt, W) - tf.freqresp(W))
            assert np.max(err) <= 0.012 * max(1.0, np.max(np.abs(tf.freqresp(W))))


def test_kernel_filter_bank_matches_scipy_and_starts_at_steady_state():
    """The numba bank (trapezoid) reproduces scipy's bilinear discretisation sample by sample."""
    from scipy import signal
    att, _ = D.Design().chain_filters()
    bank = F.FilterBank([att.f_low])
    dt = 0.01
    t = np.arange(3000) * dt
    u = 0.3 + 0.2 * np.sin(1.3 * t) + 0.1 * np.sign(np.sin(0.2 * t))
    y = bank.run(u[:, None], dt)[:, 0]
    assert y[0] == pytest.approx(u[0], abs=1e-12)   # steady state: DC gain 1, no start-up transient
    a, b, c, d = D.realise(att.f_low)
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b[:, None], c[None, :], np.array([[d]])), dt, method="bilinear")
    x0 = np.linalg.solve(np.eye(a.shape[0]) - ad, bd[:, 0] * u[0])  # the discrete steady state
    _, ref, _ = signal.dlsim((ad, bd, cd, dd, dt), u, x0=x0)
    np.testing.assert_allclose(y, ref[:, 0], atol=1e-9)


def test_kernel_discretisation_matches_reference_and_follows_dt():
    att, _ = D.Design(models=D.SensorModels.preset("thesis-mti")).chain_filters()
    bank = F.FilterBank([att.f_low, att.h_rate])
    for dt in (0.01, 1 / 285.714, 1 / 30):
        phi, gam = bank.discretised(dt)
        for i in range(2):
            ref_phi, ref_gam = D.discretise(bank.a[i], bank.b[i], dt)
            np.testing.assert_allclose(phi[i], ref_phi, atol=1e-12)
            np.testing.assert_allclose(gam[i], ref_gam, atol=1e-12)
    # A stream whose interval doubles and then drops to a third: the bank rediscretises and follows the
    # continuous filter (scipy's lsim on the same input) throughout.
    from scipy import signal
    dts = np.r_[np.full(1000, 0.01), np.full(1000, 0.02), np.full(1000, 1 / 150)]
    t = np.r_[0.0, np.cumsum(dts[1:])]
    def u_of(tt):
        return np.sin(0.5 * tt) + 0.3 * np.sin(2.0 * tt)
    y = F.FilterBank([att.f_low, None]).run(np.stack([u_of(t), 0 * t], 1), dts)
    a, b, c, d = D.realise(att.f_low)
    fine = np.arange(0.0, t[-1] + 1e-3, 5e-4)
    x0 = -np.linalg.solve(a, b) * u_of(0.0)
    _, ref, _ = signal.lsim((a, b[:, None], c[None, :], np.array([[d]])), u_of(fine), fine, X0=x0)
    assert np.max(np.abs(y[:, 0] - np.interp(t, fine, ref))) < 2e-4
    assert np.all(y[:, 1] == 0.0)


def test_shift_moves_output_by_the_offset():
    att, _ = D.Design().chain_filters()
    bank = F.FilterBank([att.f_low])
    rng = np.random.default_rng(1)
    u = rng.normal(size=300)
    base = bank.run(u[:, None], 0.01)[:, 0]
    # The same stream with a constant added to all of its history from the start: output + 0.7 (DC gain 1).
    shifted = bank.run((u + 0.7)[:, None], 0.01)[:, 0]
    np.testing.assert_allclose(shifted - base, 0.7, atol=1e-12)
    # And bank_shift adds it mid-stream to the state, which is the same thing.
    coeffs = bank.coeff_block()
    layout = bank.state_layout()  # the input and output slots by name
    s1 = np.zeros(layout.size)
    s1[layout.u] = u[0]
    F.bank_reset(s1, 0, coeffs, 0)
    for x in u[1:200]:
        F.bank_ensure_dt(s1, 0, coeffs, 0, 0.01, F.DT_REL_TOL)
        s1[layout.u] = x
        F.bank_step(s1, 0, coeffs, 0)
    s1[layout.u] = 0.7
    F.bank_shift(s1, 0, coeffs, 0)
    for i, x in enumerate(u[200:]):
        s1[layout.u] = x + 0.7
        F.bank_step(s1, 0, coeffs, 0)
        assert s1[layout.y] == pytest.approx(shifted[200 + i], abs=1e-12)


def test_bank_state_holds_only_what_evolves_and_the_coefficients_what_is_derived():
    """Φ, Γ and the interval they are for live in the coefficients (refilled when the interval changes); the
    state holds the filters' continuous states and previous inputs, besides the step's I/O and scratch."""
    att, _ = D.Design(models=D.SensorModels.preset("thesis-mti")).chain_filters()
    bank = F.FilterBank([att.f_low, att.h_rate])
    k, n = bank.n_filters, bank.n_states
    state, coeffs = bank.state_layout(), bank.coeff_layout()
    assert {s.name: s.role for s in state.slots if s.role == "state"} == {"u_prev": "state", "x": "state"}
    assert state.size == 3 * k + k * n
    assert [s.name for s in coeffs.slots if s.role == "derived"] == ["dt", "gam", "phi"]
    block = bank.coeff_block()
    F.bank_set_dt(block, 0, 0.01)
    phi, gam = bank.discretised(0.01)
    np.testing.assert_array_equal(coeffs.view(block, "phi").reshape(k, n, n), phi)
    assert coeffs.view(block, "dt")[0] == 0.01


def test_unwrap_keeps_angles_continuous():
    assert F.unwrap_to(3.1, -3.1) == pytest.approx(2 * np.pi - 3.1)
    assert F.unwrap_to(10 * np.pi, 0.1) == pytest.approx(10 * np.pi + 0.1)


def test_user_sensor_models_file_round_trip(tmp_path):
    models = D.SensorModels(acc=D.TF([0.02, 1.0], [0.01, 1.0]), mag=D.TF([20.0], [1.0, 20.0]), name="mine")
    for suffix in (".toml", ".json"):
        path = tmp_path / f"models{suffix}"
        D.save_sensor_models(models, path)
        back = D.load_sensor_models(path)
        np.testing.assert_allclose(back.acc.num, models.acc.num)
        np.testing.assert_allclose(back.mag.den, models.mag.den)
        d = D.Design(models=back, lowpass_corner_rad_s=4.0, highpass_corner_rad_s=0.5)
        att, head = d.chain_filters()
        chain = att.f_low.freqresp(W) * back.acc.freqresp(W) + att.f_high.freqresp(W)
        assert np.max(np.abs(_db(chain))) <= 0.05
    preset = tmp_path / "p.json"
    preset.write_text(json.dumps({"preset": "thesis-mti"}))
    assert D.load_sensor_models(preset).name == "thesis-mti"


def test_bad_models_raise_with_the_fix():
    with pytest.raises(ValueError, match="DC gain"):
        D.Design(models=D.SensorModels(acc=D.TF([2.0], [1.0])))
    with pytest.raises(ValueError, match="preset"):
        D.load_sensor_models("no-such-thing")
    with pytest.raises(ValueError, match="rad/s"):
        D.Design(highpass_corner_rad_s=-1.0)


def test_a_dense_block_steps_like_scipys_bilinear_discretisation():
    """A triple pole has no modal form (repeated eigenvalues): the bank keeps the dense realisation and steps
    it through the step's own scratch; the output is scipy's bilinear discretisation of the same filter."""
    from scipy import signal
    tf = D.TF([1.0], [1.0, 3.0, 3.0, 1.0])  # 1/(s + 1)³
    bank = F.FilterBank([tf])
    assert bank.row_hi[0, 0] - bank.row_lo[0, 0] == 3  # one dense 3×3 block
    dt = 0.01
    u = np.sin(0.7 * np.arange(2000) * dt) + 0.5
    y = bank.run(u[:, None], dt)[:, 0]
    a, b, c, d = D.realise(tf)
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b[:, None], c[None, :], np.array([[d]])), dt, method="bilinear")
    x0 = np.linalg.solve(np.eye(a.shape[0]) - ad, bd[:, 0] * u[0])
    _, ref, _ = signal.dlsim((ad, bd, cd, dd, dt), u, x0=x0)
    np.testing.assert_allclose(y, ref[:, 0], atol=1e-9)
