"""The pieces of the daemon that need no sensor: the unit, sd_notify, signing keys, the dialect."""
from __future__ import annotations

import shutil
import socket
import subprocess
import sys

import pytest

import mavlink_defs
from bridge.daemon import service, signing
from bridge.daemon.sdnotify import Notifier


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verify_accepts_the_installed_unit(tmp_path):
    unit = tmp_path / "acf-bridge.service"
    cfg = tmp_path / "config.toml"
    cfg.write_text('[device]\nport = "/dev/ttyUSB0"\n')
    rc = subprocess.run([sys.executable, "-m", "bridge.cli", "install-service", "--output", str(unit),
                         "--config", str(cfg)], capture_output=True, text=True, timeout=60)
    assert rc.returncode == 0, rc.stderr
    text = unit.read_text()
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "DynamicUser=yes",
                 "SupplementaryGroups=dialout", "ProtectSystem=strict", "NoNewPrivileges=yes"):
        assert line in text
    assert f"{sys.executable} -m bridge.cli run --config {cfg}" in text
    done = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    # verify exits 0 even for unknown keys; any line about our file is a complaint
    complaints = [l for l in (done.stdout + done.stderr).splitlines() if str(unit) in l or "acf-bridge" in l]
    assert done.returncode == 0 and not complaints, done.stdout + done.stderr


def test_sd_notify_datagrams_reach_the_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    server.settimeout(2)
    try:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "3000000"})
        assert n.watchdog_interval_s == 3.0
        n.ready("up")
        n.watchdog()
        n.stopping()
        got = [server.recv(4096).decode() for _ in range(3)]
        assert got == ["READY=1\nSTATUS=up", "WATCHDOG=1", "STOPPING=1"]
        n.close()
    finally:
        server.close()


def test_sd_notify_is_silent_outside_systemd():
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval_s is None
    assert n.ready() is False


def test_signing_key_file_hex_and_raw(tmp_path):
    key = bytes(range(32))
    (tmp_path / "hex.key").write_text(key.hex() + "\n")
    (tmp_path / "raw.key").write_bytes(key)
    (tmp_path / "short.key").write_text("abcd")
    assert signing.load_key(tmp_path / "hex.key") == key
    assert signing.load_key(tmp_path / "raw.key") == key
    with pytest.raises(signing.SigningKeyError, match="64 hexadecimal digits"):
        signing.load_key(tmp_path / "short.key")
    with pytest.raises(signing.SigningKeyError, match="create it with"):
        signing.load_key(tmp_path / "missing.key")


def test_dialect_generated_with_acf_status_clear_of_common():
    d = mavlink_defs.load()
    from pymavlink.dialects.v20 import all as every_dialect

    assert d.MAVLINK_MSG_ID_ACF_STATUS == mavlink_defs.ACF_STATUS_ID
    assert mavlink_defs.ACF_STATUS_ID not in every_dialect.mavlink_map
    assert d.MAVLINK_MSG_ID_ATTITUDE_QUATERNION == 31  # common.xml is included
    mav = d.MAVLink(None, srcSystem=1, srcComponent=200)
    msg = d.MAVLink_acf_status_message(1234, 2, 1, 0.4, -1, [0.01, -0.02, 0.03], 100, 3, 1, 2)
    back = mav.decode(bytearray(msg.pack(mav)))
    assert back.get_type() == "ACF_STATUS" and back.observer_state == 2 and back.gimbal_branch == -1
    assert back.gyro_bias == pytest.approx([0.01, -0.02, 0.03], abs=1e-7)
    # never written into the package: generated into a cache directory
    assert "acf.py" not in {p.name for p in mavlink_defs.XML_PATH.parent.iterdir()}


def test_param_ids_are_readable_under_one_prefix_within_16_chars():
    import estimators
    from bridge.daemon.parameters import param_ids

    names = ["kp_1_s", "ki_1_s2", "highpass_corner_rad_s", "lowpass_corner_mag_rad_s", "acc_norm_threshold",
             "a_very_long_parameter_name_x", "a_very_long_parameter_name_y"]
    ids = param_ids(names)
    assert [ids[n] for n in names[:5]] == ["ACF_KP", "ACF_KI", "ACF_HP_CORNER", "ACF_MAG_CORNER", "ACF_ACC_NORM_THR"]
    assert all(len(v) <= 16 and v.startswith("ACF_") for v in ids.values()) and len(set(ids.values())) == len(names)
    assert param_ids(names) == ids  # the same ids at every start: QGC's cache and the state file agree
    for name in estimators.NAMES:  # every estimator's parameters fit
        fields = [it[0] for it in estimators.make(name).param_items()]
        got = param_ids(fields)
        assert len(set(got.values())) == len(fields) and all(len(v) <= 16 for v in got.values()), got


def test_the_docs_table_is_the_code_s():
    """docs/parameters.md is made by ``python -m bridge.daemon.parameters``: regenerate it after a change."""
    from pathlib import Path

    import estimators
    from bridge.daemon.parameters import markdown_table

    doc = Path(__file__).resolve().parents[3] / "docs" / "parameters.md"
    assert doc.read_text(encoding="utf-8") == markdown_table(estimators.NAMES), (
        "docs/parameters.md is stale: run .venv/bin/python -m bridge.daemon.parameters > docs/parameters.md")


def test_a_stuck_serial_link_never_blocks_and_drops_whole_messages():
    import os
    import time
    import tty

    import numpy as np

    from bridge.daemon.mavlink_io import Endpoint

    master, slave = os.openpty()  # an autopilot that reads nothing
    tty.setraw(slave)
    try:
        d = mavlink_defs.load()
        reports = []
        ep = Endpoint(f"{os.ttyname(slave)},57600", d, 1, 200, on_report=lambda sev, text: reports.append(text))
        assert ep.open(time.monotonic())
        t0 = time.monotonic()
        for i in range(2000):  # ~150 kB: far more than the pty and the backlog hold
            ep.send(d.MAVLink_attitude_quaternion_message(i, 1.0, 0, 0, 0, 0, 0, 0, [0.0] * 4))
            ep.send(d.MAVLink_attitude_message(i, 0, 0, 0, 0, 0, 0))
        assert time.monotonic() - t0 < 5.0
        assert ep.dropped > 0 and any("saturated" in r for r in reports)
        # what did go out is whole messages: the reader decodes them without a single bad one
        os.set_blocking(master, False)
        data = b""
        while True:
            try:
                data += os.read(master, 65536)
            except BlockingIOError:
                break
        mav = d.MAVLink(None)
        msgs = mav.parse_buffer(data) or []
        assert msgs and all(m.get_type() in ("ATTITUDE", "ATTITUDE_QUATERNION") for m in msgs)
        ep.close()
    finally:
        os.close(master)
        os.close(slave)
