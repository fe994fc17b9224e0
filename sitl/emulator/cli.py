"""``acf-bridge emulate INPUT --link PATH [--rate HZ] [--speed X] [--loop]``: an MTi on a pseudo-terminal.

INPUT is anything ``sitl.loaders.load`` reads (a recording, a raw Xsens ``.bin`` replayed as recorded, or
``scenario:NAME``). The emulator runs until the recording ends (forever with ``--loop``) or until
interrupted; ``--write-log FILE`` saves, at exit, the recording sample and CLOCK_MONOTONIC time of every
frame written (``.npz`` with ``sample_index`` and ``t_write_s``) for the harness.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os

import numpy as np

from bridge.errors import InputError
from sitl.argtypes import nonnegative_s, probability, time_window
from bridge.stop_signals import StopSignals

log = logging.getLogger(__name__)


def baud_rate(text: str) -> int:
    """argparse type: a baud rate an MTi can be set to (bridge.xsens.messages.BAUD_TO_CODE)."""
    from bridge.xsens.messages import BAUD_TO_CODE

    try:
        baud = int(text)
    except ValueError:
        baud = -1
    if baud not in BAUD_TO_CODE:
        raise argparse.ArgumentTypeError(f"{text!r}: not an MTi baud rate; give one of "
                                         f"{', '.join(map(str, sorted(BAUD_TO_CODE)))}")
    return baud


def _axes(text: str) -> str:
    from .core import parse_axis

    try:
        for axis in (a for a in text.split(",") if a.strip()):
            parse_axis(axis)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _writable_target(path: str, flag: str) -> None:
    """The folder that will hold ``path`` exists and may be written (checked before the emulator starts)."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"{flag} {path}", f"the folder {folder} does not exist", "create it or give another path")
    if not os.access(folder, os.W_OK):
        raise InputError(f"{flag} {path}", f"the folder {folder} is not writable",
                         "give a path in a folder you may write (e.g. /tmp)")
    if os.path.isdir(path):
        raise InputError(f"{flag} {path}", "is a folder", "give a file path inside it")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="INPUT", help="recording path, raw Xsens .bin, or scenario:NAME[?k=v]")
    parser.add_argument("--link", required=True, metavar="PATH", help="symlink to create to the pty slave")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="output rate before the driver configures one (default: the recording's)")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="playback speed, × real time (0: as fast as the reader takes it)")
    parser.add_argument("--loop", action="store_true", help="start again at the end of the recording")
    parser.add_argument("--baud", type=baud_rate, default=115200, help="the emulated device's baud rate")
    parser.add_argument("--legacy", action="store_true", help="emulate a legacy MTi (MTData 0x32)")
    parser.add_argument("--drop", type=probability, default=0.0, metavar="P", help="drop each frame with probability P")
    parser.add_argument("--corrupt", type=probability, default=0.0, metavar="P",
                        help="flip bytes in each frame with probability P")
    parser.add_argument("--stall", type=time_window, default=None, metavar="AT:SECONDS",
                        help="stop streaming at AT s (recording time) for SECONDS")
    parser.add_argument("--vanish", type=time_window, default=None, metavar="AT:SECONDS",
                        help="remove the port at AT s for SECONDS, then power up again")
    parser.add_argument("--sign", type=_axes, default="", metavar="SENSOR_AXIS[,...]",
                        help="send this axis of this sensor negated (a sign error), e.g. gyr_y or gyr_x,acc_z")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random faults")
    parser.add_argument("--write-log", default=None, metavar="FILE.npz", help="save the write log at exit")
    parser.add_argument("--events", default=None, metavar="FILE.jsonl", help="save the emulator events at exit")
    parser.add_argument("--linger", type=nonnegative_s, default=1.0, metavar="S",
                        help="keep the port open this long after the recording ends")


def run(args: argparse.Namespace) -> int:
    from sitl.loaders import load

    from .core import DeviceProfile, Faults

    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise InputError(f"--rate {args.rate:g}", "not a rate", "give a positive output rate in Hz, e.g. --rate 400")
    if not (math.isfinite(args.speed) and args.speed >= 0):
        raise InputError(f"--speed {args.speed:g}", "not a speed", "give 0 (as fast as read) or a positive factor")
    _writable_target(args.link, "--link")
    for flag, path in (("--write-log", args.write_log), ("--events", args.events)):
        if path:
            _writable_target(path, flag)
    recording = load(args.input)
    faults = Faults(drop_prob=args.drop, corrupt_prob=args.corrupt, flip_axes=args.sign, seed=args.seed)
    if args.stall:
        faults.stall_at_s, faults.stall_s = args.stall
    if args.vanish:
        faults.vanish_at_s, faults.vanish_s = args.vanish
    device = DeviceProfile.legacy_mti() if args.legacy else DeviceProfile()
    stop = StopSignals()  # (bridge/stop_signals.py: a handler that takes no lock)
    try:
        _emulate(args, recording, faults, device, stop)
    finally:
        stop.restore()
    return 0


def _emulate(args, recording, faults, device, stop: StopSignals) -> None:
    from .core import Emulator

    try:
        emulator = Emulator(recording, args.link, rate_hz=args.rate, speed=args.speed, loop=args.loop,
                            faults=faults, baudrate=args.baud, device=device)
    except ValueError as exc:  # the emulator's refusals of a combination of options (e.g. --legacy with --sign)
        raise InputError(str(exc)) from exc
    emulator.start()
    log.info("emulating %s (%d samples at %.1f Hz) on %s", recording.name, len(recording.t_s),
             recording.rate_hz, args.link)
    try:
        while stop.wait(0.0) is None:  # (a stop signal now, or none)
            if emulator.finished.wait(0.2):
                stop.wait(args.linger)
                break
    finally:
        emulator.stop()
        if args.write_log:
            wl = emulator.write_log()
            np.savez(args.write_log, sample_index=wl.sample_index, t_write_s=wl.t_write_s)
        if args.events:
            with open(args.events, "w") as fh:
                for ev in emulator.events():
                    fh.write(json.dumps(ev, default=str) + "\n")
    log.info("emulator done: %d frames written", emulator.frames_written)
