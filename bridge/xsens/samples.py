"""``ImuSample``: one MTi measurement in SI units, in the FRD body frame, with its time and continuity.

``SampleBuilder`` turns decoded data messages (``mtdata2.decode`` or ``legacy.decode``: the same packet
names) into samples:
- time from SampleTimeFine (u32 ticks of 10 kHz, wrapping every 2³² ticks ≈ 119 h), unwrapped; a device
  reset (time going back) keeps ``t_s`` monotonic and is logged;
- the packet counter (u16) checked on every message, IMU or not (a GNSS-only message also takes a
  count): a jump is reported in the next sample's ``gap`` and in the builder's counters, never absorbed;
- acceleration, rate of turn and magnetic field rotated from the sensor frame (z up on an MTi) into the
  body frame by the mounting ``q_body_from_sensor`` (default ``MOUNTING_Z_UP``), once, here.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimators.rotations import MOUNTING_Z_UP, quat_to_matrix

log = logging.getLogger(__name__)

TICKS_PER_S = 10_000.0  # SampleTimeFine resolution (MT0101P)
_STF_MODULUS = 1 << 32
COUNTER_MODULUS = 1 << 16
CLIPPING_MASK = 0x1FF00  # StatusWord bits 8–16: clipping of acc x/y/z, gyr x/y/z, mag x/y/z
MAG_UNIT = "a.u. (normalised to the field at calibration)"
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True, eq=False, slots=True)
class ImuSample:
    """One sample, already in the body frame (FRD) given by the configured mounting."""

    t_s: float  # device time from SampleTimeFine (unwrapped); NaN when the device sends no time
    packet_counter: int | None  # the device's u16 counter, None when not configured
    gyr_rad_s: np.ndarray  # (3,) rate of turn, rad/s
    acc_m_s2: np.ndarray  # (3,) specific force, m/s² (level at rest: (0, 0, −9.81) in FRD)
    mag: np.ndarray  # (3,) magnetic field in MAG_UNIT, NaN when absent
    status_word: int  # StatusWord (or the legacy status byte), 0 when absent
    clipping: bool  # any of acc/gyr/mag clipped (StatusWord bits 8–16)
    gap: int  # samples missing right before this one, per the packet counter (0: none)


class SampleBuilder:
    """Decoded data messages in, ``ImuSample``s out (``None`` for messages without inertial data).

    ``rate_hz`` (the configured output rate) lets the builder estimate gaps from the time when there is
    no packet counter, and make a time from the counter when there is no SampleTimeFine (legacy MTi).
    Counters: ``samples``, ``gap_events`` (jumps seen), ``missing`` (samples lost in total),
    ``counter_resets`` (counter going back: a device reset), ``time_resets``.
    """

    def __init__(self, q_body_from_sensor=None, rate_hz: float | None = None):
        self.q_body_from_sensor = np.asarray(
            MOUNTING_Z_UP if q_body_from_sensor is None else q_body_from_sensor, dtype=float
        )
        # sensor_to_body(v, q) is R(q)·v: the matrix once, then 27 multiply-adds per sample in plain Python
        # (a numpy product on 3-vectors costs more in call overhead than the arithmetic)
        self._r_rows = tuple(tuple(float(x) for x in row) for row in quat_to_matrix(self.q_body_from_sensor))
        self.rate_hz = rate_hz
        self.samples = 0
        self.gap_events = 0
        self.missing = 0
        self.counter_resets = 0
        self.time_resets = 0
        self._last_counter: int | None = None
        self._pending_gap = 0
        self._last_ticks: int | None = None  # last raw SampleTimeFine
        self._ticks_offset = 0  # added to raw ticks: wraps and resets
        self._last_t_s: float | None = None
        self._continue_from_s: float | None = None  # set after a device restart
        self._prev_counter_for_time: int | None = None  # legacy: time made from the counter
        self._counter_ticks = 0

    # --- continuity -----------------------------------------------------------------------------------
    def _check_counter(self, counter: int) -> None:
        last = self._last_counter
        self._last_counter = counter
        if last is None:
            return
        step = (counter - last) % COUNTER_MODULUS
        if step == 1:
            return
        if step == 0:
            log.warning("packet counter %d repeated: duplicate message", counter)
            return
        if step > COUNTER_MODULUS // 2:
            self.counter_resets += 1
            log.warning("packet counter went back from %d to %d: the device restarted", last, counter)
            return
        self._pending_gap += step - 1
        self.gap_events += 1
        self.missing += step - 1

    def _time_from_ticks(self, ticks: int) -> float:
        last = self._last_ticks
        if last is not None and ticks < last:
            if last - ticks > _STF_MODULUS // 2:
                self._ticks_offset += _STF_MODULUS  # the u32 wrapped
            else:
                # the device restarted its clock: continue from the last time plus one period
                self.time_resets += 1
                period_ticks = round(TICKS_PER_S / self.rate_hz) if self.rate_hz else 1
                self._ticks_offset += last - ticks + period_ticks
                log.warning("SampleTimeFine went back from %d to %d: the device restarted", last, ticks)
        self._last_ticks = ticks
        return (ticks + self._ticks_offset) / TICKS_PER_S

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
        if self._last_ticks is not None and self._last_t_s is not None:
            self._ticks_offset = 0
            self._last_ticks = None
            self._continue_from_s = self._last_t_s

    # --- building ---------------------------------------------------------------------------------------
    def build(self, packets: dict[str, Any]) -> ImuSample | None:
        counter = packets.get("PacketCounter")
        if counter is not None:
            self._check_counter(counter)
        acc = packets.get("Acceleration")
        if acc is None:
            acc = packets.get("AccelerationHR")
        gyr = packets.get("RateOfTurn")
        if gyr is None:
            gyr = packets.get("RateOfTurnHR")
        if acc is None or gyr is None:
            # not an inertial message (GNSS-only messages carry the GNSS sample's older time): only the
            # counter above matters
            return None
        t_s = self._sample_time(packets.get("SampleTimeFine"), counter)
        mag = packets.get("MagneticField", _NAN3)
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r_rows
        flat: list[float] = []
        for x, y, z in (gyr, acc, mag):
            flat += (r00 * x + r01 * y + r02 * z, r10 * x + r11 * y + r12 * z, r20 * x + r21 * y + r22 * z)
        body = np.array(flat).reshape(3, 3)
        status = packets.get("StatusWord")
        if status is None:
            status = packets.get("StatusByte", 0)
            clipping = False  # the status byte carries no clipping flags
        else:
            clipping = bool(status & CLIPPING_MASK)
        gap, self._pending_gap = self._pending_gap, 0
        self.samples += 1
        return ImuSample(
            t_s=t_s,
            packet_counter=counter,
            gyr_rad_s=body[0],
            acc_m_s2=body[1],
            mag=body[2],
            status_word=int(status),
            clipping=clipping,
            gap=gap,
        )

    def _sample_time(self, ticks: int | None, counter: int | None) -> float:
        if ticks is not None:
            t_s = self._time_from_ticks(ticks)
            cont = self._continue_from_s
            if cont is not None:
                # first time after a restart: shift so that time keeps increasing
                period = 1.0 / self.rate_hz if self.rate_hz else 1.0 / TICKS_PER_S
                self._ticks_offset = round((cont + period) * TICKS_PER_S) - ticks
                t_s = (ticks + self._ticks_offset) / TICKS_PER_S
                self._continue_from_s = None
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
