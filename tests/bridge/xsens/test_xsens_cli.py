"""``acf-bridge xsens dump`` and ``xsens info``."""
from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.xsens import cli, codec, legacy
from sitl.emulator import Emulator

ROOT = Path(__file__).resolve().parents[3]
FIXTURES = ROOT / "tests" / "fixtures" / "xsens"
pytestmark = pytest.mark.timeout(60)


def _run(argv, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    code = cli.run(parser.parse_args(argv))
    return code, capsys.readouterr().out


def test_dump_jsonl_has_one_object_per_data_message_with_xbus_names(capsys):
    code, out = _run(["dump", str(FIXTURES / "5" / "output.bin")], capsys)
    assert code == 0
    lines = [json.loads(line) for line in out.splitlines()]
    assert len(lines) == 100 and all(m["mid"] == 54 for m in lines)
    first = lines[0]["packets"]
    assert first["PacketCounter"] == 43798 and first["BaroPressure"] == 101389
    assert isinstance(first["UtcTime"], dict) and first["UtcTime"]["year"] == 2019
    q = next(m["packets"]["Quaternion"] for m in lines if "Quaternion" in m["packets"])
    assert len(q) == 4 and np.float32(q[0]) == np.float32(0.0038471566513180733)
    sat = next(m["packets"]["GnssSatInfo"] for m in lines if "GnssSatInfo" in m["packets"])
    assert sat["numSvs"] == 28 and len(sat["satellites"]) == 28


def test_dump_csv_has_a_column_per_number(capsys):
    code, out = _run(["dump", str(FIXTURES / "1" / "output.bin"), "--format", "csv"], capsys)
    rows = list(csv.DictReader(io.StringIO(out)))
    assert code == 0 and len(rows) == 100
    assert {"Acceleration.x", "Acceleration.z", "DeltaQ.w", "UtcTime.ns", "GnssPvtData.lat"} <= set(rows[0])
    assert float(rows[0]["Acceleration.y"]) == pytest.approx(-7.255744934082031)


def test_dump_decodes_legacy_messages_given_their_layout(tmp_path, capsys):
    fmt = legacy.LegacyFormat(legacy.IMU_OUTPUT_MODE, legacy.IMU_OUTPUT_SETTINGS)
    values = {"Acceleration": (0.0, 0.0, 9.75), "RateOfTurn": (0.5, 0.0, 0.0), "MagneticField": (1.0, 0.0, 0.0),
              "StatusByte": 1}
    path = tmp_path / "legacy.bin"
    path.write_bytes(b"".join(fmt.encode_frame({**values, "PacketCounter": k}) for k in range(3)))
    code, out = _run(["dump", str(path), "--legacy-mode", "0802", "--legacy-settings", "1"], capsys)
    msgs = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and [m["packets"]["PacketCounter"] for m in msgs] == [0, 1, 2]
    assert msgs[0]["mid"] == 0x32 and msgs[0]["packets"]["Acceleration"] == [0.0, 0.0, 9.75]


def test_dump_missing_input_says_so(tmp_path, capsys, caplog):
    code, _ = _run(["dump", str(tmp_path / "nope.bin")], capsys)
    assert code == 2 and "no such file or serial port" in caplog.text


def _synthetic():
    from estimators.rotations import MOUNTING_Z_UP
    from sitl.loaders import Recording

    n = 500
    return Recording(name="synthetic", t_s=np.arange(n) / 100.0, gyr_rad_s=np.zeros((n, 3)),
                     acc_m_s2=np.tile([0.0, 0.0, 9.81], (n, 1)), mag=np.tile([1.0, 0.0, 0.0], (n, 1)),
                     mag_unit="a.u.", q_body_from_sensor=MOUNTING_Z_UP, rate_hz=100.0)


def test_info_and_dump_on_a_port(tmp_path):
    link = str(tmp_path / "ttyMTi")
    from sitl.loaders import load

    with Emulator(load(str(FIXTURES / "1" / "output.bin")), link, speed=1.0, loop=True):
        info = subprocess.run([sys.executable, "-m", "bridge.cli", "xsens", "info", "--port", link], cwd=ROOT,
                              capture_output=True, text=True, timeout=30)
        dump = subprocess.run([sys.executable, "-m", "bridge.cli", "xsens", "dump", link, "--seconds", "1.5"],
                              cwd=ROOT, capture_output=True, text=True, timeout=30)
    with Emulator(_synthetic(), link, speed=1.0):
        configured = subprocess.run([sys.executable, "-m", "bridge.cli", "xsens", "dump", link, "--seconds", "1.0",
                                     "--configure", "50", "--format", "csv"],
                                    cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert configured.returncode == 0, configured.stderr
    rows = list(csv.DictReader(io.StringIO(configured.stdout)))
    assert len(rows) >= 10
    assert set(rows[0]) == {"mid", "PacketCounter", "SampleTimeFine", "StatusWord", "Acceleration.x",
                            "Acceleration.y", "Acceleration.z", "RateOfTurn.x", "RateOfTurn.y", "RateOfTurn.z",
                            "MagneticField.x", "MagneticField.y", "MagneticField.z"}
    assert {int(b["SampleTimeFine"]) - int(a["SampleTimeFine"]) for a, b in zip(rows, rows[1:])} == {200}
    assert info.returncode == 0, info.stderr
    assert "MTi-680G" in info.stdout and "03782A5B" in info.stdout
    assert "EulerAngles" in info.stdout  # the recorded device's output configuration
    assert dump.returncode == 0, dump.stderr
    msgs = [json.loads(line) for line in dump.stdout.splitlines()]
    assert len(msgs) >= 20 and all(m["mid"] == 54 for m in msgs)
    counters = [m["packets"]["PacketCounter"] for m in msgs]
    assert np.all(np.diff(counters) == 1)


def test_info_on_a_missing_port_fails_with_the_fix(tmp_path):
    out = subprocess.run([sys.executable, "-m", "bridge.cli", "xsens", "info", "--port", str(tmp_path / "ttyX")],
                         cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "does not exist" in out.stderr  # like dump's missing input
    lines = [l for l in out.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and str(tmp_path) in lines[0] and "plugged in" in lines[0]


def test_flush_recovers_frames_behind_a_lying_length_at_the_end_of_a_file():
    frame = (FIXTURES / "1" / "output.bin").read_bytes()[:104]
    lying = bytes((0xFA, 0xFF, 0x36, 0xFF, 0x07, 0xF0))
    parser = codec.FrameParser()
    assert parser.feed(lying + frame) == []
    assert len(parser.flush()) == 1


def test_info_on_a_legacy_device_prints_its_layout(tmp_path, capsys):
    from sitl.emulator import DeviceProfile

    link = str(tmp_path / "ttyLegacy")
    with Emulator(_synthetic(), link, device=DeviceProfile.legacy_mti()):
        code, out = _run(["info", "--port", link], capsys)
    assert code == 0
    assert "MTi-28A53G35" in out and "legacy MTi" in out
    assert "output mode:  0x0802" in out and "Acceleration, RateOfTurn, MagneticField, StatusByte, PacketCounter" in out
