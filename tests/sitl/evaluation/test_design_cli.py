"""`acf-bridge design`: the printed design and the Bode plots."""
from __future__ import annotations

import re

import numpy as np
import pytest

from bridge.cli import main


def _values(pattern: str, text: str) -> list[str]:
    return re.findall(pattern, text)


def test_ideal_design_prints_the_compensator_poles_of_system_md(capsys):
    # system.md: with ideal models and the thesis's corners C = 1/(G_L + G_H) has its poles near -0.167 ± 0.166j rad/s
    assert main(["design", "--sensor-models", "ideal", "--rate", "100", "--thesis-corners"]) == 0
    out = capsys.readouterr().out
    c_ag = out.split("C_AG(s)")[1].split("\n")[1]
    poles = [complex(p.replace(" ", "")) for p in c_ag.split("poles:")[1].split(",")]
    slow = min(poles, key=lambda p: abs(p))
    assert abs(slow.real + 0.167) < 0.005 and abs(abs(slow.imag) - 0.166) < 0.005


def test_thesis_design_chain_is_flat_and_plots_are_written(tmp_path, capsys):
    assert main(["design", "--sensor-models", "thesis-mti", "--rate", "30", "--plot", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = dict(
        (m[0].strip(), (float(m[1]), float(m[2])))
        for m in _values(r"\n\s+(\w+, [\w .]+?)\s+max \|gain\|\s+([\d.]+) dB\s+max \|phase\|\s+([\d.]+) deg", out)
    )
    assert rows["attitude, continuous"][0] < 1e-6 and rows["heading, continuous"][0] < 1e-6
    # discretised at 30 Hz (the thesis's MTi), the chain stays well inside the 0.5 dB claim
    assert rows["attitude, discrete 30 Hz"][0] < 0.1
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["bode_chain.png", "bode_compensators.png", "bode_filters.png", "bode_paths.png"]
    assert all((tmp_path / p).stat().st_size > 10_000 for p in pngs)


def test_design_rejects_a_missing_sensor_models_file(tmp_path, capsys):
    assert main(["design", "--sensor-models", str(tmp_path / "absent.toml")]) == 2
    err = capsys.readouterr().err
    assert "absent.toml: no such file" in err and len(err.strip().splitlines()) == 1


def test_default_design_is_the_daemons_filter_and_the_thesis_corners_one_flag_away(capsys):
    import estimators

    p = estimators.make("acf").params
    assert main(["design"]) == 0
    out = capsys.readouterr().out
    assert f"G_H {p.highpass_corner_rad_s:.4g} rad/s" in out and f"k_P {p.kp_1_s:g}" in out
    assert main(["design", "--thesis-corners"]) == 0
    assert "G_H 0.3 rad/s" in capsys.readouterr().out


def test_printed_chain_error_is_the_plotted_definition(capsys):
    """One definition (Design.chain_response) for the printed figure and the plot: a thesis-mti design on the
    rig's sensor (thesis-mti-rig) prints the rig-corrected chain, not D_AG's own -1.15 dB."""
    from argparse import Namespace

    from estimators import design as d
    from sitl.evaluation import design_cli

    args = Namespace(estimator="acf", thesis_corners=True, sensor_models="thesis-mti-rig", lowpass_corner=None,
                     lowpass_corner_mag=None, highpass_corner=None)
    des = design_cli.build_design(args)
    w = np.logspace(-3, np.log10(0.45 * 2 * np.pi * 30), 400)
    printed = design_cli.chain_error(des, 30.0, w)
    h = des.chain_response(w, dt_s=1 / 30.0)
    assert printed["attitude, discrete 30 Hz"][0] == pytest.approx(np.max(np.abs(20 * np.log10(np.abs(h)))))
    assert printed["attitude, continuous"][0] < 1e-6
    # and D_AG alone, which the old chain (ideal sensor under a D_AG design) showed, is over a decibel
    assert np.max(np.abs(20 * np.log10(np.abs(d.PRINTED["D_AG"].freqresp(w))))) > 1.0
