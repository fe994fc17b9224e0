"""The messages as a ground station decodes them (pymavlink, the project's dialect)."""
from __future__ import annotations

import math

import numpy as np

import mavlink_defs
from bridge.daemon import messages as M
from estimators.base import Attitude


def _roundtrip(msg):
    d = mavlink_defs.load()
    mav = d.MAVLink(None, srcSystem=1, srcComponent=200)
    return mav.decode(bytearray(msg.pack(mav)))


def _att(q, rpy=(0.1, -0.2, 3.0), rates=(0.01, 0.02, 0.03)):
    return Attitude(np.asarray(q, float), np.asarray(rpy, float), np.asarray(rates, float))


def test_attitude_pair_carries_one_estimate_in_both_messages():
    d = mavlink_defs.load()
    q = np.array([-0.5, 0.5, -0.5, 0.5])  # w < 0: sent as the equivalent w ≥ 0
    mq, ma = M.attitude_pair(d, 123456, _att(q, rpy=(0.1, -0.2, 3.3)))
    bq, ba = _roundtrip(mq), _roundtrip(ma)
    assert [bq.q1, bq.q2, bq.q3, bq.q4] == [0.5, -0.5, 0.5, -0.5]
    assert bq.time_boot_ms == ba.time_boot_ms == 123456
    assert (ba.roll, ba.pitch) == (np.float32(0.1), np.float32(-0.2))
    assert -math.pi <= ba.yaw <= math.pi and math.isclose(ba.yaw, 3.3 - 2 * math.pi, abs_tol=1e-6)
    assert [bq.rollspeed, bq.pitchspeed, bq.yawspeed] == [ba.rollspeed, ba.pitchspeed, ba.yawspeed]
    assert list(bq.repr_offset_q) == [0, 0, 0, 0]


def test_a_nan_estimate_is_not_sent():
    d = mavlink_defs.load()
    assert M.attitude_pair(d, 1, _att([math.nan, 0, 0, 0])) is None
    assert M.attitude_pair(d, 1, _att([1, 0, 0, 0], rates=(0, math.inf, 0))) is None


def test_long_statustext_is_chunked_and_reassembles():
    d = mavlink_defs.load()
    text = "MTi lost on /dev/serial/by-id/usb-Xsens_MTi-G-710-if00: end of file; reconnecting"
    parts = [_roundtrip(m) for m in M.statustexts(d, M.MAV_SEVERITY_ERROR, text, 7)]
    assert len(parts) == 2 and {p.id for p in parts} == {7} and [p.chunk_seq for p in parts] == [0, 1]
    assert "".join(p.text for p in parts) == text
    short = M.statustexts(d, M.MAV_SEVERITY_INFO, "MTi connected", 8)
    assert len(short) == 1 and _roundtrip(short[0]).id == 0


def test_heartbeat_modes():
    d = mavlink_defs.load()
    onboard = _roundtrip(M.heartbeat(d, M.MAV_STATE_ACTIVE, standalone=False))
    bench = _roundtrip(M.heartbeat(d, M.MAV_STATE_CRITICAL, standalone=True))
    assert (onboard.type, onboard.autopilot, onboard.system_status) == (18, 8, 4)
    assert (bench.autopilot, bench.system_status) == (0, 5)
