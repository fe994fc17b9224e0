"""``acf-bridge xsens dump INPUT [--format jsonl|csv]`` and ``acf-bridge xsens info --port PORT``.

``dump`` decodes a byte stream — a file of raw bytes, or a serial port (read as it comes; ``--configure HZ``
first sets the MTi up for the estimators' outputs) — and prints one line per data message. jsonl:
``{"mid": 54, "packets": {NAME: VALUE, ...}}`` with the packet names of xbus.md; numbers or lists of
numbers as values, objects for composite packets, hex strings for packets it does not know. csv: one column
per number (``Acceleration.x``, ``UtcTime.ns``, ``Quaternion.w`` …), over the packets seen.
Legacy MTData (0x32) needs its layout: ``--legacy-mode`` and ``--legacy-settings`` (hex), as configured.

``info`` wakes the device into config mode (finding its baud rate), prints its id, product code, firmware
and output configuration, and puts it back into measurement. Exit status 2, with one line naming the port
and the fix, for a port that is missing or cannot be opened or a device that does not answer (like
``dump``'s missing input).
"""
from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import stat
import sys
import time
from typing import Any, Iterator

from . import codec, legacy, messages as xm, mtdata2

log = logging.getLogger(__name__)

_VECTOR_KEYS = {3: ("x", "y", "z"), 4: ("w", "x", "y", "z"), 2: ("0", "1")}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    dump = sub.add_parser("dump", help="decode a raw byte file or a serial port, one line per data message")
    dump.add_argument("input", metavar="INPUT", help="file of raw MTi bytes, or a serial port (/dev/ttyUSB0)")
    dump.add_argument("--format", choices=("jsonl", "csv"), default="jsonl")
    dump.add_argument("--baud", type=int, default=115200, help="serial port baud rate")
    dump.add_argument("--seconds", type=float, default=None, help="stop reading a port after this long")
    dump.add_argument("--configure", type=float, default=None, metavar="HZ",
                      help="on a port: configure the estimators' outputs at HZ first")
    dump.add_argument("--legacy-mode", type=lambda s: int(s, 16), default=None, metavar="HEX",
                      help="OutputMode of legacy MTData (0x32) messages, e.g. 0802")
    dump.add_argument("--legacy-settings", type=lambda s: int(s, 16), default=None, metavar="HEX",
                      help="OutputSettings of legacy MTData messages, e.g. 00000001")
    dump.add_argument("--output", "-o", default=None, help="write here instead of stdout")
    info = sub.add_parser("info", help="identify the MTi on a serial port")
    info.add_argument("--port", required=True, help="serial port, e.g. /dev/ttyUSB0")
    info.add_argument("--baud", type=int, default=115200, help="baud rate to try first (others are searched)")
    info.add_argument("--timeout", type=float, default=0.5, help="seconds to wait for each answer")


def _is_port(path: str) -> bool:
    try:
        return stat.S_ISCHR(os.stat(path).st_mode)
    except OSError:
        return False


def _file_chunks(path: str) -> Iterator[bytes]:
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(1 << 20)
            if not chunk:
                return
            yield chunk


def _port_chunks(args) -> Iterator[bytes]:
    from .session import MtiSession

    chunks: list[bytes] = []
    session = MtiSession(args.input, baudrate=args.baud, rate_hz=args.configure or 100.0,
                         raw_sink=chunks.append)
    if args.configure:
        info = session.connect()
        chunks.clear()  # what was read while configuring is not the stream asked for
        log.info("%s: %s", args.input, info.text())
    else:
        session._open(args.baud)
    end = None if args.seconds is None else time.monotonic() + args.seconds
    try:
        while end is None or time.monotonic() < end:
            session._read_chunk(0.1)
            if chunks:
                yield b"".join(chunks)
                chunks.clear()
    finally:
        session.close()


def messages(chunks: Iterator[bytes], legacy_format: legacy.LegacyFormat | None,
             source: str = "input") -> Iterator[dict[str, Any]]:
    """``{"mid", "packets"}`` per data message of a byte stream."""
    parser = codec.FrameParser(bid=None)
    decoded = 0
    for chunk in chunks:
        for frame in parser.feed(chunk):
            for msg in _message(frame, legacy_format):
                decoded += 1
                yield msg
    cut = parser.pending
    for frame in parser.flush():
        yield from _message(frame, legacy_format)
    if cut:
        log.warning("%s: the stream ends inside a frame: the tail (%d bytes) was cut; read %d bytes, %d data "
                    "messages", source, cut, parser.bytes_fed - cut, decoded)
    if decoded == 0 and parser.bytes_fed:
        from bridge.errors import InputError

        raise InputError(source, f"no XBus data message in {parser.bytes_fed} bytes",
                         "give the raw bytes an MTi sends (e.g. a file of 'acf-bridge run --record')")
    if parser.bytes_dropped:
        log.warning("%d byte(s) outside valid frames (%d bad checksums)", parser.bytes_dropped,
                    parser.bad_checksums)


def _message(frame: codec.Frame, legacy_format) -> Iterator[dict[str, Any]]:
    if frame.mid == xm.MTDATA2:
        yield {"mid": frame.mid, "packets": mtdata2.decode(frame.data)}
    elif frame.mid == xm.MTDATA:
        if legacy_format is None:
            log.warning("legacy MTData (0x32) skipped: give --legacy-mode and --legacy-settings to decode it")
            return
        try:
            yield {"mid": frame.mid, "packets": legacy_format.decode(frame.data)}
        except ValueError as exc:
            log.warning("%s", exc)
    elif frame.mid == xm.ERROR:
        log.warning("%s", xm.error_text(frame.data[0] if frame.data else 0))


def flatten(packets: dict[str, Any]) -> dict[str, Any]:
    """One column per number: ``Acceleration.x``, ``UtcTime.ns``; lists of objects as JSON text."""
    row: dict[str, Any] = {}
    for name, value in packets.items():
        _flatten_into(row, name, value)
    return row


def _flatten_into(row: dict, key: str, value: Any) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten_into(row, f"{key}.{k}", v)
    elif isinstance(value, tuple):
        names = _VECTOR_KEYS.get(len(value)) or tuple(str(i) for i in range(len(value)))
        for k, v in zip(names, value):
            row[f"{key}.{k}"] = v
    elif isinstance(value, list):
        row[key] = json.dumps(mtdata2.to_jsonable(value))
    elif isinstance(value, (bytes, bytearray)):
        row[key] = value.hex()
    else:
        row[key] = value


def _dump(args) -> int:
    fmt = None
    if args.legacy_mode is not None or args.legacy_settings is not None:
        fmt = legacy.LegacyFormat(args.legacy_mode or 0, args.legacy_settings or 0)
    if _is_port(args.input):
        chunks = _port_chunks(args)
    elif os.path.exists(args.input):
        from bridge.errors import check_readable_file

        check_readable_file(args.input, "byte stream")  # a folder, no permission, 0 bytes: one line, exit 2
        chunks = _file_chunks(args.input)
    else:
        log.error("%s: no such file or serial port — give a file of raw MTi bytes or a port like /dev/ttyUSB0",
                  args.input)
        return 2
    out = open(args.output, "w", newline="") if args.output else sys.stdout
    try:
        if args.format == "jsonl":
            for msg in messages(chunks, fmt, args.input):
                out.write(json.dumps({"mid": msg["mid"], "packets": mtdata2.to_jsonable(msg["packets"])}) + "\n")
        else:
            rows = []
            columns: dict[str, None] = {"mid": None}
            for msg in messages(chunks, fmt, args.input):
                row = {"mid": msg["mid"], **flatten(msg["packets"])}
                columns.update(dict.fromkeys(row))
                rows.append(row)
            writer = csv.DictWriter(out, fieldnames=list(columns), restval="")
            writer.writeheader()
            writer.writerows(rows)
    except BrokenPipeError:
        return 0
    finally:
        if out is not sys.stdout:
            out.close()
    return 0


def _info(args) -> int:
    from .session import MtiSession, XsensError

    if not os.path.exists(args.port):
        # a wrong input, like dump's missing file: status 2
        log.error("serial port %s: does not exist — check that the MTi is plugged in and the path "
                  "(ls -l /dev/serial/by-id/ shows the names of USB serial devices)", args.port)
        return 2
    session = MtiSession(args.port, baudrate=args.baud, timeout_s=args.timeout)
    try:
        session._open(args.baud)
        baud = session.find_baudrate()
        info = session.identify(baud)
        print(f"port:         {args.port}")
        print(f"baud rate:    {baud}" + (f" (not the {args.baud} asked for)" if baud != args.baud else ""))
        print(f"device id:    {info.device_id:08X}")
        print(f"product code: {info.product_code}")
        print(f"firmware:     {info.firmware}")
        print(f"generation:   {'legacy MTi / MTi-G (MTData 0x32)' if info.legacy else 'MTData2 (0x36)'}")
        if info.legacy:
            fmt = session.read_legacy_format()
            print(f"output mode:  0x{fmt.output_mode:04X}, settings 0x{fmt.output_settings:08X}, "
                  f"{fmt.data_length} bytes at {session.builder.rate_hz:g} Hz: "
                  + ", ".join(f[0] for f in fmt.fields))
        else:
            print("outputs:")
            for did, rate in session.output_configuration():
                kind = mtdata2.PACKETS.get(did & 0xFFF0, ("", "raw", 0))[1]
                fmt_name = mtdata2.FORMAT_NAMES[mtdata2.number_format(did)] if kind in ("num", "latlon") else ""
                print(f"  0x{did:04X} {mtdata2.packet_name(did):<18} {fmt_name:<8} "
                      f"{'every sample' if rate == 0xFFFF else f'{rate} Hz'}")
        session.go_to_measurement()
    except XsensError as exc:  # the port or the device the user named: as for 'xsens dump' (issue 13)
        log.error("%s", exc)
        return 2
    finally:
        session.close()
    return 0


def run(args: argparse.Namespace) -> int:
    return _dump(args) if args.action == "dump" else _info(args)
