"""The sample clock, TIMESYNC's offset estimate and the signing policy, in-process (fast, deterministic)."""
from __future__ import annotations

import numpy as np
import pytest

import mavlink_defs
from bridge.daemon.clock import MAX_DRIFT, SampleClock
from bridge.daemon.signing import SigningPolicy, TimestampStore
from bridge.daemon.timesync import TimeSync

KEY = bytes(range(1, 33))


def test_samples_read_in_one_burst_keep_their_device_spacing():
    """400 Hz samples read in bursts of 8 every 20 ms, 1-4 ms late: the stamps follow the device clock."""
    rng = np.random.default_rng(3)
    clock = SampleClock()
    t_dev = 100.0 + np.arange(4000) / 400.0  # the device clock has its own origin
    stamps, reads = [], []
    for burst in range(500):
        read = 5.0 + t_dev[burst * 8 + 7] - 100.0 + rng.uniform(0.001, 0.004)
        clock.observe(t_dev[burst * 8 + 7], read)
        for k in range(burst * 8, burst * 8 + 8):
            stamps.append(clock.stamp(t_dev[k], read))
            reads.append(read)
    stamps, reads = np.array(stamps), np.array(reads)
    assert np.all(np.diff(stamps) > 0) and np.all(stamps <= reads + 1e-9)  # own stamps, never in the future
    spacing_error = np.diff(stamps) - np.diff(t_dev)
    # the device's spacing, to within the envelope's slew, except when a read shows a new least delay
    assert np.mean(np.abs(spacing_error[100:]) < 1e-5) > 0.99 and np.abs(spacing_error).max() < 3e-3
    late = stamps - (t_dev - 95.0)  # the stamp's error: the least delay seen (≥ 1 ms here) plus the slew
    assert late.min() >= 1e-3 - 1e-9 and late[100:].max() < 2e-3 and late[-800:].max() < 1.3e-3


def test_the_envelope_follows_a_slower_device_clock():
    clock = SampleClock()
    t_dev = np.arange(20000) / 100.0  # 200 s at 100 Hz, device clock 80 ppm slow
    stamps = [clock.stamp(t, t * (1 + 80e-6) + 0.002) for t in t_dev]
    lag = t_dev * (1 + 80e-6) + 0.002 - np.array(stamps)  # read time - stamp: the delay it attributes
    assert lag.min() >= 0 and lag[-1] < 0.002 + 1e-4 and MAX_DRIFT > 80e-6


def test_timesync_takes_the_sharpest_round_trip():
    d = mavlink_defs.load()
    now = [0]
    ts = TimeSync(d, lambda: now[0])
    true_offset = 5_000_000_000_123
    rng = np.random.default_rng(1)
    for k in range(12):
        t_send = k * 250_000_000
        req = ts.request(1, 1)
        out_ns, back_ns = 200_000, 200_000 + int(rng.uniform(0, 5_000_000))  # answers read late, at random
        tc1 = t_send + out_ns + true_offset
        now[0] = t_send + out_ns + back_ns
        answer = d.MAVLink_timesync_message(tc1, t_send, 1, 200)
        mav = d.MAVLink(None, srcSystem=1, srcComponent=1)
        ts.handle(mav.decode(bytearray(answer.pack(mav))), 1, 200)
        now[0] = (k + 1) * 250_000_000
    assert ts.converged
    assert abs(ts.offset_ns - true_offset) < 1e6  # half the shortest late read at most
    # a request from a peer is answered on the synchronised clock, mirroring its ts1, targeted at it
    gcs = d.MAVLink(None, srcSystem=255, srcComponent=190)
    req = gcs.decode(bytearray(d.MAVLink_timesync_message(0, 42, 0, 0).pack(gcs)))
    reply = ts.handle(req, 1, 200)
    assert (reply.ts1, reply.target_system, reply.target_component) == (42, 255, 190)
    assert abs(reply.tc1 - (now[0] + true_offset)) < 1e6
    # another peer's answer (a ground station answering our broadcast) is not the autopilot's clock
    stray = gcs.decode(bytearray(d.MAVLink_timesync_message(1, now[0], 1, 200).pack(gcs)))
    before = ts.offset_ns
    ts.handle(stray, 1, 200)
    assert ts.offset_ns == before


def _signed(d, key: bytes, timestamp: int, link_id: int = 7, msg=None):
    gcs = d.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs.signing.secret_key = key
    gcs.signing.sign_outgoing = True
    gcs.signing.link_id = link_id
    gcs.signing.timestamp = timestamp
    msg = msg or d.MAVLink_param_set_message(1, 200, b"ACF_KP", 0.4, d.MAV_PARAM_TYPE_REAL32)
    parser = d.MAVLink(None)
    return parser.decode(bytearray(msg.pack(gcs)))


def test_a_forged_datagram_does_not_block_the_ground_station(tmp_path):
    d = mavlink_defs.load()
    protected = frozenset({d.MAVLINK_MSG_ID_PARAM_SET})
    policy = SigningPolicy(KEY, TimestampStore(tmp_path / "s.json"), protected)
    state = d.MAVLinkSigning()
    policy.apply(state, 1)
    now = policy.own_timestamp()
    assert not policy.accept(_signed(d, b"\x00" * 32, 2 ** 48 - 1))  # wrong key, timestamp at the end of time
    assert policy.accept(_signed(d, KEY, now + 10))  # the ground station's next signed PARAM_SET
    assert not policy.accept(_signed(d, KEY, now + 10))  # the same again: a replay
    assert policy.accept(_signed(d, KEY, now + 11))
    assert (policy.forged, policy.replayed, policy.rejected) == (1, 1, 2)
    unsigned = d.MAVLink(None, srcSystem=255, srcComponent=190)
    raw = unsigned.decode(bytearray(d.MAVLink_param_set_message(1, 200, b"ACF_KP", 0.4, 9).pack(unsigned)))
    assert not policy.accept(raw)
    beat = unsigned.decode(bytearray(d.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(unsigned)))
    assert policy.accept(beat)  # unsigned, but it changes nothing


def test_timestamps_survive_a_restart_and_replays_are_refused(tmp_path):
    d = mavlink_defs.load()
    protected = frozenset({d.MAVLINK_MSG_ID_PARAM_SET})
    store = TimestampStore(tmp_path / "s.json")
    first = SigningPolicy(KEY, store, protected)
    state = d.MAVLinkSigning()
    first.apply(state, 1)
    t = first.own_timestamp()
    captured = _signed(d, KEY, t + 5)
    assert first.accept(captured)  # persisted before it is acted on
    state.timestamp += 10_000_000  # the bridge sent many messages since
    first.persist()
    # restart, with a wall clock that went back (a board without a real-time clock)
    import bridge.daemon.signing as signing_mod

    saved = signing_mod.initial_timestamp
    signing_mod.initial_timestamp = lambda: 1000
    try:
        second = SigningPolicy(KEY, store, protected)
        state2 = d.MAVLinkSigning()
        second.apply(state2, 1)
    finally:
        signing_mod.initial_timestamp = saved
    assert state2.timestamp > state.timestamp  # outgoing timestamps keep increasing across the restart
    assert not second.accept(_signed(d, KEY, t + 5))  # the captured PARAM_SET replayed
    assert second.accept(_signed(d, KEY, t + 6))


@pytest.mark.parametrize("bad", ["{", '{"own": "x"}', '{"streams": {"a": 1}}'])
def test_an_unreadable_timestamps_file_starts_from_the_clock(tmp_path, bad):
    path = tmp_path / "s.json"
    path.write_text(bad)
    policy = SigningPolicy(KEY, TimestampStore(path))
    assert policy.streams == {} and policy.own_timestamp() > 0
