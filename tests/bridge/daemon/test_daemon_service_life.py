"""Service life of the real daemon: sd_notify under a fake service manager, a serial MAVLink link."""
from __future__ import annotations

import os
import socket
import time
import tty

import pytest

from daemon_support import Bench


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path, rate_hz=100.0, seconds=3.0, loop=True)
    yield b
    b.close()


def _read_serial(master: int, seconds: float) -> dict[str, int]:
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None)
    mav.robust_parsing = True
    seen: dict[str, int] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data = os.read(master, 4096)
        except BlockingIOError:
            time.sleep(0.02)
            continue
        for m in mav.parse_buffer(data) or []:
            seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
    return seen


def test_sd_notify_and_a_serial_telem_link_beside_udp(bench, tmp_path):
    """READY, WATCHDOG only while samples flow, STOPPING; and MAVLink on a serial TELEM port and UDP at once."""
    master, slave = os.openpty()  # the autopilot's end of a TELEM cable
    tty.setraw(slave)
    os.set_blocking(master, False)
    path = str(tmp_path / "notify.sock")
    manager = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    manager.bind(path)
    manager.settimeout(0.05)
    got: list[tuple[float, str]] = []

    def drain(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                got.append((time.monotonic(), manager.recv(4096).decode()))
            except socket.timeout:
                pass

    try:
        d = bench.start_daemon("--rate", "20", "--mavlink", f"{os.ttyname(slave)},921600",
                               env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "600000"})
        assert bench.rx.wait_for("ATTITUDE_QUATERNION", 10) is not None
        t_serial = time.monotonic()
        seen = _read_serial(master, 2.0)
        assert seen.get("ATTITUDE_QUATERNION", 0) >= 30 and seen.get("ATTITUDE", 0) >= 30
        assert seen.get("HEARTBEAT", 0) >= 1
        assert len(bench.rx.of_type("ATTITUDE", since=t_serial)) >= 30  # the UDP ground station meanwhile
        drain(1.5)
        assert any(m.startswith("READY=1") for _, m in got)
        flowing = [t for t, m in got if m == "WATCHDOG=1"]
        assert len(flowing) >= 4  # every 0.2 s while samples flow
        # the port open but silent: the pings stop (systemd would restart a wedged daemon)
        bench.emu.stall(2.5)
        t_stall = time.monotonic()
        drain(2.3)
        silent = [t for t, m in got if m == "WATCHDOG=1" and t > t_stall + 1.3]
        assert silent == []
        drain(2.0)  # samples again: pings again
        assert [t for t, m in got if m == "WATCHDOG=1" and t > t_stall + 2.8]
        assert d.terminate() == 0
        drain(0.5)
        assert any(m.startswith("STOPPING=1") for _, m in got)
    finally:
        manager.close()
        os.close(master)
        os.close(slave)
