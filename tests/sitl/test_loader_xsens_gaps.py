"""The Xsens loader counts lost samples by the driver's rule: a packet counter the elapsed device time cannot
explain (a frame that passed its 8-bit checksum by chance) is a corrupt frame, not thousands of lost samples."""
from __future__ import annotations

import numpy as np

from bridge.xsens import mtdata2
from sitl.loaders import load

PC, STF = mtdata2.data_id("PacketCounter"), mtdata2.data_id("SampleTimeFine")
ACC, GYR = mtdata2.data_id("Acceleration"), mtdata2.data_id("RateOfTurn")
UTC = mtdata2.data_id("UtcTime")
PERIOD_TICKS = 25  # 400 Hz


def _frame(counter: int, ticks: int) -> bytes:
    return mtdata2.encode_frame([(PC, counter), (STF, ticks), (ACC, (0.0, 0.0, 9.81)), (GYR, (0.01, 0.0, 0.0))])


def _write(tmp_path, frames: list[bytes]):
    path = tmp_path / "crafted.bin"
    path.write_bytes(b"".join(frames))
    return load(str(path))


def _clean(n: int, counter0: int = 29_000, ticks0: int = 1_000_000) -> list[tuple[int, int]]:
    return [((counter0 + k) % 65536, ticks0 + PERIOD_TICKS * k) for k in range(n)]


def test_a_clean_recording_with_dropped_frames_counts_exactly_those(tmp_path):
    rows = _clean(400)
    kept = rows[:100] + rows[103:250] + rows[257:]  # 3, then 7 frames lost on the line
    rec = _write(tmp_path, [_frame(c, t) for c, t in kept])
    assert rec.meta["packet_counter_gaps"] == 10
    assert rec.meta["corrupt_frames"] == 0


def test_implausible_counter_jumps_are_corrupt_frames_not_losses(tmp_path):
    rows = _clean(400)
    # the case: a frame whose counter "went back from 29337 to 11418" while its clock went on
    c, t = rows[120]
    rows[120] = (11_418, t)
    # a counter far ahead of what 2.5 ms of device time allows
    c, t = rows[300]
    rows[300] = ((c + 20_000) % 65536, t)
    kept = rows[:200] + rows[205:]  # and 5 frames really lost
    rec = _write(tmp_path, [_frame(c, t) for c, t in kept])
    assert rec.meta["corrupt_frames"] == 2
    assert rec.meta["packet_counter_gaps"] == 5  # (the plain counter differences said 85,536 + …)
    assert len(rec.t_s) == len(kept)  # the frames stay: only the loss count changes


def test_a_gnss_only_message_takes_a_count_and_is_not_a_loss(tmp_path):
    frames = []
    for k, (c, t) in enumerate(_clean(200)):
        if k % 50 == 25:  # a message without inertial data (the MTi-G's GNSS messages) takes this count
            frames.append(mtdata2.encode_frame([(PC, c), (STF, t), (UTC, dict(ns=0, year=2026, month=12, day=16, hour=14,
                                                                         minute=0, second=0, flags=0))]))
        else:
            frames.append(_frame(c, t))
    rec = _write(tmp_path, frames)
    assert rec.meta["packet_counter_gaps"] == 0
    np.testing.assert_allclose(np.diff(rec.t_s).max(), 2 * PERIOD_TICKS / 10_000, atol=1e-12)
