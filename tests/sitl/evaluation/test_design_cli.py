"""`acf-bridge design`: the printed design and the Bode plots."""
from __future__ import annotations

import re

import numpy as np
import pytest

from bridge.cli import main


def _values(pattern: str, text: str) -> list[str]:
    return re.findall(pattern, text)


def test_ideal_design_prints_the_compensator_poles_of_system_md(capsys):
    # system.md: with ideal models C = 1/(G_L + G_H) has its poles near -0.167 ± 0.166j rad/s
    assert main(["design", "--sensor-models", "ideal", "--rate", "100"]) == 0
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
