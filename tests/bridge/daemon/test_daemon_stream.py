"""The real daemon process against an MTi on a pseudo-terminal: what a ground station receives.

Received by pymavlink (the project's dialect) and by MAVSDK's independent C++ implementation.
"""
from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

import mavlink_defs
from daemon_support import Bench, Receiver, free_udp_port, offline_estimates
from estimators import rotations as rot


@pytest.fixture
def bench_factory(tmp_path):
    made = []

    def make(**kw):
        b = Bench(tmp_path, **kw)
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


def _rate_hz(times: list[float], skip_s: float = 0.5) -> float:
    t = np.array(times)
    t = t[t >= t[0] + skip_s]
    return (len(t) - 1) / (t[-1] - t[0])


def _quat_angle(a, b) -> np.ndarray:
    """The rotation angle between attitudes, well conditioned near zero (atan2 of the relative quaternion)."""
    r = rot.quat_mul(rot.quat_conj(np.asarray(a, dtype=float)), np.asarray(b, dtype=float))
    return 2 * np.arctan2(np.linalg.norm(r[..., 1:], axis=-1), np.abs(r[..., 0]))


def test_attitude_streams_at_the_configured_rate_and_matches_the_offline_estimator(bench_factory, tmp_path):
    b = bench_factory(rate_hz=200.0, seconds=6.0)
    rec = tmp_path / "rec"
    t_start = time.monotonic()
    b.start_daemon("--rate", "50", "--record", str(rec))
    b.wait_finished()
    quats = b.rx.of_type("ATTITUDE_QUATERNION", since=t_start)
    atts = b.rx.of_type("ATTITUDE", since=t_start)
    beats = b.rx.of_type("HEARTBEAT")

    # every 4th of the 1200 samples, none lost, at 50 Hz ± 5 %
    log = b.emu.write_log()
    assert len(log.sample_index) == 1200 and np.all(np.diff(log.sample_index) == 1)
    assert len(quats) == len(atts) == 300
    assert _rate_hz([t for t, _ in quats]) == pytest.approx(50.0, rel=0.05)
    assert _rate_hz([t for t, _ in atts]) == pytest.approx(50.0, rel=0.05)

    # ATTITUDE and ATTITUDE_QUATERNION of the same sample carry the same time and the same attitude
    q_rx = np.array([[m.q1, m.q2, m.q3, m.q4] for _, m in quats])
    for (_, mq), (_, ma), q in zip(quats, atts, q_rx):
        assert ma.time_boot_ms == mq.time_boot_ms
        rpy = rot.quat_to_euler(q)
        d = (np.array([ma.roll, ma.pitch, ma.yaw]) - rpy + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(d).max() < 1e-4
        assert [ma.rollspeed, ma.pitchspeed, ma.yawspeed] == [mq.rollspeed, mq.pitchspeed, mq.yawspeed]
    # each message carries its own sample's time (the MTi's clock on the boot clock), not the read time:
    # every 4th sample of 200 Hz is 20 ms on, whatever the bursts the bytes arrived in (ms rounding: ±1)
    # A read that shows a new least delay moves the mapping back at once: by what it rose since (a ms or
    # so), or, while the daemon still works off the backlog of its start on a loaded machine, by that
    # backlog's delay (17 ms seen in CI). So a step may be shorter than 20 ms a few times, never longer
    # (after its first second the mapping rises by 1 % at most, 0.2 ms per 20 ms; in it the rate is still
    # learnt, within the first 10 steps here), and never zero (stamps strictly increase).
    steps = np.diff([m.time_boot_ms for _, m in quats])
    counts = np.unique(steps, return_counts=True)
    assert np.mean(np.isin(steps[10:], (19, 20, 21))) > 0.98, counts
    assert np.all(steps[10:] <= 21) and np.all(steps >= 1) and np.sum(steps[10:] < 19) <= 3, counts

    # the recording holds the byte stream as the MTi sent it: every sample, carrying the recording's values
    raw = b"".join(p.read_bytes() for p in sorted(rec.glob("*.bin")))
    samples, off = offline_estimates(raw)
    assert len(samples) == 1200
    gyr_body = rot.sensor_to_body(b.recording.gyr_rad_s, rot.MOUNTING_Z_UP)
    np.testing.assert_allclose([s.gyr_rad_s for s in samples], gyr_body, atol=1e-6)  # float32 on the wire
    lines = next(rec.glob("*.csv")).read_text().splitlines()
    assert len(lines) == 1 + 1200

    # ... and the estimator run offline on that stream gives the attitudes the daemon sent
    q_off = off.quat_wxyz[::4]
    assert len(q_off) == len(q_rx)
    assert _quat_angle(q_rx, q_off).max() < 1e-5
    rates_rx = np.array([[m.rollspeed, m.pitchspeed, m.yawspeed] for _, m in quats])
    np.testing.assert_allclose(rates_rx, off.rates_rad_s[::4], atol=1e-5)
    # the motion is not trivial: the attitude swings by tens of degrees
    assert np.degrees(_quat_angle(q_rx[:1], q_rx)).max() > 20

    # HEARTBEAT at 1 Hz, an onboard component, healthy while samples flow
    tb = [t for t, _ in beats]
    assert np.mean(np.diff(tb)) == pytest.approx(1.0, rel=0.05)
    m = beats[-1][1]
    assert (m.type, m.autopilot, m.get_srcSystem(), m.get_srcComponent()) == (18, 8, 1, 200)
    t_first = quats[0][0]
    streaming = [x.system_status for t, x in beats if t_first + 0.5 < t < t_first + 5.5]
    assert len(streaming) >= 4 and all(st == 4 for st in streaming)  # MAV_STATE_ACTIVE


def test_mavsdk_telemetry_receives_the_standalone_attitude(bench_factory):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.telemetry import Telemetry

    b = bench_factory(rate_hz=200.0, seconds=5.0)
    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        got = []
        t_start = time.monotonic()
        b.start_daemon("--standalone", "--rate", "100", "--mavlink", f"udpout:127.0.0.1:{port}")
        system = sdk.first_autopilot(20.0)
        assert system is not None and system.has_autopilot()
        tel = Telemetry(system)
        tel.subscribe_attitude_quaternion(lambda q, _ud: got.append((time.monotonic(), (q.w, q.x, q.y, q.z))))
        b.wait_finished()
        sdk_q = [q for t, q in got if t >= t_start]
        py = b.rx.of_type("ATTITUDE_QUATERNION", since=t_start)
        assert len(py) == 500
        assert len(sdk_q) >= 400  # MAVSDK subscribes once it has seen the autopilot: the stream has begun
        assert _rate_hz([t for t, _ in got]) == pytest.approx(100.0, rel=0.05)
        # MAVSDK decodes the same quaternions pymavlink does
        py_q = np.array([[m.q1, m.q2, m.q3, m.q4] for _, m in py])
        tail = np.array(sdk_q[-400:])
        assert _quat_angle(tail, py_q[-400:]).max() < 1e-6
        beat = b.rx.of_type("HEARTBEAT")[-1][1]
        assert (beat.autopilot, beat.get_srcComponent()) == (0, 1)  # a generic autopilot
    finally:
        sdk.destroy()


def test_mavsdk_mavlink_direct_decodes_attitude_and_acf_status(bench_factory, tmp_path):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mavlink_direct import MavlinkDirect

    b = bench_factory(rate_hz=200.0, seconds=4.0)
    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        # configured from a TOML file this time, flags over it (the outputs)
        cfg = tmp_path / "bridge.toml"
        cfg.write_text(f"""
[device]
mounting = "z-up"
[mavlink]
rate_hz = 50
status_rate_hz = 2.0
component_id = 191
outputs = ["udpout:127.0.0.1:{port}"]
""")
        t_start = time.monotonic()
        b.start_daemon("--config", str(cfg), "--mavlink", f"udpout:127.0.0.1:{port}")
        deadline = time.monotonic() + 20
        while not sdk.get_systems() and time.monotonic() < deadline:
            time.sleep(0.05)
        system = sdk.get_systems()[0]
        md = MavlinkDirect(system)
        md.load_custom_xml(mavlink_defs.xml_text())
        quats, status = [], []
        md.subscribe_message("ATTITUDE_QUATERNION", lambda m, _ud: quats.append((time.monotonic(), json.loads(m.fields_json))))
        atts = []
        md.subscribe_message("ATTITUDE", lambda m, _ud: atts.append((time.monotonic(), json.loads(m.fields_json))))
        md.subscribe_message("ACF_STATUS", lambda m, _ud: status.append(json.loads(m.fields_json)))
        b.wait_finished()
        assert _rate_hz([t for t, _ in quats]) == pytest.approx(50.0, rel=0.05)
        assert _rate_hz([t for t, _ in atts]) == pytest.approx(50.0, rel=0.05)
        # as MAVSDK decodes them, the two messages of one sample agree: paired by their stamp alone (each
        # sample has its own, 20 ms apart)
        by_time = {a["time_boot_ms"]: a for _, a in atts}
        assert len(by_time) == len(atts)
        pairs = [(q, by_time[q["time_boot_ms"]]) for _, q in quats if q["time_boot_ms"] in by_time]
        assert len(pairs) >= 100
        for q, a in pairs[-100:]:
            rpy = rot.quat_to_euler(np.array([q["q1"], q["q2"], q["q3"], q["q4"]]))
            d = (np.array([a["roll"], a["pitch"], a["yaw"]]) - rpy + np.pi) % (2 * np.pi) - np.pi
            assert np.abs(d).max() < 1e-4
        last = quats[-1][1]
        py = b.rx.of_type("ATTITUDE_QUATERNION")[-1][1]
        assert [last["q1"], last["q2"], last["q3"], last["q4"]] == pytest.approx([py.q1, py.q2, py.q3, py.q4], abs=1e-6)
        assert len(status) >= 6
        s = status[-1]
        assert s["samples_received"] >= 700 and s["samples_missing"] == 0
        assert s["observer_state"] in (1, 2) and len(s["gyro_bias"]) == 3
        beat = b.rx.of_type("HEARTBEAT")[-1][1]
        assert (beat.get_srcComponent(), beat.type) == (191, 18)  # the config file's component id
        # every sample counted (the next status after the stream ended)
        assert b.rx.wait_for("ACF_STATUS", 3.0, cond=lambda m: m.samples_received == 800) is not None
    finally:
        sdk.destroy()
