"""The parameter microservice as QGroundControl drives it, the reset command, and MAVLink 2 signing."""
from __future__ import annotations

import json
import time

import pytest

from daemon_support import Bench, Receiver

SYS, COMP = 1, 200


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path, rate_hz=100.0, seconds=2.0, loop=True)
    yield b
    b.close()


def _request_list(rx: Receiver, timeout: float = 5.0) -> dict[str, object]:
    since = time.monotonic()
    rx.send(rx.dialect.MAVLink_param_request_list_message(SYS, COMP))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = rx.of_type("PARAM_VALUE", since)
        if got and len({m.param_index for _, m in got}) == got[0][1].param_count:
            return {m.param_id: m for _, m in got}
        time.sleep(0.05)
    raise AssertionError(f"incomplete parameter list: {len(rx.of_type('PARAM_VALUE', since))} values")


def _read(rx: Receiver, pid: str):
    since = time.monotonic()
    rx.send(rx.dialect.MAVLink_param_request_read_message(SYS, COMP, pid.encode(), -1))
    return rx.wait_for("PARAM_VALUE", 5, cond=lambda m: m.param_id == pid, since=since)


def _set(rx: Receiver, pid: str, value: float):
    since = time.monotonic()
    rx.send(rx.dialect.MAVLink_param_set_message(SYS, COMP, pid.encode(), value, 9))
    return rx.wait_for("PARAM_VALUE", 3, cond=lambda m: m.param_id == pid, since=since)


def _signed_on_wire(msg) -> bool:
    buf = msg.get_msgbuf()
    return buf[0] == 0xFD and bool(buf[2] & 0x01)  # MAVLink 2 incompat_flags: MAVLINK_IFLAG_SIGNED


def _pick_float_param(values: dict) -> tuple[str, float]:
    """A parameter to tune: the first one whose doubled value is accepted (checked by the test)."""
    for pid, m in values.items():
        if m.param_value > 0:
            return pid, m.param_value
    raise AssertionError("no positive parameter to tune")


def test_list_read_set_reset_and_persistence_across_restart(bench):
    """QGroundControl's sequence, signing off: unsigned traffic both ways."""
    d = bench.start_daemon()
    assert bench.rx.wait_for("ATTITUDE_QUATERNION", 5) is not None
    assert not any(_signed_on_wire(m) for _, m in bench.rx.messages[-50:])
    values = _request_list(bench.rx)
    assert values, "no parameters listed"
    first = next(iter(values.values()))
    assert sorted(m.param_index for m in values.values()) == list(range(first.param_count))
    assert all(len(pid) <= 16 and m.param_type == 9 for pid, m in values.items())

    # read by name and by index
    pid, old = _pick_float_param(values)
    assert _read(bench.rx, pid).param_value == pytest.approx(old)
    since = time.monotonic()
    bench.rx.send(bench.rx.dialect.MAVLink_param_request_read_message(SYS, COMP, b"", values[pid].param_index))
    assert bench.rx.wait_for("PARAM_VALUE", 5, cond=lambda m: m.param_id == pid, since=since) is not None

    # an accepted value is echoed, applied and persisted
    new = old * 0.5
    echo = _set(bench.rx, pid, new)
    assert echo is not None and echo.param_value == pytest.approx(new, rel=1e-6)
    state = json.loads(bench.state_file.read_text())
    assert any(v == pytest.approx(new, rel=1e-6) for per in state["params"].values() for v in per.values())

    # a rejected value is answered with the value kept, and the reason goes out as STATUSTEXT
    echo = _set(bench.rx, pid, -1e9)
    assert echo is not None and echo.param_value == pytest.approx(new, rel=1e-6)
    assert bench.rx.wait_text("rejected", 3) is not None

    # the reset command is acknowledged, an unknown command is answered as unsupported
    dl = bench.rx.dialect
    since = time.monotonic()
    bench.rx.send(dl.MAVLink_command_long_message(SYS, COMP, dl.MAV_CMD_ACF_RESET_ESTIMATOR, 0, 0, 0, 0, 0, 0, 0, 0))
    ack = bench.rx.wait_for("COMMAND_ACK", 5, cond=lambda m: m.command == dl.MAV_CMD_ACF_RESET_ESTIMATOR, since=since)
    assert ack is not None and ack.result == dl.MAV_RESULT_ACCEPTED
    assert bench.rx.wait_text("estimator reset", 3) is not None
    bench.rx.send(dl.MAVLink_command_long_message(SYS, COMP, dl.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0))
    ack = bench.rx.wait_for("COMMAND_ACK", 5, cond=lambda m: m.command == dl.MAV_CMD_DO_SET_SERVO, since=since)
    assert ack is not None and ack.result == dl.MAV_RESULT_UNSUPPORTED
    # AUTOPILOT_VERSION, which QGroundControl requests from each component: parameters are plain floats
    bench.rx.send(dl.MAVLink_command_long_message(SYS, COMP, dl.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))
    version = bench.rx.wait_for("AUTOPILOT_VERSION", 5, since=since)
    assert version is not None and version.capabilities & dl.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    assert version.capabilities & dl.MAV_PROTOCOL_CAPABILITY_MAVLINK2

    # MAV_CMD_SET_MESSAGE_INTERVAL (MAVSDK's set_rate_attitude_quaternion): 10 Hz, then back to the configured 50
    bench.rx.send(dl.MAVLink_command_long_message(SYS, COMP, dl.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 31, 100_000,
                                                  0, 0, 0, 0, 0))
    ack = bench.rx.wait_for("COMMAND_ACK", 5, cond=lambda m: m.command == dl.MAV_CMD_SET_MESSAGE_INTERVAL, since=since)
    assert ack is not None and ack.result == dl.MAV_RESULT_ACCEPTED
    time.sleep(0.3)
    t10 = time.monotonic()
    time.sleep(2.0)
    n10 = len(bench.rx.of_type("ATTITUDE_QUATERNION", since=t10))
    assert 17 <= n10 <= 23  # 10 Hz over 2 s
    since = time.monotonic()
    bench.rx.send(dl.MAVLink_command_long_message(SYS, COMP, dl.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 31, 0,
                                                  0, 0, 0, 0, 0))
    assert bench.rx.wait_for("COMMAND_ACK", 5, cond=lambda m: m.command == dl.MAV_CMD_SET_MESSAGE_INTERVAL,
                             since=since) is not None
    time.sleep(0.3)
    t50 = time.monotonic()
    time.sleep(1.0)
    assert len(bench.rx.of_type("ATTITUDE_QUATERNION", since=t50)) >= 45

    # the value survives a restart (and the reset: parameters are kept)
    assert d.terminate() == 0
    bench.start_daemon()
    back = _read(bench.rx, pid)
    assert back is not None and back.param_value == pytest.approx(new, rel=1e-6)


def test_signing_on_signs_everything_and_ignores_unsigned_param_set(bench, tmp_path):
    key = bytes(range(1, 33))
    key_file = tmp_path / "signing.key"
    key_file.write_text(key.hex())
    key_file.chmod(0o600)
    signed_rx = Receiver(key=key)
    bench.extra_receivers.append(signed_rx)
    bench.start_daemon("--signing-key", str(key_file), "--mavlink", signed_rx.url, "--status-rate", "4")
    assert bench.rx.wait_for("ATTITUDE_QUATERNION", 5) is not None
    assert all(_signed_on_wire(m) for _, m in bench.rx.messages[-50:])
    assert signed_rx.wait_for("ATTITUDE_QUATERNION", 5) is not None
    assert all(m.get_signed() for _, m in signed_rx.messages[-50:])  # signature verified with the key

    values = _request_list(bench.rx)  # unsigned reads are harmless: answered
    pid, old = _pick_float_param(values)
    # unsigned PARAM_SET: ignored (no echo, value kept) and counted in ACF_STATUS
    assert _set(bench.rx, pid, old * 0.5) is None
    assert _read(bench.rx, pid).param_value == pytest.approx(old)
    status = bench.rx.wait_for("ACF_STATUS", 3, cond=lambda m: m.rejected_unsigned >= 1)
    assert status is not None
    # signed with the key: accepted
    echo = _set(signed_rx, pid, old * 0.5)
    assert echo is not None and echo.param_value == pytest.approx(old * 0.5, rel=1e-6)
