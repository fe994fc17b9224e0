"""The sample clock, TIMESYNC's offset estimate and the signing policy, in-process (fast, deterministic)."""
from __future__ import annotations

import numpy as np
import pytest

import mavlink_defs
from bridge.daemon.clock import SampleClock
from bridge.daemon.signing import SigningPolicy, TimestampStore
from bridge.daemon.timesync import TimeSync
from bridge.daemon.wire import split_frames

KEY = bytes(range(1, 33))


def _reads(rate: float, seed: int, *, seconds: float = 12.0, fs_hz: float = 400.0, backlog_s: float = 0.5,
           restart_at_s: float | None = None):
    """An MTi and a host, generated independently of the clock under test.

    Sample k is taken at host time ``2 + k / (fs_hz · rate)`` (``rate``: device seconds per host second) and
    carries device time ``77 + k / fs_hz`` (from ``restart_at_s`` on, the device clock restarts at 0.01 s).
    The host reads what the device took in the first ``backlog_s`` (host time) at once, then bursts of 1–12 samples, each read 0.2–4 ms
    after its newest sample was taken, with now and then a read 15–40 ms late (a loaded machine); reads
    never go back. Returns the device times, the true host times, the read times and a burst id."""
    rng = np.random.default_rng(seed)
    n = int((seconds + backlog_s) * fs_hz * rate)
    t_true = 2.0 + np.arange(n) / (fs_hz * rate)
    t_dev = 77.0 + np.arange(n) / fs_hz
    cut = n if restart_at_s is None else int(np.searchsorted(t_true, 2.0 + restart_at_s))
    t_dev[cut:] = 0.01 + np.arange(n - cut) / fs_hz
    reads, burst = np.empty(n), np.empty(n, dtype=np.int64)
    i, b, last = 0, 0, 0.0
    while i < n:
        j = min(n, i + (int(backlog_s * fs_hz * rate) if i == 0 else int(rng.integers(1, 13))))
        if i < cut < j:
            j = cut  # the restart is read on its own
        late = rng.uniform(0.015, 0.040) if rng.random() < 0.01 else rng.uniform(0.0002, 0.004)
        last = max(t_true[j - 1] + late, last + 2e-5)
        reads[i:j], burst[i:j], i, b = last, b, j, b + 1
    return t_dev, t_true, reads, burst


def _stamp_all(t_dev, reads, burst, restart_burst: int | None = None):
    clock, stamps = SampleClock(), np.empty(t_dev.size)
    for b in range(burst[-1] + 1):
        (members,) = np.nonzero(burst == b)
        if b == restart_burst:
            clock.restart()  # the daemon's reconnect
        clock.observe(t_dev[members[-1]], reads[members[-1]])  # the burst's newest sample first
        for k in members:
            stamps[k] = clock.stamp(t_dev[k], reads[k])
    return clock, stamps


@pytest.mark.parametrize("rate", [1 + 100e-6, 1 - 100e-6, 0.25, 2.0, 4.0])
def test_stamps_follow_the_device_clock_at_its_own_rate(rate):
    """Quartz 100 ppm off, and the emulator at --speed 0.25/2/4: after the first second each stamp is its
    sample's true time plus about the least read delay, spaced as the device spaced the samples."""
    t_dev, t_true, reads, burst = _reads(rate, seed=int(rate * 1000))
    clock, stamps = _stamp_all(t_dev, reads, burst)
    assert np.all(np.diff(stamps) > 0)  # strictly increasing
    assert np.all(stamps <= reads)  # never in the future
    settled = t_true >= t_true[0] + 0.5 + 1.0  # the start's backlog, then a second to learn the rate
    # the delay attributed to each sample: about the least read delay (0.2 ms), never more than an
    # ordinary read's (4 ms), never much less than none
    late = (stamps - t_true)[settled]
    assert late.min() > -0.2e-3 and np.median(late) < 1e-3 and late.max() < 4e-3, (late.min(), late.max())
    assert abs(clock.rate * rate - 1.0) < 2e-4, clock.rate  # host s per device s
    # each sample's own spacing, the device's scaled by the rate: within 2 % but where a read showed a new
    # least delay (the stamps step back by it) or the line rose
    ratio = np.diff(stamps)[settled[1:]] / np.diff(t_true)[settled[1:]]
    assert np.mean(np.abs(ratio - 1.0) < 0.02) > 0.99 and np.median(np.abs(ratio - 1.0)) < 1e-3


def test_a_backlog_at_start_keeps_its_spacing_and_the_rate_is_learnt_within_a_second():
    """The daemon starts late: half a second of a 4x device is read at once, stamped back from the newest
    at the prior rate (1), each sample its own stamp; the rate is learnt from the next reads."""
    t_dev, t_true, reads, burst = _reads(4.0, seed=5, seconds=4.0)
    clock, stamps = _stamp_all(t_dev, reads, burst)
    first = burst == 0
    assert first.sum() == 800 and np.all(stamps[first] <= reads[first])
    np.testing.assert_allclose(np.diff(stamps[first]), np.diff(t_dev[first]), rtol=1e-9)  # the prior rate
    after = t_true >= t_true[0] + 0.5 + 1.0  # a second of host time after the backlog
    assert np.all(np.abs((stamps - t_true)[after]) < 4e-3)
    assert np.all(np.diff(stamps) > 0)


@pytest.mark.parametrize("tell_the_clock", [True, False])
def test_a_device_clock_restart_starts_the_envelope_again(tell_the_clock):
    """The device clock restarts mid-run (the daemon's reconnect calls ``restart``; without it, a device
    time going back says so): stamps keep increasing, never lie in the future, and follow the new clock."""
    t_dev, t_true, reads, burst = _reads(2.0, seed=8, seconds=8.0, restart_at_s=4.0)
    cut = int(np.argmax(np.diff(t_dev) < 0)) + 1
    clock, stamps = _stamp_all(t_dev, reads, burst, restart_burst=burst[cut] if tell_the_clock else None)
    assert np.all(np.diff(stamps) > 0) and np.all(stamps <= reads)
    # no jump beyond the correction needed: the first stamp after the restart is near its sample's time
    assert -5e-3 < stamps[cut] - t_true[cut] < 5e-3
    after = t_true >= t_true[cut] + 1.0
    assert np.all(np.abs((stamps - t_true)[after]) < 4e-3) and abs(clock.rate * 2.0 - 1.0) < 1e-3


def test_a_source_that_lags_the_wall_clock_keeps_the_device_spacing():
    """A simulation feeding the emulated MTi on a busy machine falls behind the wall clock and catches up
    (here 40 ms behind within half a second, twice): its rate is not a device's, and the stamps keep the
    device's spacing (within the 200 ppm a quartz may be off) instead of bending with every lag."""
    rng = np.random.default_rng(11)
    t_dev = np.arange(4000) / 400.0  # 10 s at 400 Hz
    lag = 0.040 * np.clip(np.sin(2 * np.pi * t_dev / 5.0), 0.0, None) ** 2  # behind, then caught up
    t_host = 3.0 + t_dev + lag
    clock, stamps, k = SampleClock(), np.empty(t_dev.size), 0
    while k < t_dev.size:
        j = min(t_dev.size, k + int(rng.integers(1, 6)))
        read = t_host[j - 1] + rng.uniform(0.0002, 0.002)
        clock.observe(t_dev[j - 1], read)
        for m in range(k, j):
            stamps[m] = clock.stamp(t_dev[m], read)
        k = j
    after = t_dev >= 1.0
    assert abs(clock.rate - 1.0) <= 2e-4
    spacing = np.diff(stamps)[after[1:]] / np.diff(t_dev)[after[1:]]
    assert np.mean(np.abs(spacing - 1.0) < 1e-3) > 0.99  # the device's spacing but where a read drops it
    drift = (stamps - t_dev)[after]
    assert np.ptp(drift) < 5e-3  # the mapping stays put: not 40 ms of bends


def test_a_device_without_a_clock_is_stamped_at_read_time():
    clock = SampleClock()
    assert [clock.stamp(float("nan"), r) for r in (1.0, 1.0, 2.5)] == [1.0, 1.0 + 1e-6, 2.5]


def _operations(seed: int):
    """A clock's life, generated independently of the clock: bursts from ``_reads`` at several rates, a restart
    the daemon announces and one it does not (the device time goes back), a device clock that jumps ahead, a
    device without a clock for a while, the same newest sample observed twice, stamps of samples newer than the
    last observed one (their own burst), and ``arrival_s`` asked between reads. Yields (operation, args)."""
    rng = np.random.default_rng(seed)
    t_dev, _t_true, reads, burst = _reads(float(rng.choice([1 + 100e-6, 0.25, 2.0, 4.0])), seed, seconds=6.0,
                                          restart_at_s=3.0)
    jump_at = int(burst[-1] * 0.8)
    for b in range(burst[-1] + 1):
        (members,) = np.nonzero(burst == b)
        dev = t_dev[members] + (7.0 if b >= jump_at else 0.0)  # another clock, 7 s ahead, from here on
        if b == 40:
            yield "restart", ()
        if 60 <= b < 70:  # no device clock for ten bursts
            dev = np.full(dev.size, np.nan)
        if b % 7 != 3:  # (some bursts are stamped without their observe: the newest sample is its own burst)
            yield "observe", (dev[-1], reads[members[-1]])
        if b % 11 == 5:
            yield "observe", (dev[-1], reads[members[-1]] + 1e-4)  # the same newest sample again
        for k, d in zip(members, dev):
            yield "stamp", (d, reads[k])
        yield "arrival_s", (dev[-1] + 0.02,)


@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_clock_is_the_reference_stamp_for_stamp(seed):
    """bridge/daemon/clock.py (compiled) against the rules in plain Python (clock_reference.py), the same
    operations in the same order: every stamp, prediction, rate and offset equal, bit for bit."""
    from clock_reference import ReferenceSampleClock

    fast, ref = SampleClock(), ReferenceSampleClock()
    n = 0
    for op, args in _operations(seed):
        got, want = getattr(fast, op)(*args), getattr(ref, op)(*args)
        if op == "arrival_s" and want is not None and want != want:
            want = None  # (a sample without a device time: no prediction, which the reference says as NaN)
        assert got == want or (got is None and want is None), (n, op, args, got, want)
        assert (fast.rate, fast.offset_s, fast.restarts) == (ref.rate, ref.offset_s, ref.restarts), (n, op, args)
        n += 1
    assert fast.restarts >= 2 and n > 500  # the restarts and jumps happened


def test_the_compiled_clock_keeps_at_most_its_capacity_of_vertices():
    """Points that are all vertices of the lower hull (a read delay that grows as a convex curve, faster than
    30 s of window drops them): at HULL_CAPACITY the oldest drops out, the stamps stay increasing and never in
    the future, and the reference agrees until the capacity is reached."""
    from bridge.daemon import clock as clock_mod
    from clock_reference import ReferenceSampleClock

    fast, ref = SampleClock(), ReferenceSampleClock()
    cap = clock_mod.HULL_CAPACITY
    t = np.arange(cap + 500) * 1e-3
    read = 1.0 + t + 1e-3 * (t / t[-1]) ** 2
    last = -1.0
    for k in range(t.size):
        fast.observe(t[k], read[k])
        ref.observe(t[k], read[k])
        stamp = fast.stamp(t[k], read[k])
        want = ref.stamp(t[k], read[k])
        if k < cap:
            assert stamp == want, k
        assert last < stamp <= read[k]
        last = stamp
    assert fast.state[clock_mod.HULL_N] == cap and len(ref._hull) > cap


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


class _Odometry:
    """A ``Links`` stand-in: packs each ODOMETRY telemetry sends and decodes it with pymavlink."""

    def __init__(self, d):
        self.mav, self.parser, self.got = d.MAVLink(None, srcSystem=1, srcComponent=200), d.MAVLink(None), []

    def send_frames(self, items):
        for packer, values, _source in items:
            for frame in split_frames(packer.frame(self.mav, values)):  # (the monitoring pair: two frames)
                msg = self.parser.decode(bytearray(frame))
                if msg.get_type() == "ODOMETRY":
                    self.got.append((msg.time_usec, msg.reset_counter))


def test_odometry_reset_counter_marks_every_change_of_its_time_base():
    """ODOMETRY's time_usec moves from the boot clock to the autopilot's when TIMESYNC converges (back by 60 s
    here: the autopilot booted after the bridge), back to the boot clock while it re-synchronises after the
    autopilot's clock jumped (a reboot) and when the autopilot falls silent: each such step comes with a new
    reset_counter, and the counter changes nowhere else."""
    from bridge.daemon.telemetry import Telemetry

    d = mavlink_defs.load()
    boot = [100_000_000_000]  # the bridge's boot clock, ns
    ts = TimeSync(d, lambda: boot[0])
    links = _Odometry(d)
    tel = Telemetry(d, links, system_id=1, component_id=200, monitor_system_id=101, standalone=False,
                    attitude_rate_hz=0.0, odometry_rate_hz=50.0, odometry="on",
                    mavlink_us=lambda stamp_s: ts.to_mavlink_ns(int(stamp_s * 1e9)) // 1000,
                    time_base_epoch=lambda: ts.time_base_epoch)
    att = type("Att", (), {"quat_wxyz": np.array([1.0, 0, 0, 0]), "rates_rad_s": np.zeros(3),
                           "euler_rpy_rad": np.zeros(3)})()
    autopilot_minus_boot_ns = [-60_000_000_000]
    mav = d.MAVLink(None, srcSystem=1, srcComponent=1)

    def step(answers: int = 0, silent: bool = False):
        for _ in range(answers):  # a request and the autopilot's answer 0.4 ms later
            ts1 = boot[0]
            ts.request(1, 1)
            boot[0] += 200_000
            tc1 = boot[0] + autopilot_minus_boot_ns[0]
            boot[0] += 200_000
            ts.handle(mav.decode(bytearray(d.MAVLink_timesync_message(tc1, ts1, 1, 200).pack(mav))), 1, 200)
        if silent:
            ts.reset()
        boot[0] += 20_000_000
        tel.on_estimate(boot[0] / 1e9, 0.02, att, dict, True)

    for _ in range(5):
        step()
    step(answers=5)  # converged: on the autopilot's clock
    for _ in range(5):
        step()
    autopilot_minus_boot_ns[0] += 3_000_000_000  # the autopilot rebooted: its clock jumps
    step(answers=5)  # five far answers in a row: synchronising again, on the boot clock meanwhile
    step(answers=5)  # converged again
    step()
    step(silent=True)  # the autopilot fell silent
    step()
    stamps = np.array([t for t, _ in links.got], dtype=np.int64)
    resets = np.array([r for _, r in links.got])
    jumps = np.abs(np.diff(stamps) - 20_000) > 1_000_000  # a step of the clock, not of the 20 ms (+ requests)
    assert jumps.sum() == 4 and np.diff(stamps)[np.flatnonzero(jumps)[0]] < -59e6  # backwards, by 60 s
    np.testing.assert_array_equal(np.diff(resets) != 0, jumps)
    assert list(np.diff(resets)[jumps]) == [1, 1, 1, 1] and ts.time_base_epoch == 4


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
