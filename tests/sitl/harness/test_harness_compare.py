"""The comparison on synthetic streams: the alignment finds the sample each message reflects, and each kind of
breakage moves the figure that should catch it past its threshold."""
from types import SimpleNamespace

import numpy as np
import pytest

from estimators import rotations as rot
from sitl.emulator import WriteLog
from sitl.harness.compare import compare
from sitl.harness.receiver import Received

RATE_SENSOR, RATE_OUT = 200.0, 50.0


def _recording(duration_s=10.0):
    t = np.arange(0.0, duration_s, 1.0 / RATE_SENSOR)
    rpy = np.stack([0.5 * np.sin(1.3 * t), 0.3 * np.sin(0.7 * t + 1), 0.8 * np.sin(0.4 * t)], axis=1)
    q_body = rot.euler_to_quat(rpy)
    ref_sensor = rot.quat_mul(q_body, rot.MOUNTING_Z_UP)  # NED from sensor = NED from body ⊗ body from sensor
    return SimpleNamespace(t_s=t, ref_quat_wxyz=ref_sensor, q_body_from_sensor=rot.MOUNTING_Z_UP,
                           movement=None, name="synthetic"), q_body


def _chain(rec, q_body, speed=2.0, latency_s=0.0012, stall=None, corrupt=None):
    """What the real chain would produce: writes on a clock, the daemon stamping arrival, decimating."""
    t_write = 100.0 + rec.t_s / speed
    if stall is not None:  # the emulator stops writing at stall[0] (recording time) for stall[1] s of wall time
        t_write = t_write + np.where(rec.t_s >= stall[0], stall[1], 0.0)
    log = WriteLog(np.arange(rec.t_s.size), t_write)
    received = Received()
    step = int(RATE_SENSOR / RATE_OUT)
    boot = 99.0
    for k in range(0, rec.t_s.size, step):
        q = q_body[k] if corrupt is None else corrupt(q_body[k])
        t_arrive = t_write[k] + 0.0002
        received.att_quat.append((t_write[k] + latency_s, int((t_arrive - boot) * 1000), *q, 0, 0, 0))
        received.counts["ATTITUDE_QUATERNION"] += 1
        received.counts["ATTITUDE"] += 1
    received.counts["HEARTBEAT"] = int(rec.t_s[-1] / speed) + 1
    return log, received


def test_a_faithful_stream_passes_and_its_latency_is_measured():
    rec, q = _recording()
    log, received = _chain(rec, q)
    cmp = compare(rec, log, received, rate_hz=RATE_OUT, speed=2.0)
    assert cmp.passed, cmp.failures
    assert cmp.details["alignment"]["by"] == "time stamp"
    assert cmp.details["alignment"]["slope"] == pytest.approx(0.5, rel=1e-3)  # host-clock stamps at speed 2
    assert cmp.latency_ms["p50"] == pytest.approx(1.2, abs=0.05)
    assert cmp.attitude_error_deg["rmse"]["roll_pitch"] < 1e-3
    assert cmp.lost_samples == 0 and cmp.rate_hz == pytest.approx(RATE_OUT, rel=0.01)


def test_a_roll_sign_error_fails_on_roll_pitch():
    rec, q = _recording()
    flip = lambda qq: rot.euler_to_quat(rot.quat_to_euler(qq) * np.array([-1, 1, 1]))
    log, received = _chain(rec, q, corrupt=flip)
    cmp = compare(rec, log, received, rate_hz=RATE_OUT, speed=2.0)
    assert not cmp.passed and any("roll/pitch" in f for f in cmp.failures)


def test_a_frame_mix_up_fails():
    rec, q = _recording()
    log, received = _chain(rec, q, corrupt=lambda qq: rot.quat_mul(qq, rot.MOUNTING_Z_UP))
    cmp = compare(rec, log, received, rate_hz=RATE_OUT, speed=2.0)
    assert not cmp.passed and cmp.attitude_error_deg["max"]["roll_pitch"] > 90


def test_a_stall_fails_on_the_silence_and_the_latency():
    rec, q = _recording()
    log, received = _chain(rec, q, stall=(5.0, 1.5))
    cmp = compare(rec, log, received, rate_hz=RATE_OUT, speed=2.0)
    assert not cmp.passed and any("stalled" in f for f in cmp.failures)


def test_a_stream_that_stops_early_loses_the_rest_of_the_samples():
    rec, q = _recording()
    log, received = _chain(rec, q)
    received.att_quat = received.att_quat[: len(received.att_quat) // 2]
    cmp = compare(rec, log, received, rate_hz=RATE_OUT, speed=2.0)
    assert not cmp.passed and cmp.lost_samples > 0.45 * rec.t_s.size


def _bursty_stamped_chain(rec, speed=2.0, burst=12, slope=1.0, boot_offset_s=-42.0, stamp_unit_s=1e-3):
    """Writes on the wall clock at ``speed``; the daemon reads each sample as it comes, except in every other
    second, where it reads ``burst`` samples at once (all their messages received at the same moment); it
    stamps each message with its own sample's device time mapped onto its boot clock."""
    t_write = 100.0 + rec.t_s / speed
    log = WriteLog(np.arange(rec.t_s.size), t_write)
    step = int(RATE_SENSOR / RATE_OUT)
    sent = np.arange(0, rec.t_s.size, step)
    busy = (rec.t_s[sent] % 2.0) >= 1.0
    burst_end = np.minimum((sent // burst + 1) * burst - 1, rec.t_s.size - 1)
    # 1 ms after the write: within one write interval (1.25 ms at --speed 4), which fixes the offset exactly
    t_recv = np.where(busy, t_write[burst_end], t_write[sent]) + 0.001
    stamp = np.floor((boot_offset_s + slope * rec.t_s[sent]) / stamp_unit_s) * stamp_unit_s
    return log, sent, t_recv, stamp


@pytest.mark.parametrize("slope", [1.0, 0.5, 0.25, 1.0 + 2e-4])
def test_stamps_alone_find_each_messages_sample_even_in_bursts(slope):
    """Slope 0.25: a daemon whose stamps follow its host's clock at --speed 4, where 1 ms of time_boot_ms
    is 4 ms of recording (the samples are 5 ms apart): the truncated stamps still find their samples."""
    from sitl.harness.compare import align_by_stamp

    rec, _ = _recording()
    log, sent, t_recv, stamp = _bursty_stamped_chain(rec, speed=1.0 / slope if slope < 1 else 2.0, slope=slope)
    assert np.unique(t_recv).size < 0.8 * t_recv.size  # bursts share receipt times: the clock cannot tell
    aligned = align_by_stamp(rec.t_s, log, t_recv, stamp, stamp_unit_s=1e-3)
    np.testing.assert_array_equal(aligned.sample, sent)
    assert aligned.slope == pytest.approx(slope, rel=1e-3)
    # within a stamp unit of the sample (half of it from the truncation, the rest the fitted slope's error)
    assert np.nanmax(aligned.distance_ms) < 1.0 / slope


def test_a_gyro_sign_error_loses_no_sample():
    """The match uses the stamps alone: rates of the wrong sign (and stamps read in bursts at --speed 4)
    change nothing in the alignment, so no sample is reported lost (the rate heuristics did)."""
    rec, q = _recording()
    log, sent, t_recv, stamp = _bursty_stamped_chain(rec, speed=4.0, slope=0.25)
    gyr = np.cos(np.arange(rec.t_s.size))[:, None] * np.array([[1.0, -0.5, 0.2]])
    received = Received()
    for k, t, s in zip(sent, t_recv, stamp):
        received.att_quat.append((t, round(s * 1000.0), *q[k], *(-gyr[k])))  # the gyro's sign flipped
    received.counts.update(ATTITUDE_QUATERNION=len(sent), ATTITUDE=len(sent), HEARTBEAT=int(rec.t_s[-1] / 4) + 1)
    rec.gyr_rad_s = gyr
    cmp = compare(rec, log, received, rate_hz=RATE_OUT, speed=4.0)
    assert cmp.lost_samples == 0 and cmp.attitude_error_deg["rmse"]["roll_pitch"] < 1e-3, cmp.failures


def test_stamps_in_microseconds_are_matched_the_same_way():
    from sitl.harness.compare import align_by_stamp

    rec, _ = _recording()
    log, sent, t_recv, stamp = _bursty_stamped_chain(rec, stamp_unit_s=1e-6, boot_offset_s=7.5)
    aligned = align_by_stamp(rec.t_s, log, t_recv, stamp, stamp_unit_s=1e-6)
    np.testing.assert_array_equal(aligned.sample, sent)


def test_the_odometry_stream_is_compared_on_its_own_stamps():
    # the same faithful stream as ODOMETRY rows, stamped in µs on an autopilot's clock 1000 s ahead
    rec, q = _recording()
    log, received = _chain(rec, q)
    for t_recv, tbm, w, x, y, z, p, qq, r in received.att_quat:
        received.odometry.append((t_recv, tbm * 1000 + 1_000_000_000, w, x, y, z, p, qq, r, 20, 12, 0))
    received.att_quat.clear()
    received.counts["ODOMETRY"] = len(received.odometry)
    cmp = compare(rec, log, received, rate_hz=RATE_OUT, speed=2.0, stream="odometry")
    assert cmp.passed, cmp.failures
    assert cmp.latency_ms["p50"] == pytest.approx(1.2, abs=0.05)
    assert cmp.lost_samples == 0 and cmp.rate_hz == pytest.approx(RATE_OUT, rel=0.01)
    empty = compare(rec, log, Received(), rate_hz=RATE_OUT, speed=2.0, stream="odometry")
    assert not empty.passed and "no ODOMETRY received" in empty.failures


def test_a_stream_that_moves_to_the_autopilots_clock_is_matched_on_both_clocks():
    # ODOMETRY's time_usec: the boot clock until TIMESYNC converges, then the autopilot's (3034 s ahead here)
    from sitl.harness.compare import align_by_stamp, clock_segments

    rec, _ = _recording()
    log, sent, t_recv, stamp = _bursty_stamped_chain(rec, stamp_unit_s=1e-6)
    stamp = np.where(np.arange(stamp.size) >= 40, stamp + 3034.0, stamp)
    assert [len(s) for s in clock_segments(t_recv, stamp, speed=2.0)] == [40, stamp.size - 40]
    aligned = align_by_stamp(rec.t_s, log, t_recv, stamp, speed=2.0, stamp_unit_s=1e-6)
    np.testing.assert_array_equal(aligned.sample, sent)
