"""What arrived against what should have: alignment, the figures of the table, and the verdict.

Inputs are plain arrays: the recording (its time axis, mounting and reference), the emulator's **write log**
(for every frame written to the pseudo-terminal, the recording sample it carried and the monotonic time its
last byte was written), and what the receiver got (ATTITUDE_QUATERNION rows stamped with their monotonic
receipt time and the daemon's ``time_boot_ms``).

Alignment (the daemon's ``time_boot_ms`` ↔ the recording's time)
    The daemon stamps each message with ``time_boot_ms``. Two clocks are possible and the data says which:
    the **sample clock** (the device's SampleTimeFine carried through, so ``time_boot_ms`` advances with the
    recording whatever ``--speed`` is) or the **daemon clock** (its own monotonic time since start, advancing
    with the wall clock). The slope of ``time_boot_ms`` against the recording time of the freshest sample
    written before each receipt tells them apart (1 for the sample clock, 1/speed for the daemon clock).
    The offset is then fixed by causality: a message cannot reflect a sample written after it was received.
    - sample clock: ``t_rec = time_boot_ms/1000 − a`` with ``a = max_i(time_boot_ms_i/1000 − r_i)``, ``r_i``
      the recording time of the freshest sample written before receipt ``i``. This is the freshest alignment
      that no message contradicts; it equals the true one as soon as one message arrived before the next
      sample was written (latency under one sample interval), and otherwise errs by whole samples towards
      fresher, i.e. it can only *under*-state latency.
    - daemon clock: the daemon's send time on our clock is ``time_boot_ms/1000 + c`` with
      ``c = min_i(t_recv_i − time_boot_ms_i/1000)`` (no message arrives before it was sent); a message
      reflects the freshest sample written before its send time.
    The daemon-clock stamp is the time the daemon *read* the bytes, and it reads what has accumulated: on a
    busy machine, or at start-up, several samples share one stamp. Messages go out in sample order, so a
    message reflects one of the samples written after the previous message's sample and before its stamp;
    its body rates settle which: ATTITUDE_QUATERNION carries ``ω − b̂`` of its own sample, so the candidates
    whose body-frame gyro, less the local median bias, is nearest to the message's rates (within
    ``RATE_MATCH_RAD_S``) are kept, and of those the one nearest to where the clock puts it: the freshest
    sample for the last message of a read, ``1/rate`` earlier for each later message of the same read (they
    share the stamp). In fast motion the rates decide alone; at rest the clock does, and the attitude does
    not depend on the pick there.
    Each message is thereby tied to one sample of the recording.
    At ``--speed 1`` none of this is used: the daemon stamps each message with its own sample's device time
    mapped onto its clock (issue 11, item 2), and ``align_by_stamp`` ties messages to samples by time stamp
    alone (no rates, no read order), per run of messages on one clock (``clock_segments``: ODOMETRY's
    ``time_usec`` moves to the autopilot's clock once TIMESYNC converges). Faster than real time the
    daemon's stamps of a burst collapse to its read time (its clock follows a device clock at most 100 ppm
    off the host's, and the emulated one runs ``speed`` times faster), so the heuristics above stay for now.

Latency
    Over the messages whose sample the rates identified alone (when at least 20 are; otherwise all). From the moment the emulator finished writing a sample's frame to the pseudo-terminal to the moment the
    receiver's ``recvfrom`` returned the datagram of the ATTITUDE_QUATERNION computed from that sample
    (both on CLOCK_MONOTONIC). Percentiles p50 and p99 in ms over the compared messages.

Attitude error
    The reference is the recording's sensor orientation; the body's is ``q_ref ⊗ q_body_from_sensor⁻¹``.
    With ``e = q_est ⊗ q_ref⁻¹`` (BROAD's convention, in NED): heading error ``2·atan(|e_z/e_w|)`` and
    inclination (roll/pitch) error ``2·acos(√(e_w² + e_z²))``, in degrees, RMSE and max over the messages
    that have a reference, after ``warmup_s`` of recording time, and on the recording's ``movement`` samples
    where it flags them. A constant heading offset (the reference's north is not the magnetometer's: optical
    frames, EKF declination) is removed first, as the circular mean of the signed heading error, and
    reported; a constant cannot hide a sign error or a mix-up, which vary with the motion.

Lost samples
    Samples of the compared window (from the first attitude received to the end of the recording) whose attitude (or a later one) did not reach the receiver within
    ``2.5`` output intervals of recording time: a dropped datagram costs nothing, a stall costs every sample
    it swallows, and a stream that ends early costs the rest.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from estimators import rotations as rot
from estimators.metrics import broad_errors_rad
from sitl.emulator import WriteLog  # the one write log: the emulator's (sample index, write time per frame)


@dataclass(frozen=True)
class Thresholds:
    """The pass/fail bounds. A working chain is far inside them; each breakage the tests inject is far out."""

    tilt_rmse_deg: float = 3.0
    """Roll/pitch (inclination) RMSE, degrees."""
    tilt_max_deg: float = 10.0
    """Roll/pitch (inclination) largest error, degrees."""
    heading_rmse_deg: float = 10.0
    """Heading RMSE after the constant offset is removed, degrees."""
    heading_max_deg: float = 30.0
    """Heading largest error after the constant offset is removed, degrees."""
    rate_tolerance: float = 0.10
    """Allowed relative deviation of ATTITUDE_QUATERNION's rate from the requested rate."""
    lost_fraction: float = 0.01
    """Allowed fraction of lost samples."""
    max_gap_s: float = 0.5
    """Longest wall-clock silence between two ATTITUDE_QUATERNION messages, s."""
    latency_p99_ms: float = 100.0
    """Latency p99, ms: an attitude older than this is of no use to an autopilot. Loose on purpose (CI shares
    two cores among many processes); the daemon's own benchmark holds the tight 3 ms target."""
    min_compared: int = 20
    """Fewer messages with a reference than this cannot pass."""


@dataclass
class Comparison:
    messages: dict
    rate_hz: float
    latency_ms: dict
    attitude_error_deg: dict
    lost_samples: int
    passed: bool
    failures: list = field(default_factory=list)
    details: dict = field(default_factory=dict)
    series: dict = field(default_factory=dict)  # arrays for the plots (not in the JSON)

    def to_json(self) -> dict:
        out = asdict(self)
        out.pop("series")
        return _plain(out)


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def body_reference(ref_quat_sensor, q_body_from_sensor) -> np.ndarray:
    """NED-from-body reference from the NED-from-sensor one: ``q_ref ⊗ q_body_from_sensor⁻¹``."""
    return rot.quat_mul(ref_quat_sensor, rot.quat_conj(q_body_from_sensor))


def attitude_errors(q_est, q_ref) -> tuple[np.ndarray, np.ndarray, float]:
    """(inclination error, heading error, heading offset removed), all degrees; see the module docstring."""
    e = rot.quat_mul(rot.quat_normalize(q_est), rot.quat_conj(rot.quat_normalize(q_ref)))
    signed_heading = 2.0 * np.arctan2(e[:, 3], e[:, 0])
    offset = float(np.arctan2(np.mean(np.sin(signed_heading)), np.mean(np.cos(signed_heading))))
    # q' = Rz(−offset) ⊗ q removes a constant heading offset of the estimate's earth frame
    q_aligned = rot.quat_mul(rot.quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), -offset), q_est)
    _, heading, inclination = broad_errors_rad(q_aligned, q_ref)
    return np.degrees(inclination), np.degrees(heading), math.degrees(offset)


BIAS_NEIGHBOURS = 25
RATE_MATCH_RAD_S = 0.01  # rates closer than this do not tell two samples apart (noise, bias error)


def align(t_rec_s, log: WriteLog, t_recv_s, time_boot_ms, speed: float, rates_msg=None,
          gyr_body=None, rate_hz: float = 50.0) -> tuple[np.ndarray, str, float, np.ndarray]:
    """The recording sample index each message reflects, the clock found, the offset (s), and which
    messages' samples the rates identified alone (no other candidate fitted)."""
    order = np.argsort(log.t_write_s, kind="stable")
    t_write = log.t_write_s[order]
    idx_written = log.sample_index[order]
    tbm = np.asarray(time_boot_ms, dtype=float) / 1000.0
    t_recv = np.asarray(t_recv_s, dtype=float)
    j = np.searchsorted(t_write, t_recv, side="right") - 1
    ok = j >= 0
    if ok.sum() < 2:
        return np.full(t_recv.shape, -1, dtype=np.int64), "none", math.nan, np.zeros(t_recv.shape, dtype=bool)
    freshest = np.full(t_recv.shape, math.nan)
    freshest[ok] = t_rec_s[idx_written[j[ok]]]
    slope = np.polyfit(freshest[ok], tbm[ok], 1)[0] if np.ptp(freshest[ok]) > 0 else 1.0
    sample_clock = abs(slope - 1.0) <= abs(slope - 1.0 / speed) or abs(speed - 1.0) < 1e-9
    out = np.full(t_recv.shape, -1, dtype=np.int64)
    if sample_clock and abs(speed - 1.0) > 1e-9:
        a = float(np.max(tbm[ok] - freshest[ok]))
        # the recording sample nearest to time_boot_ms − a (the daemon's ms rounding is below half a sample)
        target = tbm - a
        k = np.clip(np.searchsorted(t_rec_s, target), 1, len(t_rec_s) - 1)
        k = np.where(np.abs(t_rec_s[k - 1] - target) <= np.abs(t_rec_s[k] - target), k - 1, k)
        out[ok] = k[ok]
        return out, "sample-clock", a, np.ones(t_recv.shape, dtype=bool)
    # daemon clock (at speed 1 the two are indistinguishable; the daemon-clock treatment is right for both)
    c = float(np.min(t_recv - tbm))
    stamp = tbm + c + 1e-3  # the millisecond stamp is truncated
    js = np.searchsorted(t_write, stamp, side="right") - 1
    good = js >= 0
    out[good] = idx_written[js[good]]
    if rates_msg is None or gyr_body is None or good.sum() <= 10:
        return out, "daemon-clock", c, np.zeros(t_recv.shape, dtype=bool)
    rates_msg = np.asarray(rates_msg, dtype=float)
    # the estimator's bias b̂ moves slowly: take it locally, as the median over the neighbouring messages
    diff = np.full(rates_msg.shape, np.nan)
    diff[good] = gyr_body[out[good]] - rates_msg[good]
    # the written samples in recording order (a sample the emulator wrote twice counts once)
    written_sorted = np.unique(idx_written)
    # messages of one read share their stamp; count, for each, the messages after it from the same read
    later_in_read = np.zeros(t_recv.shape)
    for i in range(len(tbm) - 2, -1, -1):
        if tbm[i] == tbm[i + 1]:
            later_in_read[i] = later_in_read[i + 1] + 1
    certain = np.zeros(t_recv.shape, dtype=bool)
    prev = -1
    for i in np.flatnonzero(good):
        newest = out[i]
        lo = np.searchsorted(written_sorted, prev, side="right")
        hi = np.searchsorted(written_sorted, newest, side="right")
        cand = written_sorted[lo:hi]
        if cand.size == 0:
            continue  # out of order; keep the clock's pick
        if cand.size > 1:
            near = diff[max(0, i - BIAS_NEIGHBOURS):i + BIAS_NEIGHBOURS + 1]
            bias = np.nanmedian(near, axis=0) if np.isfinite(near).any() else np.zeros(3)
            resid = np.linalg.norm(gyr_body[cand] - bias - rates_msg[i], axis=1)
            fits = cand[resid <= np.nanmin(resid) + RATE_MATCH_RAD_S] if np.isfinite(resid).any() else cand
            # among the samples that fit, the one nearest to where the clock puts it: the freshest sample for
            # the last message of a read, 1/rate earlier for each later message of the same read
            expected = t_rec_s[newest] - later_in_read[i] / rate_hz
            out[i] = fits[int(np.argmin(np.abs(t_rec_s[fits] - expected)))]
            certain[i] = fits.size == 1
        else:
            out[i] = cand[0]
            certain[i] = True
        prev = out[i]
    return out, "daemon-clock", c, certain


CLOCK_JUMP_S = 1.0  # a stamp step this much beyond the receipt step (and the speed's): another clock


def clock_segments(t_recv_s, stamp_s, speed: float = 1.0) -> list[np.ndarray]:
    """The messages in runs stamped on one clock: a daemon's ODOMETRY ``time_usec`` moves from its boot clock
    to the autopilot's once TIMESYNC has converged, a step of the two clocks' offset. A run ends where a stamp
    steps by more than ``CLOCK_JUMP_S`` plus ``speed`` times the receipt step away from the receipt step (a
    stall or a gap at ``speed`` moves both together)."""
    t_recv = np.asarray(t_recv_s, dtype=float)
    stamp = np.asarray(stamp_s, dtype=float)
    if t_recv.size < 2:
        return [np.arange(t_recv.size)]
    d_recv, d_stamp = np.diff(t_recv), np.diff(stamp)
    jump = np.abs(d_stamp - d_recv) > CLOCK_JUMP_S + max(speed, 1.0) * np.abs(d_recv)
    cuts = np.flatnonzero(jump) + 1
    return np.split(np.arange(t_recv.size), cuts)


def align_by_stamp(t_rec_s, log: WriteLog, t_recv_s, stamp_s, speed: float = 1.0
                   ) -> tuple[np.ndarray, float, float]:
    """The recording sample each message reflects, from its time stamp alone; and the mapping (slope, offset)
    of the longest run on one clock (``clock_segments``: each run is mapped on its own).

    The daemon stamps each message with its sample's device time mapped onto its boot clock, one stamp per
    sample. The emulated MTi's device time is the recording's time, so ``stamp = offset + slope · t_rec`` for
    the message's own sample: the slope is 1 when the mapping carries the device clock's spacing, and is fitted
    here (least squares against the freshest sample written before each receipt, refitted on the messages at
    the causal envelope, i.e. received before the next sample was written), so that a mapping that follows
    the host clock (slope 1/speed) or drifts slowly is followed too. The offset is fixed by causality:
    a message cannot reflect a sample written after it was received, so ``offset = max_i(stamp_i − slope·r_i)``
    with ``r_i`` the recording time of the freshest sample written before receipt ``i``: the freshest alignment
    no message contradicts (exact once one message arrived before the next sample was written; otherwise
    fresher by whole samples, which can only under-state latency). Each message then goes to the sample
    nearest to ``(stamp − offset) / slope``.
    """
    stamp = np.asarray(stamp_s, dtype=float)
    t_recv = np.asarray(t_recv_s, dtype=float)
    out = np.full(t_recv.shape, -1, dtype=np.int64)
    best = (-1, math.nan, math.nan)
    for seg in clock_segments(t_recv, stamp, speed):
        out[seg], slope, offset = _align_one_clock(t_rec_s, log, t_recv[seg], stamp[seg])
        if seg.size > best[0]:
            best = (seg.size, slope, offset)
    return out, best[1], best[2]


def _align_one_clock(t_rec_s, log: WriteLog, t_recv, stamp) -> tuple[np.ndarray, float, float]:
    order = np.argsort(log.t_write_s, kind="stable")
    t_write = log.t_write_s[order]
    idx_written = log.sample_index[order]
    out = np.full(t_recv.shape, -1, dtype=np.int64)
    j = np.searchsorted(t_write, t_recv, side="right") - 1
    ok = j >= 0
    if ok.sum() < 2:
        return out, math.nan, math.nan
    freshest = t_rec_s[idx_written[j[ok]]]
    s_ok = stamp[ok]
    slope = float(np.polyfit(freshest, s_ok, 1)[0]) if np.ptp(freshest) > 0 else 1.0
    # refit on the tight messages (received before the next sample was written: residual at the envelope),
    # which late (burst-read) messages would otherwise bias
    tight_s = 0.5 * float(np.median(np.diff(t_rec_s))) if len(t_rec_s) > 1 else 0.0
    for _ in range(3):
        resid = s_ok - slope * freshest
        tight = resid >= resid.max() - tight_s * abs(slope)
        if tight.sum() < 2 or np.ptp(freshest[tight]) <= 0:
            break
        slope = float(np.polyfit(freshest[tight], s_ok[tight], 1)[0])
    offset = float(np.max(s_ok - slope * freshest))
    target = (stamp - offset) / slope
    k = np.clip(np.searchsorted(t_rec_s, target), 1, len(t_rec_s) - 1)
    k = np.where(np.abs(t_rec_s[k - 1] - target) <= np.abs(t_rec_s[k] - target), k - 1, k)
    out[ok] = k[ok]
    return out, slope, offset


def compare(recording, log: WriteLog, received, *, rate_hz: float, speed: float = 1.0,
            warmup_s: float = 2.0, thresholds: Thresholds | None = None,
            expect_heartbeat: bool = True, stream_start_s: float | None = None,
            stream: str = "attitude_quaternion") -> Comparison:
    """The table's figures and the verdict for one run (see the module docstring for every definition).

    ``stream_start_s`` (monotonic): when the daemon took the stream (its GoToMeasurement); samples the device
    sent before, while the driver was still configuring it, are not counted as lost. ``stream``: the messages
    compared, ``"attitude_quaternion"`` (stamped by ``time_boot_ms``) or ``"odometry"`` (ODOMETRY, stamped by
    ``time_usec``: what an autopilot, and the closed loop's vehicle, consume).
    """
    th = thresholds or Thresholds()
    log = WriteLog(np.asarray(log.sample_index, dtype=np.int64).reshape(-1),
                   np.asarray(log.t_write_s, dtype=float).reshape(-1))
    if log.sample_index.shape != log.t_write_s.shape:
        raise ValueError("write log: sample_index and t_write_s must have the same length")
    failures: list[str] = []
    t_rec = np.asarray(recording.t_s, dtype=float)
    if stream == "odometry":
        od = received.odometry_array()
        # the same row layout as ATTITUDE_QUATERNION's: t_recv, stamp in ms, q, rates
        quat_rows = np.column_stack([od[:, 0], od[:, 1] / 1000.0, od[:, 2:9]]) if od.size else od.reshape(0, 9)
    elif stream == "attitude_quaternion":
        quat_rows = received.quat_array()
    else:
        raise ValueError(f"compare: unknown stream {stream!r}; use 'attitude_quaternion' or 'odometry'")
    kind_compared = "ODOMETRY" if stream == "odometry" else "ATTITUDE_QUATERNION"
    counts = dict(sorted(received.counts.items()))
    n_q = quat_rows.shape[0]
    details: dict = {"statustext": [text for _, _, text in received.statustexts],
                     "lost_datagrams": received.lost_datagrams, "samples_written": int(log.sample_index.size)}

    if n_q == 0 or log.sample_index.size == 0:
        failures.append(f"no {kind_compared} received" if n_q == 0 else "the emulator wrote no sample")
        return Comparison(counts, 0.0, {"p50": None, "p99": None},
                          {"rmse": {"roll_pitch": None, "heading": None}, "max": {"roll_pitch": None, "heading": None}},
                          int(len(t_rec)), False, failures, details)

    t_recv, tbm = quat_rows[:, 0], quat_rows[:, 1]
    q_est = quat_rows[:, 2:6]
    gyr_body = None
    if getattr(recording, "gyr_rad_s", None) is not None:
        gyr_body = rot.sensor_to_body(recording.gyr_rad_s, recording.q_body_from_sensor)
    if abs(speed - 1.0) < 1e-9:
        # at real time the daemon's per-sample stamps carry the device clock's spacing: matched by stamp alone
        sample, slope, offset = align_by_stamp(t_rec, log, t_recv, tbm / 1000.0, speed)
        certain = np.ones(t_recv.shape, dtype=bool)
        details["alignment"] = {"by": "time stamp", "clocks": len(clock_segments(t_recv, tbm / 1000.0, speed)),
                                "slope": slope, "offset_s": offset}
    else:
        # faster than real time the daemon's clock (its offset may rise 100 ppm only) collapses a burst's stamps
        # to the read time: the clock and rate matching above
        sample, clock, offset, certain = align(t_rec, log, t_recv, tbm, speed, quat_rows[:, 6:9], gyr_body, rate_hz)
        details["alignment"] = {"clock": clock, "offset_s": offset}
    mapped = sample >= 0

    # rate, in the recording's time so that it compares with --rate at any --speed
    # (the daemon decimates on the samples' own time, so this is the figure --rate sets at any --speed)
    span_s = float(np.ptp(t_rec[sample[mapped]])) if mapped.sum() > 1 else 0.0
    rate = (int(mapped.sum()) - 1) / span_s if span_s > 0 else 0.0
    if not (abs(rate / rate_hz - 1.0) <= th.rate_tolerance):
        failures.append(f"{kind_compared} rate {rate:.1f} Hz is not within {th.rate_tolerance:.0%} of {rate_hz:g} Hz")
    for kind in ("ATTITUDE", "ATTITUDE_QUATERNION"):
        if counts.get(kind, 0) < 0.5 * n_q:
            failures.append(f"{kind}: only {counts.get(kind, 0)} received")
    wall_s = np.ptp(t_recv)
    if expect_heartbeat and wall_s >= 2.5 and counts.get("HEARTBEAT", 0) < wall_s / 1.5:
        failures.append(f"HEARTBEAT: {counts.get('HEARTBEAT', 0)} in {wall_s:.1f} s, expected 1 Hz")

    gaps = np.diff(np.sort(t_recv))
    max_gap = float(gaps.max()) if gaps.size else math.inf
    details["max_gap_s"] = max_gap
    if max_gap > th.max_gap_s:
        failures.append(f"the attitude stream stalled: {max_gap:.2f} s without {kind_compared}")

    # latency
    t_write_of = np.full(log.sample_index.max() + 1, math.nan)
    t_write_of[log.sample_index] = log.t_write_s  # a sample written twice keeps its last write
    lat_ms = np.full(n_q, math.nan)
    lat_ms[mapped] = (t_recv[mapped] - t_write_of[sample[mapped]]) * 1000.0
    fin = np.isfinite(lat_ms)
    # latency from the messages whose sample the rates identified alone, when there are enough of them
    if (certain & fin).sum() >= 20:
        fin &= certain
    details["latency_messages"] = int(fin.sum())
    latency = {"p50": float(np.percentile(lat_ms[fin], 50)) if fin.any() else None,
               "p99": float(np.percentile(lat_ms[fin], 99)) if fin.any() else None}
    if latency["p99"] is None or latency["p99"] > th.latency_p99_ms:
        failures.append(f"latency p99 {latency['p99']} ms exceeds {th.latency_p99_ms:g} ms")

    # lost samples over the window the emulator was asked to play
    written = log.sample_index if stream_start_s is None else log.sample_index[log.t_write_s >= stream_start_s]
    first = int(written.min()) if written.size else int(log.sample_index.min())
    if mapped.any():  # counted from the first attitude on: the start-up is the daemon's, not a loss
        details["startup_samples"] = max(0, int(sample[mapped].min()) - first)
        first = max(first, int(sample[mapped].min()))
    window = np.arange(first, len(t_rec))
    msg_times = np.sort(t_rec[sample[mapped]])
    allowance = 2.5 / rate_hz
    nxt = np.searchsorted(msg_times, t_rec[window] - 1e-9)
    wait = np.where(nxt < msg_times.size, msg_times[np.minimum(nxt, msg_times.size - 1)] - t_rec[window], math.inf)
    lost = int(np.sum(wait > allowance))
    # the tail: the last sample's attitude is always "in flight"; do not count the final allowance
    lost -= int(np.sum((wait > allowance) & (t_rec[window] > t_rec[-1] - allowance)))
    details["window_samples"] = int(window.size)
    if lost > th.lost_fraction * window.size:
        failures.append(f"{lost} of {window.size} samples lost (more than {th.lost_fraction:.0%})")

    # attitude error
    err = {"rmse": {"roll_pitch": None, "heading": None}, "max": {"roll_pitch": None, "heading": None}}
    series: dict = {"t_rec_s": t_rec, "msg_t_s": np.full(n_q, math.nan), "q_est": q_est}
    if recording.ref_quat_wxyz is None:
        failures.append("the recording has no reference attitude: nothing to compare with")
    else:
        use = mapped.copy()
        s_idx = np.where(mapped, sample, 0)
        ref_body = body_reference(recording.ref_quat_wxyz[s_idx], recording.q_body_from_sensor)
        use &= np.all(np.isfinite(ref_body), axis=1)
        use &= t_rec[s_idx] >= warmup_s
        if recording.movement is not None:
            use &= recording.movement[s_idx]
        series.update(msg_t_s=np.where(mapped, t_rec[s_idx], math.nan), ref_body=ref_body, use=use)
        details["compared_messages"] = int(use.sum())
        if use.sum() < th.min_compared:
            failures.append(f"only {int(use.sum())} messages have a reference to compare with (need {th.min_compared})")
        else:
            incl, head, head_offset = attitude_errors(q_est[use], ref_body[use])
            details["heading_offset_deg"] = head_offset
            err = {"rmse": {"roll_pitch": float(np.sqrt(np.mean(incl**2))), "heading": float(np.sqrt(np.mean(head**2)))},
                   "max": {"roll_pitch": float(incl.max()), "heading": float(head.max())}}
            series.update(incl_err_deg=incl, head_err_deg=head, heading_offset_deg=head_offset)
            for what, value, bound in (
                ("roll/pitch RMSE", err["rmse"]["roll_pitch"], th.tilt_rmse_deg),
                ("roll/pitch max", err["max"]["roll_pitch"], th.tilt_max_deg),
                ("heading RMSE", err["rmse"]["heading"], th.heading_rmse_deg),
                ("heading max", err["max"]["heading"], th.heading_max_deg),
            ):
                if value > bound:
                    failures.append(f"{what} {value:.2f}° exceeds {bound:g}°")

    details["thresholds"] = asdict(th)
    details["warmup_s"] = warmup_s
    return Comparison(counts, float(rate), latency, err, lost, not failures, failures, details, series)
