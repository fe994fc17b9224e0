"""The messages as a ground station decodes them (pymavlink, the project's dialect), and the fast packer."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

import mavlink_defs
from bridge.daemon import status as S
from bridge.daemon import telemetry as T
from bridge.daemon.signing import SigningPolicy
from bridge.daemon.wire import FLT_MAX, FramePacker, sanitize, split_frames
from estimators.angles import wrap_pi
from estimators.base import Attitude


def _mav(signed: bool = False, system_id: int = 1, component_id: int = 200):
    d = mavlink_defs.load()
    mav = d.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    if signed:
        SigningPolicy(bytes(range(32))).apply(mav.signing, 3)
    return d, mav


def _decode(buf: bytes, key: bytes | None = None):
    d = mavlink_defs.load()
    rx = d.MAVLink(None)
    if key is not None:
        rx.signing.secret_key = key
    return rx.decode(bytearray(buf))


def _roundtrip(msg):
    d, mav = _mav()
    return _decode(msg.pack(mav))


def _att(q, rpy=(0.1, -0.2, 3.0), rates=(0.01, 0.02, 0.03)):
    return Attitude(np.asarray(q, float), np.asarray(rpy, float), np.asarray(rates, float))


@pytest.mark.parametrize("signed", [False, True])
def test_the_fast_packer_makes_pymavlink_s_bytes(signed):
    """Frame by frame identical to pymavlink's own packing (sequence, CRC extra, truncation, signature)."""
    d, ours = _mav(signed)
    _, theirs = _mav(signed)
    theirs.signing.timestamp = ours.signing.timestamp
    cases = [
        ("ATTITUDE", T.ATTITUDE_ORDER, (123456, 0.1, -0.2, 3.0, 0.01, 0.0, -0.03),
         d.MAVLink_attitude_message(123456, 0.1, -0.2, 3.0, 0.01, 0.0, -0.03)),
        ("ATTITUDE_QUATERNION", T.ATTITUDE_Q_ORDER, (7, 0.5, -0.5, 0.5, -0.5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.0),
         d.MAVLink_attitude_quaternion_message(7, 0.5, -0.5, 0.5, -0.5, 0.1, 0.2, 0.3, [0.0] * 4)),
        ("ODOMETRY", T.ODOMETRY_ORDER,
         (5_000_123_456, math.nan, math.nan, math.nan, 1.0, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0.1, 0.2,
          0.3, *T.pose_covariance((1e-4, 2e-4, 3e-3)), *T._NAN21, 20, 12, 3, 2, 100),
         d.MAVLink_odometry_message(5_000_123_456, 20, 12, math.nan, math.nan, math.nan, [1.0, 0, 0, 0], math.nan,
                                    math.nan, math.nan, 0.1, 0.2, 0.3, list(T.pose_covariance((1e-4, 2e-4, 3e-3))),
                                    list(T._NAN21), 3, 2, 100)),
    ]
    for _ in range(2):  # twice: sequence numbers and signing timestamps advance alike
        for name, order, values, msg in cases:
            assert FramePacker(d, name, order).frame(ours, values) == msg.pack(theirs)
            theirs.seq = (theirs.seq + 1) % 256
    assert ours.seq == theirs.seq == 6
    if signed:
        back = _decode(FramePacker(d, "ATTITUDE", T.ATTITUDE_ORDER).frame(ours, cases[0][2]), key=bytes(range(32)))
        assert back.get_signed()


@pytest.mark.parametrize("compiled", [True, False])
def test_the_pair_packer_makes_pymavlink_s_bytes(compiled):
    """The monitoring pair by one compiled call (and by its Python fallback) against pymavlink packing the two
    messages itself, over random estimates with what the wire must get right: a stamp past 2³² ms (wraps),
    Euler angles outside ±π (wrapped), zero rates (the payload truncated), −0.0 (not a zero byte), the
    sequence wrapping past 255, another source's ids."""
    from bridge.daemon import fastpath

    assert fastpath.load_pair_kernel() is not None  # (a little-endian machine)
    d, ours = _mav(system_id=101, component_id=1)
    _, theirs = _mav(system_id=101, component_id=1)
    ours.seq = theirs.seq = 250
    pair = T.monitoring_pair(d)
    pair.compiled = compiled
    rng = np.random.default_rng(4)
    for k in range(200):
        q = rng.normal(size=4)
        q = q / np.linalg.norm(q) * np.sign(q[0])
        rpy = rng.uniform(-7.0, 7.0, 3)
        rates = rng.normal(0.0, 2.0, 3) if k % 4 else (np.zeros(3) if k % 8 else np.array([0.0, -0.0, 0.0]))
        stamp_s = rng.uniform(0.0, 1e4) if k % 5 else 4_300_000.123 + k
        values = (stamp_s, *q.tolist(), *rpy.tolist(), *rates.tolist())
        got = pair.frame(ours, values)
        tb = int(stamp_s * 1000.0) & 0xFFFFFFFF
        want = d.MAVLink_attitude_quaternion_message(tb, *q.tolist(), *rates.tolist(), [0.0] * 4).pack(theirs)
        theirs.seq = (theirs.seq + 1) % 256  # (pymavlink's send advances it; pack does not)
        want += d.MAVLink_attitude_message(tb, *[wrap_pi(a) for a in rpy], *rates.tolist()).pack(theirs)
        theirs.seq = (theirs.seq + 1) % 256
        assert got == want, k
        assert [_decode(f).get_type() for f in split_frames(got)] == ["ATTITUDE_QUATERNION", "ATTITUDE"]
    assert ours.seq == (250 + 400) % 256


class _Capture:
    """A ``Links`` stand-in that packs what telemetry sends, for pymavlink to decode."""

    def __init__(self):
        self.d, self.mav = _mav()
        self.got = []

    def send_frames(self, items):
        for packer, values, source in items:
            for frame in split_frames(packer.frame(self.mav, values)):  # (the pair: two frames)
                self.got.append((source, _decode(frame)))


def _telemetry(**kw):
    d = mavlink_defs.load()
    links = _Capture()
    args = dict(system_id=1, component_id=200, monitor_system_id=101, standalone=False, attitude_rate_hz=50.0,
                odometry_rate_hz=50.0, odometry="on")
    args.update(kw)
    return T.Telemetry(d, links, **args), links


def test_one_estimate_in_both_monitoring_messages_and_odometry():
    tel, links = _telemetry()
    q = np.array([-0.5, 0.5, -0.5, 0.5])  # w < 0: sent as the equivalent w ≥ 0
    diag = {"initialised": True, "attitude_var_rad2": (1e-4, 2e-4, math.nan), "reset_counter": 2}
    tel.on_estimate(123.4567, 0.02, _att(q, rpy=(0.1, -0.2, 3.3)), lambda: diag, True)
    (_, bq), (_, ba), (_, bo) = links.got
    assert [bq.q1, bq.q2, bq.q3, bq.q4] == [0.5, -0.5, 0.5, -0.5] == list(bo.q)
    assert bq.time_boot_ms == ba.time_boot_ms == 123456 and bo.time_usec == 123456700
    assert (ba.roll, ba.pitch) == (np.float32(0.1), np.float32(-0.2))
    assert -math.pi <= ba.yaw <= math.pi and math.isclose(ba.yaw, 3.3 - 2 * math.pi, abs_tol=1e-6)
    assert [bq.rollspeed, bq.pitchspeed, bq.yawspeed] == [ba.rollspeed, ba.pitchspeed, ba.yawspeed] == \
        [bo.rollspeed, bo.pitchspeed, bo.yawspeed]
    assert (bo.frame_id, bo.child_frame_id, bo.estimator_type, bo.quality, bo.reset_counter) == (20, 12, 2, 100, 2)
    assert all(math.isnan(v) for v in (bo.x, bo.y, bo.z, bo.vx, bo.vy, bo.vz, bo.velocity_covariance[0]))
    cov = np.array(bo.pose_covariance)
    assert cov[15] == pytest.approx(1e-4) and cov[18] == pytest.approx(2e-4)
    assert cov[20] == pytest.approx(math.pi ** 2)  # the estimator's NaN: no information
    assert np.all(np.isfinite(cov)) and cov[0] > 0


def test_odometry_says_what_the_estimator_does_not_know():
    tel, links = _telemetry()
    tel.on_estimate(1.0, 0.02, _att([1, 0, 0, 0]), lambda: {"initialised": False}, False)
    bo = links.got[-1][1]
    assert math.isnan(bo.pose_covariance[0]) and bo.quality == -1
    tel.on_estimate(1.02, 0.02, _att([1, 0, 0, 0]), lambda: {"initialised": True}, False)
    assert links.got[-1][1].quality == 1  # no magnetometer: heading from the gyro alone


def test_monitoring_moves_to_its_own_system_only_with_an_autopilot():
    tel, links = _telemetry(odometry="auto")
    tel.on_estimate(1.0, 0.02, _att([1, 0, 0, 0]), dict, True)
    assert [s for s, _ in links.got] == [None, None]  # as the bridge; no ODOMETRY without an autopilot
    tel.autopilot_present = True
    tel.on_estimate(1.02, 0.02, _att([1, 0, 0, 0]), dict, True)
    assert [s for s, m in links.got[2:]] == [(101, 1), (101, 1), None]
    assert links.got[-1][1].get_type() == "ODOMETRY"
    mixing, links = _telemetry(monitor_system_id=1)
    mixing.autopilot_present = True
    mixing.on_estimate(1.0, 0.02, _att([1, 0, 0, 0]), dict, True)
    assert links.got[0][0] is None  # asked for: on the vehicle's id


def test_a_nan_estimate_is_not_sent():
    tel, links = _telemetry()
    tel.on_estimate(1.0, 0.02, _att([math.nan, 0, 0, 0]), dict, True)
    tel.on_estimate(1.02, 0.02, _att([1, 0, 0, 0], rates=(0, math.inf, 0)), dict, True)
    assert links.got == [] and tel.nonfinite == 2


def test_values_beyond_float32_are_clamped_not_fatal():
    """Issue 13: an accelerometer norm above float32's maximum raised OverflowError in ACF_STATUS packing."""
    d = mavlink_defs.load()
    hostile = {"initialised": True, "observer_disturbed": True, "external_acceleration": 5.2e38 * 1e10,
               "gyro_bias_rad_s": (1e300, -math.inf, math.nan), "gimbal_branch": 1e9}
    back = _roundtrip(S.acf_status(d, 2 ** 40, hostile, 2 ** 33, -5, 10 ** 6, 2 ** 32))
    assert back.external_acceleration == pytest.approx(FLT_MAX, rel=1e-6)
    assert back.gyro_bias == pytest.approx([FLT_MAX, 0.0, 0.0], rel=1e-6) and back.gimbal_branch == 127
    assert (back.samples_received, back.samples_missing, back.gap_events, back.rejected_unsigned) == \
        (2 ** 32 - 1, 0, 0xFFFF, 2 ** 32 - 1)
    # and any message whose packing fails is clamped field by field by the links (wire.sanitize)
    msg = d.MAVLink_attitude_message(-1, 1e39, -1e39, math.nan, math.inf, 0.0, 0.0)
    with pytest.raises((OverflowError, struct.error)):
        _roundtrip(msg)
    sanitize(msg)
    back = _roundtrip(msg)
    assert back.time_boot_ms == 0 and back.roll == pytest.approx(FLT_MAX, rel=1e-6) and math.isnan(back.yaw)
    # rates from the sensor beyond float32 in the per-sample path: clamped as well
    tel, links = _telemetry()
    tel.on_estimate(1.0, 0.02, _att([1, 0, 0, 0], rates=(1e39, 0, -1e39)), dict, True)
    assert links.got[0][1].rollspeed == pytest.approx(FLT_MAX, rel=1e-6)


def test_long_statustext_is_chunked_and_reassembles():
    d = mavlink_defs.load()
    text = "MTi lost on /dev/serial/by-id/usb-Xsens_MTi-G-710-if00: end of file; reconnecting"
    parts = [_roundtrip(m) for m in S.statustexts(d, d.MAV_SEVERITY_ERROR, text, 7)]
    assert len(parts) == 2 and {p.id for p in parts} == {7} and [p.chunk_seq for p in parts] == [0, 1]
    assert "".join(p.text for p in parts) == text
    short = S.statustexts(d, d.MAV_SEVERITY_INFO, "MTi connected", 8)
    assert len(short) == 1 and _roundtrip(short[0]).id == 0


def test_heartbeat_modes_and_boot_state():
    d = mavlink_defs.load()
    onboard = _roundtrip(S.heartbeat(d, d.MAV_STATE_ACTIVE, as_autopilot=False))
    bench = _roundtrip(S.heartbeat(d, d.MAV_STATE_CRITICAL, as_autopilot=True))
    assert (onboard.type, onboard.autopilot, onboard.system_status) == (18, 8, 4)
    assert (bench.autopilot, bench.system_status) == (0, 5)
    health = S.Health(d, stale_after_s=1.0)
    assert health.state(1000.0, False, False, None, False) == d.MAV_STATE_BOOT  # compiling, however long
    health.kernels_ready_s = 1000.0
    assert health.state(1005.0, True, True, None, False) == d.MAV_STATE_BOOT
    assert health.state(1011.0, True, True, None, False) == d.MAV_STATE_CRITICAL
    assert health.state(1011.0, True, True, 1010.5, True) == d.MAV_STATE_ACTIVE


def test_an_autopilot_is_recognised_by_its_heartbeat():
    d = mavlink_defs.load()
    watch = S.AutopilotWatch(d, system_id=1, own_component=200)
    gcs = d.MAVLink(None, srcSystem=255, srcComponent=190)
    px4 = d.MAVLink(None, srcSystem=1, srcComponent=1)
    companion = d.MAVLink(None, srcSystem=1, srcComponent=191)

    def beat(mav, kind, autopilot):
        return mav.decode(bytearray(d.MAVLink_heartbeat_message(kind, autopilot, 0, 0, 4, 3).pack(mav)))

    assert not watch.on_heartbeat(beat(gcs, d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID), 0.0)
    assert not watch.on_heartbeat(beat(companion, d.MAV_TYPE_ONBOARD_CONTROLLER, d.MAV_AUTOPILOT_INVALID), 0.0)
    assert not watch.present(0.0)
    assert watch.on_heartbeat(beat(px4, d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_PX4), 0.0)
    assert watch.present(4.9) and not watch.present(5.1) and watch.component == 1


def test_a_samples_messages_go_in_one_datagram_that_pymavlink_reads_whole_and_the_tap_logs_frame_by_frame():
    """Over a real UDP socket: the monitoring pair and ODOMETRY of one estimate in one datagram (one send per
    sample, not per message); a receiver that parses datagrams as byte streams gets all three, and the tap (the
    tlog) still gets one frame per entry."""
    import socket

    from bridge.daemon.mavlink_io import Links

    d = mavlink_defs.load()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    links = Links([f"udpout:127.0.0.1:{rx.getsockname()[1]}"], d, 1, 200)
    tapped = []
    links.tap_into(lambda frame, link: tapped.append(frame))
    links.open_due(0.0)
    try:
        tel = T.Telemetry(d, links, system_id=1, component_id=200, monitor_system_id=101, standalone=False,
                          attitude_rate_hz=50.0, odometry_rate_hz=50.0, odometry="on")
        for k in range(3):
            tel.on_estimate(1.0 + 0.02 * k, 0.02, _att([1, 0, 0, 0]), lambda: {"initialised": True}, True)
        datagrams = [rx.recv(4096) for _ in range(3)]
    finally:
        links.close()
        rx.close()
    parser = d.MAVLink(None)
    for buf in datagrams:
        got = parser.parse_buffer(buf)
        assert [m.get_type() for m in got] == ["ATTITUDE_QUATERNION", "ATTITUDE", "ODOMETRY"]
    assert len(tapped) == 9 and all(len(_decode(f).get_msgbuf()) == len(f) for f in tapped)
    assert b"".join(tapped) == b"".join(datagrams)
