"""``ImuSample``: one MTi measurement in SI units, in the FRD body frame, with its time and continuity.

``SampleBuilder`` turns decoded data messages (``mtdata2.decode`` or ``legacy.decode``: the same packet
names) into samples:
- time from SampleTimeFine (u32 ticks of 10 kHz, wrapping every 2³² ticks ≈ 119 h), unwrapped by
  ``stream.TickUnwrapper`` (the streaming form of the loader's ``stream.unwrap_ticks``: one kernel); a device
  reset (time going back) keeps ``t_s`` monotonic and is logged;
- the packet counter (u16) checked on every message, IMU or not (a GNSS-only message also takes a
  count): a jump is reported in the next sample's ``gap`` and in the builder's counters, never absorbed;
- continuity that the elapsed time cannot explain is corruption, not loss: a frame that passed the 8-bit
  checksum by chance carries a wrong counter or clock. A counter going back while the clock goes on, a
  jump larger than the elapsed time allows at the output rate (``MAX_COUNTS_PER_PERIOD`` per period, plus
  ``COUNTER_SLACK``), or a clock jump the counter does not explain: the message is dropped and counted in
  ``corrupt_frames``, and the counter and clock keep their last good values. Elapsed time is the device's
  clock between IMU messages, else the arrival time the caller passes (``now_s``, with
  ``ARRIVAL_SLACK_S`` for bytes that arrive in bursts); with neither, a forward jump is taken as a loss.
  ``REANCHOR_AFTER`` rejections in a row mean the reference was what was wrong: the stream re-anchors;
- plausibility (``implausible``): a sample outside the sensor's physical range (``SensorLimits``, from the
  product code, with documented defaults) or not finite never leaves the builder; it is counted in
  ``implausible``. A magnetic field alone out of range is dropped (NaN), the sample kept;
- acceleration, rate of turn and magnetic field rotated from the sensor frame (z up on an MTi) into the
  body frame by the mounting ``q_body_from_sensor`` (default ``MOUNTING_Z_UP``), once, here.
"""
from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimators.rotations import MOUNTING_Z_UP, quat_to_matrix

from .stream import COUNTER_MODULUS, STF_MODULUS, TICKS_PER_S, TickUnwrapper

log = logging.getLogger(__name__)

CLIPPING_MASK = 0x1FF00  # StatusWord bits 8–16: clipping of acc x/y/z, gyr x/y/z, mag x/y/z
MAG_UNIT = "a.u. (normalised to the field at calibration)"
_NAN3 = (math.nan, math.nan, math.nan)

MAX_COUNTS_PER_PERIOD = 3.0  # packet counts one output period can take (other messages, e.g. GNSS, count too)
COUNTER_SLACK = 3  # counts allowed beyond that
ARRIVAL_SLACK_S = 0.5  # elapsed wall-clock time added when only arrival times tell (bytes come in bursts)
REANCHOR_AFTER = 3  # consecutive messages rejected for continuity before the reference is taken as wrong
STANDARD_GRAVITY = 9.80665
_RANGE_MARGIN = 1.25  # a sensor clips at its range; beyond this factor of it, a value is not a measurement


@dataclass(frozen=True)
class SensorLimits:
    """The largest magnitudes per axis a sample may carry; beyond them it is not a measurement."""

    acc_m_s2: float = 20 * STANDARD_GRAVITY * _RANGE_MARGIN  # ±20 g: no MTi accelerometer reads more
    gyr_rad_s: float = math.radians(2000.0) * _RANGE_MARGIN  # ±2000 °/s: the widest MTi gyroscope range
    mag: float = 8.0 / 0.25 * _RANGE_MARGIN  # ±8 G over a weakest earth field of 0.25 G, in MAG_UNIT

    def __post_init__(self):
        for name in ("acc_m_s2", "gyr_rad_s", "mag"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"sensor limit {name} = {value!r}: give a positive finite number")


# Product codes end in A<n>G<n> (e.g. MTi-10-2A5G4: ±5 g, ±450 °/s). The codes below are the ones whose
# ranges the datasheets state; any other code keeps the defaults of SensorLimits (the widest MTi ranges).
_ACC_RANGE_G = {"5": 5.0}
_GYR_RANGE_DEG_S = {"4": 450.0}
_RANGE_CODE = re.compile(r"A(\d)G(\d)")


def limits_for_product(product_code: str | None) -> SensorLimits:
    """Limits for a device's product code (``DeviceInfo.product_code``), the defaults where unknown."""
    default = SensorLimits()
    m = _RANGE_CODE.search(product_code or "")
    if m is None:
        return default
    acc_g = _ACC_RANGE_G.get(m.group(1))
    gyr_deg_s = _GYR_RANGE_DEG_S.get(m.group(2))
    return SensorLimits(
        acc_m_s2=acc_g * STANDARD_GRAVITY * _RANGE_MARGIN if acc_g else default.acc_m_s2,
        gyr_rad_s=math.radians(gyr_deg_s) * _RANGE_MARGIN if gyr_deg_s else default.gyr_rad_s,
        mag=default.mag,
    )


def implausible(acc, gyr, mag, limits: SensorLimits) -> str | None:
    """Which of acceleration / rate of turn / magnetic field (sensor or body frame: the limits are per
    axis magnitudes, the same in any frame up to the rotation's mixing, covered by the margin) is not a
    measurement: "acc", "gyr", "mag", or None. NaN and ±inf are not measurements; a NaN magnetic field
    means "absent" and is fine."""
    a, g = limits.acc_m_s2, limits.gyr_rad_s
    for x in acc:
        if not -a <= x <= a:  # also False for NaN
            return "acc"
    for x in gyr:
        if not -g <= x <= g:
            return "gyr"
    m = limits.mag
    for x in mag:
        if x != x:
            continue
        if not -m <= x <= m:
            return "mag"
    return None


@dataclass(eq=False, slots=True)
class ImuSample:
    """One sample, already in the body frame (FRD) given by the configured mounting. Read-only by contract
    (not ``frozen``: a frozen dataclass's ``__init__`` costs twice as much, once per sample on the daemon's
    path)."""

    t_s: float  # device time from SampleTimeFine (unwrapped); NaN when the device sends no time
    packet_counter: int | None  # the device's u16 counter, None when not configured
    gyr_rad_s: tuple[float, float, float]  # rate of turn, rad/s
    acc_m_s2: tuple[float, float, float]  # specific force, m/s² (level at rest: (0, 0, −9.81) in FRD)
    mag: tuple[float, float, float]  # magnetic field in MAG_UNIT, NaN when absent
    status_word: int  # StatusWord (or the legacy status byte), 0 when absent
    clipping: bool  # any of acc/gyr/mag clipped (StatusWord bits 8–16)
    gap: int  # samples missing right before this one, per the packet counter (0: none)


def _signed_permutation(rows) -> tuple | None:
    """((sensor axis, sign) per body axis) when the rotation matrix maps axes onto axes, else None."""
    out = []
    for row in rows:
        big = [(k, 1.0 if x > 0 else -1.0) for k, x in enumerate(row) if abs(abs(x) - 1.0) < 1e-12]
        if len(big) != 1 or any(abs(x) > 1e-12 for k, x in enumerate(row) if k != big[0][0]):
            return None
        out.append(big[0])
    return tuple(out) if sorted(k for k, _ in out) == [0, 1, 2] else None


class SampleBuilder:
    """Decoded data messages in, ``ImuSample``s out (``None`` for messages without inertial data, and for
    those dropped as corrupt or implausible).

    ``rate_hz`` (the configured output rate) lets the builder estimate gaps from the time when there is
    no packet counter, bound the counter jumps the elapsed time allows, and make a time from the counter
    when there is no SampleTimeFine (legacy MTi). ``limits``: the plausibility ranges (``SensorLimits``).
    Counters: ``samples``, ``gap_events`` (jumps seen), ``missing`` (samples lost in total),
    ``corrupt_frames`` (messages whose counter or clock the elapsed time cannot explain), ``implausible``
    (samples out of range or not finite, per sensor in ``implausible_by_sensor``), ``counter_resets``
    (counter and clock going back together: a device reset, or a re-anchoring), ``time_resets``.
    """

    def __init__(self, q_body_from_sensor=None, rate_hz: float | None = None, limits: SensorLimits | None = None):
        self.q_body_from_sensor = np.asarray(
            MOUNTING_Z_UP if q_body_from_sensor is None else q_body_from_sensor, dtype=float
        )
        # sensor_to_body(v, q) is R(q)·v: the matrix once, then 27 multiply-adds per sample in plain Python
        # (a numpy product on 3-vectors costs more in call overhead than the arithmetic) ...
        self._r_rows = tuple(tuple(float(x) for x in row) for row in quat_to_matrix(self.q_body_from_sensor))
        # the usual mountings (z up, z down, axes swapped) are signed permutations: each body axis is one sensor
        # axis, ± (the same values as the product up to the sign of a zero): 3 multiplications, not 27 per vector
        self._axes = _signed_permutation(self._r_rows)
        self.rate_hz = rate_hz  # (a property: also sets the period a clock restart is bridged by)
        self.limits = limits or SensorLimits()
        self.samples = 0
        self.gap_events = 0
        self.missing = 0
        self.corrupt_frames = 0
        self.implausible = 0
        self.implausible_by_sensor = {"acc": 0, "gyr": 0, "mag": 0}
        self.counter_resets = 0
        self._last_counter: int | None = None
        self._ref_ticks: int | None = None  # SampleTimeFine of the last good IMU message
        self._ref_arrival_s: float | None = None  # arrival time of the last good message
        self._rejected_in_a_row = 0
        self._period_ticks: int | None = None  # the smallest clock step seen between consecutive samples
        self._pending_gap = 0
        self._clock = TickUnwrapper()  # SampleTimeFine -> device seconds, wraps and restarts bridged
        self._last_t_s: float | None = None
        self._prev_counter_for_time: int | None = None  # legacy: time made from the counter
        self._counter_ticks = 0

    @property
    def rate_hz(self) -> float | None:
        return self._rate_hz

    @rate_hz.setter
    def rate_hz(self, value: float | None) -> None:
        self._rate_hz = value
        # a clock restart is bridged by one configured period (else the smallest step seen)
        self._rate_period_ticks = round(TICKS_PER_S / value) if value else 0

    # --- continuity -----------------------------------------------------------------------------------
    def _max_counts(self, elapsed_s: float) -> float:
        rate = self.rate_hz or 0.0
        if self._period_ticks:
            rate = max(rate, TICKS_PER_S / self._period_ticks)
        return elapsed_s * rate * MAX_COUNTS_PER_PERIOD + COUNTER_SLACK if rate else math.inf

    def continuity_holds(self, counter: int | None, ticks: int | None, imu: bool, now_s: float | None) -> bool:
        """Whether this message's counter and clock fit the last good message's, given the time elapsed.
        Updates the references and the gap counters when they do."""
        last = self._last_counter
        ref_ticks = self._ref_ticks if imu else None
        if (counter is not None and last is not None and ref_ticks is not None and ticks is not None
                and (counter - last) % COUNTER_MODULUS == 1 and self._period_ticks
                and 0 < (ticks - ref_ticks) % STF_MODULUS <= 2 * self._period_ticks):
            # the next sample, one period or so later: nothing to check (the common case, kept cheap)
            self._rejected_in_a_row = 0
            self._last_counter = counter
            self._ref_ticks = ticks
            if now_s is not None:
                self._ref_arrival_s = now_s
            return True
        d_ticks = None
        if ticks is not None and ref_ticks is not None:
            d_ticks = (ticks - ref_ticks) % STF_MODULUS
        if counter is not None and last is not None:
            step = (counter - last) % COUNTER_MODULUS
            if d_ticks is not None:
                clock_back = d_ticks > STF_MODULUS // 2
                elapsed_s = None if clock_back else d_ticks / TICKS_PER_S
            elif now_s is not None and self._ref_arrival_s is not None:
                clock_back = False
                elapsed_s = max(0.0, now_s - self._ref_arrival_s) + ARRIVAL_SLACK_S
            else:
                clock_back, elapsed_s = None, None  # nothing tells the time
            ok = True
            if step > COUNTER_MODULUS // 2:  # the counter went back
                ok = clock_back is not False  # with the clock: a restart; with the clock going on: corrupt
            elif step > 1 and elapsed_s is not None and step > self._max_counts(elapsed_s):
                ok = False  # more samples lost than the elapsed time holds
            elif d_ticks is not None and step >= 1 and self._period_ticks and not clock_back:
                # the clock jumped further than the counter says samples went by
                ok = d_ticks <= (step * MAX_COUNTS_PER_PERIOD + COUNTER_SLACK) * self._period_ticks
            elif d_ticks is not None and clock_back and step <= COUNTER_MODULUS // 2:
                ok = False  # the clock went back but the counter went on
            if not ok and not self._reanchor():
                log.debug("packet counter %d after %d (clock step %s): corrupt frame, dropped", counter, last,
                          d_ticks)
                return False
            if ok:
                if step == 0:
                    log.warning("packet counter %d repeated: duplicate message", counter)
                elif step > COUNTER_MODULUS // 2:
                    self.counter_resets += 1
                    log.warning("packet counter went back from %d to %d: the device restarted", last, counter)
                elif step > 1 + self._rejected_in_a_row:
                    # the messages dropped as corrupt since the last good one took counts: not lost
                    lost = step - 1 - self._rejected_in_a_row
                    self._pending_gap += lost
                    self.gap_events += 1
                    self.missing += lost
                if step == 1 and d_ticks and not clock_back and d_ticks < (self._period_ticks or STF_MODULUS):
                    self._period_ticks = d_ticks
        elif counter is None and d_ticks is not None and now_s is not None and self._ref_arrival_s is not None:
            # no counter: the clock alone, checked against the arrival times
            if d_ticks <= STF_MODULUS // 2 and d_ticks / TICKS_PER_S > now_s - self._ref_arrival_s + ARRIVAL_SLACK_S:
                if not self._reanchor():
                    return False
        self._rejected_in_a_row = 0
        if counter is not None:
            self._last_counter = counter
        if imu and ticks is not None:
            self._ref_ticks = ticks
        if now_s is not None:
            self._ref_arrival_s = now_s
        return True

    def _reanchor(self) -> bool:
        """Count one more rejection; after REANCHOR_AFTER in a row the reference is what was wrong."""
        self._rejected_in_a_row += 1
        if self._rejected_in_a_row < REANCHOR_AFTER:
            self.corrupt_frames += 1
            return False
        self.corrupt_frames -= REANCHOR_AFTER - 1  # those were right after all
        self.counter_resets += 1
        log.warning("packet counter and clock re-anchored after %d messages that did not fit the last good one",
                    REANCHOR_AFTER)
        self._last_counter = None
        self._ref_ticks = None
        self._rejected_in_a_row = 0
        return True

    @property
    def time_resets(self) -> int:
        """Times the device clock went back (a restart) and time was bridged by one period."""
        return self._clock.restarts

    def _gap_from_time(self, t_s: float) -> None:
        if self._last_t_s is not None and self.rate_hz:
            step = round((t_s - self._last_t_s) * self.rate_hz)
            if step > 1:
                self._pending_gap += step - 1
                self.gap_events += 1
                self.missing += step - 1

    def forget_continuity(self) -> None:
        """After the device restarted (WakeUp seen): its counter and clock start again, no gap to report."""
        self._last_counter = None
        self._ref_ticks = None
        self._rejected_in_a_row = 0
        self._clock.bridge_next()  # its clock restarts too: time continues one period after the last sample

    # --- building ---------------------------------------------------------------------------------------
    def build(self, packets: dict[str, Any], now_s: float | None = None) -> ImuSample | None:
        """The sample a decoded message carries, or None. ``now_s``: when its bytes arrived (monotonic
        seconds), which bounds the counter jumps of a device that sends no clock."""
        get = packets.get
        status = get("StatusWord")
        if status is None:
            status, clipping_mask = get("StatusByte", 0), 0  # the status byte carries no clipping flags
        else:
            clipping_mask = CLIPPING_MASK
        # stream.inertial, inline (once per sample): the packets, else their HR variants
        return self.build_values(get("PacketCounter"), get("SampleTimeFine"),
                                 get("Acceleration") or get("AccelerationHR"), get("RateOfTurn") or get("RateOfTurnHR"),
                                 get("MagneticField", _NAN3), status, clipping_mask, now_s)

    def build_values(self, counter: int | None, ticks: int | None, acc, gyr, mag, status: int, clipping_mask: int,
                     now_s: float | None = None) -> ImuSample | None:
        """``build`` from the packets' values (``layout.FrameLayout.read`` gives them in this order): the packet
        counter, SampleTimeFine, acceleration, rate of turn, magnetic field (3-tuples, sensor frame; acc or gyr
        None: not an inertial message), the status and the mask of its clipping bits."""
        imu = acc is not None and gyr is not None
        if counter is not None or (imu and ticks is not None):
            if not self.continuity_holds(counter, ticks, imu, now_s):
                return None
        if not imu:
            # not an inertial message (GNSS-only messages carry the GNSS sample's older time): only the
            # counter above matters
            return None
        lim = self.limits
        a, g, m = lim.acc_m_s2, lim.gyr_rad_s, lim.mag
        ax, ay, az = acc
        gx, gy, gz = gyr
        mx, my, mz = mag
        # the common case in one expression (False for NaN too); implausible() says which when it fails
        if not (-a <= ax <= a and -a <= ay <= a and -a <= az <= a and -g <= gx <= g and -g <= gy <= g
                and -g <= gz <= g and ((-m <= mx <= m and -m <= my <= m and -m <= mz <= m)
                                       or (mx != mx and my != my and mz != mz))):
            bad = implausible(acc, gyr, mag, lim)
            if bad is not None:
                self.implausible += 1
                self.implausible_by_sensor[bad] += 1
                if bad != "mag":
                    log.debug("%s out of range (%s, %s): sample dropped", bad, acc, gyr)
                    return None
                mx, my, mz = _NAN3
        t_s = self._sample_time(ticks, counter)
        gap, self._pending_gap = self._pending_gap, 0
        self.samples += 1
        # positional, in the field order: t_s, packet_counter, gyr_rad_s, acc_m_s2, mag, status_word, clipping, gap;
        # the vectors as tuples (a numpy array per vector cost more than the rest of the sample together)
        axes = self._axes
        if axes is not None:
            (i, si), (j, sj), (k, sk) = axes
            mag = (mx, my, mz)
            return ImuSample(t_s, counter, (si * gyr[i], sj * gyr[j], sk * gyr[k]),
                             (si * acc[i], sj * acc[j], sk * acc[k]), (si * mag[i], sj * mag[j], sk * mag[k]),
                             int(status), bool(status & clipping_mask), gap)
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r_rows
        return ImuSample(
            t_s, counter,
            (r00 * gx + r01 * gy + r02 * gz, r10 * gx + r11 * gy + r12 * gz, r20 * gx + r21 * gy + r22 * gz),
            (r00 * ax + r01 * ay + r02 * az, r10 * ax + r11 * ay + r12 * az, r20 * ax + r21 * ay + r22 * az),
            (r00 * mx + r01 * my + r02 * mz, r10 * mx + r11 * my + r12 * mz, r20 * mx + r21 * my + r22 * mz),
            int(status), bool(status & clipping_mask), gap)

    def _sample_time(self, ticks: int | None, counter: int | None) -> float:
        if ticks is not None:
            t_s = self._clock.seconds(ticks, self._rate_period_ticks or self._period_ticks or 1)
            if counter is None:
                self._gap_from_time(t_s)
        elif counter is not None and self.rate_hz:
            t_s = self._time_from_counter(counter)
        else:
            return math.nan
        self._last_t_s = t_s
        return t_s

    def _time_from_counter(self, counter: int) -> float:
        """Legacy devices send a sample counter, not a clock: time = unwrapped count / rate."""
        last = self._prev_counter_for_time
        if last is not None:
            step = (counter - last) % COUNTER_MODULUS
            self._counter_ticks += step if step <= COUNTER_MODULUS // 2 else 1
        self._prev_counter_for_time = counter
        return self._counter_ticks / self.rate_hz
