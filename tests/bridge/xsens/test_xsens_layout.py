"""The stream's own data frame read by one struct (``layout.FrameLayout``, ``FrameParser.feed_known``): the same
samples as the general path, the same frames at any read size and through any damage."""
from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from bridge.xsens import codec, mtdata2
from bridge.xsens.layout import FrameLayout
from bridge.xsens.samples import SampleBuilder

from xbus_streams import corrupt

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "xsens"


def _read(layout: FrameLayout, frame: codec.Frame):
    wire = codec.encode_frame(frame)
    return layout.read(wire, 0) if len(wire) == layout.size else None


def _recorded(name: str) -> list[codec.Frame]:
    return codec.parse_stream((FIXTURES / name / "output.bin").read_bytes())


def _stream_layout(frames: list[codec.Frame]) -> FrameLayout:
    """The layout of most of the stream's data frames (recording 1 has four, GNSS ones among them)."""
    from collections import Counter

    length = Counter(len(f.data) for f in frames).most_common(1)[0][0]
    return FrameLayout.compile(next(f for f in frames if len(f.data) == length))


def _same(a, b) -> bool:
    """Field by field, NaN equal to NaN (an absent magnetic field)."""
    fa, fb = [getattr(a, k) for k in a.__slots__], [getattr(b, k) for k in b.__slots__]
    flat = lambda fs: [x for f in fs for x in (f if isinstance(f, tuple) else (f,))]  # noqa: E731
    return all(x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
               for x, y in zip(flat(fa), flat(fb), strict=True))


def test_a_recorded_stream_read_by_its_layout_gives_the_general_paths_samples():
    frames = _recorded("1")  # float32 IMU packets, with UtcTime, DeltaV, DeltaQ the builder does not use
    layout = _stream_layout(frames)
    general, fast = SampleBuilder(rate_hz=100), SampleBuilder(rate_hz=100)
    compared = 0
    for f in frames:
        values = _read(layout, f)
        want = general.build(mtdata2.decode(f.data)) if f.mid == mtdata2.MTDATA2 else None
        if values is None:  # another layout or message: the general path, into the same builder (as the session)
            assert want is None or len(f.data) != layout.data_length
            if f.mid == mtdata2.MTDATA2:
                fast.build(mtdata2.decode(f.data))
            continue
        got = fast.build_values(*values)
        assert (got is None) == (want is None)
        if got is not None:
            assert _same(got, want)
            compared += 1
    assert compared >= 70 and fast.missing == general.missing


def test_fixed_point_and_non_inertial_frames_keep_the_general_path():
    # recordings 2 and 3 carry FP12.20 / FP16.32 vectors (decoded to floats by mtdata2), 5 no IMU packets
    for name in ("2", "3", "5"):
        assert all(FrameLayout.compile(f) is None for f in _recorded(name)), name
    assert FrameLayout.compile(codec.Frame(0x36, b"")) is None


def _normalised(items, layout) -> list:
    """Frames the layout reads as what it reads them to, so that both paths' outputs compare."""
    out = []
    for item in items:
        if isinstance(item, codec.Frame):
            values = _read(layout, item)
            out.append(values if values is not None else item)
        else:
            out.append(item)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_feed_known_recovers_what_feed_does_at_any_read_size_through_damage(seed):
    rng = random.Random(seed)
    recorded = _recorded("1")
    real = [codec.encode_frame(f) for f in recorded]
    layout = _stream_layout(recorded)
    wire = corrupt(rng, real * 3) if seed else b"".join(real * 3)  # seed 0: clean, frames back to back
    results, taken = [], 0
    for known_path in (False, True):
        parser, got, i = codec.FrameParser(), [], 0
        while i < len(wire):
            step = rng.choice((1, 5, 69, 103, 206, 700, 4096))
            if known_path:
                known, frames = parser.feed_known(wire[i:i + step], layout)
                got += known + frames
                taken += len(known)
            else:
                got += parser.feed(wire[i:i + step])
            i += step
        got += parser.flush()
        results.append((_normalised(got, layout), parser.bytes_dropped, parser.bad_checksums, parser.frames))
    assert results[0] == results[1]
    assert len(results[0][0]) >= (300 if seed == 0 else 200)
    assert taken >= 10  # the struct path read frames (not all: other layouts stop it until the next read)


def test_a_stream_of_one_layout_is_read_by_its_struct_whatever_the_read_sizes():
    recorded = _recorded("1")
    layout = _stream_layout(recorded)
    wire = [codec.encode_frame(f) for f in recorded if len(f.data) == layout.data_length]
    # frames whose checksum byte is a preamble, or that hold one before the bus id, go by the general rule
    plain = [w for w in wire if w[-1] != codec.PREAMBLE and b"\xfa\xff" not in w[1:]]
    stream = b"".join(plain)
    for step in (1, 7, layout.size, 3 * layout.size + 5, len(stream)):
        parser, known = codec.FrameParser(), []
        for i in range(0, len(stream), step):
            k, frames = parser.feed_known(stream[i:i + step], layout)
            assert frames == []
            known += k
        assert known == [layout.read(w, 0) for w in plain] and parser.pending == 0, step
