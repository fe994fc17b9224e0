"""Throughput of the XBus parser and the MTData2 decoder on the recorded MTi-G-710 streams.

Prints frames/s for: the parser fed the whole stream at once, in 4 KiB chunks (a serial read) and
byte by byte; MTData2 decoding; the full path to ImuSample (general, and by the stream layout's one struct as the
daemon reads it); and, as a peer measured in the same run, a
plain scan that only finds preambles and checks checksums with nothing else. Target: > 100,000 frames/s
(fifty times a 2 kHz MTi) for the parser. Then the crafted streams of the resynchronisation tests (issue
13: 2048-byte frames each followed by a junk byte, at several read sizes) and, with ``--fuzz N``, the
fuzzer over N corrupted streams (crashes, frames not on the wire, chunking-dependent results, memory).

    .venv/bin/python benchmarks/bench_xbus.py [--repeat N] [--fuzz 100000]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bridge.xsens import codec, mtdata2  # noqa: E402
from bridge.xsens.samples import SampleBuilder  # noqa: E402

sys.path.insert(0, str(ROOT / "tests" / "bridge" / "xsens"))
from xbus_streams import big_frames_with_junk, fuzz, parse_in_chunks, recovered  # noqa: E402

FIXTURES = ROOT / "tests" / "fixtures" / "xsens"


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _peer_scan(stream: bytes) -> int:
    """The least a parser must do: find each preamble and sum each frame (no resync logic, no objects)."""
    n, i, count = len(stream), 0, 0
    while i + 4 <= n:
        length = stream[i + 3]
        end = i + 4 + length
        if sum(stream[i + 1 : end + 1]) & 0xFF == 0:
            count += 1
        i = stream.find(b"\xfa", end + 1)
        if i < 0:
            break
    return count


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--copies", type=int, default=50, help="the recordings are concatenated this many times")
    ap.add_argument("--fuzz", type=int, default=0, metavar="N", help="also run the fuzzer over N corrupted streams")
    args = ap.parse_args()
    logging.disable(logging.WARNING)  # the concatenated copies make the counter jump back: expected here
    one = b"".join((d / "output.bin").read_bytes() for d in sorted(FIXTURES.iterdir()) if (d / "output.bin").is_file())
    stream = one * args.copies
    frames = codec.FrameParser().feed(stream)
    n = len(frames)
    print(f"{n} frames, {len(stream) / 1e6:.2f} MB ({len(stream) / n:.0f} bytes per frame)")

    def whole():
        assert len(codec.FrameParser().feed(stream)) == n

    def chunked(size):
        def run():
            p = codec.FrameParser()
            got = 0
            for i in range(0, len(stream), size):
                got += len(p.feed(stream[i : i + size]))
            assert got == n
        return run

    small = one * 2
    n_small = len(codec.FrameParser().feed(small))

    def bytewise():
        p = codec.FrameParser()
        got = 0
        for i in range(len(small)):
            got += len(p.feed(small[i : i + 1]))
        assert got == n_small

    def decode():
        for f in frames:
            mtdata2.decode(f.data)

    def samples():
        b = SampleBuilder(rate_hz=100)
        for f in codec.FrameParser().feed(stream):
            b.build(mtdata2.decode(f.data))

    rows = [
        ("parser, whole stream", _best(whole, args.repeat), n),
        ("parser, 4 KiB chunks", _best(chunked(4096), args.repeat), n),
        ("parser, 64-byte chunks", _best(chunked(64), args.repeat), n),
        ("parser, byte by byte", _best(bytewise, max(1, args.repeat // 2)), n_small),
        ("MTData2 decode", _best(decode, args.repeat), n),
        ("bytes -> ImuSample", _best(samples, max(1, args.repeat // 2)), n),
        ("peer: bare preamble+checksum scan", _best(lambda: _peer_scan(stream), args.repeat), n),
    ]
    peer = rows[-1][2] / rows[-1][1]
    print(f"{'path':<36}{'frames/s':>14}{'vs peer':>10}")
    for name, seconds, count in rows:
        rate = count / seconds
        print(f"{name:<36}{rate:>14,.0f}{rate / peer:>10.2f}")
    parser_rate = rows[1][2] / rows[1][1]
    print(f"target > 100,000 frames/s (4 KiB chunks): {'met' if parser_rate > 100_000 else 'NOT met'}")

    print("\nper-sample stages, one frame per read (what a 400 Hz stream gives), the daemon's output layout:")
    per_read = [mtdata2.encode_frame([
        (mtdata2.PACKET_COUNTER, k % 65536), (mtdata2.SAMPLE_TIME_FINE, 1_000_000 + 25 * k), (mtdata2.STATUS_WORD, 3),
        (mtdata2.ACCELERATION, (0.01 * (k % 7), -0.02, 9.81)), (mtdata2.RATE_OF_TURN, (0.001, 0.002 * (k % 5), -0.003)),
        (mtdata2.MAGNETIC_FIELD, (0.4, 0.1, -0.9))]) for k in range(20_000)]
    one_each = [codec.decode(f) for f in per_read]
    decoded = [mtdata2.decode(f.data) for f in one_each]

    def feed_each():
        p = codec.FrameParser()
        for f in per_read:
            p.feed(f)

    def decode_each():
        for f in one_each:
            mtdata2.decode(f.data)

    def build_each():
        b = SampleBuilder(rate_hz=400)
        for d in decoded:
            b.build(d)

    def whole_each():
        p, b = codec.FrameParser(), SampleBuilder(rate_hz=400)
        for f in per_read:
            for fr in p.feed(f):
                b.build(mtdata2.decode(fr.data))

    from bridge.xsens.layout import FrameLayout

    layout = FrameLayout.compile(one_each[0])

    def known_each():  # the daemon's session once it knows the stream's layout: one struct per frame
        p, b = codec.FrameParser(), SampleBuilder(rate_hz=400)
        for f in per_read:
            for values in p.feed_known(f, layout)[0]:
                b.build_values(*values)

    stages = [("parse (feed one frame)", feed_each), ("decode MTData2", decode_each), ("build ImuSample", build_each),
              ("bytes -> ImuSample", whole_each), ("bytes -> ImuSample by the layout's struct", known_each)]
    print("  " + "   ".join(f"{name} {_best(fn, args.repeat) / len(per_read) * 1e6:.2f} µs" for name, fn in stages))

    print("\ncrafted streams (510 frames of 2048 data bytes, one junk byte after each): frames recovered, garbage")
    for kind in ("embedded", "sparse", "dense"):
        wire, real = big_frames_with_junk(510, seed=1, fake_headers=kind)
        cells = []
        for size in (1, 512, 4096, len(wire)):
            if size == 1 and kind == "dense":
                cells.append("   (skipped)")
                continue
            t0 = time.perf_counter()
            hits, extra = recovered(parse_in_chunks(codec.FrameParser, wire, [size]), real)
            cells.append(f"{hits:>4}/510 +{extra} {time.perf_counter() - t0:4.1f}s")
        print(f"  {kind:<9} reads of 1, 512, 4096 B, whole: " + " | ".join(cells))

    if args.fuzz:
        t0 = time.perf_counter()
        totals = fuzz(args.fuzz, seed=1)
        dt = time.perf_counter() - t0
        print(f"\nfuzzer: {totals['streams']:,} corrupted streams, {totals['bytes'] / 1e6:.1f} MB in {dt:.0f} s: "
              f"{totals['frames']:,} frames out, {totals['not_on_wire']} not on the wire or with a bad checksum, "
              f"{totals['chunking_differs']} streams whose frames depended on the chunking, at most "
              f"{totals['max_pending']:,} bytes held (bound {codec.MAX_LOOKAHEAD_BYTES:,}); 0 exceptions")
    return 0


if __name__ == "__main__":
    sys.exit(main())
