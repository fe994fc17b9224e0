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
    assert all(len(pid) <= 16 and pid.startswith("ACF_") and m.param_type == 9 for pid, m in values.items())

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

    # a rejected value is answered with PARAM_ERROR, then the value kept, and the reason goes out as STATUSTEXT
    since = time.monotonic()
    echo = _set(bench.rx, pid, -1e9)
    assert echo is not None and echo.param_value == pytest.approx(new, rel=1e-6)
    err = bench.rx.wait_for("PARAM_ERROR", 3, since=since)
    dl = bench.rx.dialect
    assert err is not None and err.param_id == pid and err.error == dl.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    assert (err.target_system, err.target_component) == (255, 190)
    assert bench.rx.wait_text("rejected", 3) is not None
    since = time.monotonic()
    bench.rx.send(dl.MAVLink_param_set_message(SYS, COMP, b"ACF_NO_SUCH", 1.0, 9))
    err = bench.rx.wait_for("PARAM_ERROR", 3, since=since)
    assert err is not None and err.param_id == "ACF_NO_SUCH" and err.error == dl.MAV_PARAM_ERROR_DOES_NOT_EXIST

    # the reset command is acknowledged (COMMAND_LONG and COMMAND_INT alike), an unknown one is unsupported
    since = time.monotonic()
    bench.rx.send(dl.MAVLink_command_long_message(SYS, COMP, dl.MAV_CMD_ACF_RESET_ESTIMATOR, 0, 0, 0, 0, 0, 0, 0, 0))
    ack = bench.rx.wait_for("COMMAND_ACK", 5, cond=lambda m: m.command == dl.MAV_CMD_ACF_RESET_ESTIMATOR, since=since)
    assert ack is not None and ack.result == dl.MAV_RESULT_ACCEPTED
    assert bench.rx.wait_text("estimator reset", 3) is not None
    since = time.monotonic()
    bench.rx.send(dl.MAVLink_command_int_message(SYS, COMP, 0, dl.MAV_CMD_ACF_RESET_ESTIMATOR, 0, 0, 0, 0, 0, 0,
                                                 0, 0, 0))
    ack = bench.rx.wait_for("COMMAND_ACK", 5, cond=lambda m: m.command == dl.MAV_CMD_ACF_RESET_ESTIMATOR, since=since)
    assert ack is not None and ack.result == dl.MAV_RESULT_ACCEPTED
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

    # MAV_CMD_GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL with the rate in force (ODOMETRY off: no autopilot)
    for msg_id, want in ((dl.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20_000), (dl.MAVLINK_MSG_ID_HEARTBEAT, 1_000_000),
                         (dl.MAVLINK_MSG_ID_ODOMETRY, -1), (dl.MAVLINK_MSG_ID_GPS_RAW_INT, 0)):
        since = time.monotonic()
        bench.rx.send(dl.MAVLink_command_int_message(SYS, COMP, 0, dl.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 0, msg_id,
                                                     0, 0, 0, 0, 0, 0))
        got = bench.rx.wait_for("MESSAGE_INTERVAL", 5, cond=lambda m: m.message_id == msg_id, since=since)
        assert got is not None and got.interval_us == want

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

    # a forged datagram on the ground station's stream (wrong key, timestamp 2^48 - 1) blocks nothing
    dl = bench.rx.dialect
    forger = dl.MAVLink(None, srcSystem=255, srcComponent=190)
    forger.signing.secret_key = b"\xee" * 32
    forger.signing.sign_outgoing = True
    forger.signing.link_id = signed_rx.mav.signing.link_id
    forger.signing.timestamp = 2 ** 48 - 1
    signed_rx.sock.sendto(dl.MAVLink_param_set_message(SYS, COMP, pid.encode(), old * 0.25, 9).pack(forger),
                          signed_rx.peer)
    time.sleep(0.3)
    assert _read(bench.rx, pid).param_value == pytest.approx(old * 0.5, rel=1e-6)  # the forgery did nothing
    echo = _set(signed_rx, pid, old * 0.75)  # ... and the ground station's next signed PARAM_SET is accepted
    assert echo is not None and echo.param_value == pytest.approx(old * 0.75, rel=1e-6)


def test_a_signed_param_set_replayed_after_a_restart_is_refused(bench, tmp_path):
    key = bytes(range(1, 33))
    key_file = tmp_path / "signing.key"
    key_file.write_text(key.hex())
    key_file.chmod(0o600)
    signed_rx = Receiver(key=key)
    bench.extra_receivers.append(signed_rx)
    args = ("--signing-key", str(key_file), "--mavlink", signed_rx.url)
    d = bench.start_daemon(*args)
    assert signed_rx.wait_for("ATTITUDE_QUATERNION", 5) is not None
    values = _request_list(bench.rx)
    pid, old = _pick_float_param(values)
    dl = signed_rx.dialect
    captured = dl.MAVLink_param_set_message(SYS, COMP, pid.encode(), old * 0.5, 9).pack(signed_rx.mav)
    signed_rx.mav.seq = (signed_rx.mav.seq + 1) % 256
    signed_rx.sock.sendto(captured, signed_rx.peer)  # what an eavesdropper records
    assert bench.rx.wait_for("PARAM_VALUE", 3, cond=lambda m: m.param_id == pid and
                             abs(m.param_value - old * 0.5) < 1e-6 * old) is not None
    echo = _set(signed_rx, pid, old * 0.25)
    assert echo is not None and echo.param_value == pytest.approx(old * 0.25, rel=1e-6)
    assert d.terminate() == 0
    since = time.monotonic()
    bench.start_daemon(*args)
    assert signed_rx.wait_for("ATTITUDE_QUATERNION", 5, since=since) is not None  # its new address is known
    signed_rx.sock.sendto(captured, signed_rx.peer)  # the replay
    time.sleep(0.5)
    assert _read(bench.rx, pid).param_value == pytest.approx(old * 0.25, rel=1e-6)
    status = bench.rx.wait_for("ACF_STATUS", 3, cond=lambda m: m.rejected_unsigned >= 1, since=since)
    assert status is not None
    echo = _set(signed_rx, pid, old * 0.125)  # the ground station itself carries on
    assert echo is not None and echo.param_value == pytest.approx(old * 0.125, rel=1e-6)


def test_mavsdk_set_param_returns_at_once_with_the_error(bench):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.param import Param, ParamError

    from daemon_support import free_udp_port

    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        bench.start_daemon("--standalone", "--mavlink", f"udpout:127.0.0.1:{port}")
        system = sdk.first_autopilot(20.0)
        assert system is not None
        param = Param(system)
        kp = param.get_param_float("ACF_KP")
        t0 = time.monotonic()
        with pytest.raises(ParamError) as refused:
            param.set_param_float("ACF_KP", -5.0)
        elapsed = time.monotonic() - t0
        assert elapsed < 1.0, f"set_param took {elapsed:.2f} s: PARAM_ERROR was not understood"
        assert param.get_param_float("ACF_KP") == pytest.approx(kp)
        param.set_param_float("ACF_KP", kp * 0.5)  # an accepted value still goes through
        assert param.get_param_float("ACF_KP") == pytest.approx(kp * 0.5)
        print(f"MAVSDK set_param refused in {elapsed * 1e3:.0f} ms: {refused.value}")
    finally:
        sdk.destroy()
