"""The compiled common case (``fastread``) against the Python path it short-cuts: two sessions read the same bytes
cut into the same reads, one with a ``SampleBlock`` (compiled, falling back to Python for what it does not take),
one without (Python alone); they must give the same samples, field by field and bit for bit, the same events
and the same counters, on recorded MTi streams and synthetic ones, cut at random and damaged at random."""
from __future__ import annotations

import math
import os
import random
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.xsens import fastread, mtdata2
from bridge.xsens.samples import ImuSample
from bridge.xsens.session import MtiSession

from xbus_streams import corrupt

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "xsens"


def _session(mounting=None) -> MtiSession:
    s = MtiSession("/dev/null-test", rate_hz=400.0, q_body_from_sensor=mounting, stall_timeout_s=1e9,
                   reconnect_after_stall_s=0)
    return s


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def _sample_key(s) -> tuple:
    """Every field, floats by their bits (NaN payloads aside: every NaN the same)."""
    f = lambda v: b"nan" if v != v else _bits(v)  # noqa: E731
    return (f(s[0]), s[1], tuple(map(f, s[2])), tuple(map(f, s[3])), tuple(map(f, s[4])), int(s[5]), bool(s[6]),
            int(s[7]))


def _run(wire: bytes, cuts: list[int], fast: bool, mounting=None) -> tuple[list, list, dict]:
    """Feed ``wire`` in reads of the sizes ``cuts`` (cycled) to a session; its samples, events and counters."""
    session = _session(mounting)
    r, w = os.pipe()
    os.set_blocking(r, False)
    session._ser, session._fd = object(), r  # as connected: poll() reads the pipe
    block = fastread.SampleBlock() if fast else None
    samples, events = [], []
    taken = 0
    try:
        i, k = 0, 0
        while i < len(wire):
            step = cuts[k % len(cuts)]
            k += 1
            os.write(w, wire[i:i + step])
            i += step
            items = session.poll(0.0, True, block)
            if block is not None:
                taken += block.n
                for j in range(block.n):
                    samples.append((float(block.t_s[j]), int(block.counter[j]),
                                    tuple(map(float, block.gyr_rad_s[j])), tuple(map(float, block.acc_m_s2[j])),
                                    tuple(map(float, block.mag[j])), int(block.status_word[j]),
                                    bool(block.clipping[j]), 0))
            for item in items:
                if isinstance(item, ImuSample):
                    samples.append(tuple(getattr(item, k) for k in item.__slots__))
                else:
                    events.append((item.kind, item.message))
    finally:
        os.close(r)
        os.close(w)
        session._ser = session._fd = None
    b, p = session.builder, session.parser
    counters = {"samples": b.samples, "gap_events": b.gap_events, "missing": b.missing,
                "corrupt": b.corrupt_frames, "implausible": b.implausible, "resets": b.counter_resets,
                "time_resets": b.time_resets, "frames": p.frames, "bad": p.bad_checksums, "dropped": p.bytes_dropped,
                "pending": p.pending}
    return [_sample_key(s) for s in samples], events, {**counters, "taken": taken}


def _check_same(wire: bytes, cuts: list[int], mounting=None) -> int:
    want_s, want_e, want_c = _run(wire, cuts, False, mounting)
    got_s, got_e, got_c = _run(wire, cuts, True, mounting)
    taken = got_c.pop("taken")
    want_c.pop("taken")
    assert len(got_s) == len(want_s)
    for k, (g, w) in enumerate(zip(got_s, want_s)):
        assert g == w, f"sample {k} differs"
    assert got_e == want_e
    assert got_c == want_c
    return taken


def _synthetic(n: int, seed: int, fmt: int = mtdata2.FLOAT32, mag: bool = True, counter0: int = 65500,
               ticks0: int = (1 << 32) - 300) -> bytes:
    """n frames as the daemon configures an MTi (counter, SampleTimeFine, StatusWord, acc, gyr, mag), at
    400 Hz, through a counter wrap and a SampleTimeFine wrap, with clipping flags now and then."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        acc = tuple(rng.uniform(-30, 30) for _ in range(3))
        gyr = tuple(rng.uniform(-10, 10) for _ in range(3))
        packets = [(mtdata2.PACKET_COUNTER, (counter0 + i) % 65536),
                   (mtdata2.SAMPLE_TIME_FINE, (ticks0 + 25 * i) % (1 << 32)),
                   (mtdata2.STATUS_WORD, 0x3 | (0x100 if rng.random() < 0.05 else 0)),
                   (mtdata2.ACCELERATION | fmt, acc), (mtdata2.RATE_OF_TURN | fmt, gyr)]
        if mag:
            packets.append((mtdata2.MAGNETIC_FIELD | fmt, tuple(rng.uniform(-1.5, 1.5) for _ in range(3))))
        out.append(mtdata2.encode_frame(packets))
    return b"".join(out)


def _frames(wire: bytes) -> list[bytes]:
    from bridge.xsens import codec

    return [codec.encode_frame(f) for f in codec.parse_stream(wire)]


@pytest.mark.parametrize("fmt", [mtdata2.FLOAT32, mtdata2.FLOAT64])
def test_a_clean_stream_is_taken_by_the_compiled_path_with_the_python_paths_samples(fmt):
    wire = _synthetic(600, seed=1, fmt=fmt)
    taken = _check_same(wire, [5 * 60 + 7, 61, 900])
    assert taken > 500  # (all but the stream's start, which sets the builder's references)


def test_a_mounting_that_is_not_an_axis_permutation_gives_the_same_body_frame_values():
    wire = _synthetic(300, seed=2)
    half = math.sqrt(0.5)
    assert _check_same(wire, [333, 47], mounting=(math.cos(0.3), 0.2, math.sin(0.3) * 0.9, 0.1)) > 250
    assert _check_same(wire, [333], mounting=(half, 0.0, 0.0, half)) > 250  # z up turned 90°: a permutation


def test_without_a_magnetometer_the_field_is_nan_in_both():
    assert _check_same(_synthetic(200, seed=3, mag=False), [401]) > 150


def test_implausible_values_counter_jumps_and_clock_steps_fall_back_to_python():
    frames = _frames(_synthetic(400, seed=4))
    rng = random.Random(4)
    odd = []
    for i, f in enumerate(frames):
        if i % 37 == 5:
            continue  # a counter jump (a lost sample)
        if i % 53 == 7:  # an accelerometer value beyond the sensor's range, checksum kept valid
            f = _with_packet(f, mtdata2.ACCELERATION, (500.0, 0.0, 0.0))
        if i == 200:
            odd.append(_with_packet(f, mtdata2.SAMPLE_TIME_FINE, 5))  # the clock jumps back: a restart
            continue
        odd.append(f)
        if rng.random() < 0.02:
            odd.append(f)  # a repeated frame: counter step 0
    wire = b"".join(odd)
    assert _check_same(wire, [250, 1000, 77]) > 200


def _with_packet(frame: bytes, group: int, value) -> bytes:
    """The frame with one packet's value replaced (its checksum made valid again)."""
    from bridge.xsens import codec

    f = codec.decode(frame)
    packets = [(p.data_id, value if p.data_id & mtdata2.GROUP_MASK == group else p.value)
               for p in mtdata2.parse(f.data)]
    return mtdata2.encode_frame(packets)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 32 - 1), cuts=st.lists(st.integers(1, 700), min_size=1, max_size=6),
       damaged=st.booleans())
def test_random_reads_of_a_damaged_stream_give_the_same_samples(seed, cuts, damaged):
    frames = _frames(_synthetic(150, seed=seed % 1000))
    wire = corrupt(random.Random(seed), frames) if damaged else b"".join(frames)
    _check_same(wire, cuts)


def _recorded_check(folder: Path, seed: int) -> int:
    wire = (folder / "output.bin").read_bytes()
    rng = random.Random(seed)
    taken = _check_same(wire, [rng.randint(1, 900) for _ in range(5)])
    _check_same(corrupt(rng, _frames(wire)), [rng.randint(1, 400) for _ in range(5)])
    return taken


@pytest.mark.parametrize("name", ["1", "2", "3", "5"])
def test_the_recorded_mti_streams_give_the_same_samples_cut_and_damaged(name):
    taken = _recorded_check(FIXTURES / name, seed=int(name))
    if name == "1":  # float32 with counter and SampleTimeFine: the compiled path takes most frames (folders 2
        assert taken > 40  # and 3 are fixed-point, 5 mixes layouts: the Python path's)


@pytest.mark.shared
@pytest.mark.parametrize("name", ["1", "2", "3", "5"])
def test_the_shared_mti_streams_give_the_same_samples_cut_and_damaged(shared_dir, name):
    _recorded_check(shared_dir / "data" / "xsens" / name, seed=100 + int(name))
