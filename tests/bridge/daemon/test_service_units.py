"""The pieces of the daemon that need no sensor: the unit, sd_notify, signing keys, the dialect."""
from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

import mavlink_defs
from bridge.daemon import service, signing
from bridge.daemon.sdnotify import Notifier


SYSTEM_PYTHON = "/usr/bin/python3"  # outside every path the unit's protections hide


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
@pytest.mark.skipif(not Path(SYSTEM_PYTHON).exists(), reason=f"needs {SYSTEM_PYTHON} as the unit's interpreter")
def test_systemd_analyze_verify_and_security_accept_the_unit(tmp_path):
    unit = tmp_path / "acf-bridge.service"
    unit.write_text(service.render(service.DEFAULT_CONFIG, SYSTEM_PYTHON, protect_home="yes"))
    text = unit.read_text()
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "DynamicUser=yes", "ProtectHome=yes",
                 "SupplementaryGroups=dialout", "ProtectSystem=strict", "NoNewPrivileges=yes",
                 "CacheDirectory=acf-bridge", "CPUSchedulingPolicy=fifo", "CPUSchedulingResetOnFork=yes", f"ExecStart={SYSTEM_PYTHON} -m bridge.cli run --config /etc/acf-bridge/config.toml"):
        assert line in text
    for tty in ("ttyUSB", "ttyACM", "ttyAMA", "ttyS", "ttyTHS"):
        assert f"DeviceAllow=char-{tty} rw" in text
    assert "@" not in text.replace("@system-service", "")  # every placeholder filled in
    done = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    # verify exits 0 even for unknown keys; any line about our file is a complaint
    complaints = [l for l in (done.stdout + done.stderr).splitlines() if str(unit) in l or "acf-bridge" in l]
    assert done.returncode == 0 and not complaints, done.stdout + done.stderr
    sec = subprocess.run(["systemd-analyze", "security", "--offline=true", str(unit)], capture_output=True,
                         text=True, timeout=60)
    score = [l for l in sec.stdout.splitlines() if "Overall exposure level" in l]
    print(f"systemd-analyze security --offline=true: {score[0].strip() if score else sec.stdout[-300:]}")
    assert score, sec.stdout + sec.stderr
    assert float(score[0].split("level for")[1].split(":")[1].split()[0]) <= 3.0  # "OK" or better, as shipped


def test_exec_start_under_home_chooses_protect_home_read_only_and_says_so():
    p = service.place(("/home/pi/venv/bin/python", "/usr/lib/python3.11"), "/home/pi/venv/bin/python",
                      check_permissions=False)
    assert p.protect_home == "read-only" and "ProtectHome=read-only" in p.note and "/home" in p.note
    p = service.place(("/opt/acf-bridge/bin/python", "/usr/lib/python3.11"), "/opt/acf-bridge/bin/python",
                      check_permissions=False)
    assert p.protect_home == "yes"
    unit = service.render("/etc/acf-bridge/config.toml", "/home/pi/venv/bin/python", protect_home="read-only")
    assert "ProtectHome=read-only" in unit and "ProtectHome=yes" not in unit


def test_exec_start_under_tmp_or_unreadable_is_refused_with_the_fix(tmp_path):
    with pytest.raises(service.ServiceError, match="PrivateTmp=yes.*/opt/acf-bridge"):
        service.place(("/tmp/x/venv/bin/python",), "/tmp/x/venv/bin/python", check_permissions=False)
    import tempfile

    base = Path(tempfile.mkdtemp())  # not tmp_path: pytest's own base directory is private (0700)
    try:
        base.chmod(0o755)
        private = base / "private"
        (private / "venv").mkdir(parents=True)
        private.chmod(0o700)
        assert service._unreadable_by_others(str(private / "venv")) == str(private)  # /home/pi on Bookworm: 0700
        private.chmod(0o755)
        assert service._unreadable_by_others(str(private / "venv")) is None
    finally:
        shutil.rmtree(base)


def _install_service_args(tmp_path, *flags):
    import argparse

    parser = argparse.ArgumentParser()
    service.add_arguments(parser)
    return parser.parse_args(["--output", str(tmp_path / "acf-bridge.service"), "--no-warm-up", *flags])


def test_install_service_shows_the_unit_and_refuses_to_write_without_yes(tmp_path, monkeypatch, capsys, caplog):
    # placed as a /opt venv would be (this suite's own interpreter may live where the unit cannot see it)
    monkeypatch.setattr(service, "_installation_paths", lambda python: ("/opt/acf-bridge/bin/python",))
    monkeypatch.setattr(service, "place", lambda paths, python: service.Placement(python, paths, "yes", "placed"))
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))  # not a terminal: nobody to ask
    unit = tmp_path / "acf-bridge.service"
    assert service.run(_install_service_args(tmp_path)) == 1 and not unit.exists()
    shown = capsys.readouterr().out
    assert f"--- {unit} ---" in shown and "ExecStart=" in shown and "ProtectHome=yes" in shown
    assert "pass --yes" in caplog.text
    assert service.run(_install_service_args(tmp_path, "--yes")) == 0
    assert unit.read_text() in capsys.readouterr().out  # what was written is what was shown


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


def test_acf_status_carries_the_rest_and_disturbance_flags_and_the_bias_with_its_uncertainty():
    """Issue 10: what acf-plus knows of its own state reaches the ground station (MAVLink 2 extension fields)."""
    import numpy as np

    import estimators
    from bridge.daemon import status as S

    d = mavlink_defs.load()
    mav = d.MAVLink(None, srcSystem=1, srcComponent=200)
    n = 800  # 8 s at rest, a small gyro bias
    gyr = np.tile([0.004, -0.002, 0.001], (n, 1))
    acc, mag = np.tile([0.0, 0.0, -9.81], (n, 1)), np.tile([0.45, 0.0, 0.85], (n, 1))
    est = estimators.make("acf-plus")
    est.batch(gyr, acc, mag, 0.01)
    back = mav.decode(bytearray(S.acf_status(d, 8000, est.diagnostics(), n, 0, 0, 0).pack(mav)))
    assert back.at_rest == 1 and back.mag_disturbed == 0
    assert back.gyro_bias == pytest.approx([0.004, -0.002, 0.001], abs=2e-4)
    assert 0.0 < back.gyro_bias_sd < est.params.bias_sd_init_rad_s
    est.batch(gyr[:300], acc[:300], 3.0 * mag[:300], 0.01)  # a field three times as strong: a magnet nearby
    back = mav.decode(bytearray(S.acf_status(d, 11000, est.diagnostics(), n, 0, 0, 0).pack(mav)))
    assert back.mag_disturbed == 1
    plain = mav.decode(bytearray(S.acf_status(d, 0, estimators.make("acf").diagnostics(), 0, 0, 0, 0).pack(mav)))
    assert plain.at_rest == 0 and plain.mag_disturbed == 0 and plain.gyro_bias_sd != plain.gyro_bias_sd  # NaN


def test_dialect_temporary_directory_is_never_one_another_user_made(tmp_path, monkeypatch):
    """No home: the generated module goes to the temporary directory under a predictable name; one made first
    by someone else (here: open to everyone) must not be imported from."""
    monkeypatch.setattr(mavlink_defs.tempfile, "tempdir", str(tmp_path))
    planted = tmp_path / f"acf-bridge-{os.getuid()}"
    planted.mkdir(mode=0o777)
    planted.chmod(0o777)
    chosen = mavlink_defs._private_temp_dir()
    assert chosen != planted and chosen.parent == tmp_path and (chosen.stat().st_mode & 0o077) == 0
    planted.chmod(0o700)  # this user's own and private: used
    assert mavlink_defs._private_temp_dir() == planted


def test_dialect_generates_from_a_read_only_pymavlink(tmp_path, monkeypatch):
    """A read-only install (chmod -R a-w) run by a user: the shipped XML files are read-only, and the copy the
    build edits (TIMESYNC's targets) must be writable, or the daemon's first start fails as that user. The
    mode is checked, not the write: root (as the suite may run) writes through mode bits."""
    shipped = tmp_path / "v20"
    shipped.mkdir()
    for name in ("common.xml", "standard.xml", "minimal.xml"):
        (shipped / name).write_bytes((mavlink_defs._pymavlink_v20_dir() / name).read_bytes())
        (shipped / name).chmod(0o444)
    monkeypatch.setattr(mavlink_defs, "_pymavlink_v20_dir", lambda: shipped)
    modes = []
    edit = mavlink_defs._add_timesync_targets

    def noting_the_mode(common):
        modes.append(common.stat().st_mode)
        edit(common)

    monkeypatch.setattr(mavlink_defs, "_add_timesync_targets", noting_the_mode)
    made = mavlink_defs.generate(tmp_path / "out")
    assert "MAVLINK_MSG_ID_ACF_STATUS" in made.read_text()
    assert modes and modes[0] & 0o200, f"the build's copy of common.xml is mode {oct(modes[0] & 0o777)}"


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


def test_sd_notify_extends_the_start_timeout_around_a_long_step(tmp_path):
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    server.settimeout(2)
    try:
        n = Notifier({"NOTIFY_SOCKET": path})
        with n.extending("compiling the estimator kernels", budget_s=300):
            got = [server.recv(4096).decode() for _ in range(2)]
        n.ready("running")
        got.append(server.recv(4096).decode())
        assert got == ["STATUS=compiling the estimator kernels", "EXTEND_TIMEOUT_USEC=300000000",
                       "READY=1\nSTATUS=running"]
        n.close()
    finally:
        server.close()


def test_daemon_is_ready_without_its_mti_and_says_so(tmp_path):
    """A board that boots without its sensor: READY=1 once the kernels and links are up, STATUS says the MTi
    is not streaming, and the process stays up retrying (the start timeout must not kill it)."""
    import os
    import time

    path = str(tmp_path / "notify.sock")
    manager = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    manager.bind(path)
    manager.settimeout(1.0)
    env = dict(os.environ, NOTIFY_SOCKET=path)
    daemon = subprocess.Popen([sys.executable, "-m", "bridge.cli", "run", "--device", str(tmp_path / "ttyNone"),
                               "--mavlink", "udpout:127.0.0.1:9", "--state-file", str(tmp_path / "p.json")],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    got: list[str] = []
    try:
        deadline = time.monotonic() + 240  # a cold kernel cache compiles first
        while time.monotonic() < deadline and not any(m.startswith("READY=1") for m in got):
            try:
                got.append(manager.recv(4096).decode())
            except socket.timeout:
                assert daemon.poll() is None, daemon.communicate()[0][-2000:]
        ready = [m for m in got if m.startswith("READY=1")]
        assert ready and "not streaming yet" in ready[0], got
        time.sleep(1.0)
        assert daemon.poll() is None  # still up, retrying the port
    finally:
        daemon.terminate()
        out, _ = daemon.communicate(timeout=30)
        manager.close()
    assert daemon.returncode == 0, out[-2000:]


def test_sd_notify_never_blocks_when_the_manager_does_not_read(tmp_path):
    import time

    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)  # bound, never read: its queue fills up
    server.bind(path)
    try:
        n = Notifier({"NOTIFY_SOCKET": path})
        t0 = time.monotonic()
        sent = [n.watchdog() for _ in range(200)]
        assert time.monotonic() - t0 < 1.0  # a blocking send would hang here (net.unix.max_dgram_qlen)
        assert sent[0] and n.dropped == sent.count(False) > 0
        n.close()
    finally:
        server.close()


def test_a_cold_start_compiles_in_a_child_that_marks_the_cache_warm(caplog):
    """Issue 12 item 5: LLVM's compile heap (~330 MB, kept by the process that compiled) goes with a child, and
    the daemon loads what the child cached; a child that fails says the daemon compiles itself instead."""
    from bridge.daemon import warmup

    marker = warmup.warm_marker("acf-plus")
    if marker is None:
        pytest.skip("numba's default cache (no digest directory): no marker to write")
    marker.unlink(missing_ok=True)  # as after an upgrade: the next daemon would compile in a child
    assert not warmup.is_warm("acf-plus")
    assert warmup.compile_in_child("acf-plus", {"tau_mag_s": 13.0})  # kernels cached already: a short child
    assert warmup.is_warm("acf-plus")
    with caplog.at_level("WARNING", logger="bridge.daemon.warmup"):
        assert not warmup.compile_in_child("acf-plus", {"tau_mag_s": -1.0})  # the child's make() refuses it
    assert "compiling in the daemon" in caplog.text
