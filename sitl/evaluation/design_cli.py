"""``acf-bridge design``: the complementary-filter design of chapter 4 for given sensor models.

    acf-bridge design [--sensor-models FILE|ideal|thesis-mti] [--rate HZ] [--plot DIR]

Prints each filter (G_LA, G_H, G_LM), the paths' responses (P_AG, P_MG), the compensators (C_AG, C_MG, D_AG,
C'_AG) with their poles and zeros, the kernel-ready chain filters, and the discretised chain's worst gain
and phase error at the sample rate; ``--plot`` writes Bode plots as PNG. The numbers come from
``estimators.design``, the same code the estimators run.
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sensor-models", default="ideal", metavar="FILE",
        help="a sensor-models file (.toml/.json, written by 'acf-bridge identify') or a preset: ideal, thesis-mti",
    )
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                        help="sample rate the filters are discretised for (default 100; the thesis's MTi ran at 30)")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write Bode plots (PNG) into this folder")
    parser.add_argument("--lowpass-corner", type=float, default=None, metavar="RAD_S",
                        help="corner of G_LA (4.1), rad/s (default the thesis's 2.513)")
    parser.add_argument("--lowpass-corner-mag", type=float, default=None, metavar="RAD_S",
                        help="corner of G_LM (4.4), rad/s (default 2.513)")
    parser.add_argument("--highpass-corner", type=float, default=None, metavar="RAD_S",
                        help="corner of G_H (4.2), rad/s (default 0.3)")


def _poly_text(c: np.ndarray) -> str:
    n = len(c) - 1
    terms = []
    for i, a in enumerate(c):
        p = n - i
        if a == 0.0:
            continue
        s = f"{a:.6g}" + ("" if p == 0 else "s" if p == 1 else f"s^{p}")
        terms.append(s)
    return " + ".join(terms).replace("+ -", "- ") or "0"


def _roots_text(r: np.ndarray) -> str:
    if r.size == 0:
        return "none"
    parts = []
    for z in sorted(r, key=lambda z: (z.real, z.imag)):
        parts.append(f"{z.real:.4g}" if abs(z.imag) < 1e-9 else f"{z.real:.4g}{z.imag:+.4g}j")
    return ", ".join(parts)


def describe(name: str, tf) -> list[str]:
    """Lines: the transfer function, its poles, zeros and DC gain."""
    return [
        f"{name}(s) = ({_poly_text(tf.num)}) / ({_poly_text(tf.den)})",
        f"    poles: {_roots_text(tf.poles())}",
        f"    zeros: {_roots_text(tf.zeros())}",
        f"    DC gain: {tf.dcgain():.6g}",
    ]


def chain_error(design, rate_hz: float, w_rad_s: np.ndarray) -> dict[str, tuple[float, float]]:
    """Worst |gain| (dB) and |phase| (deg) error of the compensated chains ``C'·P``, continuous and as
    discretised at ``rate_hz`` (the chain filters acting on the modelled sensor angles)."""
    from estimators import design as d

    dt = 1.0 / rate_hz
    out = {}
    (att, head) = design.chain_filters()
    models = design.models
    for label, chain, g_sensor in (("attitude", att, models.acc), ("heading", head, models.mag)):
        cont = chain.f_low.freqresp(w_rad_s) * g_sensor.freqresp(w_rad_s) + chain.f_high.freqresp(w_rad_s) * models.gyro.freqresp(w_rad_s)
        disc = d.discrete_freqresp(chain.f_low, dt, w_rad_s) * g_sensor.freqresp(w_rad_s) + d.discrete_freqresp(
            chain.f_high, dt, w_rad_s) * models.gyro.freqresp(w_rad_s)
        if label == "attitude":  # D_AG corrects the rig; the chain's target is D_AG itself
            target = design.d_ag.freqresp(w_rad_s)
            cont, disc = cont / target, disc / target
        for kind, h in (("continuous", cont), (f"discrete {rate_hz:g} Hz", disc)):
            out[f"{label}, {kind}"] = (
                float(np.max(np.abs(20 * np.log10(np.abs(h))))),
                float(np.max(np.abs(np.degrees(np.angle(h))))),
            )
    return out


def build_design(args: argparse.Namespace):
    from estimators import design as d
    from sitl.evaluation import inputs

    models = inputs.sensor_models(args.sensor_models)
    kwargs = {}
    if args.lowpass_corner is not None:
        kwargs["lowpass_corner_rad_s"] = args.lowpass_corner
    if args.lowpass_corner_mag is not None:
        kwargs["lowpass_corner_mag_rad_s"] = args.lowpass_corner_mag
    if args.highpass_corner is not None:
        kwargs["highpass_corner_rad_s"] = args.highpass_corner
    return d.Design(models=models, **kwargs)


def run(args: argparse.Namespace) -> int:
    from estimators import design as d

    if not (np.isfinite(args.rate) and args.rate > 0):
        from bridge.errors import InputError

        raise InputError(f"--rate {args.rate}", "not a sample rate", "give a positive sample rate in Hz")
    if args.plot:
        from bridge.errors import check_writable

        check_writable(args.plot, "--plot", folder=True)
    design = build_design(args)
    m = design.models
    lines = [f"sensor models: {m.name}", ""]
    lines += ["chapter 3, sensor models (sensor angle / true angle)"]
    for name, tf in (("G_A", m.acc), ("G_M", m.mag), ("G_G", m.gyro)):
        lines += describe(name, tf)
    lines += ["", "chapter 4, filters"]
    for name, tf in (("G_LA", design.g_la), ("G_H", design.g_h), ("G_LM", design.g_lm)):
        lines += describe(name, tf)
    lines += ["", "paths (4.3), (4.5)"]
    for name, tf in (("P_AG", design.p_ag), ("P_MG", design.p_mg)):
        lines += describe(name, tf)
    lines += ["", "compensators (4.6), (4.7), (6.1)"]
    for name, tf in (("C_AG", design.c_ag), ("C_MG", design.c_mg), ("D_AG", design.d_ag), ("C'_AG", design.c_ag_final)):
        lines += describe(name, tf)
    att, head = design.chain_filters()
    lines += ["", "kernel-ready chain filters: O' = G + F·(A − G) + H·dG/dt"]
    for path, chain in (("attitude", att), ("heading", head)):
        lines += describe(f"F_{path}", chain.f_low)
        lines += describe(f"F_high_{path}", chain.f_high)
        lines += [f"H_{path}: none (zero for these models)"] if chain.h_rate is None else describe(f"H_{path}", chain.h_rate)
    w = np.logspace(-3, np.log10(0.45 * 2 * np.pi * args.rate), 400)
    lines += ["", f"compensated chain error over {w[0]:.3g}..{w[-1]:.3g} rad/s (0 dB and 0 deg is exact)"]
    for label, (gain_db, phase_deg) in chain_error(design, args.rate, w).items():
        lines.append(f"    {label:<28} max |gain| {gain_db:8.4f} dB   max |phase| {phase_deg:8.4f} deg")
    if m.name == "thesis-mti" and design.lowpass_corner_rad_s == d.THESIS_LOWPASS_CORNER_RAD_S:
        lines += ["", "the printed P_AG (4.3) has s^2 coefficient "
                  f"{d.P_AG_TYPO['printed']} in its denominator; the parts give {d.P_AG_TYPO['computed']}"]
    print("\n".join(lines))
    if args.plot:
        from sitl.evaluation import report

        for path in report.design_plots(design, args.rate, args.plot):
            log.info("wrote %s", path)
    return 0
