"""What arrived against what should have: alignment, the figures of the table, and the verdict.

Inputs are plain arrays: the recording (its time axis, mounting and reference), the emulator's **write log**
(for every frame written to the pseudo-terminal, the recording sample it carried and the monotonic time its
last byte was written), and what the receiver got (ATTITUDE_QUATERNION rows stamped with their monotonic
receipt time and the daemon's ``time_boot_ms``).

Alignment (the daemon's stamps ↔ the recording's time), by time stamp alone
    The daemon stamps each message with its own sample's device time mapped onto its clock
    (``bridge.daemon.clock``: offset and rate of the device clock estimated, so at ``--speed s`` a stamp
    advances ``1/s`` of the recording's time), one stamp per sample, samples read in one burst each their
    own. The emulated MTi's device time is the recording's, so ``stamp = offset + slope · t_rec`` for the
    message's own sample. ``align_by_stamp`` splits the messages into runs on one clock
    (``clock_segments``: ODOMETRY's ``time_usec`` moves to the autopilot's clock once TIMESYNC converges),
    and for each run fits the slope and fixes the offset by causality (a message cannot reflect a sample
    written after it was received: the freshest alignment no message contradicts), both from the messages
    after the start-up (below). The slope is the run's; the offset is found for each message over the
    messages received within ``LOCAL_S`` (2 s) of it, so that a device clock that wanders against the host's
    (the closed loop's simulation falling behind the wall clock on a busy machine, which the daemon's clock
    follows) or a reconnect's backlog moves the match only there. Each message is then tied to the sample
    nearest to ``(stamp − offset)/slope`` (but never to one written after the message was received), and
    ``local_offset_ms`` reports how far the local offsets wandered. Nothing else is used (no
    body rates, no receipt order): a gyro sign error changes the rates, never the match.
    ``details["alignment"]`` reports the slope, the offset, the number of clocks, the sample interval, the
    stamp's resolution in recording time (``stamp_unit_ms``: 1 ms of ``time_boot_ms`` is ``speed`` ms of
    recording, so at ``--speed 4`` on a 286 Hz recording two neighbouring samples may share a stamp value and
    a message is tied to its sample to within one sample), and ``distance_to_sample_ms`` (p50, p99: how far
    each mapped stamp lies from the sample it was tied to; at most half a sample interval by construction,
    small where the stamp resolution is finer than the samples).

Latency
    From the moment the emulator finished writing a sample's frame to the pseudo-terminal to the moment the
    receiver's ``recvfrom`` returned the datagram of the ATTITUDE_QUATERNION computed from that sample
    (both on CLOCK_MONOTONIC). Percentiles p50 and p99 in ms over the messages tied to a sample after the
    start-up.

Attitude error
    The reference is the recording's sensor orientation; the body's is ``q_ref ⊗ q_body_from_sensor⁻¹``.
    With ``e = q_est ⊗ q_ref⁻¹`` (BROAD's convention, in NED): heading error ``2·atan(|e_z/e_w|)`` and
    inclination (roll/pitch) error ``2·acos(√(e_w² + e_z²))``, in degrees, RMSE and max over the messages
    that have a reference, after ``warmup_s`` of recording time, and on the recording's ``movement`` samples
    where it flags them. A constant heading offset (the reference's north is not the magnetometer's: optical
    frames, EKF declination) is removed first, as the circular mean of the signed heading error, and
    reported; a constant cannot hide a sign error or a mix-up, which vary with the motion.

Start-up
    The messages received in the run's first ``STAMPS_SETTLE_S`` (0.25 s; a quarter of a shorter run):
    the daemon's clock learns the device's rate from its first reads (its first burst is stamped at the
    prior rate, back from its read time), and the emulator may still catch up with its own start, so their
    stamps lie off the line the rest follow. They are matched like the others but neither set the mapping
    nor count for latency or lost samples (``details["startup_messages"]``).

Lost samples
    Samples of the compared window (from the first attitude after the start-up to the end of the recording) whose attitude (or a later one) did not reach the receiver within
    ``2.5`` output intervals of recording time: a dropped datagram costs nothing, a stall costs every sample
    it swallows, and a stream that ends early costs the rest.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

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


class StampAlignment(NamedTuple):
    sample: np.ndarray
    """The recording sample index each message reflects (−1: received before any sample was written)."""
    slope: float
    """Stamp seconds per recording second of the longest run on one clock (1/speed for a daemon whose
    stamps follow its host's clock)."""
    offset_s: float
    """The stamp of recording time 0 on that run's clock, s."""
    settled: np.ndarray
    """Messages received after the start-up (``settle_time``): the ones that set the mapping."""
    distance_ms: np.ndarray
    """For each message, how far its mapped stamp ``(stamp − offset)/slope`` lies from the recording time of
    the sample it was tied to, in ms of recording time (NaN where not tied): well under half a sample
    interval when the stamps carry their samples' times; spread up to half of it when they do not."""
    local_offset_ms: np.ndarray
    """For each message, its local offset (within ``LOCAL_S``) less its run's, ms of stamp: 0 for a device
    clock at a constant rate; how far the mapping wandered where it is not."""


LOCAL_S = 2.0  # s of receipt time either side of a message over which its offset is found
STAMPS_SETTLE_S = 0.25  # s of receipt time at a run's start (a quarter of a shorter run): the daemon's clock still learns


def align_by_stamp(t_rec_s, log: WriteLog, t_recv_s, stamp_s, speed: float = 1.0,
                   stamp_unit_s: float = 0.0) -> StampAlignment:
    """The recording sample each message reflects, from its time stamp alone (the module docstring); each run
    on one clock (``clock_segments``) is mapped on its own, the slope and offset reported are the longest's.

    The daemon stamps each message with its sample's device time mapped onto its boot clock, one stamp per
    sample. The emulated MTi's device time is the recording's, so ``stamp = offset + slope · t_rec`` for the
    message's own sample: the slope is fitted (least squares against the freshest sample written before
    each receipt, refitted on the messages at the causal envelope, i.e. received before the next sample was
    written), so that a daemon whose stamps follow its host's clock (slope 1/speed) or drift slowly is
    followed too. The offset is fixed by causality: a message cannot reflect a sample written after it was
    received, so ``offset = max_i(stamp_i − slope·r_i)`` with ``r_i`` the recording time of the freshest
    sample written before receipt ``i``: the freshest alignment no message contradicts (exact once one
    message arrived before the next sample was written; otherwise fresher by whole samples, which can only
    under-state latency). ``stamp_unit_s``: the stamps' resolution (1 ms for ``time_boot_ms``); they are
    truncated, so each maps half a unit later than its truncated value. Each message then goes to the
    sample nearest to ``(stamp − offset) / slope``. Slope and offset come from the messages after the first
    ``STAMPS_SETTLE_S`` of the run (the daemon's clock learns the device's rate in its first second; one
    start-up stamp late by a backlog's delay would otherwise shift every match by that delay); all
    messages are then matched.
    """
    stamp = np.asarray(stamp_s, dtype=float)
    t_recv = np.asarray(t_recv_s, dtype=float)
    out = np.full(t_recv.shape, -1, dtype=np.int64)
    distance = np.full(t_recv.shape, math.nan)
    settled = t_recv >= settle_time(t_recv)
    wander = np.zeros(t_recv.shape)
    best = (-1, math.nan, math.nan)
    for seg in clock_segments(t_recv, stamp, speed):
        out[seg], distance[seg], slope, offset, wander[seg] = _align_one_clock(
            t_rec_s, log, t_recv[seg], stamp[seg], stamp_unit_s, settled[seg])
        if seg.size > best[0]:
            best = (seg.size, slope, offset)
    return StampAlignment(out, best[1], best[2], settled, distance, wander * 1000.0)


def settle_time(t_recv_s) -> float:
    """When the start-up ends (monotonic): ``STAMPS_SETTLE_S`` after the first message, or a quarter of a
    shorter run."""
    t = np.asarray(t_recv_s, dtype=float)
    if t.size == 0:
        return math.inf
    return float(t.min() + min(STAMPS_SETTLE_S, 0.25 * float(np.ptp(t))))


def _align_one_clock(t_rec_s, log: WriteLog, t_recv, stamp, stamp_unit_s: float, settled):
    order = np.argsort(log.t_write_s, kind="stable")
    t_write = log.t_write_s[order]
    idx_written = log.sample_index[order]
    out = np.full(t_recv.shape, -1, dtype=np.int64)
    distance = np.full(t_recv.shape, math.nan)
    j = np.searchsorted(t_write, t_recv, side="right") - 1
    ok = j >= 0
    if ok.sum() < 2:
        return out, distance, math.nan, math.nan, np.zeros(t_recv.shape)
    # the mapping from the messages after the start-up (the daemon's clock learns the device's rate from its
    # first reads, a start-up backlog's stamps carry that read's delay, the emulator catches up its start)
    fit = ok & settled
    if fit.sum() < 2:
        fit = ok
    freshest = t_rec_s[idx_written[j[fit]]]
    slope = _upper_envelope_slope(freshest, stamp[fit])
    # the least-truncated tight stamp fixes the offset; the others map half a unit later than truncated.
    # Locally: within LOCAL_S of each message's receipt (a device clock that wanders against the host's, as a
    # lagging simulation does, moves the daemon's mapping slowly; a start-up or reconnect backlog's late
    # stamps then reach no further than that)
    resid = stamp[fit] - slope * freshest
    offset = float(np.max(resid)) - 0.5 * stamp_unit_s
    t_fit = t_recv[fit]
    lo = np.searchsorted(t_fit, t_recv - LOCAL_S, side="left")
    hi = np.searchsorted(t_fit, t_recv + LOCAL_S, side="right")
    local = np.array([resid[a:b].max() if b > a else math.nan for a, b in zip(lo, hi)]) - 0.5 * stamp_unit_s
    local = np.where(np.isfinite(local), local, offset)
    target = (stamp - local) / slope
    k = np.clip(np.searchsorted(t_rec_s, target), 1, len(t_rec_s) - 1)
    k = np.where(np.abs(t_rec_s[k - 1] - target) <= np.abs(t_rec_s[k] - target), k - 1, k)
    # never a sample written after the message was received (where the stamp's resolution is coarser than
    # the samples, the nearest may be the next one)
    k[ok] = np.minimum(k[ok], idx_written[j[ok]])
    out[ok] = k[ok]
    distance[ok] = np.abs(target[ok] - t_rec_s[k[ok]]) * 1000.0
    return out, distance, slope, offset, local - offset


def _upper_envelope_slope(x, y) -> float:
    """The slope of the upper convex hull of ``(x, y)`` over the middle of ``x``: every message lies on or
    below ``offset + slope · (freshest recording time)`` (it reflects a sample no fresher than that), the
    ones received at once with the least-truncated stamps on it; a least-squares fit would be tilted by the
    late ones and by the stamps' truncation."""
    order = np.lexsort((-y, x))
    hull: list[tuple[float, float]] = []
    last_x = None
    for xi, yi in zip(x[order].tolist(), y[order].tolist()):
        if xi == last_x:
            continue  # the highest of the messages with the same freshest sample came first
        last_x = xi
        while len(hull) >= 2:
            (x0, y0), (x1, y1) = hull[-2], hull[-1]
            if (x1 - x0) * (yi - y0) - (y1 - y0) * (xi - x0) < 0:
                break
            hull.pop()
        hull.append((xi, yi))
    if len(hull) < 2:
        return 1.0
    mid = 0.5 * (hull[0][0] + hull[-1][0])
    k = next((i for i in range(1, len(hull)) if hull[i][0] >= mid), len(hull) - 1)
    (x0, y0), (x1, y1) = hull[k - 1], hull[k]
    return (y1 - y0) / (x1 - x0)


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
    # ATTITUDE_QUATERNION's time_boot_ms is in whole ms; ODOMETRY's time_usec in µs (rows carry it in ms)
    unit_s = 1e-6 if stream == "odometry" else 1e-3
    aligned = align_by_stamp(t_rec, log, t_recv, tbm / 1000.0, speed, stamp_unit_s=unit_s)
    sample = aligned.sample
    dist = aligned.distance_ms[np.isfinite(aligned.distance_ms)]
    interval_ms = 1000.0 * float(np.median(np.diff(t_rec))) if t_rec.size > 1 else math.nan
    details["alignment"] = {
        "by": "time stamp", "clocks": len(clock_segments(t_recv, tbm / 1000.0, speed)),
        "slope": aligned.slope, "offset_s": aligned.offset_s,
        # how well the stamps sit on the samples (recording ms): a faithful stamp is near its sample; the
        # resolution (1 ms of stamp is 1/slope ms of recording) bounds it from below
        "sample_interval_ms": interval_ms, "stamp_unit_ms": unit_s * 1000.0 / aligned.slope,
        "distance_to_sample_ms": {"p50": float(np.percentile(dist, 50)) if dist.size else None,
                                  "p99": float(np.percentile(dist, 99)) if dist.size else None},
        # how far the local offsets wandered from the run's (ms of stamp; 0 for a steady device clock)
        "local_offset_ms": {"min": float(aligned.local_offset_ms.min()) if n_q else None,
                            "max": float(aligned.local_offset_ms.max()) if n_q else None}}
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
    # over the messages after the start-up (their stamps set the mapping), when there are any
    fin = np.isfinite(lat_ms) & (aligned.settled if (aligned.settled & np.isfinite(lat_ms)).any() else True)
    details["latency_messages"] = int(fin.sum())
    details["startup_messages"] = int(np.sum(~aligned.settled))
    latency = {"p50": float(np.percentile(lat_ms[fin], 50)) if fin.any() else None,
               "p99": float(np.percentile(lat_ms[fin], 99)) if fin.any() else None}
    if latency["p99"] is None or latency["p99"] > th.latency_p99_ms:
        failures.append(f"latency p99 {latency['p99']} ms exceeds {th.latency_p99_ms:g} ms")

    # lost samples over the window the emulator was asked to play
    written = log.sample_index if stream_start_s is None else log.sample_index[log.t_write_s >= stream_start_s]
    first = int(written.min()) if written.size else int(log.sample_index.min())
    # counted from the first attitude after the start-up on: the start-up is the daemon's, not a loss (its
    # first messages' stamps are those of a clock that has not yet seen the device's rate)
    counted = mapped & aligned.settled if (mapped & aligned.settled).any() else mapped
    if counted.any():
        details["startup_samples"] = max(0, int(sample[counted].min()) - first)
        first = max(first, int(sample[counted].min()))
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
