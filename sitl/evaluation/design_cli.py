"""``acf-bridge design``: the complementary-filter design of chapter 4 for given sensor models.

    acf-bridge design [--estimator acf|acf-euler|cf] [--thesis-corners] [--sensor-models FILE|PRESET]
                      [--rate HZ] [--plot DIR]

By default it shows the filter the daemon runs: the estimator's (default ``acf``) own defaults, its corners and,
for ``acf``/``acf-euler``, the PCF gains whose path the compensator inverts; ``--thesis-corners`` gives the
thesis's corners (G_LA 2.513, G_H 0.3, G_LM 2.513 rad/s). Prints each filter (G_LA, G_H, G_LM), the paths'
responses (P_AG, P_MG), the compensators (C_AG, C_MG, D_AG, C'_AG) with their poles and zeros, the kernel-ready
chain filters, and the chain's worst gain and phase error, continuous and as run at the sample rate
(``Design.chain_response``: the same definition the plot draws); ``--plot`` writes Bode plots as PNG. The
numbers come from ``estimators.design``, the same code the estimators run.
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


DESIGNED = ("acf", "acf-euler", "cf")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--estimator", default="acf", choices=DESIGNED,
                        help="whose design to show, with its default parameters (default acf, the daemon's)")
    parser.add_argument("--thesis-corners", action="store_true",
                        help="the thesis's corners (G_LA 2.513, G_H 0.3, G_LM 2.513 rad/s) instead of the estimator's")
    parser.add_argument(
        "--sensor-models", default=None, metavar="FILE",
        help="a sensor-models file (.toml/.json, written by 'acf-bridge identify') or a preset: ideal, thesis-mti, "
             "thesis-mti-rig (default: the estimator's, ideal)",
    )
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                        help="sample rate the filters are discretised for (default 100; the thesis's MTi ran at 30)")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write Bode plots (PNG) into this folder")
    parser.add_argument("--lowpass-corner", type=float, default=None, metavar="RAD_S",
                        help="corner of G_LA (4.1), rad/s (overrides the estimator's or the thesis's)")
    parser.add_argument("--lowpass-corner-mag", type=float, default=None, metavar="RAD_S",
                        help="corner of G_LM (4.4), rad/s")
    parser.add_argument("--highpass-corner", type=float, default=None, metavar="RAD_S",
                        help="corner of G_H (4.2), rad/s")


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


def chain_form(estimator: str) -> str:
    """``"error"`` for acf (G + F·(A − G) + H·Ġ), ``"euler"`` for the Euler chains."""
    return "error" if estimator == "acf" else "euler"


def chain_error(design, rate_hz: float, w_rad_s: np.ndarray, form: str = "error") -> dict[str, tuple[float, float]]:
    """Worst |gain| (dB) and |phase| (deg) of the chain's response to the true angle (``Design.chain_response``,
    for a sensor these models describe, rig residual included), continuous and as run at ``rate_hz``."""
    out = {}
    for label in ("attitude", "heading"):
        for kind, dt in (("continuous", None), (f"discrete {rate_hz:g} Hz", 1.0 / rate_hz)):
            h = design.chain_response(w_rad_s, path=label, dt_s=dt, form=form)
            out[f"{label}, {kind}"] = (
                float(np.max(np.abs(20 * np.log10(np.abs(h))))),
                float(np.max(np.abs(np.degrees(np.angle(h))))),
            )
    return out


def build_design(args: argparse.Namespace):
    """The design of ``args.estimator`` with its defaults, the thesis's corners if asked, and any override."""
    import estimators
    from estimators import design as d
    from sitl.evaluation import inputs

    est = estimators.make(getattr(args, "estimator", "acf"))
    p = est.params
    corners = {"lowpass_corner_rad_s": p.lowpass_corner_rad_s, "lowpass_corner_mag_rad_s": p.lowpass_corner_mag_rad_s,
               "highpass_corner_rad_s": p.highpass_corner_rad_s}
    if getattr(args, "thesis_corners", False):
        corners = {"lowpass_corner_rad_s": d.THESIS_LOWPASS_CORNER_RAD_S,
                   "lowpass_corner_mag_rad_s": d.THESIS_LOWPASS_CORNER_RAD_S,
                   "highpass_corner_rad_s": d.THESIS_HIGHPASS_CORNER_RAD_S}
    for key, arg in (("lowpass_corner_rad_s", args.lowpass_corner), ("lowpass_corner_mag_rad_s", args.lowpass_corner_mag),
                     ("highpass_corner_rad_s", args.highpass_corner)):
        if arg is not None:
            corners[key] = arg
    spec = args.sensor_models if args.sensor_models is not None else p.sensor_models
    models = inputs.sensor_models(spec)
    observer = {}
    if hasattr(p, "kp_1_s"):
        observer = {"observer_kp_1_s": p.kp_1_s, "observer_ki_1_s2": p.ki_1_s2}
    try:
        return d.Design(models=models, **corners, **observer)
    except ValueError as exc:  # a model the design cannot use, or corners whose compensator is unstable
        from bridge.errors import InputError

        given = [flag for flag, arg in (("--lowpass-corner", args.lowpass_corner),
                                        ("--lowpass-corner-mag", args.lowpass_corner_mag),
                                        ("--highpass-corner", args.highpass_corner)) if arg is not None]
        what = ", ".join(f"{k} {v:g}" for k, v in corners.items())
        raise InputError(f"--sensor-models {spec} with {' '.join(given) or 'the corners'} ({what})", str(exc),
                         "see estimators/design.py for what the design needs") from None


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
    which = "the thesis's corners" if args.thesis_corners else f"{args.estimator}'s defaults (what the daemon runs)"
    lines = [f"filter: {args.estimator}, {which}: G_LA {design.lowpass_corner_rad_s:.4g} rad/s, "
             f"G_H {design.highpass_corner_rad_s:.4g} rad/s, G_LM {design.lowpass_corner_mag_rad_s:.4g} rad/s"
             + (f"; fed by the PCF, k_P {design.observer_kp_1_s:g} 1/s, k_I {design.observer_ki_1_s2:g} 1/s² "
                f"(P is the path it feeds)" if design.observer_kp_1_s is not None else ""),
             f"sensor models: {m.name}" + (" (with the rig residual 1/D_AG that D_AG corrects)" if m.has_correction
                                          else ""), ""]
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
    lines += ["", f"compensated chain O'/θ over {w[0]:.3g}..{w[-1]:.3g} rad/s, for a sensor these models describe "
              f"(0 dB and 0 deg is exact; the plot bode_chain.png draws the same)"]
    for label, (gain_db, phase_deg) in chain_error(design, args.rate, w, chain_form(args.estimator)).items():
        lines.append(f"    {label:<28} max |gain| {gain_db:8.4f} dB   max |phase| {phase_deg:8.4f} deg")
    if (m.name.startswith("thesis-mti") and design.lowpass_corner_rad_s == d.THESIS_LOWPASS_CORNER_RAD_S
            and design.observer_kp_1_s is None):  # (4.3) is the cf path; acf's P is the PCF-fed one
        lines += ["", "the printed P_AG (4.3) has s^2 coefficient "
                  f"{d.P_AG_TYPO['printed']} in its denominator; the parts give {d.P_AG_TYPO['computed']}"]
    print("\n".join(lines))
    if args.plot:
        from sitl.evaluation import report

        for path in report.design_plots(design, args.rate, args.plot, form=chain_form(args.estimator)):
            log.info("wrote %s", path)
    return 0
