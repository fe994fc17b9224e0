"""Property-based round trips: encode then decode gives back the same frames, packets and legacy fields."""
from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.xsens import codec, legacy, mtdata2

NUM_GROUPS = [g for g, (_, kind, _) in mtdata2.PACKETS.items() if kind in ("num", "latlon")]


def _number(fmt):
    """Numbers exactly representable in a format, so that the round trip must be exact."""
    if fmt == mtdata2.FLOAT32:
        return st.floats(width=32, allow_nan=False, allow_infinity=False)
    if fmt == mtdata2.FLOAT64:
        return st.floats(allow_nan=False, allow_infinity=False)
    if fmt == mtdata2.FP1220:
        return st.integers(-(1 << 31), (1 << 31) - 1).map(lambda i: i / float(1 << 20))
    return st.integers(-(1 << 47), (1 << 47) - 1).map(lambda i: i / float(1 << 32))


@st.composite
def packets(draw):
    group = draw(st.sampled_from(list(mtdata2.PACKETS) + [0x9990]))  # 0x9990: an id nobody knows
    if group not in mtdata2.PACKETS:
        return (group | draw(st.integers(0, 15)), draw(st.binary(max_size=40)))
    name, kind, count = mtdata2.PACKETS[group]
    if kind in ("num", "latlon"):
        fmt = draw(st.integers(0, 3))
        did = group | fmt | draw(st.sampled_from([mtdata2.ENU, mtdata2.NED, mtdata2.NWU]))
        nums = draw(st.lists(_number(fmt), min_size=count, max_size=count))
        if kind == "latlon":
            return (did, {"lat": nums[0], "lon": nums[1]})
        return (did, nums[0] if count == 1 else tuple(nums))
    if kind == "u8":
        return (group, draw(st.integers(0, 0xFF)))
    if kind == "u16":
        return (group, draw(st.integers(0, 0xFFFF)))
    if kind == "u32":
        return (group, draw(st.integers(0, 0xFFFFFFFF)))
    if kind == "u64":
        return (group, draw(st.integers(0, (1 << 64) - 1)))
    if kind == "u16x3":
        return (group, tuple(draw(st.lists(st.integers(0, 0xFFFF), min_size=3, max_size=3))))
    if kind == "raw10":
        signed = draw(st.integers(0, 1))
        lo, hi = (-(1 << 15), (1 << 15) - 1) if signed else (0, 0xFFFF)
        v = draw(st.lists(st.integers(lo, hi), min_size=10, max_size=10))
        return (group | signed, {"acc": tuple(v[0:3]), "gyr": tuple(v[3:6]), "mag": tuple(v[6:9]), "temp": v[9]})
    raw = draw(st.binary(min_size=8, max_size=8 + 4 * 20).filter(lambda b: len(b) % 4 == 0)) if kind == "satinfo" \
        else draw(st.binary(min_size={"utc": 12, "pvt": 94}[kind], max_size={"utc": 12, "pvt": 94}[kind]))
    return (group, mtdata2.decode(mtdata2.encode_packets([(group, raw)]))[name])


def _same(a, b):
    if isinstance(a, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


@settings(max_examples=300, deadline=None)
@given(st.lists(packets(), max_size=12))
def test_mtdata2_encode_then_decode_returns_the_same_packets(items):
    data = mtdata2.encode_packets(items)
    if len(data) > 2048:
        return
    frame = codec.decode(codec.encode(0x36, data))
    assert frame.mid == 0x36
    back = mtdata2.parse(frame.data)
    assert [p.data_id for p in back] == [d for d, _ in items]
    for p, (did, value) in zip(back, items):
        assert _same(p.value, value), (hex(did), p.value, value)
    # and the bytes are canonical: re-encoding what was decoded gives the same data
    assert mtdata2.encode_packets(back) == data


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=2048), st.integers(1, 64))
def test_frames_survive_any_chunking(bid, mid, data, chunk):
    wire = codec.encode(mid, data, bid) * 2
    parser = codec.FrameParser(bid=None)
    got = []
    for i in range(0, len(wire), chunk):
        got += parser.feed(wire[i : i + chunk])
    # a frame with a plausible header inside waits for the bytes after it (codec's rule 3): the end of
    # this finite input tells it that none come
    got += parser.flush()
    assert got == [codec.Frame(mid, data, bid)] * 2
    assert parser.pending == 0 and parser.bytes_dropped == 0


@st.composite
def legacy_formats(draw):
    mode = draw(st.integers(0, 0xFFFF)) & (0x0001 | 0x0002 | 0x0004 | 0x0008 | 0x0010 | 0x0020 | 0x0800 | 0x1000 | 0x4000)
    settings_ = (draw(st.integers(0, 3)) | (draw(st.integers(0, 2)) << 2) | (draw(st.integers(0, 7)) << 4)
                 | (draw(st.integers(0, 2)) << 8) | (draw(st.integers(0, 3)) << 10) | (draw(st.booleans()) << 31))
    return legacy.LegacyFormat(mode, settings_)


@settings(max_examples=200, deadline=None)
@given(legacy_formats(), st.randoms(use_true_random=False))
def test_legacy_encode_then_decode_returns_the_same_fields(fmt, rnd):
    data = bytes(rnd.getrandbits(8) for _ in range(fmt.data_length))
    if fmt._fmt == mtdata2.FLOAT32:
        # make every float32 a number (NaN payloads compare unequal)
        data = bytearray(data)
        for name, kind, count, off, _ in fmt.fields:
            if kind in ("num", "position"):
                for k in range(count):
                    struct.pack_into(">f", data, off + 4 * k, rnd.uniform(-1e6, 1e6))
        data = bytes(data)
    values = fmt.decode(data)
    assert fmt.encode(values) == data
    assert _same(fmt.decode(fmt.encode(values)), values)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=3000), st.lists(st.integers(1, 700), min_size=1, max_size=20))
def test_parser_emits_only_frames_that_were_on_the_wire_with_a_valid_checksum(junk, cuts):
    parser = codec.FrameParser(bid=None)
    got, i, k = [], 0, 0
    while i < len(junk):
        step = cuts[k % len(cuts)]
        got += parser.feed(junk[i : i + step])
        i, k = i + step, k + 1
    got += parser.flush()
    for f in got:
        raw = codec.encode_frame(f)
        assert raw in junk and sum(raw[1:]) % 256 == 0
    assert parser.pending == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=500).map(lambda b: b.replace(b"\xfa", b"\x00")), st.integers(0, 255),
       st.binary(max_size=300), st.binary(max_size=500), st.integers(1, 64))
def test_a_frame_behind_garbage_is_always_found(prefix, mid, data, suffix, chunk):
    # the garbage before it has no preamble, so nothing can start there; the garbage after it may
    frame = codec.encode(mid, data)
    wire = prefix + frame + suffix
    parser = codec.FrameParser()
    got = []
    for i in range(0, len(wire), chunk):
        got += parser.feed(wire[i : i + chunk])
    got += parser.flush()
    assert got[:1] == [codec.Frame(mid, data)]
