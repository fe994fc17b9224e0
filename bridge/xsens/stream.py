"""A finite MTi byte stream (a recording) message by message, and the time base of its samples: the one
place that knows how Xsens data messages carry time (MT0101P; ../shared/docs/xbus.md).

Used by the driver (``samples``, ``session``), the recording loader (``sitl.loaders.xsens``) and the
emulator's raw replay (``sitl.emulator``), so that a recording loads, replays and streams alike:

- ``TICKS_PER_S``, ``STF_MODULUS``, ``COUNTER_MODULUS``: SampleTimeFine counts 10 kHz ticks in a u32
  (wrapping every 4.97 days), the packet counter is a u16;
- ``unwrap_ticks``: SampleTimeFine values as seconds from the first, wraps unwrapped and a device restart
  (the clock going back) bridged by one sample period; ``TickUnwrapper`` is its streaming form (the driver's,
  one value at a time), and both take their steps from the one kernel ``forward_ticks``;
- ``legacy_layout``: the MTData layout and sample period a legacy device's Configuration message gives;
- ``messages``: every frame of a stream with its byte span and, for data messages, the decoded packets
  (legacy MTData decoded with the layout of the last Configuration message before it).
"""
from __future__ import annotations

import logging
from typing import Any, Iterator, NamedTuple

import numpy as np

from . import codec, legacy, mtdata2
from .messages import CONFIGURATION, MTDATA, MTDATA2

log = logging.getLogger(__name__)

TICKS_PER_S = 10_000.0  # SampleTimeFine resolution
STF_MODULUS = 1 << 32  # SampleTimeFine is a u32
COUNTER_MODULUS = 1 << 16  # PacketCounter is a u16


def tick_step(ticks, last):
    """SampleTimeFine ticks from ``last`` to ``ticks`` across a wrap; above STF_MODULUS // 2: it went back.
    Ints or int64 arrays alike."""
    return (ticks - last) % STF_MODULUS


def counter_step(counter: int, last: int) -> int:
    """Packet counts from ``last`` to ``counter`` across a wrap; above COUNTER_MODULUS // 2: it went back."""
    return (counter - last) % COUNTER_MODULUS


def forward_ticks(step, period_ticks):
    """The unwrapping kernel: the ticks a clock step (``tick_step``) advances the unwrapped time by. A step
    forward (a u32 wrap included) is itself; a step back (above STF_MODULUS // 2) is a device restart, bridged
    by ``period_ticks``. Branch-free arithmetic, so that one definition serves ints (``TickUnwrapper``, per
    sample) and int64 arrays (``unwrap_ticks``, a whole recording) alike."""
    return step + (step > STF_MODULUS // 2) * (period_ticks - step)


def unwrap_ticks(ticks, period_ticks: int | None = None) -> np.ndarray:
    """SampleTimeFine values (u32) as seconds from the first: wraps unwrapped, each restart (the clock going
    back) bridged by ``period_ticks`` (default: the median forward step). The batch form of
    ``TickUnwrapper``: the same kernel, ``forward_ticks``."""
    a = np.asarray(ticks, dtype=np.int64)
    d = tick_step(a[1:], a[:-1])
    restart = d > STF_MODULUS // 2
    if restart.any():
        log.warning("SampleTimeFine went back %d time(s): the device restarted; time continues", int(restart.sum()))
        if period_ticks is None:
            ok = (d > 0) & ~restart
            period_ticks = int(np.median(d[ok])) if ok.any() else 1
    steps = forward_ticks(d, period_ticks or 0)
    return np.concatenate(([0.0], np.cumsum(steps) / TICKS_PER_S))


class TickUnwrapper:
    """The streaming form of ``unwrap_ticks``: SampleTimeFine values one at a time -> device seconds.

    Time counts from the device clock's zero (the first value's ticks), not from the first value:
    ``seconds(t) - seconds(t₀)`` is what ``unwrap_ticks`` gives for the same values and period. A restart
    (the clock going back) is bridged by the ``period_ticks`` the caller passes with each value (the driver
    knows its configured rate) and counted in ``restarts``. ``bridge_next()``: the device restarted by a
    path the clock does not show (a WakeUp message): the next value continues one period after the last."""

    __slots__ = ("_last", "_total", "_bridge", "restarts")

    def __init__(self):
        self._last: int | None = None  # the last raw value
        self._total = 0  # the unwrapped ticks of the last value
        self._bridge = False
        self.restarts = 0

    def seconds(self, ticks: int, period_ticks: int) -> float:
        last = self._last
        if last is None:
            if self._bridge:
                self._total += period_ticks
                self._bridge = False
            else:
                self._total = ticks
        else:
            step = tick_step(ticks, last)
            if step > STF_MODULUS // 2:
                self.restarts += 1
                log.warning("SampleTimeFine went back from %d to %d: the device restarted", last, ticks)
            self._total += forward_ticks(step, period_ticks)
        self._last = ticks
        return self._total / TICKS_PER_S

    def bridge_next(self) -> None:
        if self._last is not None:
            self._last = None
            self._bridge = True


def legacy_layout(configuration: bytes) -> tuple[legacy.LegacyFormat, float, dict[str, int]]:
    """(MTData layout, sample period in s, the decoded fields) from a Configuration message's data."""
    cfg = legacy.decode_configuration(configuration)
    fmt = legacy.LegacyFormat(cfg["output_mode"], cfg["output_settings"])
    period_s = cfg["period_ticks"] * (cfg["skip_factor"] + 1) / legacy.TICKS_PER_S
    return fmt, period_s, cfg


class Message(NamedTuple):
    """One frame of a stream: where its bytes are, and what it says."""

    frame: codec.Frame
    start: int  # its first byte in the stream (-1 if not found there verbatim)
    end: int  # one past its last byte
    packets: dict[str, Any] | None  # decoded data (MTData2, or MTData with a known layout), else None
    coord: int  # earth frame of its orientation packets (mtdata2.ENU / NED / NWU)
    legacy: legacy.LegacyFormat | None  # the layout in force (legacy streams)
    legacy_period_s: float | None


def messages(raw: bytes, bid: int | None = None) -> Iterator[Message]:
    """Every frame of ``raw``, in order. A Configuration message sets the layout of the legacy MTData
    after it; MTData before any Configuration comes with ``packets`` None (its layout is unknown)."""
    fmt = None
    period_s = None
    pos = 0
    for frame in codec.parse_stream(raw, bid=bid):
        wire = codec.encode_frame(frame)
        start = raw.find(wire, pos)
        end = start + len(wire) if start >= 0 else -1
        if start >= 0:
            pos = end
        packets = None
        coord = mtdata2.ENU
        if frame.mid == CONFIGURATION:
            try:
                fmt, period_s, _ = legacy_layout(frame.data)
            except ValueError as exc:
                log.warning("Configuration message not understood (%s)", exc)
        elif frame.mid == MTDATA2:
            parsed = mtdata2.parse(frame.data)
            packets = {p.name: p.value for p in parsed}
            coord = next((mtdata2.coordinate_system(p.data_id) for p in parsed
                          if p.name in ("Quaternion", "EulerAngles")), mtdata2.ENU)
        elif frame.mid == MTDATA and fmt is not None:
            try:
                packets = fmt.decode(frame.data)
            except ValueError as exc:
                log.debug("%s", exc)
            coord = mtdata2.NED if fmt.ned else mtdata2.NWU
        yield Message(frame, start, end, packets, coord, fmt, period_s)


def inertial(packets: dict[str, Any] | None) -> tuple[Any, Any] | None:
    """(acceleration, rate of turn) a data message carries (their HR variants otherwise), or None."""
    if not packets:
        return None
    acc = packets.get("Acceleration")
    if acc is None:
        acc = packets.get("AccelerationHR")
    gyr = packets.get("RateOfTurn")
    if gyr is None:
        gyr = packets.get("RateOfTurnHR")
    if acc is None or gyr is None:
        return None
    return acc, gyr
