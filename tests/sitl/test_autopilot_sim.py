"""The simulated autopilot, seen from pymavlink as a companion computer would see a PX4 flight controller."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sitl.autopilot_sim import AutopilotSim


@pytest.fixture
def peer():
    """A pymavlink connection (common.xml) that talks to the simulator as a bridge would."""
    from pymavlink import mavutil

    made = []

    def connect(port: int):
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=200,
                                          dialect="common")
        made.append(conn)
        return conn

    yield connect
    for conn in made:
        conn.close()


def _recv(conn, kind: str, timeout_s: float = 5.0, cond=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.1)
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def test_it_announces_itself_as_a_px4_autopilot_with_its_own_attitude(peer):
    from pymavlink.dialects.v20 import common

    from estimators.rotations import euler_to_quat

    with AutopilotSim(attitude_rate_hz=50.0) as ap:
        ap.set_attitude(euler_to_quat(np.radians([10.0, -5.0, 120.0])))
        conn = peer(ap.port)
        conn.mav.heartbeat_send(common.MAV_TYPE_ONBOARD_CONTROLLER, common.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        beat = _recv(conn, "HEARTBEAT")
        assert beat is not None, "no HEARTBEAT from the simulated autopilot"
        assert (beat.autopilot, beat.type, beat.get_srcSystem(), beat.get_srcComponent()) == \
            (common.MAV_AUTOPILOT_PX4, common.MAV_TYPE_QUADROTOR, 1, common.MAV_COMP_ID_AUTOPILOT1)
        att = _recv(conn, "ATTITUDE")
        assert att is not None
        assert np.degrees([att.roll, att.pitch, att.yaw]) == pytest.approx([10.0, -5.0, 120.0], abs=1e-4)
        # stamped on its own clock (booted clock_offset_s before this process's monotonic zero)
        assert abs(att.time_boot_ms - ap.time_boot_ms() % 2**32) < 1000
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 1.0:
            n += _recv(conn, "ATTITUDE", timeout_s=0.2) is not None
        assert 35 <= n <= 60, f"{n} ATTITUDE in 1 s, expected about 50"


def test_it_answers_timesync_by_echoing_ts1_with_its_clock_in_tc1(peer):
    with AutopilotSim(timesync_interval_s=None, clock_offset_s=1000.0) as ap:
        conn = peer(ap.port)
        answers = []
        for ts1 in (123_456_789, 987_654_321_000):
            before = ap.time_ns()
            conn.mav.timesync_send(0, ts1)
            m = _recv(conn, "TIMESYNC", cond=lambda m, ts1=ts1: m.ts1 == ts1)
            after = ap.time_ns()
            assert m is not None, "no TIMESYNC answer"
            assert before <= m.tc1 <= after  # its clock, in ns, taken between request and answer
            answers.append(m)
        assert ap.seen.timesync_requests_answered == 2
        # the clock is the simulator's own: offset_s ahead of monotonic time
        assert answers[-1].tc1 * 1e-9 - time.monotonic() == pytest.approx(1000.0, abs=1.0)


def test_its_own_timesync_requests_yield_round_trips_and_an_offset(peer):
    with AutopilotSim(timesync_interval_s=0.1, clock_offset_s=250.0) as ap:
        conn = peer(ap.port)
        conn.mav.heartbeat_send(18, 8, 0, 0, 4)  # let it know where we are
        answered = 0
        deadline = time.monotonic() + 5.0
        while answered < 3 and time.monotonic() < deadline:
            m = _recv(conn, "TIMESYNC", timeout_s=0.5, cond=lambda m: m.tc1 == 0)
            if m is None:
                continue
            # answer as a peer whose clock is monotonic time in ns (250 s behind the simulator's)
            conn.mav.timesync_send(int(time.monotonic() * 1e9), m.ts1)
            answered += 1
        assert answered == 3
        deadline = time.monotonic() + 2.0
        while len(ap.timesync_answers()) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        trips = ap.timesync_answers()
        assert len(trips) >= 3
        for trip in trips:
            assert trip.offset_ns * 1e-9 == pytest.approx(-250.0, abs=0.05)


def test_it_consumes_odometry_packed_by_pymavlink(peer):
    from pymavlink.dialects.v20 import common

    with AutopilotSim() as ap:
        conn = peer(ap.port)
        q = np.array([math.cos(0.2), math.sin(0.2), 0.0, 0.0])
        cov = [0.01, 0, 0, 0, 0, 0, 0.01, 0, 0, 0, 0, 0.01, 0, 0, 0, 0.02, 0, 0, 0.02, 0, 0.05]
        for k in range(5):
            conn.mav.odometry_send(1_000_000 + k * 20_000, common.MAV_FRAME_LOCAL_FRD, common.MAV_FRAME_BODY_FRD,
                                   math.nan, math.nan, math.nan, q.tolist(), math.nan, math.nan, math.nan,
                                   0.1, -0.2, 0.3, cov, [math.nan] + [0.0] * 20, k // 3,
                                   common.MAV_ESTIMATOR_TYPE_VIO, 80)
        assert ap.wait_for("ODOMETRY", 5, timeout_s=5.0)
        got = ap.odometry()
        assert [o.time_usec for o in got] == [1_000_000 + k * 20_000 for k in range(5)]
        last = ap.latest_odometry()
        assert (last.frame_id, last.child_frame_id) == (common.MAV_FRAME_LOCAL_FRD, common.MAV_FRAME_BODY_FRD)
        np.testing.assert_allclose(last.quat_wxyz, q, atol=1e-7)
        np.testing.assert_allclose(last.rates_rad_s, [0.1, -0.2, 0.3], atol=1e-7)
        assert last.pose_covariance[15] == pytest.approx(0.02)
        assert (last.reset_counter, last.estimator_type, last.quality, last.src) == \
            (1, common.MAV_ESTIMATOR_TYPE_VIO, 80, (1, 200))


def test_as_its_own_process_it_answers_a_pymavlink_peer_and_stops_on_sigterm(peer):
    import signal
    import subprocess
    import sys

    from sitl.harness.receiver import free_udp_port

    port = free_udp_port()
    # -X faulthandler: if it does not stop, SIGABRT makes it print every thread's stack (once seen in CI:
    # still running 10 s after SIGTERM, cause unknown)
    proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "sitl.autopilot_sim", "--port", str(port)],
                            stderr=subprocess.PIPE, text=True)
    try:
        conn = peer(port)
        deadline = time.monotonic() + 20.0
        beat = None
        while beat is None and time.monotonic() < deadline:
            conn.mav.heartbeat_send(18, 8, 0, 0, 4)
            beat = _recv(conn, "HEARTBEAT", timeout_s=0.5)
        assert beat is not None and beat.autopilot == 12  # MAV_AUTOPILOT_PX4
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            pytest.fail("still running 10 s after SIGTERM; its threads:\n" + proc.communicate(timeout=10)[1][-6000:])
        assert code == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
