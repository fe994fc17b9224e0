"""The parser's resynchronisation: what it recovers depends on the bytes, never on the read sizes, and a
garbage candidate whose checksum passes by chance loses to the real frames it overlaps (codec's rule)."""
from __future__ import annotations

import random
from pathlib import Path

from hypothesis import given, settings, strategies as st

from bridge.xsens import codec

from xbus_streams import big_frames_with_junk, flood_then_frames, fuzz, parse_in_chunks, recovered

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "xsens"
RECORDED = [codec.encode_frame(f) for f in codec.parse_stream((FIXTURES / "1" / "output.bin").read_bytes())]


def test_big_frames_each_followed_by_a_junk_byte_are_all_recovered_at_any_read_size():
    # the stream: 510 frames of 2048 data bytes, one junk byte after each, preamble-like bytes
    # inside (here: one valid small frame and stray preambles per frame). Before: 0–64 of 510 with reads
    # of 512 bytes or more, 510 with 1-byte reads
    wire, real = big_frames_with_junk(510, seed=3, fake_headers="embedded")
    for sizes in ([512], [4096], [len(wire)], [1, 511, 2048, 7]):
        assert recovered(parse_in_chunks(codec.FrameParser, wire, sizes), real) == (510, 0), sizes


def test_big_frames_full_of_fake_headers_are_all_recovered():
    # fake headers FA FF at every fourth byte: many pass their checksum by chance and claim bytes past
    # the frame they sit in; the real frame, and nothing else, must come out
    wire, real = big_frames_with_junk(60, seed=4, fake_headers="dense")
    whole = parse_in_chunks(codec.FrameParser, wire, [len(wire)])
    assert recovered(whole, real) == (60, 0)
    assert parse_in_chunks(codec.FrameParser, wire, [1]) == whole


def test_a_garbage_candidate_in_a_flood_does_not_swallow_the_frames_after_it():
    for seed in range(20):
        wire, real = flood_then_frames(RECORDED[:30], flood_bytes=random.Random(seed).randint(1, 3000), seed=seed)
        parser = codec.FrameParser()
        got = parser.feed(wire) + parser.flush()
        assert recovered(got, real) == (30, 0), seed
        assert parser.overlapped >= 1  # the crafted garbage passed its checksum and lost


def test_a_frame_is_released_without_waiting_when_nothing_inside_it_looks_like_a_header():
    # latency: a clean MTi frame comes out as soon as its last byte is in
    parser = codec.FrameParser()
    clean = [f for f in RECORDED if b"\xfa" not in f[1:]]
    assert clean
    assert parser.feed(clean[0]) == [codec.decode(clean[0])]
    assert parser.pending == 0


def test_a_contested_frame_waits_for_the_next_frame_and_no_longer():
    # a frame whose data holds a plausible header claiming bytes past its end: held until the next
    # frame's bytes say whether it is followed by a frame
    data = bytes(20) + b"\xfa\xff\x36\x40" + bytes(10)
    first = codec.encode(0x36, data)
    second = next(f for f in RECORDED if b"\xfa" not in f[1:])
    parser = codec.FrameParser()
    assert parser.feed(first) == []
    assert parser.feed(second) == [codec.decode(first), codec.decode(second)]


def _stream(kind: str, seed: int) -> tuple[bytes, list[bytes]]:
    if kind == "junk":
        return big_frames_with_junk(12, seed=seed, fake_headers=random.Random(seed).choice(("dense", "embedded", "sparse")))
    if kind == "flood":
        return flood_then_frames(RECORDED[:20], flood_bytes=500 + seed % 700, seed=seed)
    rng = random.Random(seed)  # recorded frames with random damage between them
    out = bytearray()
    for f in RECORDED[:60]:
        r = rng.random()
        if r < 0.1:
            out += bytes(rng.choice((0xFA, 0xFF, rng.getrandbits(8))) for _ in range(rng.randint(1, 40)))
        elif r < 0.15:
            out += f[: rng.randint(1, len(f) - 1)]
            continue
        out += f
    return bytes(out), RECORDED[:60]


@settings(max_examples=120, deadline=None)
@given(st.sampled_from(("junk", "flood", "damage")), st.integers(0, 10_000),
       st.lists(st.integers(1, 3000), min_size=1, max_size=40))
def test_the_frames_recovered_do_not_depend_on_the_chunking(kind, seed, sizes):
    wire, _ = _stream(kind, seed)
    whole = codec.parse_stream(wire)
    parser = codec.FrameParser()
    got = []
    i = k = 0
    while i < len(wire):
        got += parser.feed(wire[i : i + sizes[k % len(sizes)]])
        i += sizes[k % len(sizes)]
        k += 1
        assert got == whole[: len(got)]  # what came out so far is final: a prefix of the whole answer
    got += parser.flush()
    assert got == whole


def test_fuzzer_a_few_thousand_corrupted_streams():
    # the bounded fuzzer (benchmarks/bench_xbus.py --fuzz runs 10^5): no exception, nothing emitted that
    # was not on the wire with a valid checksum, the same frames at two chunkings, bounded memory
    totals = fuzz(2000, seed=13)
    assert totals["streams"] == 2000 and totals["frames"] > 0
    assert totals["not_on_wire"] == 0 and totals["chunking_differs"] == 0
    assert totals["max_pending"] <= codec.MAX_LOOKAHEAD_BYTES


def test_a_frame_whose_checksum_byte_is_a_preamble_waits_for_one_byte_only():
    # the checksum byte 0xFA could start a frame: the next byte (not the bus id) says it does not
    data = next(bytes([k]) + bytes(6) for k in range(256) if codec.encode(0x36, bytes([k]) + bytes(6))[-1] == 0xFA)
    frame = codec.encode(0x36, data)
    parser = codec.FrameParser()
    assert parser.feed(frame) == []
    assert parser.feed(b"\xfa") == [codec.decode(frame)]
