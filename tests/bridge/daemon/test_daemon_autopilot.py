"""The daemon with an autopilot on the link: ODOMETRY for it, TIMESYNC with it, no mixing on the ground station.

Real processes on loopback: the emulated MTi (pty), the daemon, a simulated PX4 (``fake_autopilot.py``:
HEARTBEAT as MAV_AUTOPILOT_PX4 from 1/1, its own ATTITUDE, TIMESYNC both ways), pymavlink as one ground
station and MAVSDK (an independent C++ implementation) as another, fed by both the daemon and the autopilot.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from daemon_support import ESTIMATOR, Bench, FakeAutopilot, free_udp_port, subscribe_odometry_raw

RATE_HZ = 200.0
OUT_HZ = 50.0
MONITOR_ID = 101


def _estimator_gives_variances() -> bool:
    import estimators

    return "attitude_var_rad2" in estimators.make(ESTIMATOR).diagnostics()


@pytest.fixture
def rig(tmp_path):
    from mavsdk import ComponentType, Configuration, Mavsdk

    gcs_port = free_udp_port()
    ap = FakeAutopilot(tmp_path, gcs_port, clock_offset_s=5000.0, roll_rad=0.5)
    bench = Bench(tmp_path, rate_hz=RATE_HZ, seconds=10.0)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{gcs_port}")
    yield bench, ap, sdk, gcs_port
    sdk.destroy()
    bench.close()
    ap.close()


def _system(sdk, system_id: int, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for s in sdk.get_systems():
            if s.get_system_id() == system_id:
                return s
        time.sleep(0.05)
    raise AssertionError(f"MAVSDK never saw system {system_id}: {[s.get_system_id() for s in sdk.get_systems()]}")


def test_odometry_timesync_and_a_separate_monitoring_system(rig):
    from mavsdk.plugins.telemetry import Telemetry

    bench, ap, sdk, gcs_port = rig
    t_start = time.monotonic()
    bench.start_daemon("--mavlink", ap.url, "--mavlink", f"udpout:127.0.0.1:{gcs_port}", "--rate", f"{OUT_HZ:g}",
                       "--odometry-rate", f"{OUT_HZ:g}", "--monitor-system-id", str(MONITOR_ID))
    vehicle, monitor = _system(sdk, 1), _system(sdk, MONITOR_ID)
    vehicle_att, monitor_q, odometry = [], [], []
    vehicle_tel, monitor_tel = Telemetry(vehicle), Telemetry(monitor)  # kept: a plugin unsubscribes when freed
    vehicle_tel.subscribe_attitude_euler(lambda a, _ud: vehicle_att.append((time.monotonic(), a.roll_deg)))
    monitor_tel.subscribe_attitude_quaternion(lambda q, _ud: monitor_q.append((time.monotonic(), (q.w, q.x, q.y, q.z))))
    subscribe_odometry_raw(vehicle_tel, odometry)
    # a ground station treats the monitoring system as a vehicle: it answers the parameter protocol as it
    d = bench.rx.dialect
    since = time.monotonic()
    bench.rx.send(d.MAVLink_param_request_read_message(MONITOR_ID, 1, b"ACF_KP", -1))
    kp = bench.rx.wait_for("PARAM_VALUE", 5, cond=lambda m: m.param_id == "ACF_KP", since=since)
    assert kp is not None and (kp.get_srcSystem(), kp.get_srcComponent()) == (MONITOR_ID, 1)
    bench.wait_finished()
    measured = ap.finish()
    rx = bench.rx

    # the bridge saw the autopilot, and from then on its ATTITUDE* go out under the monitoring id only
    seen = rx.wait_text("autopilot 1/1 seen", 1)
    assert seen is not None and f"system id {MONITOR_ID}" in seen
    t_seen = next(t for t, m in rx.of_type("STATUSTEXT") if "autopilot 1/1 seen" in m.text)
    after = [m for kind in ("ATTITUDE", "ATTITUDE_QUATERNION") for t, m in rx.of_type(kind, since=t_seen)]
    assert after and all((m.get_srcSystem(), m.get_srcComponent()) == (MONITOR_ID, 1) for m in after)
    monitor_beats = [m for _, m in rx.of_type("HEARTBEAT") if m.get_srcSystem() == MONITOR_ID]
    assert monitor_beats and monitor_beats[-1].autopilot != 8  # a vehicle of its own, not an onboard component

    # MAVSDK: system 1's attitude is the autopilot's (roll 0.5 rad), the bridge's is on the monitoring system
    rolls = [r for t, r in vehicle_att if t > t_seen + 0.2]
    assert len(rolls) > 50 and all(r == pytest.approx(math.degrees(0.5), abs=1e-4) for r in rolls)
    q_rx = [m for _, m in rx.of_type("ATTITUDE_QUATERNION") if m.get_srcSystem() == MONITOR_ID]
    assert len(monitor_q) > 100
    last = q_rx[-1]
    assert monitor_q[-1][1] == pytest.approx((last.q1, last.q2, last.q3, last.q4), abs=1e-6)

    # TIMESYNC: the bridge's clock, as the autopilot measures it, within 1 ms of its own once synchronised
    # (measured to ±half the autopilot's own round trip: the bridge's answer lies in that interval)
    errors = [e for e in measured["timesync"] if abs(e["error_ns"]) < 1e9]  # before: the boot clock
    assert len(errors) >= 5, measured["timesync"]
    assert all(abs(e["error_ns"]) < e["rtt_ns"] / 2 + 1e6 for e in errors), errors
    best = sorted(errors, key=lambda e: e["rtt_ns"])[:3]  # the autopilot's own sharpest measurements
    assert all(abs(e["error_ns"]) < 1e6 for e in best), best
    print(f"TIMESYNC offset error on the 3 sharpest of {len(errors)} measurements: "
          + ", ".join(f"{e['error_ns'] / 1e3:.0f} µs (rtt {e['rtt_ns'] / 1e3:.0f} µs)" for e in best))

    # ODOMETRY as MAVSDK decodes it: frames, covariance, quaternion = ATTITUDE_QUATERNION of the same sample
    assert len(odometry) >= 200
    # MAVSDK 4.1 knows four frames (UNDEF, BODY_NED, VISION_NED, ESTIM_NED) and reports any other as UNDEF (0);
    # the frames themselves are checked on pymavlink's decoding below
    assert {(o["frame_id"], o["child_frame_id"]) for o in odometry} == {(0, 0)}
    stamps = [o["time_usec"] for o in odometry]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    odom_rx = [m for _, m in rx.of_type("ODOMETRY")]
    # pair each pymavlink ODOMETRY with the ATTITUDE_QUATERNION sent just before it for the same sample
    sent = [m for _, m in sorted(rx.of_type("ATTITUDE_QUATERNION") + rx.of_type("ODOMETRY"), key=lambda x: x[0])]
    pair = {}
    last_q = None
    for m in sent:
        if m.get_type() == "ATTITUDE_QUATERNION":
            last_q = m
        elif last_q is not None:
            pair[m.time_usec] = last_q
            last_q = None
    matched = [o for o in odometry if o["time_usec"] in pair]
    assert len(matched) >= 0.9 * len(odometry)
    for o in matched:
        q = pair[o["time_usec"]]
        assert o["q"] == pytest.approx((q.q1, q.q2, q.q3, q.q4), abs=1e-6)
        assert o["rates"] == pytest.approx((q.rollspeed, q.pitchspeed, q.yawspeed), abs=1e-6)
    assert {(m.frame_id, m.child_frame_id) for m in odom_rx} == {(20, 12)}  # MAV_FRAME_LOCAL_FRD, _BODY_FRD
    m = odom_rx[-1]
    assert math.isnan(m.x) and math.isnan(m.vx) and math.isnan(m.velocity_covariance[0])
    assert m.estimator_type == 2 and m.quality == 100  # MAV_ESTIMATOR_TYPE_VISION; aligned, field present
    cov = np.array(odometry[-1]["pose_covariance"])
    if _estimator_gives_variances():
        assert np.all(np.isfinite(cov)) and np.all(cov[[0, 6, 11, 15, 18, 20]] > 0)
    else:  # the estimator does not say: unknown, as the message defines it
        assert math.isnan(cov[0])

    # time_usec is each sample's time: after synchronisation on the autopilot's clock (arriving after it was
    # stamped, by the read and processing delay), and spaced as the MTi's own clock spaced the samples
    offset_us = measured["offset_ns"] / 1e3
    synced = [o for o in measured["odometry"] if o["time_usec"] > offset_us]
    # the step of time_usec onto the autopilot's clock is a discontinuity, and ODOMETRY says so
    k_sync = next(k for k, m in enumerate(odom_rx) if m.time_usec > offset_us)
    if k_sync > 0:
        assert odom_rx[k_sync].reset_counter == (odom_rx[k_sync - 1].reset_counter + 1) % 256
    assert len(synced) >= 200
    age_ms = np.array([o["arrival_ns"] / 1e3 - o["time_usec"] for o in synced]) / 1e3
    assert age_ms.min() > -1.0 and np.median(age_ms) < 20.0, (age_ms.min(), np.median(age_ms))
    t_dev = bench.recording.t_s[:: int(RATE_HZ / OUT_HZ)]
    k0 = len(odom_rx) - len([m for m in odom_rx if m.time_usec > offset_us])
    tu = np.array([m.time_usec for m in odom_rx[k0:]], dtype=np.int64)
    dev_us = (t_dev[k0:k0 + len(tu)] - t_dev[k0]) * 1e6
    assert len(tu) == len(dev_us) >= 200
    drift = (tu - tu[0]) - dev_us
    # between consecutive messages: the sample clock's rate refits (µs per 20 ms) and TIMESYNC's updates,
    # except where a read showed a new least delay (the mapping drops by it) or the mapping rose
    assert np.mean(np.abs(np.diff(drift)) <= 10.0) > 0.9, np.diff(drift)
    assert np.abs(drift).max() < 1000.0 + 100e-6 * dev_us[-1]
