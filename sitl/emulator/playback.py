"""What the emulated MTi plays, and when: a recording's samples at the configured output rate (each at its
recorded time when the rate is the recording's or a whole fraction of it, else resampled: the latest
sample at or before each output time), or a recorded byte stream replayed frame by frame at its own
SampleTimeFine (or sample counter × period, legacy); looping when asked, with time moving on."""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from bridge.xsens import codec, mtdata2, stream
from bridge.xsens.messages import CONFIGURATION, MTDATA, MTDATA2

from . import encoder

# the packets a device outputs with every sample whatever the rate (counters, clocks, status)
_EVERY_SAMPLE_GROUPS = (mtdata2.UTC_TIME, mtdata2.PACKET_COUNTER, mtdata2.SAMPLE_TIME_FINE,
                        mtdata2.SAMPLE_TIME_COARSE, mtdata2.STATUS_BYTE, mtdata2.STATUS_WORD)


class RawReplay(NamedTuple):
    """A recorded byte stream ready to replay."""

    frames: list  # (frame bytes, recording time of the frame or None, sample index or None)
    legacy_configuration: dict | None  # the Configuration of a legacy stream (the device to answer as)
    counter_span: int  # packet counts per loop (0: replayed as recorded, legacy)
    ticks_span: int  # SampleTimeFine ticks per loop
    data_ids: list  # the MTData2 data ids seen, in order


def prepare_raw(raw: bytes, rate_hz: float) -> RawReplay:
    """Raw replay: each recorded frame with its time and sample index (``stream.messages`` decodes)."""
    out = []
    index = 0
    last_ticks = None
    last_counter = None
    t_rel = 0.0
    seen_ids: dict[int, None] = {}
    cfg = None
    counters = []
    for msg in stream.messages(raw):
        f = msg.frame
        wire = codec.encode_frame(f)
        t_s = sample = None
        if f.mid == CONFIGURATION and msg.legacy is not None:
            _, _, cfg = stream.legacy_layout(f.data)
        elif f.mid == MTDATA and msg.packets is not None and stream.inertial(msg.packets) is not None:
            counter = msg.packets.get("PacketCounter")
            if index:
                step = 1 if counter is None or last_counter is None else stream.counter_step(counter, last_counter)
                t_rel += max(step, 1) * msg.legacy_period_s
            last_counter = counter
            t_s, sample = t_rel, index
            index += 1
        elif f.mid == MTDATA2 and msg.packets is not None:
            for p in mtdata2.parse(f.data):
                seen_ids.setdefault(p.data_id, None)
            if msg.packets.get("PacketCounter") is not None:
                counters.append(msg.packets["PacketCounter"])
            ticks = msg.packets.get("SampleTimeFine")
            if stream.inertial(msg.packets) is not None and ticks is not None:
                if last_ticks is not None:
                    step = stream.tick_step(ticks, last_ticks)
                    if step == 0:
                        out.append((wire, None, None))
                        continue
                    t_rel += step / stream.TICKS_PER_S
                last_ticks = ticks
                t_s, sample = t_rel, index
                index += 1
        out.append((wire, t_s, sample))
    if not any(s is not None for _, _, s in out):
        raise ValueError("the recording's raw bytes hold no data message with inertial data to replay "
                         "(legacy MTData needs the device's Configuration message in the stream)")
    if cfg is not None:
        return RawReplay(out, cfg, 0, 0, [])  # legacy frames are replayed as recorded, also when looping
    counter_span = stream.counter_step(counters[-1], counters[0]) + 1 if counters else 0
    ticks_span = int(round((t_rel + 1.0 / rate_hz) * stream.TICKS_PER_S))
    return RawReplay(out, None, counter_span, ticks_span, list(seen_ids))


def recorded_outputs(data_ids, rate_hz: float) -> list[tuple[int, int]]:
    """What the recorded device was configured to output (an empty SetOutputConfiguration reports it)."""
    rate = int(round(rate_hz))
    return [(did, mtdata2.EVERY_SAMPLE if did & mtdata2.GROUP_MASK in _EVERY_SAMPLE_GROUPS else rate)
            for did in data_ids if did & mtdata2.GROUP_MASK in mtdata2.PACKETS]


class Playback:
    """The position in the recording (or raw stream) and the loops done; ``next_due`` / ``advance``."""

    def __init__(self, recording, raw: RawReplay | None, loop: bool):
        self.recording = recording
        self.raw = raw
        self.loop = loop
        self.index = 0  # next recording sample (or raw frame)
        self.t_s = 0.0  # time of the next frame, recording clock (resampling)
        self.loop_offset = 0.0  # recording time added per completed loop
        self.loops = 0
        self._last_raw_t = 0.0
        self._t_rec: list[float] | None = None
        self.rows: tuple[list, list, list] = ([], [], [])

    def _raw_span(self) -> float:
        ts = [t for _, t, _ in self.raw.frames if t is not None]
        return ts[-1] if ts else 0.0

    def decimation(self, rate_hz: float) -> int:
        """N when the output rate is the recording's divided by a whole N (within 2 %), else 0 (resample)."""
        rec_rate = getattr(self.recording, "rate_hz", math.nan)
        if not math.isfinite(rec_rate) or rec_rate <= 0:
            return 0
        ratio = rec_rate / rate_hz
        step = round(ratio)
        return step if step >= 1 and abs(ratio - step) <= 0.02 * step else 0

    def next_due(self, rate_hz: float) -> tuple[float | None, Any]:
        """(recording time of the next frame, what to send) or (None, None) when the recording is over."""
        rec = self.recording
        if self.raw is not None:
            frames = self.raw.frames
            if self.index >= len(frames):
                if not self.loop:
                    return None, None
                self.loop_offset = self.loop_offset + self._raw_span() + 1.0 / rate_hz
                self.loops += 1
                self.index = 0
            frame, t_s, sample = frames[self.index]
            t_s = self._last_raw_t if t_s is None else t_s + self.loop_offset
            return t_s, ("raw", frame, sample)
        t_s = self.t_s
        if self._t_rec is None:  # the recording as plain Python numbers, once (numpy scalars pack slowly)
            self._t_rec = (np.asarray(rec.t_s, dtype=float) - float(rec.t_s[0])).tolist()
            self.rows = (np.asarray(rec.gyr_rad_s, dtype=float).tolist(),
                         np.asarray(rec.acc_m_s2, dtype=float).tolist(),
                         encoder.field_to_au(rec.mag, getattr(rec, "mag_unit", "a.u.")).tolist())
        t_rec = self._t_rec
        n = len(t_rec)
        span = t_rec[-1] + 1.0 / max(rec.rate_hz, 1e-9) if math.isfinite(rec.rate_hz) else t_rec[-1]
        step = self.decimation(rate_hz)
        if self.index >= n or (not step and (t_s - self.loop_offset) > t_rec[-1] + 1e-9):
            if not self.loop:
                return None, None
            self.loop_offset = self.loop_offset + span
            self.index = 0
        if step:
            # the output rate is the recording's (or a whole fraction of it): every step-th sample, at its
            # own recorded time, so that each is written once and a gap in the recording stays a gap
            idx = self.index
            return t_rec[idx] + self.loop_offset, ("sample", idx)
        t_local = t_s - self.loop_offset + 1e-9
        # the latest recording sample at or before this output time (playback moves forward: a short walk)
        idx = max(self.index - 1, 0)
        while idx + 1 < n and t_rec[idx + 1] <= t_local:
            idx += 1
        return t_s, ("sample", idx)

    def advance(self, what, rate_hz: float) -> None:
        if what[0] == "raw":
            _, t_s, _ = self.raw.frames[self.index]
            if t_s is not None:
                self._last_raw_t = t_s + self.loop_offset
            self.index += 1
            return
        step = self.decimation(rate_hz)
        if step:
            self.index = what[1] + step
            self.t_s = self._t_rec[what[1]] + self.loop_offset + 1.0 / rate_hz
        else:
            self.index = what[1] + 1
            self.t_s += 1.0 / rate_hz
