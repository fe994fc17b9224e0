"""Crafted XBus byte streams for the parser's resynchronisation tests, the fuzzer and bench_xbus.py.

Each builder returns ``(wire, frames)``: the bytes and the real frames in them, in order, so a test can
say which real frames a parser recovered and which garbage it let through.
"""
from __future__ import annotations

import random

from bridge.xsens import codec


def big_frames_with_junk(n_frames: int = 510, seed: int = 0, fake_headers: str = "dense") -> tuple[bytes, list[bytes]]:
    """Frames of 2048 data bytes, each followed by one junk byte, with preamble-like bytes inside.

    ``fake_headers``: "dense" puts ``FA FF mid len`` at every fourth byte of the data (many of them pass
    their checksum by chance, and those near the end claim bytes past the frame); "embedded" puts one
    complete valid small frame and a few preambles in random data; "sparse" puts a preamble and bus id
    every ~64 bytes.
    """
    rng = random.Random(seed)
    wire = bytearray()
    frames = []
    for _ in range(n_frames):
        data = bytearray(rng.randbytes(2048))
        if fake_headers == "dense":
            for k in range(0, 2048 - 4, 4):
                data[k : k + 2] = b"\xfa\xff"
        elif fake_headers == "embedded":
            inner = codec.encode(0x36, rng.randbytes(rng.randint(0, 60)))
            at = rng.randrange(2048 - len(inner))
            data[at : at + len(inner)] = inner
            for _ in range(8):
                data[rng.randrange(2047)] = 0xFA
        else:
            for k in range(rng.randrange(64), 2046, 64):
                data[k : k + 2] = b"\xfa\xff"
        frame = codec.encode(0x36, bytes(data))
        frames.append(frame)
        wire += frame
        wire.append(rng.getrandbits(8))
    return bytes(wire), frames


def flood_then_frames(frames: list[bytes], flood_bytes: int, seed: int = 0) -> tuple[bytes, list[bytes]]:
    """A 0xFA/0xFF flood, then ``frames`` back to back; the flood's last bytes are a header whose checksum
    holds over the first real frame's bytes (the garbage candidate that would swallow it)."""
    rng = random.Random(seed)
    flood = bytearray(rng.choice((0xFA, 0xFF)) for _ in range(flood_bytes))
    stream = b"".join(frames)
    # a garbage header FA FF MID LEN right before the first real frame, its length ending inside that frame
    # (or in the second), its MID chosen so that its checksum holds: it overlaps the real frames
    length = rng.randrange(len(frames[0]) // 2, min(250, len(stream) - 1))
    body = stream[:length]
    cs = stream[length]
    mid = (-(0xFF + length + sum(body) + cs)) & 0xFF
    garbage = bytes((0xFA, 0xFF, mid, length))
    wire = bytes(flood) + garbage + stream
    assert sum(wire[len(flood) + 1 : len(flood) + 4 + length + 1]) % 256 == 0
    return wire, list(frames)


def recovered(frames: list[codec.Frame], real: list[bytes]) -> tuple[int, int]:
    """(real frames recovered, frames returned that are not real ones)."""
    wanted = set(real)
    got = [codec.encode_frame(f) for f in frames]
    hits = sum(1 for g in got if g in wanted)
    return hits, len(got) - hits


def parse_in_chunks(parser_cls, wire: bytes, sizes) -> list[codec.Frame]:
    """Feed ``wire`` to a new parser in chunks of the sizes given (cycled), then flush."""
    parser = parser_cls()
    out = []
    i = 0
    k = 0
    sizes = list(sizes)
    while i < len(wire):
        step = sizes[k % len(sizes)]
        out += parser.feed(wire[i : i + step])
        i += step
        k += 1
    return out + parser.flush()


def corrupt(rng: random.Random, frames: list[bytes]) -> bytes:
    """The frames with random damage: flipped bytes, cuts, insertions of garbage and of 0xFA/0xFF floods,
    lying lengths, duplicated and reordered pieces."""
    out = bytearray()
    for frame in frames:
        r = rng.random()
        f = bytearray(frame)
        if r < 0.05:
            f[rng.randrange(len(f))] ^= rng.randint(1, 255)
        elif r < 0.08:
            f = f[: rng.randint(1, len(f) - 1)] if rng.random() < 0.6 else f[rng.randint(1, len(f) - 1) :]
        elif r < 0.11:
            out += bytes(rng.choice((0xFA, 0xFF)) for _ in range(rng.randint(1, 300)))
        elif r < 0.14:
            junk = bytearray(rng.randbytes(rng.randint(1, 120)))
            for _ in range(rng.randint(0, 4)):
                at = rng.randrange(len(junk))
                junk[at : at + 4] = bytes((0xFA, 0xFF, rng.getrandbits(8), rng.getrandbits(8)))
            out += junk
        elif r < 0.15:
            f[3:4] = bytes((0xFF, rng.randint(0, 8), rng.getrandbits(8)))
        elif r < 0.16 and out:
            at = rng.randrange(len(out))
            out += out[at : at + rng.randint(1, 200)]
        out += f
    return bytes(out)


def fuzz(n_streams: int, seed: int = 0, frames: list[bytes] | None = None) -> dict[str, int]:
    """Parse ``n_streams`` corrupted streams at two random chunkings; the totals of what went wrong."""
    from pathlib import Path

    if frames is None:
        fixtures = Path(__file__).resolve().parents[2] / "fixtures" / "xsens"
        frames = []
        for folder in sorted(fixtures.iterdir()):
            if (folder / "output.bin").is_file():
                frames += [codec.encode_frame(f) for f in codec.parse_stream((folder / "output.bin").read_bytes())]
    rng = random.Random(seed)
    totals = {"streams": 0, "bytes": 0, "frames": 0, "not_on_wire": 0, "chunking_differs": 0, "max_pending": 0}
    for _ in range(n_streams):
        start = rng.randrange(len(frames))
        wire = corrupt(rng, frames[start : start + rng.randint(1, 40)])
        runs = []
        for _ in range(2):
            parser = codec.FrameParser(bid=rng.choice((codec.BID_MASTER, None)) if not runs else runs[0][1])
            got = []
            i = 0
            while i < len(wire):
                step = rng.choice((1, 3, 17, 64, 512, 4096))
                got += parser.feed(wire[i : i + step])
                totals["max_pending"] = max(totals["max_pending"], parser.pending)
                i += step
            got += parser.flush()
            runs.append((got, parser._bid))
        got = runs[0][0]
        totals["chunking_differs"] += got != runs[1][0]
        for f in got:
            raw = codec.encode_frame(f)
            if sum(raw[1:]) & 0xFF or raw not in wire:
                totals["not_on_wire"] += 1
        totals["streams"] += 1
        totals["bytes"] += len(wire)
        totals["frames"] += len(got)
    return totals
