"""XBus framing: checksums, extended length, and a parser that survives damaged streams."""
from __future__ import annotations

import random
from pathlib import Path

import pytest

from bridge.xsens import codec

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "xsens"


def _recorded_frames() -> list[bytes]:
    frames = []
    for folder in sorted(FIXTURES.iterdir()):
        if (folder / "output.bin").is_file():
            stream = (folder / "output.bin").read_bytes()
            frames += [codec.encode_frame(f) for f in codec.FrameParser().feed(stream)]
    assert frames, f"no recorded frames under {FIXTURES}: the tests below would check nothing"
    return frames


FRAMES = _recorded_frames()


def test_known_frames_encode_as_documented():
    assert codec.encode(0x30) == bytes.fromhex("FAFF3000D1")  # GoToConfig, MT0101P's example
    assert codec.encode(0x10) == bytes.fromhex("FAFF1000F1")  # GoToMeasurement
    assert codec.encode(0x3F) == bytes.fromhex("FAFF3F00C2")  # WakeUpAck


def test_extended_length_frames_round_trip():
    data = bytes(range(256)) * 4 + b"\x01\x02"
    wire = codec.encode(0x36, data)
    assert wire[3] == 0xFF and (wire[4] << 8 | wire[5]) == len(data)
    assert codec.FrameParser().feed(wire) == [codec.Frame(0x36, data)]
    assert sum(wire[1:]) % 256 == 0
    with pytest.raises(ValueError, match="at most 2048"):
        codec.encode(0x36, bytes(2049))


def test_byte_by_byte_equals_all_at_once():
    stream = b"".join(FRAMES)
    parser = codec.FrameParser()
    one = [f for b in stream for f in parser.feed(bytes((b,)))]
    assert one == codec.FrameParser().feed(stream)
    assert len(one) == len(FRAMES) == 400


def _damage(rng: random.Random):
    """The recorded frames with damage at random places; returns (wire, intact frames in order)."""
    out = bytearray()
    intact = []
    for k, frame in enumerate(FRAMES):
        r = rng.random()
        if r < 0.05:  # garbage before the frame, rich in preambles and fake headers
            junk = bytearray(rng.getrandbits(8) for _ in range(rng.randint(1, 80)))
            for _ in range(rng.randint(0, 3)):
                at = rng.randrange(len(junk))
                junk[at : at + 4] = bytes((0xFA, 0xFF, rng.getrandbits(8), rng.getrandbits(8)))
            out += junk
        elif r < 0.08:  # a flipped byte (header or body)
            f = bytearray(frame)
            f[rng.randrange(len(f))] ^= rng.randint(1, 255)
            out += f
            continue
        elif r < 0.11:  # cut: the tail or the head of the frame missing
            cut = rng.randint(1, len(frame) - 1)
            out += frame[:cut] if rng.random() < 0.7 else frame[cut:]
            continue
        elif r < 0.12:  # a length that lies (extended, long)
            f = bytearray(frame)
            f[3:4] = bytes((0xFF, 0x07, 0xF0))
            out += f
            continue
        out += frame
        intact.append(frame)
    return bytes(out), intact


@pytest.mark.parametrize("seed", range(120))
def test_damaged_stream_recovers_every_intact_frame(seed):
    rng = random.Random(seed)
    wire, intact = _damage(rng)
    parser = codec.FrameParser()
    got = []
    i = 0
    while i < len(wire):
        step = rng.choice((1, 7, 100, 1000, 100_000))
        got += parser.feed(wire[i : i + step])
        i += step
    got += parser.flush()
    encoded = [codec.encode_frame(f) for f in got]
    for raw in encoded:  # every emitted frame was on the wire, with a checksum that holds
        assert raw in wire and sum(raw[1:]) % 256 == 0
    recovered = [raw for raw in encoded if raw in set(FRAMES)]
    assert recovered == intact, f"seed {seed}: {len(intact) - len(recovered)} intact frames lost"
    assert parser.bad_checksums > 0 or len(intact) == len(FRAMES)


def test_garbage_yields_nothing_and_is_counted_as_dropped():
    junk = random.Random(1).randbytes(200_000)
    parser = codec.FrameParser()
    assert parser.feed(junk) + parser.flush() == []
    assert parser.bytes_dropped == len(junk) and parser.pending == 0


def test_preamble_rich_garbage_passes_no_more_than_the_checksum_allows():
    rng = random.Random(2)
    junk = bytes(rng.choice((0xFA, 0xFF, 0x36, 0x00, rng.getrandbits(8))) for _ in range(200_000))
    parser = codec.FrameParser()
    frames = parser.feed(junk) + parser.flush()
    for f in frames:  # what passes an 8-bit checksum by chance must really be such a frame on the wire
        assert codec.encode_frame(f) in junk
    candidates = junk.count(b"\xfa\xff")
    assert len(frames) < candidates / 256  # one in 256 passes the checksum; the look-ahead rejects more


def test_truncated_frame_at_the_end_stays_pending_until_more_bytes_come():
    parser = codec.FrameParser()
    assert parser.feed(FRAMES[0][:-1]) == []
    assert parser.pending == len(FRAMES[0]) - 1
    assert parser.feed(FRAMES[0][-1:]) == [codec.FrameParser().feed(FRAMES[0])[0]]
